"""Moving views between an object grid and a prior's grid of another resolution.

Both grids share the frame T_world_grid (origin at the corner of voxel (0, 0, 0)). When the
object grid is k times finer (R_obj = k R_prior, voxel_obj = voxel_prior / k) views are pooled
exactly: a prior voxel is known-occupied if any of its k³ voxels is, known-free only if all are.
Otherwise each prior voxel takes the object voxel holding its centre (nearest), which loses
detail; DESIGN.md quantifies the cost.

A prior whose grid spans less than the object grid (a 32³ grid of 7 mm is 22.4 cm; the front
end's 64³ of 7 mm is 44.8 cm) reads a window of it (:func:`prior_window`): the object grid cut,
by whole voxels, to the prior's extent around its known-occupied voxels. A prior whose grid spans
as much or more reads the object grid whole, as before.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from clasp_perception.errors import ClaspError
from clasp_perception.priors.data import FRONT_MARGIN
from clasp_perception.types import ObjectObservation, VoxelGrid


def _cubic_side(grid: torch.Tensor, name: str) -> int:
    """N of an (N, N, N) grid with N >= 1; ClaspError naming ``name`` for any other shape."""
    n = grid.shape[0] if grid.ndim else 0
    if tuple(grid.shape) != (n, n, n) or n < 1:
        raise ClaspError(f"{name} must be a cubic (N, N, N) grid, got shape {tuple(grid.shape)}")
    return n


def _factor(n_from: int, size_from: float, n_to: int, size_to: float) -> int | None:
    k = n_from // n_to
    if k >= 1 and k * n_to == n_from and math.isclose(size_from * k, size_to, rel_tol=1e-6):
        return k
    return None


def _nearest(grid: torch.Tensor, size_from: float, n_to: int, size_to: float) -> torch.Tensor:
    """(n_to,)*3 values of ``grid`` (N, N, N) at the centres of the target voxels (outside: 0)."""
    n = grid.shape[0]
    centres = (torch.arange(n_to, dtype=torch.float64) + 0.5) * size_to
    idx = torch.floor(centres / size_from).long()
    inside = (idx >= 0) & (idx < n)
    idx = idx.clamp(0, n - 1)
    out = grid[idx][:, idx][:, :, idx]
    mask = inside[:, None, None] & inside[None, :, None] & inside[None, None, :]
    return out & mask if out.dtype == torch.bool else out * mask


def view_to_prior(
    known_occupied: torch.Tensor, known_free: torch.Tensor, voxel_size: float, resolution: int, prior_voxel_size: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """(R, R, R) bool known-occupied / known-free on the prior's grid from (N, N, N) bool ones."""
    n = _cubic_side(known_occupied, "known_occupied")
    if known_free.shape != known_occupied.shape:
        raise ClaspError(f"known_free {tuple(known_free.shape)} differs from known_occupied {(n, n, n)}")
    if n == resolution and math.isclose(voxel_size, prior_voxel_size, rel_tol=1e-6):
        return known_occupied, known_free
    k = _factor(n, voxel_size, resolution, prior_voxel_size)
    if k is not None:
        occ = F.max_pool3d(known_occupied[None, None].float(), k)[0, 0] > 0
        free = -F.max_pool3d(-known_free[None, None].float(), k)[0, 0] > 0
        return occ, free & ~occ
    occ = _nearest(known_occupied, voxel_size, resolution, prior_voxel_size)
    return occ, _nearest(known_free, voxel_size, resolution, prior_voxel_size) & ~occ


