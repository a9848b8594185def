"""Damped-least-squares IK: reachable targets (FK of random configurations) are met within the
tolerances, with and without axis constraints, inside the joint limits; unreachable ones are not."""

from __future__ import annotations

import numpy as np
import pytest

from clasp_perception.robot import ik
from clasp_perception.robot.model import RobotModel

LINK = "gripper_palm"
POINT = np.array([0.0, 0.0, 0.12])  # the gripper tip in the palm frame
DOWN = np.array([0.0, 0.0, 1.0])  # the palm's finger direction


@pytest.fixture(scope="module")
def iiwa():
    return RobotModel.load("iiwa14")


def _reachable(model, rng, count):
    """Configurations (count, n), their tip positions (count, 3) and finger directions (count, 3)."""
    q = rng.uniform(0.7 * model.lower, 0.7 * model.upper, size=(count, model.n_joints))
    T = model.forward_kinematics(q)[LINK].numpy()
    return q, T[:, :3, :3] @ POINT + T[:, :3, 3], T[:, :3, :3] @ DOWN


def _errors(model, q, targets, directions):
    T = model.forward_kinematics(q)[LINK].numpy()
    distance = np.linalg.norm(T[:, :3, :3] @ POINT + T[:, :3, 3] - targets, axis=1)
    angle = np.arccos(np.clip(np.sum(T[:, :3, :3] @ DOWN * directions, axis=1), -1.0, 1.0))
    return distance, angle


@pytest.mark.parametrize("with_axis", [True, False])
def test_reachable_targets_are_met_within_the_limits(iiwa, with_axis):
    rng = np.random.default_rng(0)
    q_true, targets, directions = _reachable(iiwa, rng, 12)
    seeds = np.clip(q_true + rng.normal(0.0, 0.3, size=q_true.shape), iiwa.lower, iiwa.upper)
    axes = [(DOWN, directions)] if with_axis else []
    q, ok = ik.solve_ik(iiwa, seeds, LINK, POINT, targets, axes)
    assert q.shape == seeds.shape and ok.dtype == bool and ok.all()
    assert np.all(q >= iiwa.lower) and np.all(q <= iiwa.upper)
    distance, angle = _errors(iiwa, q[ok], targets[ok], directions[ok])
    assert distance.max() < ik.POSITION_TOL
    if with_axis:
        assert angle.max() < ik.ANGLE_TOL


def test_seeds_are_left_alone_and_unreachable_targets_fail(iiwa):
    seeds = np.zeros((2, iiwa.n_joints))
    targets = np.array([[3.0, 0.0, 0.5], [0.0, -3.0, 0.5]])  # beyond the arm's 1.3 m reach
    q, ok = ik.solve_ik(iiwa, seeds, LINK, POINT, targets)
    assert not ok.any() and np.all(seeds == 0.0)
    assert np.all(q >= iiwa.lower) and np.all(q <= iiwa.upper)
