"""Perception front end against analytic ground truth: a box and a cylinder on a table, depth
ray-cast by Open3D from a pinhole camera looking down at 45°."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from clasp_perception.perception.pipeline import Perception
from clasp_perception.perception.segmentation import MaskSegmenter, TablePlaneClusterSegmenter
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA, box_and_cylinder_scene, head_camera_pose

VOXEL = 0.007


@pytest.fixture(scope="module")
def scene():
    return box_and_cylinder_scene()


@pytest.fixture(scope="module")
def frame(scene):
    return scene.render(DEFAULT_CAMERA, head_camera_pose(elevation_deg=45.0))


@pytest.fixture(scope="module")
def second_frame(scene):
    return scene.render(DEFAULT_CAMERA, head_camera_pose(elevation_deg=35.0, azimuth_deg=40.0), t=1.0, index=1)


def raycasting(mesh):
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return rc


def perceive(frames, segmenter=None):
    perception = Perception(segmenter or TablePlaneClusterSegmenter())
    for f in frames:
        perception.add_frame(f)
    return perception.observations()


def match_objects(scene, observations):
    """Ground-truth object of each observation: the one nearest to its visible points."""
    matched = {}
    for obs in observations:
        centroid = obs.points_world.mean(axis=0)
        best = min(scene.objects, key=lambda o: np.linalg.norm(np.asarray(o.mesh.get_center()) - centroid))
        matched[obs.object_id] = best
    return matched


@pytest.fixture(scope="module")
def clustered(scene, frame):
    return perceive([frame])


def test_both_objects_found_by_table_clustering(scene, clustered):
    matched = match_objects(scene, clustered)
    assert len(clustered) == 2
    assert sorted(o.name for o in matched.values()) == ["box", "cylinder"]


def test_clusters_agree_with_rendered_masks(scene, frame):
    """Clustering labels the pixels the renderer says belong to each object (bar the rim within
    the table-removal margin)."""
    seg = TablePlaneClusterSegmenter().segment(frame)
    for oid in seg.object_ids:
        mine = seg.labels == oid
        truth_label = np.bincount(frame.mask[mine]).argmax()
        truth = frame.mask == truth_label
        assert np.sum(mine & ~truth) == 0  # nothing from the table or the other object
        assert np.sum(mine & truth) / np.sum(truth) > 0.9


def test_no_known_free_voxel_centre_inside_an_object(scene, clustered):
    for obs in clustered:
        centres = obs.known_free.centers_world(obs.known_free.occupied_indices())
        assert len(centres) > 10000
        for obj in scene.objects:
            inside = raycasting(obj.mesh).compute_occupancy(o3d.core.Tensor(centres.astype(np.float32))).numpy()
            assert inside.sum() == 0, f"{obj.name}: {inside.sum()} free voxel centres inside"


def test_known_occupied_voxels_lie_on_the_true_surface(scene, clustered):
    matched = match_objects(scene, clustered)
    for obs in clustered:
        centres = obs.known_occupied.centers_world(obs.known_occupied.occupied_indices())
        assert len(centres) > 100
        dist = (
            raycasting(matched[obs.object_id].mesh)
            .compute_distance(o3d.core.Tensor(centres.astype(np.float32)))
            .numpy()
        )
        assert dist.max() <= 1.5 * VOXEL


def test_voxels_behind_each_object_are_unknown(scene, frame, clustered):
    """A voxel whose centre the object hides from the camera by more than two voxels is neither
    known free nor known occupied."""
    matched = match_objects(scene, clustered)
    camera = frame.camera_position
    for obs in clustered:
        grid = obs.known_free
        centres = grid.centers_world().astype(np.float32)
        rays = np.concatenate([np.broadcast_to(camera, centres.shape), centres - camera], axis=1).astype(np.float32)
        t_hit = raycasting(matched[obs.object_id].mesh).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        hidden_by = (1.0 - t_hit) * np.linalg.norm(centres - camera, axis=1)  # metres behind the first hit
        shadow = np.isfinite(t_hit) & (hidden_by > 2 * VOXEL)
        assert shadow.sum() > 2000
        known = (obs.known_free.values | obs.known_occupied.values).numpy().reshape(-1)
        assert known[shadow].sum() == 0


def test_grid_is_oriented_along_the_view_and_rests_on_the_table(scene, frame, clustered):
    for obs in clustered:
        T = obs.T_world_grid
        assert np.allclose(T[:3, 2], [0, 0, 1])  # grid z = world up
        view = obs.points_world.mean(axis=0) - frame.camera_position
        view[2] = 0
        assert np.dot(T[:3, 0], view / np.linalg.norm(view)) > 0.999  # grid x = horizontal view
        assert abs(T[2, 3] - scene.table_height) < 0.005  # floor on the table
        # the grid extends ~0.15 m behind the farthest visible point
        local = (obs.points_world - T[:3, 3]) @ T[:3, :3]
        behind = 64 * VOXEL - local[:, 0].max()
        assert 0.1 <= behind <= 0.2


def test_two_viewpoints_fuse_to_more_known_voxels(frame, second_frame):
    def known(observations):
        return {o.object_id: int((o.known_free.values | o.known_occupied.values).sum()) for o in observations}

    first = known(perceive([frame], MaskSegmenter()))
    fused = known(perceive([frame, second_frame], MaskSegmenter()))
    # grids are placed by the first view: measure the second view alone on those same grids
    same_grids = Perception(MaskSegmenter())
    same_grids.add_frame(frame)
    for vol in same_grids.volumes.values():
        vol.occupied.zero_(), vol.free.zero_(), vol.points.clear()
    same_grids.add_frame(second_frame)
    second = known(same_grids.observations())
    assert set(fused) == {1, 2}
    for oid in fused:
        assert fused[oid] > first[oid] and fused[oid] > second[oid]


def test_stable_ids_across_frames(scene, frame, second_frame):
    segmenter = TablePlaneClusterSegmenter()
    first = segmenter.segment(frame)
    second = segmenter.segment(second_frame)
    for oid in first.object_ids:
        truth = np.bincount(frame.mask[first.labels == oid]).argmax()
        assert np.bincount(second_frame.mask[second.labels == oid]).argmax() == truth


def test_points_just_below_the_grid_floor_are_dropped_as_depth_noise():
    """Points up to GridConfig.floor_noise (two voxels) under the floor that the first frame placed
    are dropped; points farther below are kept, for the prior's grid check to refuse."""
    from clasp_perception.perception.voxelize import GridConfig, ObjectVolume, carve_limits
    from clasp_perception.types import CameraIntrinsics

    config = GridConfig(resolution=16, voxel_size=0.01)
    T_world_grid = np.eye(4)
    T_world_grid[:3, 3] = [0.5, -0.08, 0.2]  # the floor at z = 0.2 m
    volume = ObjectVolume(1, T_world_grid, config)
    above, just_below, far_below = [0.55, 0.0, 0.21], [0.55, 0.0, 0.185], [0.55, 0.0, 0.175]
    points = np.array([above, just_below, far_below, [0.56, 0.01, 0.2]])
    intrinsics = CameraIntrinsics(width=4, height=4, fx=100.0, fy=100.0, cx=2.0, cy=2.0)
    nothing_carved = carve_limits(np.zeros((4, 4), np.float32), config.carve_margin)
    volume.integrate(nothing_carved, intrinsics, np.eye(4), points)
    np.testing.assert_array_equal(volume.points_world, points[[0, 2, 3]])
    assert int(volume.occupied.sum()) == 2  # the two points inside the grid
    keep_all = ObjectVolume(1, T_world_grid, GridConfig(resolution=16, voxel_size=0.01, floor_noise=0.0))
    keep_all.integrate(nothing_carved, intrinsics, np.eye(4), points)
    np.testing.assert_array_equal(keep_all.points_world, points)


@pytest.mark.parametrize(
    "field, value",
    [
        ("resolution", 1),
        ("resolution", 32.0),
        ("voxel_size", 0.0),
        ("behind", -0.1),
        ("front_margin", 1.5),
        ("free_margin", float("nan")),
        ("floor_noise", -0.01),
    ],
)
def test_grid_settings_are_validated(field, value):
    from clasp_perception.errors import ClaspError
    from clasp_perception.perception.voxelize import GridConfig

    with pytest.raises(ClaspError, match=f"grid {field} must be"):
        GridConfig(**{field: value})
