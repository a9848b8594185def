"""A prior whose grid spans less than the front end's reads a window of it around the object
(priors.resample.prior_window): the voxels keep their place in the world, the window starts in
front of the object and is centred on it, a grid that fits is read whole, and the Scene built on a
window equals the Scene built on the same view made directly on the smaller grid."""

from __future__ import annotations

import numpy as np
import torch
from boxprior import BoxPrior

from clasp_perception.clasp.scene import Scene
from clasp_perception.priors.data import FRONT_MARGIN
from clasp_perception.priors.resample import prior_window, window_offset
from clasp_perception.types import ObjectObservation, VoxelGrid, make_transform, transform_points


def face_observation(n: int, voxel: float, T_world_grid: np.ndarray, at=(20, 20, 0), size=(7, 6)) -> ObjectObservation:
    """A front face at i = at[0], j from at[1], k from at[2] on an n³ grid; free in front of it."""
    occ = torch.zeros((n,) * 3, dtype=torch.bool)
    i, j, k = at
    occ[i, j : j + size[0], k : k + size[1]] = True
    free = torch.zeros_like(occ)
    free[:i] = True
    centres = (occ.nonzero().double().numpy() + 0.5) * voxel
    points = transform_points(T_world_grid, centres).astype(np.float32)
    return ObjectObservation(5, VoxelGrid(occ, voxel, T_world_grid), VoxelGrid(free, voxel, T_world_grid), points)


def world_centres(grid: VoxelGrid) -> set:
    return {tuple(np.round(p, 9)) for p in grid.centers_world(grid.occupied_indices())}


T = make_transform(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), np.array([0.3, -0.2, 0.05]))


def test_the_window_holds_the_object_where_it_was_in_the_world():
    obs = face_observation(64, 0.007, T, at=(30, 40, 0))
    offset = window_offset(obs, 32, 0.007)
    # FRONT_MARGIN voxels in front of the face, centred on its 7 columns in y, on the floor
    assert offset == (30 - FRONT_MARGIN, 40 + 3 - 16, 0)
    window = prior_window(obs, 32, 0.007)
    assert window.known_occupied.shape == (32, 32, 32) and window.voxel_size == 0.007
    assert world_centres(window.known_occupied) == world_centres(obs.known_occupied)
    free = window.known_free.values
    assert free[:FRONT_MARGIN].all() and not free[FRONT_MARGIN:].any()  # the free space in front, no more


def test_a_window_past_the_grid_edge_is_unknown_there_and_a_grid_that_fits_is_read_whole():
    obs = face_observation(64, 0.007, T, at=(1, 58, 0), size=(6, 4))  # near the front and the +y side
    offset = window_offset(obs, 32, 0.007)
    assert offset[0] < 0 and offset[1] + 32 > 64
    window = prior_window(obs, 32, 0.007)
    assert world_centres(window.known_occupied) == world_centres(obs.known_occupied)
    beyond_y = window.known_free.values[:, 64 - offset[1] :]
    assert beyond_y.numel() and not beyond_y.any()
    assert prior_window(obs, 32, 0.014) is obs  # 32 × 14 mm spans the 64 × 7 mm grid
    assert prior_window(obs, 64, 0.007) is obs


def test_a_scene_on_a_window_equals_the_scene_on_the_smaller_grid():
    big = face_observation(32, 1.0, T, at=(20, 20, 0))
    offset = window_offset(big, 16, 1.0)
    moved = T @ make_transform(np.eye(3), np.array(offset, dtype=float))
    small = face_observation(16, 1.0, moved, at=(20 - offset[0], 20 - offset[1], 0))
    prior = BoxPrior(16)
    a, b = Scene([big], prior).objects[0], Scene([small], prior).objects[0]
    np.testing.assert_allclose(a.T_world_grid, b.T_world_grid, atol=1e-12)
    for name in ("known_occupied", "view_occupied", "view_free"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert a.window == offset and b.window == (0, 0, 0)
    assert torch.equal(a.vision_free, b.vision_free)
    # the live estimator's later views are cut by the same window: the same view adds nothing
    scene = Scene([big], prior)
    assert scene.update_view(0, big) == (0, 0)
