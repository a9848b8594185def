"""Simulated logs: read back like a robot's, ground truth consistent, deterministic, contacts exact."""

from __future__ import annotations

import filecmp
import json
import warnings
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from clitools import assert_recording_holds, run_cli

from clasp_perception.io import LogReader
from clasp_perception.robot.collision import RobotCollider
from clasp_perception.robot.contact import split_measurements
from clasp_perception.robot.model import RobotModel
from clasp_perception.simulation.scenes import SCENES, table_mesh
from clasp_perception.simulation.simulator import SimulationConfig, simulate


def groundtruth_meshes(log: Path) -> list[o3d.geometry.TriangleMesh]:
    """The objects.json meshes placed in the world frame."""
    meshes = []
    for obj in LogReader(log).groundtruth():
        mesh = o3d.io.read_triangle_mesh(str(obj["mesh"]))
        meshes.append(mesh.transform(obj["T_world_object"]))
    return meshes


def raycasting(meshes):
    scene = o3d.t.geometry.RaycastingScene()
    for mesh in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def assert_contacts_hidden(log: Path, summary: dict) -> None:
    """Every planned contact point is hidden from the log's camera: the ray towards it hits a
    ground-truth object more than 2 mm before reaching it."""
    camera = LogReader(log).T_world_camera[:3, 3]
    scene = raycasting(groundtruth_meshes(log))
    for motion in summary["motions"]:
        if motion["contact_point"] is not None:
            p = np.asarray(motion["contact_point"])
            ray = np.concatenate([camera, p - camera]).astype(np.float32)[None]
            assert scene.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0] < 1 - 0.002 / np.linalg.norm(p - camera)


@pytest.fixture(scope="module")
def noise_free(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "log"
    summary = simulate("shallow_box", out, SimulationConfig(seed=0, noise_sigma=None))
    return out, summary


def test_noise_free_points_lie_on_the_ground_truth(noise_free):
    log, _ = noise_free
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        frame = next(LogReader(log).frames())
    points, _ = frame.points_world()
    distance = raycasting([*groundtruth_meshes(log), table_mesh()]).compute_distance(o3d.core.Tensor(points))
    assert len(points) > 100_000 and distance.numpy().max() < 1e-3


def test_contact_flags_agree_with_fcl_and_contacts_are_hidden(noise_free):
    log, summary = noise_free
    reader = LogReader(log)
    model = RobotModel.load(reader.meta.robot.urdf)
    samples = list(reader.joints())
    collider = RobotCollider(model)
    objects = [*groundtruth_meshes(log), table_mesh()]
    flags = np.array([s.contact for s in samples])
    checked = np.unique(np.concatenate([np.flatnonzero(flags), np.arange(0, len(samples), 7)]))
    for k in checked:
        assert collider.in_collision(samples[k].positions, objects) == flags[k], f"sample {k} (t={samples[k].t})"
    measurements = split_measurements(samples, model.joint_names, reader.meta.robot.contact_torque_threshold)
    assert sum(m.contact is None for m in measurements) >= 1 and sum(m.contact is not None for m in measurements) >= 2
    assert_contacts_hidden(log, summary)


def test_log_reads_back_perceives_and_is_byte_identical_for_a_seed(tmp_path, capfd):
    first, second = tmp_path / "a", tmp_path / "b"
    for out in (first, second):
        code, _, err = run_cli(["simulate", "mug", "--out", out, "--seed", 3, "--motions", 2, "-q"], capfd)
        assert code == 0, err
    compared = filecmp.dircmp(first, second)
    files = [p.relative_to(first) for p in first.rglob("*") if p.is_file()]
    assert len(files) >= 8 and all(filecmp.cmp(first / f, second / f, shallow=False) for f in files)
    assert not compared.left_only and not compared.right_only
    code, _, err = run_cli(["perceive", first, "--out", tmp_path / "perceived", "-q"], capfd)
    assert code == 0 and err == ""
    assert len(json.loads((tmp_path / "perceived" / "summary.json").read_text())["objects"]) == 1


@pytest.mark.parametrize(
    "args, expected",
    [
        (["no_such_scene"], "unknown scene 'no_such_scene' (valid: shallow_box, deep_box"),
        (["mesh", "--mesh", "missing.ply"], "missing.ply: mesh file not found"),
        (["mesh", "--mesh", "{open_box}"], "not watertight"),
        (["mesh", "--mesh", "{tiny_box}", "--scale", "0.0005,0.0005,0.0005"], "the camera sees no"),
    ],
)
def test_bad_input_gives_one_line_error(tmp_path, capfd, args, expected):
    box = o3d.geometry.TriangleMesh.create_box(0.1, 0.1, 0.1)
    o3d.io.write_triangle_mesh(str(tmp_path / "tiny.ply"), box)
    box.triangles = o3d.utility.Vector3iVector(np.asarray(box.triangles)[:-1])
    o3d.io.write_triangle_mesh(str(tmp_path / "open.ply"), box)
    args = [a.format(open_box=tmp_path / "open.ply", tiny_box=tmp_path / "tiny.ply") for a in args]
    code, _, err = run_cli(["simulate", *args, "--out", tmp_path / "log", "-q"], capfd)
    assert code == 2 and len(err.strip().splitlines()) == 1 and expected in err, err
    assert not (tmp_path / "log").exists()


@pytest.mark.slow
@pytest.mark.parametrize("scene", list(SCENES))
@pytest.mark.parametrize("seed", range(5))
def test_every_scene_and_seed_has_a_free_motion_and_two_hidden_contacts(tmp_path, scene, seed):
    summary = simulate(scene, tmp_path / "log", SimulationConfig(seed=seed))
    kinds = [m["kind"] for m in summary["motions"]]
    assert "free" in kinds and kinds.count("contact") >= 2
    assert_contacts_hidden(tmp_path / "log", summary)


def test_rerun_recording_of_a_simulation(tmp_path, capfd):
    code, _, err = run_cli(
        ["simulate", "shallow_box", "--out", tmp_path / "log", "--motions", 2, "--rrd", tmp_path / "sim.rrd", "-q"],
        capfd,
    )
    assert code == 0, err
    assert_recording_holds(
        tmp_path / "sim.rrd", {"/world/groundtruth/box_1": ["Mesh3D"], "/world/robot/iiwa_link_7": ["Transform3D"]}
    )


@pytest.mark.parametrize("scene_name", ["mug", "pitcher"])
@pytest.mark.parametrize("seed", range(3))
def test_handles_are_hidden_from_the_camera(scene_name, seed):
    from clasp_perception.simulation.scenes import build_scene

    scene, T_world_camera = build_scene(scene_name, seed)
    (obj,) = scene.objects
    camera = T_world_camera[:3, 3]
    handle = obj.handle_points
    rays = np.concatenate([np.broadcast_to(camera, handle.shape), handle - camera], axis=1).astype(np.float32)
    t_hit = raycasting([obj.mesh]).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    seen = t_hit > 1 - 0.002 / np.linalg.norm(handle - camera, axis=1)  # first hit is the handle point itself
    assert len(handle) > 20 and seen.mean() < 0.05
