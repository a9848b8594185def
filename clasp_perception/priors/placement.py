"""Where on its grid a prior expects an object: views are moved there before encoding, so that a
completion does not depend on where the object sits on the grid floor or which front end made
the grid.

Training (priors.data) places every object at ``data.front_end_offset`` (its nearest visible voxel
``BEHIND`` m plus its visible depth in front of the grid's back, at least ``FRONT_MARGIN`` voxels
from the front; centred in y; on the floor), shifted by a few voxels in x and y. A prior completes
poorly far from there: the same box moved elsewhere on the floor drops from IoU ≈ 0.83 to ≈ 0.3.
:func:`training_placement` finds the integer shift (dx, dy, 0) that brings a view's visible voxels
to that placement; the shifted grid's frame is ``Placement.frame(T_world_grid)``, so shapes
decoded there are already placed in the world, and ``Placement.back`` maps them onto the view's
own voxels where a caller needs those. Heights are kept: every front end puts the grid floor on
the supporting surface, and a view's lowest visible voxel is not the object's bottom when the
table hides it.

Views are moved both ways. Two measured facts set the rule:

- The visible depth that sets training's placement is taken as the 90th percentile of the view's
  first-hit depths less the nearest. Training's orthographic views never see a box's top face; a
  real camera a little above the objects does, and the few voxels it sees there (and noise) would
  otherwise count as depth: the perception front end then leaves deep_box's front face 10–13
  voxels from the grid's front, nearer than any training view. Its mean-latent IoU there is
  0.21–0.25 (seeds 0–2); moved 16–21 voxels back to the placement, 0.70–0.79, and shallow_box
  goes from 0.30–0.39 to 0.50–0.52 (``benchmarks/placement.py``).
- The farthest visible voxel is kept ``BACK_ROOM`` m from the grid's back, so that an object
  whose far end the camera only grazes is not cut off by the move (``benchmarks/placement.py``
  counts the true voxels each placement leaves outside the grid: none on deep_box seeds 0–2;
  without the room, measured once by hand, seed 2 lost 2,500).

On training-style views of boxes deeper than 22 voxels, which training clamps against the grid's
back so that their front lies nearer than the placement, moving them back costs best-of-100 IoU
(0.91 → 0.72 when last measured); front-end views are the ones users have.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from clasp_perception.priors.data import BEHIND, FRONT_MARGIN

BACK_ROOM = 0.05  # m kept between a view's farthest visible voxel and the grid's back
DEPTH_QUANTILE = 0.9  # of the first-hit depths, for the visible depth (module note)


@dataclass(frozen=True)
class Placement:
    """An integer translation (3,) in voxels, grid index i → i + shift."""

    shift: tuple[int, int, int]

    def apply(self, grid: torch.Tensor, reverse: bool = False) -> torch.Tensor:
        """``grid`` (..., R, R, R) translated by the shift (or back, with ``reverse``); voxels that
        enter are 0 / False and those that leave are dropped."""
        shift = [-s if reverse else s for s in self.shift]
        out = torch.zeros_like(grid)
        src, dst = [], []
        for s, n in zip(shift, grid.shape[-3:]):
            src.append(slice(max(0, -s), min(n, n - s)))
            dst.append(slice(max(0, s), min(n, n + s)))
        out[(..., *dst)] = grid[(..., *src)]
        return out

    def back(self, grid: torch.Tensor) -> torch.Tensor:
        """``grid`` (..., R, R, R) on the placed grid moved back onto the view's own voxels."""
        return self.apply(grid, reverse=True)

    def frame(self, T_world_grid: np.ndarray, voxel_size: float) -> np.ndarray:
        """(4, 4) T_world_grid of the placed grid, for the view's grid frame ``T_world_grid``."""
        T = np.eye(4)
        T[:3, 3] = -np.asarray(self.shift, dtype=np.float64) * voxel_size
        return np.asarray(T_world_grid, dtype=np.float64) @ T


def training_placement(view_occupied: torch.Tensor, voxel_size: float) -> Placement:
    """The shift that moves a view's visible voxels (R, R, R) bool, as priors.resample's
    orthographic_view gives them (one per (j, k) column at most), to where training put objects on
    a grid of ``voxel_size``: centred in y, the nearest at training's distance in x for the view's
    visible depth (module note), the farthest at least BACK_ROOM from the grid's back; no shift
    for an empty view. The visible voxels stay inside the grid."""
    R = view_occupied.shape[0]
    indices = view_occupied.nonzero()
    if not len(indices):
        return Placement((0, 0, 0))
    lo, hi = indices.amin(0).tolist(), indices.amax(0).tolist()
    depth = round(float(torch.quantile(indices[:, 0].double(), DEPTH_QUANTILE))) - lo[0]
    near = max(FRONT_MARGIN, R - round(BEHIND / voxel_size) - 1 - depth)
    room = max(R - 1 - round(BACK_ROOM / voxel_size) - hi[0], 0)
    dx = max(min(near - lo[0], room), -lo[0])
    left = (R - (hi[1] - lo[1] + 1)) // 2
    dy = min(max(left - lo[1], -lo[1]), R - 1 - hi[1])
    return Placement((int(dx), int(dy), 0))


def prior_placement(prior, view_occupied: torch.Tensor) -> Placement:
    """:func:`training_placement` of a view (R, R, R) bool for ``prior``; no shift for a prior
    that completes views anywhere (``placed_views`` False)."""
    if not getattr(prior, "placed_views", True):  # duck-typed priors (not ShapePrior subclasses) too
        return Placement((0, 0, 0))
    return training_placement(view_occupied, prior.voxel_size)


def placed_view(
    prior, known_occupied: torch.Tensor, known_free: torch.Tensor
) -> tuple[Placement, torch.Tensor, torch.Tensor]:
    """An orthographic view's (R, R, R) bool grids moved where ``prior`` expects the object (and
    the placement, :func:`prior_placement`): the voxels that enter the grid are known-free in
    front of their column's first known-occupied voxel, or throughout a column with none, as
    training's views are; unknown behind it."""
    placement = prior_placement(prior, known_occupied)
    occupied, free = placement.apply(known_occupied), placement.apply(known_free)
    entering = ~placement.apply(torch.ones_like(known_occupied))
    R = known_occupied.shape[0]
    hit = occupied.any(0)
    first = torch.where(hit, occupied.to(torch.uint8).argmax(0), torch.full_like(hit, R, dtype=torch.long))
    in_front = torch.arange(R, device=occupied.device)[:, None, None] < first[None]
    return placement, occupied, free | (entering & in_front)
