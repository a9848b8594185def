"""Core types: transforms against Open3D's rotation helpers and composition identities."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.types import (
    CameraIntrinsics,
    VoxelGrid,
    as_transform,
    invert_transform,
    make_transform,
    quaternion_to_matrix,
    transform_from_tum,
    transform_points,
    tum_from_transform,
)


def random_transforms(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return [make_transform(quaternion_to_matrix(*qi), rng.normal(size=3)) for qi in q], q


def test_quaternion_matches_open3d():
    _, quats = random_transforms(20)
    for x, y, z, w in quats:
        expected = o3d.geometry.get_rotation_matrix_from_quaternion([w, x, y, z])  # Open3D: (w, x, y, z)
        assert np.allclose(quaternion_to_matrix(x, y, z, w), expected, atol=1e-12)


def test_tum_round_trip_and_inverse():
    transforms, _ = random_transforms(20, seed=1)
    for T in transforms:
        assert np.allclose(transform_from_tum(*tum_from_transform(T)), T, atol=1e-12)
        assert np.allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)
    batch = np.stack(transforms)
    assert np.allclose(invert_transform(batch) @ batch, np.eye(4), atol=1e-12)


def test_transform_points_composes():
    (A, B), _ = random_transforms(2, seed=2)
    p = np.random.default_rng(3).normal(size=(10, 3))
    assert np.allclose(transform_points(A @ B, p), transform_points(A, transform_points(B, p)))


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.eye(3), "must be 4x4"),
        (np.full((4, 4), np.nan), "non-finite"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "not a proper rotation"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], "last row"),
    ],
)
def test_as_transform_refuses(bad, message):
    with pytest.raises(ClaspError, match=message):
        as_transform(bad, "T_test")


def test_intrinsics_refuse_nan_and_non_positive():
    with pytest.raises(ClaspError, match="fx is nan"):
        CameraIntrinsics(640, 480, float("nan"), 525.0, 319.5, 239.5)
    with pytest.raises(ClaspError, match="fy must be positive"):
        CameraIntrinsics(640, 480, 525.0, 0.0, 319.5, 239.5)


def test_voxel_grid_centres_and_lookup_are_inverse():
    T, _ = random_transforms(1, seed=4)
    grid = VoxelGrid(values=torch.zeros((4, 5, 6), dtype=torch.bool), voxel_size=0.01, T_world_grid=T[0])
    idx = np.array([[0, 0, 0], [3, 4, 5], [1, 2, 3]])
    back, inside = grid.world_to_index(grid.centers_world(idx))
    assert inside.all() and np.array_equal(back, idx)
    outside = grid.centers_world(np.array([[4, 0, 0], [-1, 0, 0]]))
    assert not grid.world_to_index(outside)[1].any()
