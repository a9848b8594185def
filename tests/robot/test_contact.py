"""Contact detection and measurement splitting on synthetic joint logs with known events."""

from __future__ import annotations

import numpy as np
import pytest

from clasp_perception.errors import ClaspError
from clasp_perception.robot.contact import split_measurements
from clasp_perception.types import JointSample

JOINTS = [f"j{i}" for i in range(1, 8)]
RATE = 100.0  # Hz


def segment(q0, q1, seconds):
    """Linear joint motion from q0 to q1 sampled at RATE (end excluded)."""
    n = int(seconds * RATE)
    return [q0 + (q1 - q0) * k / n for k in range(n)]


def log(with_tau=True, with_flag=False, seed=0):
    """Motion 1 (free) → rest 0.5 s → motion 2 touches at sample 40 (torque on joints 1–4), stays
    in contact 10 samples → retreat (free) → rest. Returns samples and the contact index."""
    rng = np.random.default_rng(seed)
    a, b, c = np.zeros(7), np.full(7, 0.5), np.full(7, 0.2)
    q = (
        segment(a, b, 1.0)
        + [b] * 50
        + segment(b, c, 0.4)
        + [segment(b, c, 0.4)[-1]] * 10
        + segment(c, a, 0.5)
        + [a] * 50
    )
    contact_start, contact_end = 150 + 40, 150 + 50
    samples = []
    for k, qk in enumerate(q):
        tau = rng.normal(0, 0.2, size=7)
        touching = contact_start <= k < contact_end
        if touching:
            tau[:4] += np.array([3.0, -4.0, 2.5, 2.2])
        samples.append(
            JointSample(
                t=k / RATE,
                positions=np.asarray(qk, float),
                tau_ext=tau if with_tau else None,
                contact=touching if with_flag else None,
            )
        )
    return samples, contact_start


def test_free_motion_contact_and_retreat():
    samples, contact_at = log()
    m = split_measurements(samples, JOINTS, threshold=2.0)
    assert [x.ended_in_contact for x in m] == [False, True, False]
    assert len(m[0].free_q) >= 100 and np.allclose(m[0].free_q[-1], 0.5)
    event = m[1].contact
    assert event.t == pytest.approx(contact_at / RATE)
    assert np.allclose(event.q, samples[contact_at].positions)
    assert event.distal_joint == "j4"
    # free samples of the touching motion end right before the contact; none of the contact is free
    assert m[1].free_t[-1] == pytest.approx((contact_at - 1) / RATE)
    assert m[2].free_t[0] == pytest.approx((contact_at + 10) / RATE)


def test_contact_flag_alone_is_used_when_there_are_no_torques():
    samples, contact_at = log(with_tau=False, with_flag=True)
    m = split_measurements(samples, JOINTS, threshold=2.0)
    assert [x.ended_in_contact for x in m] == [False, True, False]
    assert m[1].contact.t == pytest.approx(contact_at / RATE) and m[1].contact.distal_joint is None


def test_threshold_override_and_no_false_contacts_from_noise():
    samples, _ = log()
    assert all(not x.ended_in_contact for x in split_measurements(samples, JOINTS, threshold=10.0))


def test_neither_torques_nor_flag_is_refused():
    samples, _ = log(with_tau=False)
    with pytest.raises(ClaspError, match="neither tau_ext_<joint> columns nor a contact column"):
        split_measurements(samples, JOINTS, threshold=2.0, source="LOG/joints.csv")


def test_nan_joint_values_are_refused():
    samples, _ = log()
    samples[7].positions[2] = np.nan
    with pytest.raises(ClaspError, match="t=0.07 are not finite"):
        split_measurements(samples, JOINTS, threshold=2.0)
