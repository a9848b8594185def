"""Collision hypothesis sets (paper eq. 2): where an object must be to explain a contact.

CHS(q_contact) = R(q_contact) \\ W_known_free on one object grid, where R here is every voxel the
robot's geometry touches at q_contact (exact, python-fcl: the robot stops on first contact, so
the object point it touched may lie in a voxel whose centre is outside the robot). As in the
original implementation it can be restricted to the links that could have produced the torque
signature: every link moved by the most distal joint that felt the contact.

Beyond the paper, a CHS can also be localized by the torques themselves (:meth:`CollisionHypotheses.localize`):
a single contact force f at a point p of a link gives tau_ext = J_p(q)^T f, with J_p the (3, n)
positional Jacobian of p. Each CHS voxel is scored by how well one force at its centre explains
the measured torques, r(p) = min_f ||J_p^T f - tau_ext|| / ||tau_ext||, and only the voxels
within the tolerance of the best one are kept. The points that explain tau_ext exactly lie on
the force's line of action, so what remains is the few voxels along that line (the contact
particle filter's observation model, Manuelli and Tedrake, IROS 2016, without its friction cone).
This is the default of the CLASP stage and of ``clasp robot sweep`` (DEFAULT_TORQUE_TOLERANCE);
``--localize-contacts off`` gives the paper's CHS.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import fcl
import numpy as np
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.robot.collision import RobotCollider
from clasp_perception.robot.contact import ContactEvent
from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings

# Candidate voxels come from samples of the robot grown by 1.5 voxels: every voxel touching the
# robot then has its centre at least 0.63 voxel deep inside, close enough to a lattice sample.
CANDIDATE_GROWTH = 1.5

DEFAULT_TORQUE_TOLERANCE = 0.1
"""Relative torque residual above the best voxel's that a localized CHS keeps. The simulator's
torque noise (0.1 N·m per joint) moves r by a few hundredths; near the wrist 1 cm off the line
of action changes the torques by about 1 %. 0.05 gave the same results as 0.1 on every box scene
of docs/results (session 10)."""


def parse_torque_tolerance(text: str | None, name: str = "--localize-contacts") -> float | None:
    """None (not given) → DEFAULT_TORQUE_TOLERANCE; "off" → None (the paper's CHS); a number ≥ 0
    → that tolerance; ClaspError naming ``name`` otherwise."""
    if text is None:
        return DEFAULT_TORQUE_TOLERANCE
    if text.strip().lower() == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise ClaspError(f"{name} must be a number ≥ 0 or off, got {text!r}")
    return value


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

    def torque_residuals(self, event: ContactEvent, chs: torch.Tensor, T_world_grid: np.ndarray, links: list[str]):
        """(X, Y, Z) float64 r(p) of every voxel of chs (X, Y, Z) bool (module docstring; inf
        elsewhere): per voxel the least over the links among ``links`` whose grown geometry
        (the candidates' voxelizer) holds it, by torque_residuals_at."""
        best = torch.full(tuple(chs.shape), float("inf"), dtype=torch.float64)
        for link in links:
            near = self.candidates.occupancy(event.q[None], tuple(chs.shape), T_world_grid, links=[link])[0]
            idx = torch.nonzero(near.cpu() & chs).numpy()
            if not len(idx):
                continue
            centres = (idx + 0.5) * self.voxel_size @ T_world_grid[:3, :3].T + T_world_grid[:3, 3]
            r = torch.from_numpy(torque_residuals_at(self.model, event.q, event.tau_ext, link, centres))
            cell = tuple(torch.from_numpy(idx).T)
            best[cell] = torch.minimum(best[cell], r)
        return best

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

    def residuals(self, event: ContactEvent, chs: dict, grids: dict, restrict: bool = True) -> dict[int, torch.Tensor]:
        """The torque residual r (module docstring) of every CHS voxel of one contact, per object
        grid with a non-empty CHS (object id → (X, Y, Z) float64, inf outside its CHS; chs: id →
        (X, Y, Z) bool, grids: id → T_world_grid). Empty when the event has no torques."""
        if event.tau_ext is None or not np.abs(event.tau_ext).max() > 0:
            return {}
        links = self.candidate_links(event, restrict)
        return {i: self.torque_residuals(event, h, grids[i], links) for i, h in chs.items() if h.any()}

    def localize(
        self,
        event: ContactEvent,
        chs: dict,
        grids: dict,
        tolerance: float,
        restrict: bool = True,
        residuals: dict | None = None,
    ) -> dict[int, torch.Tensor]:
        """The CHS of one contact on every object grid (object id → (X, Y, Z) bool, grids: id →
        T_world_grid) cut to the voxels whose torque residual r is at most the least over all the
        grids plus ``tolerance`` (module docstring): a grid that no force explains as well as
        another loses its whole CHS. Unchanged when the event has no torques. residuals: the
        contact's :meth:`residuals`, if already computed."""
        r = self.residuals(event, chs, grids, restrict) if residuals is None else residuals
        if not r:
            return chs
        least = min(float(v.min()) for v in r.values())
        return {i: h & (r[i] <= least + tolerance) if i in r else h for i, h in chs.items()}


def torque_residuals_at(model, q: np.ndarray, tau: np.ndarray, link: str, centres: np.ndarray) -> np.ndarray:
    """(M,) r(p) = min_f ||J_p^T f - tau|| / ||tau|| (module docstring) for world points centres
    (M, 3) fixed on ``link`` at q (n,) rad, tau (n,) N·m not all zero: one least-squares fit of
    the force f (3,) per point."""
    T = model.forward_kinematics(q)[link][0].double().numpy()
    local = (np.asarray(centres, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]  # link frame
    Q = torch.as_tensor(np.repeat(np.asarray(q, dtype=np.float64)[None], len(local), axis=0))
    A = model.jacobian(Q, link, torch.from_numpy(local))[:, :3, :].transpose(1, 2).double()  # (M, n, 3) = J_p^T
    t = torch.as_tensor(np.asarray(tau, dtype=np.float64))
    b = t.expand(len(local), -1)[..., None]  # (M, n, 1)
    f = torch.linalg.lstsq(A, b).solution
    return (torch.linalg.vector_norm((A @ f - b)[..., 0], dim=1) / torch.linalg.vector_norm(t)).numpy()
