"""A simulated wrist-camera (eye-in-hand) log: the reader places each frame where the simulator
took it, from calibration.json and the joint states; perception, `clasp robot sweep` and `clasp
run` see the moving camera; the arm is masked out; bad calibrations and stamps are refused."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from clitools import run_cli

from clasp_perception.errors import ClaspError
from clasp_perception.io import LogReader, open_log
from clasp_perception.robot.model import RobotModel
from clasp_perception.simulation.scenes import table_mesh
from clasp_perception.simulation.simulator import (
    T_GRIPPER_CAMERA,
    WRIST_FRAMES,
    WRIST_LINK,
    SimulationConfig,
    simulate,
)
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA, SceneObject, TabletopScene, box_mesh
from clasp_perception.types import invert_transform, make_transform, tum_from_transform


@pytest.fixture(scope="module")
def wrist(tmp_path_factory):
    """A noise-free wrist log of shallow_box with one (free) motion, and its summary."""
    out = tmp_path_factory.mktemp("wrist") / "log"
    summary = simulate("shallow_box", out, SimulationConfig(seed=0, noise_sigma=None, motions=1, camera="wrist"))
    return out, summary


def copy_log(log: Path, to: Path) -> Path:
    shutil.copytree(log, to)
    return to


def rewrite_frames(log: Path, change) -> None:
    """frames.csv's rows (lists of cells, header first) through ``change``."""
    with open(log / "frames.csv", newline="") as f:
        rows = list(csv.reader(f))
    with open(log / "frames.csv", "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(change(rows))


def test_each_frame_is_placed_where_the_simulator_took_it(wrist):
    log, summary = wrist
    reader = LogReader(log)
    assert reader.meta.eye_in_hand.gripper_link == WRIST_LINK and not reader.meta.has_poses
    frames = list(reader.frames())
    assert len(frames) == WRIST_FRAMES == len(summary["frames"])
    for frame, truth in zip(frames, summary["frames"]):
        assert frame.t == truth["t"]
        np.testing.assert_allclose(frame.T_world_camera, truth["T_world_camera"], atol=1e-9)
    centres = np.array([f.camera_position for f in frames])
    assert np.linalg.norm(centres[1:] - centres[:-1], axis=1).min() > 0.01  # the camera moves between frames


def test_frames_between_joint_samples_get_the_pose_at_the_interpolated_joints(wrist, tmp_path):
    log = copy_log(wrist[0], tmp_path / "log")
    shift = 0.0037  # s: between two 100 Hz joint samples
    rewrite_frames(log, lambda rows: [rows[0], *([f"{float(r[0]) + shift!r}", *r[1:]] for r in rows[1:])])
    # The expected pose from joints.csv by numpy (np.interp per joint) and a plain FK call.
    with open(log / "joints.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    meta = json.loads((log / "meta.json").read_text())
    t = np.array([float(r["t"]) for r in rows])
    q = np.array([[float(r[j]) for j in meta["robot"]["joints"]] for r in rows])
    model = RobotModel.load("iiwa14")
    assert model.joint_names == meta["robot"]["joints"]
    for frame in LogReader(log).frames():
        q_t = np.array([np.interp(frame.t, t, q[:, j]) for j in range(q.shape[1])])
        expected = model.forward_kinematics(q_t)[WRIST_LINK][0].numpy() @ T_GRIPPER_CAMERA
        np.testing.assert_allclose(frame.T_world_camera, expected, atol=1e-9)


def test_noise_free_points_of_every_frame_lie_on_the_ground_truth(wrist):
    log, _ = wrist
    reader = LogReader(log)
    scene = o3d.t.geometry.RaycastingScene()
    for obj in reader.groundtruth():
        mesh = o3d.io.read_triangle_mesh(str(obj["mesh"])).transform(obj["T_world_object"])
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(table_mesh()))
    for frame in reader.frames():
        points, _ = frame.points_world()
        assert len(points) > 100_000
        assert scene.compute_distance(o3d.core.Tensor(points)).numpy().max() < 1e-3


def test_the_arm_is_rendered_and_masked_out():
    table = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 0.01).translate([-0.5, -0.5, -0.01])
    box = box_mesh((0.1, 0.1, 0.1), (0.0, 0.0), 0.0)
    scene = TabletopScene([SceneObject(1, "box", box)], table, 0.0)
    T = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 1.0])  # 1 m above, looking down
    arm = o3d.geometry.TriangleMesh.create_box(0.05, 1.0, 0.05).translate([-0.025, -0.5, 0.5])  # a bar across
    plain, masked = scene.render(DEFAULT_CAMERA, T), scene.render(DEFAULT_CAMERA, T, robot=[arm])
    # where the bar is: no reading, no label; elsewhere the frame is the same; the box behind it is hidden
    bar = np.zeros(plain.depth.shape, bool)
    u = DEFAULT_CAMERA.fx * 0.025 / 0.45  # the bar's half width in pixels at its top, 0.45 m away
    bar[:, int(np.ceil(DEFAULT_CAMERA.cx - u)) : int(DEFAULT_CAMERA.cx + u) + 1] = True
    assert np.all(masked.depth[bar] == 0) and np.all(masked.mask[bar] == 0)
    np.testing.assert_array_equal(masked.depth[~bar & (masked.depth > 0)], plain.depth[~bar & (masked.depth > 0)])
    assert (masked.mask == 1).sum() < (plain.mask == 1).sum()


