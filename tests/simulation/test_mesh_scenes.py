"""Scenes of the user's meshes: placed with their most informative side hidden, listed from a folder."""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import pytest

from clasp_perception.errors import ClaspError
from clasp_perception.io import LogReader
from clasp_perception.simulation import shapes
from clasp_perception.simulation.render import render_depth_and_labels
from clasp_perception.simulation.scenes import build_scene, mesh_folder_scenes
from clasp_perception.simulation.simulator import SimulationConfig, simulate
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA
from clasp_perception.types import make_transform, transform_points

CEREAL = (0.06, 0.16, 0.21)  # x, y, z (m): the smallest side face (0.06 × 0.21) has its normal along y
FILE_YAW = math.radians(30.0)  # the box is written turned by this about z: no side faces the camera at yaw 0


def rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def cereal_box(tmp_path):
    box = o3d.geometry.TriangleMesh.create_box(*CEREAL).rotate(rz(FILE_YAW), center=(0.0, 0.0, 0.0))
    o3d.io.write_triangle_mesh(str(tmp_path / "cereal.obj"), box)
    return tmp_path / "cereal.obj"


def pixels(mesh, T_world_camera) -> int:
    return int(np.count_nonzero(render_depth_and_labels([(1, mesh)], DEFAULT_CAMERA, T_world_camera)[1]))


@pytest.mark.parametrize("seed", range(3))
def test_a_box_shows_the_camera_its_smallest_side(cereal_box, seed):
    scene, T_world_camera = build_scene("mesh", seed, mesh=str(cereal_box))
    (obj,) = scene.objects
    normal = obj.T_world_object[:3, :3] @ rz(FILE_YAW) @ [0.0, 1.0, 0.0]  # of the 0.06 × 0.21 face, world frame
    to_camera = T_world_camera[:2, 3] - obj.T_world_object[:2, 3]
    cosine = abs(normal[:2] @ to_camera) / np.linalg.norm(to_camera)
    assert abs(normal[2]) < 1e-9 and cosine > math.cos(math.radians(10.0))
    centre = obj.T_world_object[:3, 3]
    turned = o3d.geometry.TriangleMesh(obj.mesh).rotate(rz(math.pi / 2), center=centre)
    assert pixels(obj.mesh, T_world_camera) <= pixels(turned, T_world_camera)


@pytest.mark.parametrize("seed", range(3))
def test_a_mug_hides_its_handle_behind_the_cup(tmp_path, seed):
    mug = shapes.mug(np.random.default_rng(seed))  # cup axis on the shape's z axis, handle on +y
    o3d.io.write_triangle_mesh(str(tmp_path / "mug.ply"), mug.mesh)
    lo, hi = mug.mesh.get_min_bound(), mug.mesh.get_max_bound()
    origin = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])  # where mesh_file puts the object frame
    scene, T_world_camera = build_scene("mesh", seed, mesh=str(tmp_path / "mug.ply"))
    (obj,) = scene.objects
    T = obj.T_world_object @ make_transform(np.eye(3), -origin)  # world from the mug's own frame
    camera = T_world_camera[:3, 3]
    cup_centre = transform_points(T, np.array([0.0, 0.0, mug.params["height"] / 2]))
    handle = transform_points(T, mug.handle_points)
    assert np.all(np.linalg.norm(handle - camera, axis=1) > np.linalg.norm(cup_centre - camera))
    raycasting = o3d.t.geometry.RaycastingScene()
    raycasting.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(obj.mesh))
    rays = np.concatenate([np.broadcast_to(camera, handle.shape), handle - camera], axis=1).astype(np.float32)
    t_hit = raycasting.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert np.mean(t_hit > 1 - 0.002 / np.linalg.norm(handle - camera, axis=1)) < 0.05  # handle points in view


def test_simulating_a_mesh_records_it_as_ground_truth(cereal_box, tmp_path):
    summary = simulate("mesh", tmp_path / "log", SimulationConfig(noise_sigma=None, motions=1), mesh=str(cereal_box))
    assert summary["visible_pixels"]["cereal"] > 1000 and len(summary["motions"]) == 1
    (truth,) = LogReader(tmp_path / "log").groundtruth()
    assert truth["name"] == "cereal" and truth["class"] == "mesh"
    mesh = o3d.io.read_triangle_mesh(str(truth["mesh"]))  # object frame: the file's box, bottom centre at 0
    box = mesh.rotate(rz(-FILE_YAW), center=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(box.get_max_bound() - box.get_min_bound(), CEREAL, atol=1e-6)
    np.testing.assert_allclose(truth["T_world_object"][:3, 3], [0.65, 0.0, 0.25], atol=0.011)


def touch(folder, *names):
    folder.mkdir(exist_ok=True)
    for name in names:
        (folder / name).write_text("")


def test_mesh_folder_scenes_lists_the_meshes_by_name(tmp_path):
    touch(tmp_path / "objects", "mug.ply", "Box.STL", "can.obj", "notes.txt", "zebra.obj")
    (tmp_path / "objects" / "nested.ply").mkdir()
    scenes = mesh_folder_scenes(tmp_path / "objects")
    expected = ["Box.STL", "can.obj", "mug.ply", "zebra.obj"]
    assert scenes == [(f"mesh:{name.split('.')[0]}", tmp_path / "objects" / name) for name in expected]


@pytest.mark.parametrize(
    "make, expected",
    [
        (lambda folder: None, "mesh folder not found"),
        (lambda folder: folder.write_text(""), "not a folder"),
        (lambda folder: touch(folder, "readme.md"), "holds no mesh file"),
        (lambda folder: touch(folder, "a.obj", "a.ply", "b.stl"), "a.obj, a.ply"),
    ],
)
def test_mesh_folder_scenes_errors_name_the_folder(tmp_path, make, expected):
    folder = tmp_path / "objects"
    make(folder)
    with pytest.raises(ClaspError, match=expected) as error:
        mesh_folder_scenes(folder)
    assert error.value.path == folder
