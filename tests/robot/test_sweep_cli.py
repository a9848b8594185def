"""`clasp robot sweep` and `clasp robot voxelize` end to end: outputs, a contact with known ground
truth, the rerun recording, and one-line errors (exit 2) for bad logs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch
from clitools import assert_recording_holds, run_cli

from clasp_perception.io import LogWriter, RobotMeta
from clasp_perception.io.objects import write_object
from clasp_perception.robot.collision import RobotCollider
from clasp_perception.robot.model import RobotModel
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA, box_and_cylinder_scene, head_camera_pose
from clasp_perception.types import JointSample, ObjectObservation, VoxelGrid, make_transform, transform_points

BIN = Path(sys.executable).parent
JOINTS = [f"iiwa_joint_{i}" for i in range(1, 8)]
IIWA = RobotMeta(urdf="iiwa14", joints=JOINTS, contact_torque_threshold=2.0)
DT = 0.05


@pytest.fixture(scope="module")
def iiwa() -> RobotModel:
    return RobotModel.load("iiwa14")


def reach(model: RobotModel, tip_world, q0=(0.0, 0.6, 0.0, -1.2, 0.0, 1.2, 0.0)) -> np.ndarray:
    """(7,) configuration putting gripper_tip at ``tip_world`` with the gripper pointing down
    (damped least squares on float64 FK, within the joint limits)."""
    q = torch.tensor(q0, dtype=torch.float64, requires_grad=True)
    target = torch.as_tensor(tip_world, dtype=torch.float64)
    down = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    opt = torch.optim.LBFGS([q], max_iter=200, line_search_fn="strong_wolfe")

    def loss():
        opt.zero_grad()
        T = model.forward_kinematics(q[None])["gripper_tip"][0]
        value = (T[:3, 3] - target).square().sum() + 0.1 * (T[:3, 2] - down).square().sum() + 1e-4 * q.square().sum()
        value.backward()
        return value

    opt.step(loss)
    q = q.detach().numpy()
    assert np.all((q >= model.lower) & (q <= model.upper))
    tip = model.forward_kinematics(torch.from_numpy(q[None]))["gripper_tip"][0, :3, 3].numpy()
    assert np.linalg.norm(tip - np.asarray(tip_world)) < 2e-3
    return q


def path(a: np.ndarray, b: np.ndarray, n: int) -> list[np.ndarray]:
    """n joint-space samples from a (excluded) to b (included)."""
    return [a + (b - a) * k / n for k in range(1, n + 1)]


def samples_of(configurations: list[np.ndarray], contacts: set[int], t0: float = 0.0) -> list[JointSample]:
    """Joint samples DT apart; tau_ext above the 2 N·m threshold on joint 7 at the indices in contacts."""
    out = []
    for k, q in enumerate(configurations):
        tau = np.zeros(7)
        if k in contacts:
            tau[6] = 3.0
        out.append(JointSample(t=t0 + DT * k, positions=q, tau_ext=tau, contact=None))
    return out


# --------------------------------------------------------------------------------------------
# End to end on a rendered tabletop log
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tabletop_log(tmp_path_factory, iiwa):
    """Log: one rendered frame of the box-and-cylinder scene; the arm descends onto the box top
    (contact), retreats, moves above the cylinder and rests, then descends onto it (contact)."""
    root = tmp_path_factory.mktemp("sweep")
    scene = box_and_cylinder_scene()
    camera = head_camera_pose()
    home = reach(iiwa, (0.45, 0.0, 0.45))
    above_box, on_box = reach(iiwa, (0.70, 0.15, 0.30)), reach(iiwa, (0.70, 0.15, 0.125))
    above_cyl, on_cyl = reach(iiwa, (0.75, -0.15, 0.30)), reach(iiwa, (0.75, -0.15, 0.155))
    qs = [home, *path(home, above_box, 8), *path(above_box, on_box, 8)]
    first_contact = len(qs) - 1
    qs += [*path(on_box, above_box, 6), *path(above_box, above_cyl, 8), *[above_cyl] * 8]
    qs += path(above_cyl, on_cyl, 8)
    with LogWriter(root / "log", DEFAULT_CAMERA, camera, robot=IIWA) as log:
        log.add_frame(scene.render(DEFAULT_CAMERA, camera))
        for sample in samples_of(qs, {first_contact, len(qs) - 1}):
            log.add_joint_sample(sample)
    return root / "log"


@pytest.fixture(scope="module")
def tabletop_sweep(tabletop_log):
    out = tabletop_log.parent / "out"
    rrd = tabletop_log.parent / "sweep.rrd"
    proc = subprocess.run(
        [BIN / "clasp", "robot", "sweep", tabletop_log, "--out", out, "--rrd", rrd, "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return out, rrd


def test_sweep_writes_grids_and_summary(tabletop_sweep):
    out, _ = tabletop_sweep
    summary = json.loads((out / "summary.json").read_text())
    assert [m["index"] for m in summary["measurements"]] == [0, 1, 2]
    m0, m1, m2 = summary["measurements"]
    assert m0["contact_t"] == pytest.approx(16 * DT) and m0["distal_joint"] == "iiwa_joint_7"
    assert m1["contact_t"] is None and m2["contact_t"] is not None
    assert m0["free_configurations"] == 16 and m0["t_range"] == pytest.approx([0.0, 15 * DT])
    assert [o["id"] for o in summary["objects"]] == [1, 2]
    for obj in summary["objects"]:
        with np.load(out / obj["file"]) as data:
            swept, chs = data["swept_free"], data["chs"]
            assert swept.shape == (3, 64, 64, 64) and swept.dtype == np.bool_
            assert chs.shape == (2, 64, 64, 64) and chs.dtype == np.bool_
            assert data["chs_measurement"].tolist() == [0, 2]
            assert data["chs_time"] == pytest.approx([m0["contact_t"], m2["contact_t"]])
            assert float(data["voxel_size"]) == pytest.approx(0.007) and data["T_world_grid"].shape == (4, 4)
            assert np.all(swept[1:] >= swept[:-1])  # cumulative: non-decreasing
            assert not np.any(chs[0] & swept[0]) and not np.any(chs[1] & swept[2])
            assert obj["swept_free_voxels"] == [int(s.sum()) for s in swept]
            assert obj["chs_voxels"] == [int(c.sum()) for c in chs]
    box, cylinder = summary["objects"]
    assert box["swept_free_voxels"][0] > 1000 and box["chs_voxels"][0] > 10
    assert cylinder["swept_free_voxels"][2] > cylinder["swept_free_voxels"][1] and cylinder["chs_voxels"][1] > 10
    # the box grid does not reach the cylinder contact: that empty CHS is reported
    assert box["chs_voxels"][1] == 0
    assert any("measurement 2" in w and "object 1" in w for w in summary["warnings"])
    assert not list(out.parent.glob(".out.tmp-*"))


def test_sweep_recording_verifies_and_holds_robot_and_chs(tabletop_sweep):
    _, rrd = tabletop_sweep
    expected = {
        "/world/robot/iiwa_link_4": ["Transform3D"],
        "/world/robot/gripper_palm/collision": ["Mesh3D"],
        "/world/objects/obj_1/grid/swept_free": ["Points3D"],
        "/world/objects/obj_1/grid/chs_0": ["Boxes3D"],
        "/world/objects/obj_2/grid/chs_1": ["Boxes3D"],
        "/world/objects/obj_2/grid/known_free": ["Points3D"],
    }
    assert_recording_holds(rrd, expected)


# --------------------------------------------------------------------------------------------
# A contact with known ground truth
# --------------------------------------------------------------------------------------------


def test_chs_holds_the_true_contact_point(tmp_path, iiwa, capfd):
    """The arm swings (joint 1) its palm's +y face into a 3 cm box: the first sample in collision
    (fcl) is the contact; the CHS holds the voxel of a contact point on the palm's surface."""
    q_c = reach(iiwa, (0.6, 0.0, 0.25))
    T_palm = iiwa.forward_kinematics(torch.from_numpy(q_c[None]))["gripper_palm"][0].numpy()
    R = T_palm[:3, :3]
    # box overlapping the palm's +y face (palm y = 0.07) by 1 cm; the true point: on that face
    box = o3d.geometry.TriangleMesh.create_box(0.03, 0.03, 0.03).translate([-0.015, -0.015, -0.015])
    box.transform(T_palm @ make_transform(np.eye(3), [0.0, 0.07 + 0.015 - 0.01, 0.02]))
    p = transform_points(T_palm, np.array([[0.0, 0.07, 0.02]]))[0]

    radius = np.linalg.norm(p[:2])
    tangent = np.array([-p[1], p[0], 0.0]) / radius  # motion of p as joint 1 increases
    sign = np.sign(tangent @ R[:, 1])  # swing so that the palm's +y face leads
    qs = []
    for k in range(-8, 1):
        q = q_c.copy()
        q[0] += sign * k * 0.012 / radius  # 1.2 cm steps at p
        qs.append(q)
    collider = RobotCollider(iiwa)
    assert collider.in_collision(qs[-1], [box]) and not collider.in_collision(qs[-2], [box])
    assert not any(collider.in_collision(q, [box]) for q in qs[:-1])
    assert collider.colliding_links(qs[-1], [box]) == ["gripper_palm"]

    # an object grid aligned with the palm, p at the centre of voxel (16, 16, 16)
    size, n = 0.007, 32
    T_world_grid = make_transform(R, p - R @ np.full(3, 16.5 * size))
    occupied = VoxelGrid(torch.zeros((n, n, n), dtype=torch.bool), size, T_world_grid)
    centres = occupied.centers_world()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
    inside = scene.compute_signed_distance(o3d.core.Tensor(centres.astype(np.float32))).numpy() < 0
    occupied.values = torch.from_numpy(inside.reshape(n, n, n))
    free = VoxelGrid(torch.zeros((n, n, n), dtype=torch.bool), size, T_world_grid)
    write_object(tmp_path / "perceived" / "objects" / "obj_1.npz", ObjectObservation(1, occupied, free, p[None]))
    # the contact's torques: J_p^T f of a force at p, 20 N into the palm's +y face and 40 N along
    # it (2.8 N·m about joint 7)
    J = iiwa.jacobian(torch.from_numpy(q_c[None]), "gripper_palm", torch.tensor([0.0, 0.07, 0.02]).to(torch.float64))
    tau = J[0, :3].numpy().T @ (-20.0 * R[:, 1] + 40.0 * R[:, 0])
    samples = samples_of(qs, set())
    samples[-1] = JointSample(samples[-1].t, qs[-1], tau_ext=tau, contact=None)
    with LogWriter(tmp_path / "log", DEFAULT_CAMERA, np.eye(4), robot=IIWA) as log:
        for sample in samples:
            log.add_joint_sample(sample)

    code, _, err = run_cli(
        ["robot", "sweep", tmp_path / "log", "--out", tmp_path / "out", "--objects", tmp_path / "perceived", "-q"],
        capfd,
    )
    assert code == 0, err
    with np.load(tmp_path / "out" / "obj_1.npz") as data:
        chs, swept = data["chs"][0], data["swept_free"][0]
    assert chs[16, 16, 16], "the voxel of the true contact point"
    assert swept.sum() > 100 and not np.any(chs & swept)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["measurements"][0]["distal_joint"] == "iiwa_joint_7" and summary["warnings"] == []
    assert summary["torque_tolerance"] == 0.1  # localized by default
    # --localize-contacts off: the paper's CHS, which holds the localized one
    args = ["robot", "sweep", tmp_path / "log", "--out", tmp_path / "paper", "--objects", tmp_path / "perceived"]
    code, _, err = run_cli([*args, "--localize-contacts", "off", "-q"], capfd)
    assert code == 0, err
    with np.load(tmp_path / "paper" / "obj_1.npz") as data:
        paper = data["chs"][0]
    assert json.loads((tmp_path / "paper" / "summary.json").read_text())["torque_tolerance"] is None
    assert np.all(paper >= chs) and paper.sum() > chs.sum()
    for bad in ("-1", "none"):
        code, _, err = run_cli([*args, "--localize-contacts", bad, "-q"], capfd)
        assert code == 2 and f"--localize-contacts must be a number ≥ 0 or off, got {bad!r}" in err, err


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


