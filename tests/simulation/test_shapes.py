"""The shape library: watertight object-frame meshes with the dimensions they were built from."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest

from clasp_perception.errors import ClaspError
from clasp_perception.simulation.shapes import (
    CHEEZIT_SIZE,
    SHAPES,
    aab_box,
    box,
    drill,
    mesh_file,
    mug,
    pitcher,
    stacked_boxes,
)

SEEDS = range(5)


def occupied(mesh, points) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_occupancy(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy() > 0


def bounds(mesh):
    return np.asarray(mesh.get_min_bound()), np.asarray(mesh.get_max_bound())


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", sorted(SHAPES))
def test_every_shape_is_a_closed_outward_solid_resting_on_the_origin(name, seed):
    shape = SHAPES[name](np.random.default_rng(seed))
    mesh = shape.mesh
    assert mesh.is_watertight() and mesh.is_orientable()
    assert mesh.get_volume() > 0  # outward normals
    assert len(mesh.triangles) < 30000
    v = np.asarray(mesh.vertices)
    assert v[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    foot = v[v[:, 2] < 1e-6, :2]
    np.testing.assert_allclose((foot.min(0) + foot.max(0)) / 2, 0.0, atol=1e-3)
    if shape.handle_points is not None:
        assert shape.handle_points.shape[1] == 3 and len(shape.handle_points) > 10
        assert np.all(shape.handle_points[:, 1] > 0)
    assert json.loads(json.dumps(shape.params)) == shape.params


@pytest.mark.parametrize("name", ["aab_box", "stacked_aab", "mug", "pitcher", "drill"])
def test_same_seed_same_mesh(name):
    a, b, c = (SHAPES[name](np.random.default_rng(s)) for s in (3, 3, 4))
    np.testing.assert_array_equal(np.asarray(a.mesh.vertices), np.asarray(b.mesh.vertices))
    np.testing.assert_array_equal(np.asarray(a.mesh.triangles), np.asarray(b.mesh.triangles))
    assert a.params == b.params != c.params


def test_box_dimensions_and_volume():
    shape = box((0.1, 0.2, 0.3))
    lo, hi = bounds(shape.mesh)
    np.testing.assert_allclose(lo, [-0.05, -0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(hi, [0.05, 0.1, 0.3], atol=1e-12)
    assert shape.mesh.get_volume() == pytest.approx(0.006, rel=1e-9)
    assert len(shape.mesh.triangles) == 12


@pytest.mark.parametrize("seed", SEEDS)
def test_aab_box_sides_are_whole_voxels(seed):
    shape = aab_box(np.random.default_rng(seed))
    lo, hi = bounds(shape.mesh)
    voxels = (hi - lo) / 0.007
    np.testing.assert_allclose(voxels, np.round(voxels), atol=1e-9)
    assert np.all((voxels > 1.5) & (voxels < 41.5))
    assert shape.params["voxels"] == [int(v) for v in np.round(voxels)]
    assert shape.mesh.get_volume() == pytest.approx(np.prod(hi - lo), rel=0.01)


def test_stack_of_equal_boxes_is_one_box():
    shape = stacked_boxes([CHEEZIT_SIZE] * 3)
    assert len(shape.mesh.triangles) == 12
    lo, hi = bounds(shape.mesh)
    np.testing.assert_allclose(hi - lo, [0.18, 0.158, 0.21], atol=1e-12)
    np.testing.assert_allclose(lo[:2] + hi[:2], 0.0, atol=1e-12)


SIZES = [(0.05, 0.10, 0.20), (0.08, 0.06, 0.25), (0.03, 0.12, 0.10)]


@pytest.mark.parametrize("direction", ["+x", "-x", "+y", "-y", "+z"])
def test_stack_of_different_boxes(direction):
    shape = stacked_boxes(SIZES, direction)
    mesh = shape.mesh
    assert mesh.is_watertight() and mesh.is_orientable()
    assert mesh.get_volume() == pytest.approx(sum(np.prod(s) for s in SIZES), rel=0.01)
    lo, hi = bounds(mesh)
    s = np.array(SIZES)
    axis = "xyz".index(direction[1])
    expected = s.max(axis=0)
    expected[axis] = s[:, axis].sum()
    np.testing.assert_allclose(hi - lo, expected, atol=1e-12)
    # The first box is at the start of the line: its centre is inside, nearest the start.
    first = np.zeros(3)
    sign = -1.0 if direction[0] == "+" else 1.0
    if axis < 2:
        first[axis] = sign * (expected[axis] / 2 - SIZES[0][axis] / 2)
    first[2] = SIZES[0][2] / 2
    assert occupied(mesh, [first])[0]


@pytest.mark.parametrize("seed", SEEDS)
def test_mug_dimensions_cavity_and_handle(seed):
    shape = mug(np.random.default_rng(seed))
    p = shape.params
    r, h, w = p["radius"], p["height"], p["wall"]
    assert 0.035 <= r <= 0.05 and 0.08 <= h <= 0.12 and 0.003 <= w <= 0.006
    lo, hi = bounds(shape.mesh)
    np.testing.assert_allclose(lo, [-r, -r, 0.0], atol=1e-3)
    handle_out = r + p["handle_radius"] + p["handle_thickness"] / 2
    np.testing.assert_allclose(hi, [r, handle_out, h], atol=1.5e-3)
    inside = occupied(
        shape.mesh,
        [
            (0.0, 0.0, h / 2),  # the cavity
            (r - w / 2, 0.0, h / 2),  # the wall
            (0.0, 0.0, w / 2),  # the floor
            (0.0, r + p["handle_radius"], p["handle_z"]),  # the handle's tube
            (0.0, r + p["handle_radius"] / 2, p["handle_z"]),  # the hole of the handle
        ],
    )
    assert list(inside) == [False, True, True, True, False]
    assert np.all(shape.handle_points[:, 1] > r)


def test_mug_explicit_dimensions_and_errors():
    shape = mug(radius=0.04, height=0.1, wall=0.004, handle_radius=0.025, handle_thickness=0.008)
    assert shape.params["radius"] == 0.04 and shape.params["handle_thickness"] == 0.008
    lo, hi = bounds(shape.mesh)
    np.testing.assert_allclose(hi, [0.04, 0.04 + 0.025 + 0.004, 0.1], atol=1.5e-3)
    with pytest.raises(ClaspError, match="wall"):
        mug(radius=0.04, wall=0.03)
    with pytest.raises(ClaspError, match="handle"):
        mug(height=0.05, handle_radius=0.03)
    with pytest.raises(ClaspError, match="radius"):
        mug(radius=-0.01)


@pytest.mark.parametrize("seed", SEEDS)
def test_pitcher_dimensions_cavity_and_handle(seed):
    shape = pitcher(np.random.default_rng(seed))
    p = shape.params
    r0, r1, h, w = p["radius"], p["top_radius"], p["height"], p["wall"]
    lo, hi = bounds(shape.mesh)
    np.testing.assert_allclose(lo, [-r0, -r0, 0.0], atol=1e-3)
    np.testing.assert_allclose(hi[[0, 2]], [r0, h], atol=1e-3)
    assert hi[1] > r1 + p["handle_radius"]
    r_mid = (r0 + r1) / 2
    inside = occupied(shape.mesh, [(0.0, 0.0, h / 2), (-(r_mid - w / 2), 0.0, h / 2), (0.0, 0.0, w / 2)])
    assert list(inside) == [False, True, True]
    z = shape.handle_points[:, 2]
    assert np.all(np.hypot(*shape.handle_points[:, :2].T) > r0 + (r1 - r0) * z / h)


@pytest.mark.parametrize("seed", SEEDS)
def test_drill_dimensions_and_grip(seed):
    shape = drill(np.random.default_rng(seed))
    p = shape.params
    lo, hi = bounds(shape.mesh)
    half_x = max(p["battery_x"] / 2, p["barrel_radius"])
    np.testing.assert_allclose(lo, [-half_x, p["barrel_front"] - p["chuck_length"], 0.0], atol=1e-3)
    np.testing.assert_allclose(hi, [half_x, p["grip_y1"] + 0.015, p["barrel_axis_z"] + p["barrel_radius"]], atol=1e-3)
    grip_centre = (0.0, (p["grip_y0"] + p["grip_y1"]) / 2, p["battery_z"] + p["grip_z"] / 2)
    in_front_of_grip = (0.0, p["grip_y0"] - 0.01, p["battery_z"] + p["grip_z"] / 2)
    assert list(occupied(shape.mesh, [grip_centre, in_front_of_grip])) == [True, False]


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj"])
def test_mesh_file_round_trip(tmp_path, suffix):
    mesh = box((0.1, 0.2, 0.3)).mesh.translate([1.0, 2.0, 3.0])
    mesh.compute_triangle_normals()
    path = tmp_path / f"thing{suffix}"
    assert o3d.io.write_triangle_mesh(str(path), mesh)
    shape = mesh_file(path, scale=(2.0, 1.0, 0.5))
    assert shape.name == "thing" and shape.object_class == "mesh"
    assert shape.mesh.is_watertight() and shape.mesh.get_volume() > 0
    lo, hi = bounds(shape.mesh)
    np.testing.assert_allclose(lo, [-0.1, -0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(hi, [0.1, 0.1, 0.15], atol=1e-6)
    assert shape.mesh.get_volume() == pytest.approx(0.2 * 0.2 * 0.15, rel=1e-4)


def test_mesh_file_errors(tmp_path):
    with pytest.raises(ClaspError, match="missing.ply.*not found"):
        mesh_file(tmp_path / "missing.ply")
    open_box = box((0.1, 0.1, 0.1)).mesh
    triangles = np.asarray(open_box.triangles)
    face = np.all(np.asarray(open_box.vertices)[triangles][:, :, 2] == 0.0, axis=1)  # the bottom face
    open_box.triangles = o3d.utility.Vector3iVector(triangles[~face])
    path = tmp_path / "open.ply"
    o3d.io.write_triangle_mesh(str(path), open_box)
    with pytest.raises(ClaspError, match=r"open.ply: mesh is not watertight: 0 non-manifold edges, 4 boundary edges"):
        mesh_file(path)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(ClaspError, match="empty.obj"):
        mesh_file(empty)
    other = tmp_path / "thing.dae"
    other.write_text("")
    with pytest.raises(ClaspError, match="thing.dae: unsupported"):
        mesh_file(other)


def test_stack_errors():
    with pytest.raises(ClaspError, match="direction"):
        stacked_boxes(SIZES, "up")
    with pytest.raises(ClaspError, match="box size 1"):
        stacked_boxes([(0.1, 0.1, 0.1), (0.1, 0.0, 0.1)])