def orthographic_view(known_occupied: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(R, R, R) bool known-occupied / known-free in the convention the priors are trained on
    (priors.data.observe: an orthographic view along +x) from a front end's known-occupied
    (R, R, R) bool.

    The front end sees objects in perspective from above, so its known-occupied voxels include
    the top face and its known-free space covers only what the camera's frustum reached; a prior
    conditioned on that is out of its training distribution. Per column (j, k): the first
    known-occupied voxel along +x stays known-occupied, the voxels in front of it are known-free;
    a column with no known-occupied voxel is known-free throughout, as a training column that
    sees nothing. The camera's own free space is not used: it is what the robot may check
    against, not what the prior was trained to read.
    """
    R = _cubic_side(known_occupied, "known_occupied")
    i = torch.arange(R, device=known_occupied.device)[:, None, None]
    hit = known_occupied.any(0)
    first = torch.where(hit, known_occupied.to(torch.uint8).argmax(0), torch.full_like(hit, R, dtype=torch.long))
    return (i == first[None]) & hit[None], (i < first[None]).expand(R, R, R).clone()


def hide_columns(view_occupied: torch.Tensor, view_free: torch.Tensor, hidden: torch.Tensor) -> torch.Tensor:
    """view_free (R, R, R) bool of an orthographic view with the columns (j, k) of hidden (R, R)
    bool that hold no known-occupied voxel made unknown (no longer free): columns another object
    hides from the camera, which a view that sees nothing there would otherwise call free
    (:func:`orthographic_view`), as a slit of training's views leaves them (priors.data.observe)."""
    unknown = hidden & ~view_occupied.any(0)
    return view_free & ~unknown[None]


def _window_side(n: int, voxel: float, extent: float) -> int:
    """Object-grid voxels along a window's side: those that span ``extent`` m, at most n."""
    return min(n, math.ceil(extent / voxel - 1e-6))


def window_offset(observation: ObjectObservation, resolution: int, prior_voxel_size: float) -> tuple[int, int, int]:
    """(3,) int: the object-grid voxel where the window of a prior's R³ grid of ``prior_voxel_size``
    starts (module note). (0, 0, 0) when the object grid spans no more than the prior's, or has no
    known-occupied voxel. Otherwise, by the known-occupied voxels: FRONT_MARGIN prior voxels in
    front of the nearest along x (the camera's side, where training places views), centred on
    them along y, and on the floor along z (every front end puts the floor on the supporting
    surface)."""
    voxel = observation.voxel_size
    occupied = observation.known_occupied.values
    extent = resolution * prior_voxel_size
    if occupied.shape[0] * voxel <= extent * (1 + 1e-9) or not occupied.any():
        return (0, 0, 0)
    index = occupied.nonzero()
    low, high = index.amin(0).tolist(), index.amax(0).tolist()
    margin = math.ceil(FRONT_MARGIN * prior_voxel_size / voxel - 1e-9)
    side = _window_side(occupied.shape[0], voxel, extent)
    return (low[0] - margin, (low[1] + high[1] + 1 - side) // 2, 0)


def prior_window(observation: ObjectObservation, resolution: int, prior_voxel_size: float, offset=None):
    """``observation`` cut to the window of a prior's grid (module note) that starts at object-grid
    voxel ``offset`` (default :func:`window_offset`): the same voxel size, as many voxels as span
    the prior's extent, its frame moved to the window's corner; voxels beyond the object grid are
    unknown. The observation itself where the offset is (0, 0, 0) and the grid already fits."""
    offset = window_offset(observation, resolution, prior_voxel_size) if offset is None else tuple(offset)
    voxel = observation.voxel_size
    n = observation.known_occupied.shape[0]
    side = _window_side(n, voxel, resolution * prior_voxel_size)
    if offset == (0, 0, 0) and side == n:
        return observation
    T = np.eye(4)
    T[:3, 3] = np.asarray(offset, dtype=np.float64) * voxel
    T_world_window = np.asarray(observation.T_world_grid, dtype=np.float64) @ T

    def cut(grid: torch.Tensor) -> torch.Tensor:
        out = torch.zeros((side,) * 3, dtype=grid.dtype, device=grid.device)
        src = tuple(slice(max(o, 0), min(o + side, n)) for o in offset)
        dst = tuple(slice(s.start - o, s.stop - o) for s, o in zip(src, offset))
        if all(s.stop > s.start for s in src):
            out[dst] = grid[src]
        return out

    return ObjectObservation(
        observation.object_id,
        VoxelGrid(cut(observation.known_occupied.values), voxel, T_world_window),
        VoxelGrid(cut(observation.known_free.values), voxel, T_world_window),
        observation.points_world,
    )
