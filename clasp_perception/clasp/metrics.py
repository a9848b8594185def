"""Evaluation metrics against ground truth: Chamfer distance on voxel centres and the paper's
kernel likelihood of the true shape under a belief (appendix A.4).

Distances are metric (metres, world frame), Euclidean, not squared and not max-pooled: DESIGN.md
notes that the original pooled by 3 and so reported about a third of metric values.
"""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.types import transform_points


def occupied_centres(occupancy, voxel_size: float, T_world_grid: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """(N, 3) float64 world-frame centres of the voxels of an (X, Y, Z) grid (torch tensor or numpy
    array; bool, or float probabilities) whose value is > ``threshold`` (True for bool). The grid is
    placed by ``T_world_grid`` (4, 4); voxel centres are at (index + 0.5) · voxel_size in its frame."""
    values = occupancy.detach().cpu().numpy() if isinstance(occupancy, torch.Tensor) else np.asarray(occupancy)
    if values.ndim != 3:
        raise ClaspError(f"occupancy must be an (X, Y, Z) grid, got shape {values.shape}")
    indices = np.argwhere(values if values.dtype == bool else values > threshold)
    return transform_points(np.asarray(T_world_grid, dtype=np.float64), (indices + 0.5) * float(voxel_size))


def _points(value, name: str) -> np.ndarray:
    """(N, 3) float64 of a point set; an empty one of any shape gives (0, 3)."""
    points = np.asarray(value, dtype=np.float64)
    if points.size == 0:
        return points.reshape(0, 3)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ClaspError(f"point set {name} must have shape (N, 3), got {points.shape}")
    return points


def _nearest_distances(query: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud) -> np.ndarray:
    """(N,) distance from each point of ``query`` to its nearest point of ``target`` (KD-tree)."""
    return np.asarray(query.compute_point_cloud_distance(target))


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance (m) between point sets a (N, 3) and b (M, 3) in one frame: the mean
    over a of the distance to the nearest point of b plus the mean over b of the distance to the
    nearest point of a. 0.0 when both are empty, inf when exactly one is."""
    a, b = _points(a, "a"), _points(b, "b")
    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else math.inf
    cloud_a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a))
    cloud_b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b))
    return float(_nearest_distances(cloud_a, cloud_b).mean() + _nearest_distances(cloud_b, cloud_a).mean())


def likelihood(chamfers) -> float:
    """Non-normalised likelihood of the ground truth s under a belief of n particles s_i (paper A.4):
    p(s | Φ) = Σ_i (1/n) k(s, s_i) with the kernel k = 1 / CD(s, s_i). ``chamfers``: the n Chamfer
    distances (m). 0.0 for no particles; a particle with CD 0 (the true shape) makes it inf."""
    cd = np.asarray(list(chamfers), dtype=np.float64)
    if cd.size == 0:
        return 0.0
    with np.errstate(divide="ignore"):
        return float(np.mean(1.0 / cd))