def _joint_log(path: Path, robot: RobotMeta = IIWA, with_tau: bool = True) -> Path:
    qs = [np.full(7, 0.1 * k) for k in range(4)]
    with LogWriter(path, DEFAULT_CAMERA, np.eye(4), robot=robot) as log:
        for sample in samples_of(qs, {3}):
            log.add_joint_sample(sample if with_tau else JointSample(sample.t, sample.positions))
    return path


def _set_urdf(log: Path, urdf: str) -> None:
    meta = json.loads((log / "meta.json").read_text())
    meta["robot"]["urdf"] = urdf
    (log / "meta.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("case", ["unknown_joints", "nan", "no_torque_or_contact", "urdf_missing", "urdf_malformed"])
def test_bad_log_one_line_exit_2(case, tmp_path, capfd):
    log = tmp_path / "log"
    if case == "unknown_joints":
        _joint_log(log, RobotMeta(urdf="iiwa14", joints=[f"kuka_joint_{i}" for i in range(1, 8)]))
        expected = ["meta.json", "unknown joints 'kuka_joint_1'"]
    elif case == "nan":
        _joint_log(log)
        lines = (log / "joints.csv").read_text().splitlines()
        cells = lines[2].split(",")
        cells[3] = "nan"
        lines[2] = ",".join(cells)
        (log / "joints.csv").write_text("\n".join(lines) + "\n")
        expected = ["joints.csv:3", "iiwa_joint_3", "finite"]
    elif case == "no_torque_or_contact":
        _joint_log(log, with_tau=False)
        expected = ["joints.csv", "neither tau_ext"]
    elif case == "urdf_missing":
        _set_urdf(_joint_log(log), "robots/missing.urdf")
        expected = ["missing.urdf", "not found"]
    else:
        _set_urdf(_joint_log(log), "bad.urdf")
        (log / "bad.urdf").write_text("<robot name='bad'>\n  <link name='a'>\n</robot>\n")
        expected = ["bad.urdf", "not well-formed"]
    code, _, err = run_cli(["robot", "sweep", log, "--out", tmp_path / "out", "-q"], capfd)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    for text in expected:
        assert text in lines[0], (text, lines[0])
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------------
# voxelize
# --------------------------------------------------------------------------------------------


def test_voxelize_centres_lie_on_the_robot(tmp_path, iiwa, capfd):
    out = tmp_path / "f.npz"
    code, _, err = run_cli(
        ["robot", "voxelize", "iiwa14", "--q", "0,0,0,0,0,0,0", "--voxel-size", 0.01, "--out", out], capfd
    )
    assert code == 0, err
    with np.load(out) as data:
        centres, size = data["centers"], float(data["voxel_size"])
    assert size == 0.01 and centres.dtype == np.float64 and len(centres) > 10_000
    assert np.allclose(np.round(centres / size - 0.5), centres / size - 0.5, atol=1e-6)  # origin on the lattice
    poses = iiwa.forward_kinematics(torch.zeros((1, 7), dtype=torch.float64))
    query = o3d.core.Tensor(centres.astype(np.float32))
    distance = np.full(len(centres), np.inf)
    for link, shapes in iiwa.collision.items():
        for shape in shapes:
            scene = o3d.t.geometry.RaycastingScene()
            mesh = shape.to_mesh().transform(poses[link][0].numpy())
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            distance = np.minimum(distance, scene.compute_signed_distance(query).numpy())
    assert np.all(distance <= size), distance.max()
