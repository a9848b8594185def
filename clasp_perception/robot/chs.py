"""Collision hypothesis sets (paper eq. 2): where an object must be to explain a contact.

CHS(q_contact) = R(q_contact) \\ W_known_free, on one object grid. As in the original
implementation it can be restricted to the links that could have produced the torque signature:
every link moved by the most distal joint that felt the contact (ContactEvent.distal_joint).
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from clasp_perception.robot.contact import ContactEvent
from clasp_perception.robot.voxelize import RobotVoxelizer


def candidate_links(voxelizer: RobotVoxelizer, event: ContactEvent, restrict: bool = True) -> list[str]:
    """Links that may have touched: those moved by event.distal_joint (all links if unknown or
    ``restrict`` is off)."""
    if not restrict or event.distal_joint is None:
        return voxelizer.link_names
    moved = set(voxelizer.model.links_from_joint(event.distal_joint))
    return [link for link in voxelizer.link_names if link in moved]


def collision_hypothesis_set(
    voxelizer: RobotVoxelizer,
    event: ContactEvent,
    shape: tuple[int, int, int],
    T_world_grid: np.ndarray,
    known_free: torch.Tensor,
    restrict: bool = True,
    name: str = "contact",
) -> torch.Tensor:
    """(X, Y, Z) bool CHS of a contact on one grid; known_free (X, Y, Z) bool on the same grid.

    An empty CHS (the contact cannot be explained inside this grid) warns, naming the event.
    """
    links = candidate_links(voxelizer, event, restrict)
    robot = voxelizer.occupancy(event.q[None], shape, T_world_grid, links=links)[0]
    chs = robot & ~known_free.to(robot.device)
    if not chs.any():
        warnings.warn(f"{name} at t={event.t:.3f} s: empty collision hypothesis set on this grid", stacklevel=2)
    return chs
