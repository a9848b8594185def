"""Collision hypothesis sets (paper eq. 2): where an object must be to explain a contact.

CHS(q_contact) = R(q_contact) \\ W_known_free on one object grid, where R here is every voxel the
robot's geometry touches at q_contact (exact, python-fcl: the robot stops on first contact, so
the object point it touched may lie in a voxel whose centre is outside the robot). As in the
original implementation it can be restricted to the links that could have produced the torque
signature: every link moved by the most distal joint that felt the contact.
"""

from __future__ import annotations

import dataclasses
import warnings

import fcl
import numpy as np
import torch

from clasp_perception.robot.collision import RobotCollider
from clasp_perception.robot.contact import ContactEvent
from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings

# Candidate voxels come from samples of the robot grown by 1.5 voxels: every voxel touching the
# robot then has its centre at least 0.63 voxel deep inside, close enough to a lattice sample.
CANDIDATE_GROWTH = 1.5


class CollisionHypotheses:
    """CHS builder for one robot at one voxel size (settings: the swept-space voxelizer's)."""

    def __init__(self, model, settings: RobotVoxelSettings, device: str | torch.device = "cpu"):
        self.model = model
        self.voxel_size = settings.voxel_size
        self.candidates = RobotVoxelizer(model, dataclasses.replace(settings, erosion=-CANDIDATE_GROWTH), device)
        self.collider = RobotCollider(model)

    def candidate_links(self, event: ContactEvent, restrict: bool = True) -> list[str]:
        """Links that may have touched: those moved by event.distal_joint (all links if unknown or
        ``restrict`` is off)."""
        if not restrict or event.distal_joint is None:
            return list(self.model.collision)
        moved = set(self.model.links_from_joint(event.distal_joint))
        return [link for link in self.model.collision if link in moved]

    def touched_voxels(self, q: np.ndarray, shape, T_world_grid: np.ndarray, links: list[str]) -> torch.Tensor:
        """(X, Y, Z) bool: voxels of the grid that the geometry of ``links`` at q ((n,)) touches."""
        near = self.candidates.occupancy(q[None], shape, T_world_grid, links=links)[0]
        idx = torch.nonzero(near).cpu().numpy()
        touched = torch.zeros(shape, dtype=torch.bool)
        if len(idx) == 0:
            return touched
        R = T_world_grid[:3, :3]
        centres = (idx + 0.5) * self.voxel_size @ R.T + T_world_grid[:3, 3]
        boxes = [fcl.Box(self.voxel_size, self.voxel_size, self.voxel_size) for _ in centres]
        manager = fcl.DynamicAABBTreeCollisionManager()
        manager.registerObjects([fcl.CollisionObject(b, fcl.Transform(R, c)) for b, c in zip(boxes, centres)])
        manager.setup()
        index_of = {id(b): i for i, b in enumerate(boxes)}
        hit = np.zeros(len(idx), dtype=bool)
        for shape_obj in self.collider.posed_shapes(q, links):
            data = fcl.CollisionData(request=fcl.CollisionRequest(num_max_contacts=1 << 30))  # never stop early
            manager.collide(shape_obj, data, fcl.defaultCollisionCallback)
            for contact in data.result.contacts:
                for geometry in (contact.o1, contact.o2):
                    if id(geometry) in index_of:
                        hit[index_of[id(geometry)]] = True
        touched[tuple(torch.from_numpy(idx[hit]).T)] = True
        return touched

    def build(
        self,
        event: ContactEvent,
        shape,
        T_world_grid: np.ndarray,
        known_free: torch.Tensor,
        restrict: bool = True,
        name: str = "contact",
    ) -> torch.Tensor:
        """(X, Y, Z) bool CHS of a contact on one grid; known_free (X, Y, Z) bool on the same grid.

        An empty CHS (the contact cannot be explained inside this grid) warns, naming the event.
        """
        touched = self.touched_voxels(event.q, shape, T_world_grid, self.candidate_links(event, restrict))
        chs = touched & ~known_free.cpu()
        if not chs.any():
            warnings.warn(f"{name} at t={event.t:.3f} s: empty collision hypothesis set on this grid", stacklevel=2)
        return chs
