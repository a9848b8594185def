"""Batched damped-least-squares inverse kinematics of a RobotModel: put a point fixed on a link at
world targets and, optionally, turn link axes onto world directions (world = the robot's base link).

Each iteration takes ``dq = J^T (J J^T + DAMPING^2 I)^-1 e`` with J the point's (B, 6, n) world
Jacobian (:meth:`RobotModel.jacobian`), e the position error (m) and, with axes, ROTATION_WEIGHT
times the sum of ``a x a_target`` (the angular rows weighted alike); the largest joint change is
capped at MAX_STEP and q clipped to the limits.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from clasp_perception.robot.model import RobotModel

ITERATIONS = 120
POSITION_TOL = 2e-3  # m
ANGLE_TOL = math.radians(2.0)
DAMPING = 0.05
STALL_ITERATION, STALL_DISTANCE = 40, 0.05  # rows still this far (m) after this many give up
ROTATION_WEIGHT = 0.2  # m per rad of axis misalignment
MAX_STEP = 0.3  # rad (or m): the largest joint change of one iteration


def solve_ik(
    model: RobotModel,
    seeds: np.ndarray,
    link: str,
    point: np.ndarray,
    targets: np.ndarray,
    axes: Sequence[tuple[np.ndarray, np.ndarray]] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """From seeds (B, n) (model.joint_names order): put ``point`` ((3,), link frame) at targets
    (B, 3) world and turn each link axis a ((3,), unit, link frame) onto its world direction (B, 3).
    Returns q (B, n) float64 within the limits and converged (B,) bool (within POSITION_TOL and
    ANGLE_TOL)."""
    lower, upper = model.lower, model.upper
    q = np.clip(np.array(seeds, dtype=np.float64), lower, upper)
    point = np.asarray(point, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    axes = [(np.asarray(a, dtype=np.float64), np.asarray(w, dtype=np.float64)) for a, w in axes]
    done = np.zeros(len(q), dtype=bool)
    active = np.arange(len(q))  # rows still iterating
    for iteration in range(ITERATIONS + 1):
        J, T = (x.numpy() for x in model.jacobian(q[active], link, point, with_pose=True))
        R = T[:, :3, :3]
        error = [targets[active] - T[:, :3, 3]]
        distance = np.linalg.norm(error[0], axis=1)
        angle = np.zeros(len(active))
        turn = np.zeros_like(error[0])
        for a_link, a_world in axes:
            a, a_target = R @ a_link, a_world[active]
            turn += np.cross(a, a_target)
            angle = np.maximum(angle, np.arccos(np.clip((a * a_target).sum(axis=1), -1.0, 1.0)))
        converged = (distance < POSITION_TOL) & (angle < ANGLE_TOL)
        done[active[converged]] = True
        going = ~converged & ((distance < STALL_DISTANCE) | (iteration < STALL_ITERATION))
        if iteration == ITERATIONS or not going.any():
            break
        active, J = active[going], J[going]
        if axes:
            error.append(ROTATION_WEIGHT * turn)
            J[:, 3:] *= ROTATION_WEIGHT
        else:
            J = J[:, :3]
        e = np.concatenate(error, axis=1)[going]
        JJt = J @ J.transpose(0, 2, 1) + DAMPING**2 * np.eye(J.shape[1])
        dq = (J.transpose(0, 2, 1) @ np.linalg.solve(JJt, e[..., None]))[..., 0]
        dq *= np.minimum(MAX_STEP / np.maximum(np.abs(dq).max(axis=1, keepdims=True), 1e-12), 1.0)
        q[active] = np.clip(q[active] + dq, lower, upper)
    return q, done
