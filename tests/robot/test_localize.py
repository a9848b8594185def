"""Contact localization by joint torques (robot.chs, beyond the paper): the residual of one force
at a point against a finite-difference Jacobian, and the physics it rests on (a force's torques
are the same anywhere along its line of action, and differ off it)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clasp_perception.robot.chs import torque_residuals_at
from clasp_perception.robot.model import RobotModel
from clasp_perception.simulation.motions import contact_torque

LINK = "gripper_left_finger"


@pytest.fixture(scope="module")
def model():
    return RobotModel.load("iiwa14")


def finite_difference_residual(model, q, tau, link, point_world) -> float:
    """The residual with J_p (3, n) from central differences of forward kinematics, by numpy."""
    T = model.forward_kinematics(q)[link][0].double().numpy()
    local = T[:3, :3].T @ (point_world - T[:3, 3])
    J = np.zeros((3, len(q)))
    h = 1e-6
    for j in range(len(q)):
        dq = np.zeros(len(q))
        dq[j] = h
        ends = []
        for sign in (1, -1):
            Tj = model.forward_kinematics(q + sign * dq)[link][0].double().numpy()
            ends.append(Tj[:3, :3] @ local + Tj[:3, 3])
        J[:, j] = (ends[0] - ends[1]) / (2 * h)
    f, *_ = np.linalg.lstsq(J.T, tau, rcond=None)
    return float(np.linalg.norm(J.T @ f - tau) / np.linalg.norm(tau))


def test_residuals_agree_with_a_finite_difference_jacobian(model):
    rng = np.random.default_rng(0)
    q = rng.uniform(model.lower * 0.6, model.upper * 0.6)
    tau = rng.normal(size=model.n_joints)
    T = model.forward_kinematics(q)[LINK][0].double().numpy()
    points = T[:3, 3] + rng.normal(scale=0.05, size=(6, 3))
    fast = torque_residuals_at(model, q, tau, LINK, points)
    slow = [finite_difference_residual(model, q, tau, LINK, p) for p in points]
    np.testing.assert_allclose(fast, slow, atol=1e-6)
    assert np.all((fast > 0.05) & (fast < 1.0))  # a random torque is not one force's


def test_the_line_of_action_explains_a_contact_and_points_off_it_do_not(model):
    q = np.array([0.2, 0.6, -0.1, -1.2, 0.3, 0.9, 0.1])
    T = model.forward_kinematics(q)[LINK][0].double().numpy()
    point = T[:3, :3] @ np.array([0.0, 0.01, 0.03]) + T[:3, 3]
    normal = np.array([0.3, -0.8, 0.2]) / np.linalg.norm([0.3, -0.8, 0.2])  # the object's push on the finger
    tau = contact_torque(model, q, LINK, point, normal, 5.0)
    across = np.cross(normal, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    along = [point, point + 0.02 * normal, point - 0.03 * normal]
    off = [point + 0.01 * across, point - 0.02 * across]
    r_along = torque_residuals_at(model, q, tau, LINK, np.array(along))
    r_off = torque_residuals_at(model, q, tau, LINK, np.array(off))
    assert np.all(r_along < 1e-9)
    assert np.all(r_off > 0.01)


def grid_at(centre: np.ndarray, size: int, voxel: float) -> np.ndarray:
    """T_world_grid of a size³ grid of voxel m with centre (3,) world at the centre of its voxel
    (size // 2,)*3 (not on a corner, where rounding would pick the voxel)."""
    T = np.eye(4)
    T[:3, 3] = centre - (size // 2 + 0.5) * voxel
    return T


def test_localize_keeps_the_voxels_on_the_line_of_action_across_grids(model):
    """Two object grids at one contact on the finger: one around the contact point, one around
    the elbow (link 4), off the force's line. The CHS keeps the contact's voxel and is cut to a fraction
    (near the wrist a centimetre off the line changes the torques by about 1 %);
    the elbow's grid, which no force explains as well, loses its whole CHS (the least residual is
    taken over both grids)."""
    from clasp_perception.robot.chs import CollisionHypotheses
    from clasp_perception.robot.contact import ContactEvent
    from clasp_perception.robot.voxelize import RobotVoxelSettings

    q = np.array([0.2, 0.6, -0.1, -1.2, 0.3, 0.9, 0.1])
    fk = model.forward_kinematics(q)
    T = fk[LINK][0].double().numpy()
    point = T[:3, :3] @ np.array([0.0, 0.006, 0.03]) + T[:3, 3]  # on the finger box's +y face
    normal = T[:3, :3] @ np.array([0.0, -1.0, 0.0])  # pushing that face inwards
    tau = contact_torque(model, q, LINK, point, normal, 5.0)
    event = ContactEvent(0.0, q, tau, "iiwa_joint_4")  # links 4 on may have touched
    size, voxel = 24, 0.005
    elbow = fk["iiwa_link_4"][0].double().numpy()[:3, 3]
    grids = {1: grid_at(point, size, voxel), 2: grid_at(elbow, size, voxel)}
    hypotheses = CollisionHypotheses(model, RobotVoxelSettings(voxel_size=voxel))
    free = torch.zeros((size,) * 3, dtype=torch.bool)
    chs = {i: hypotheses.build(event, (size,) * 3, T, free) for i, T in grids.items()}
    assert chs[1].any() and chs[2].any()
    cut = hypotheses.localize(event, chs, grids, 0.005)  # noise-free torques: a tight tolerance
    contact_voxel = tuple(np.floor((point - grids[1][:3, 3]) / voxel).astype(int))
    assert cut[1][contact_voxel] and chs[1][contact_voxel]
    assert not (cut[1] & ~chs[1]).any() and cut[1].sum() < 0.5 * chs[1].sum()
    assert not cut[2].any()
    # the residuals the cut rests on (what CLASP's aim weighs, clasp.scene) give the same cut
    residuals = hypotheses.residuals(event, chs, grids)
    assert set(residuals) == {1, 2} and all(torch.isinf(r[~chs[i]]).all() for i, r in residuals.items())
    again = hypotheses.localize(event, chs, grids, 0.005, residuals=residuals)
    assert all(torch.equal(again[i], cut[i]) for i in cut)
    # without torques (a contact flag alone) nothing is cut and no voxel has a residual
    flagged = ContactEvent(0.0, q, None, None)
    assert all(torch.equal(a, b) for a, b in zip(hypotheses.localize(flagged, chs, grids, 0.05).values(), chs.values()))
    assert hypotheses.residuals(flagged, chs, grids) == {}


def test_the_tolerance_option_reads_a_number_or_off_and_defaults_to_the_documented_value():
    from clasp_perception.cli.common import LocalizeContactsOption
    from clasp_perception.errors import ClaspError
    from clasp_perception.robot.chs import DEFAULT_TORQUE_TOLERANCE, parse_torque_tolerance

    assert parse_torque_tolerance(None) == DEFAULT_TORQUE_TOLERANCE
    assert f"default {DEFAULT_TORQUE_TOLERANCE:g} " in LocalizeContactsOption.help
    assert parse_torque_tolerance("off") is None and parse_torque_tolerance(" OFF ") is None
    assert parse_torque_tolerance("0.05") == 0.05 and parse_torque_tolerance("0") == 0.0
    for bad in ("-0.1", "nan", "inf", "", "none"):
        with pytest.raises(ClaspError, match=f"--localize-contacts must be a number ≥ 0 or off, got {bad!r}"):
            parse_torque_tolerance(bad)
