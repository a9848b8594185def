"""Chamfer distance, occupied voxel centres and the kernel likelihood (clasp_perception.clasp.metrics)."""

import math
import time

import numpy as np
import pytest
import torch

from clasp_perception.clasp.metrics import chamfer_distance, likelihood, occupied_centres
from clasp_perception.errors import ClaspError
from clasp_perception.types import make_transform


def brute_force_chamfer(a: np.ndarray, b: np.ndarray) -> float:
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_chamfer_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(300, 3))
    b = rng.normal(size=(170, 3)) * 0.5 + 0.2
    assert chamfer_distance(a, b) == pytest.approx(brute_force_chamfer(a, b), rel=1e-12)
    assert chamfer_distance(b, a) == pytest.approx(chamfer_distance(a, b), rel=1e-12)


def test_chamfer_analytic_cases():
    assert chamfer_distance([[0.0, 0.0, 0.0]], [[0.3, 0.4, 0.0]]) == pytest.approx(2 * 0.5)
    points = np.random.default_rng(3).random((50, 3))
    assert chamfer_distance(points, points) == 0.0


def test_chamfer_block_shifted_by_one_voxel():
    v = 0.01
    grid = np.zeros((4, 3, 3), dtype=bool)
    block, shifted = grid.copy(), grid.copy()
    block[0:3] = True
    shifted[1:4] = True
    a, b = occupied_centres(block, v, np.eye(4)), occupied_centres(shifted, v, np.eye(4))
    # Each way, the 9 voxels of the layer the other block lacks are 1 voxel from it, the other 18
    # coincide: 9 * v / 27 = v / 3 each way.
    assert chamfer_distance(a, b) == pytest.approx(2 * v / 3)


def test_chamfer_empty_sets():
    points = np.ones((4, 3))
    assert chamfer_distance(np.zeros((0, 3)), points) == math.inf
    assert chamfer_distance(points, []) == math.inf
    assert chamfer_distance([], np.zeros((0, 3))) == 0.0


def test_chamfer_refuses_points_that_are_not_3d():
    with pytest.raises(ClaspError, match=r"point set a must have shape \(N, 3\)"):
        chamfer_distance(np.ones((3, 2)), np.ones((3, 3)))


def test_chamfer_is_fast_on_20k_voxel_centres():
    rng = np.random.default_rng(4)
    a = (np.indices((40, 25, 20)).reshape(3, -1).T + 0.5) * 0.007  # 20,000 centres
    b = a + rng.normal(scale=0.005, size=a.shape)
    times = []
    for _ in range(3):
        start = time.perf_counter()
        chamfer_distance(a, b)
        times.append(time.perf_counter() - start)
    assert min(times) < 0.25  # ~30 ms on an idle core; brute force would take seconds


def test_occupied_centres_in_a_rotated_translated_grid():
    v = 0.1
    T_world_grid = make_transform([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], [1.0, 2.0, 3.0])
    occupancy = torch.zeros(2, 3, 4)
    occupancy[0, 0, 0] = 0.9
    occupancy[1, 2, 3] = 0.6
    occupancy[1, 0, 0] = 0.5  # not above the threshold
    # grid (0.05, 0.05, 0.05) -> rotated (-0.05, 0.05, 0.05); grid (0.15, 0.25, 0.35) -> (-0.25, 0.15, 0.35)
    expected = np.array([[0.95, 2.05, 3.05], [0.75, 2.15, 3.35]])
    centres = occupied_centres(occupancy, v, T_world_grid)
    assert centres.dtype == np.float64 and centres.shape == (2, 3)
    np.testing.assert_allclose(centres, expected, atol=1e-12)
    np.testing.assert_allclose(occupied_centres(occupancy.numpy() > 0.5, v, T_world_grid), expected, atol=1e-12)
    np.testing.assert_allclose(occupied_centres(occupancy, v, T_world_grid, threshold=0.7), expected[:1], atol=1e-12)
    assert occupied_centres(torch.zeros(2, 2, 2, dtype=torch.bool), v, T_world_grid).shape == (0, 3)


def test_occupied_centres_refuses_a_non_3d_grid():
    with pytest.raises(ClaspError, match=r"\(X, Y, Z\) grid"):
        occupied_centres(np.zeros((4, 4)), 0.1, np.eye(4))


def test_likelihood_is_the_mean_inverse_chamfer():
    assert likelihood([0.5, 0.25]) == pytest.approx((2.0 + 4.0) / 2)
    assert likelihood(np.array([0.1])) == pytest.approx(10.0)
    assert likelihood([math.inf, 0.5]) == pytest.approx(1.0)
    assert likelihood([]) == 0.0
    assert likelihood([0.0, 1.0]) == math.inf
