"""Moving views between an object grid and a prior's grid of another resolution.

Both grids share the frame T_world_grid (origin at the corner of voxel (0, 0, 0)). When the
object grid is k times finer (R_obj = k R_prior, voxel_obj = voxel_prior / k) views are pooled
exactly: a prior voxel is known-occupied if any of its k³ voxels is, known-free only if all are.
Otherwise each prior voxel takes the object voxel holding its centre (nearest), which loses
detail; DESIGN.md quantifies the cost.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from clasp_perception.errors import ClaspError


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