def perceived(log: Path, out: Path, capfd) -> dict:
    code, _, err = run_cli(["perceive", log, "--out", out, "-q"], capfd)
    assert code == 0, err
    with np.load(out / "objects" / "obj_1.npz") as obj:
        return {k: obj[k] for k in obj.files}


def with_pose_columns(log: Path, summary: dict, to: Path) -> Path:
    """A copy of the wrist log whose frames.csv carries the true poses and that has no calibration."""
    copy_log(log, to)
    (to / "calibration.json").unlink()
    poses = [tum_from_transform(np.array(f["T_world_camera"])) for f in summary["frames"]]
    columns = ["tx", "ty", "tz", "qx", "qy", "qz", "qw"]
    rewrite_frames(to, lambda rows: [rows[0] + columns, *(r + [repr(v) for v in p] for r, p in zip(rows[1:], poses))])
    return to


def test_perceive_sweep_and_run_see_the_moving_camera(wrist, tmp_path, capfd):
    log, summary = wrist
    posed = with_pose_columns(log, summary, tmp_path / "posed")
    assert open_log(log).meta.eye_in_hand is not None
    mine, theirs = perceived(log, tmp_path / "p1", capfd), perceived(posed, tmp_path / "p2", capfd)
    assert mine.keys() == theirs.keys()
    for key in mine:
        np.testing.assert_allclose(mine[key], theirs[key], atol=1e-6, err_msg=key)
    code, _, err = run_cli(["robot", "sweep", log, "--out", tmp_path / "sweep", "-q"], capfd)
    assert code == 0, err
    with np.load(tmp_path / "sweep" / "obj_1.npz") as swept:
        np.testing.assert_allclose(swept["T_world_grid"], mine["T_world_grid"], atol=1e-9)
    code, _, err = run_cli(
        ["run", log, "--out", tmp_path / "run", "--particles", 2, "--method", "rejection", "-q"], capfd
    )
    assert code == 0, err
    vision = json.loads((tmp_path / "run" / "run.json").read_text())["observations"][0]
    assert vision["mean_chamfer_m"] < 0.03  # metres: the 6 cm deep box completed from the wrist's views


def test_a_calibration_on_a_link_the_urdf_lacks_is_refused(wrist, tmp_path, capfd):
    log = copy_log(wrist[0], tmp_path / "log")
    calibration = json.loads((log / "calibration.json").read_text())
    (log / "calibration.json").write_text(json.dumps({**calibration, "gripper_link": "camera_mount"}))
    with pytest.raises(ClaspError, match=r"calibration.json: the camera rides on link 'camera_mount', which robot "):
        LogReader(log)
    code, _, err = run_cli(["perceive", log, "--out", tmp_path / "out", "-q"], capfd)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "link 'camera_mount'" in err, err


def test_a_frame_outside_the_joint_states_is_refused(wrist, tmp_path, capfd):
    log = copy_log(wrist[0], tmp_path / "log")
    rewrite_frames(log, lambda rows: [*rows[:3], ["30.0", *rows[3][1:]]])
    frames = LogReader(log).frames()
    assert len([next(frames), next(frames)]) == 2
    with pytest.raises(ClaspError, match=r"frames.csv:4: frame 2: stamp 30.0 s is after the last joint state"):
        next(frames)
    code, _, err = run_cli(["perceive", log, "--out", tmp_path / "out", "-q"], capfd)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "stamp 30.0 s is after" in err, err


def test_clasp_simulate_camera_flag(tmp_path, capfd):
    code, _, err = run_cli(["simulate", "mug", "--camera", "eye", "--out", tmp_path / "log", "-q"], capfd)
    assert code == 2 and "--camera must be one of head, wrist, got 'eye'" in err, err
    assert not (tmp_path / "log").exists()
    code, _, err = run_cli(["simulate", "mug", "--camera", "wrist", "--motions", 1, "--out", tmp_path / "log"], capfd)
    assert code == 0, err
    frames = list(LogReader(tmp_path / "log").frames())
    assert len(frames) == WRIST_FRAMES
    head = LogReader(tmp_path / "log").T_world_camera
    np.testing.assert_allclose(invert_transform(head) @ frames[0].T_world_camera, np.eye(4), atol=1e-9)
