"""Robot measurements from a joint log: free motions, contact events and which joints felt them.

A configuration is in contact where any |tau_ext| exceeds the threshold (paper A.2: 2 N·m) or the
robot's own ``contact`` flag is 1. A measurement (one CLASP update) is the stretch of samples
since the previous one: the configurations it visited free of contact (they add to
W_known_free) and, if it ended in contact, the contact event at the first contact configuration
(the robot is assumed to stop there; later samples of the same contact add nothing). A motion
that ends free is delimited by the robot coming to rest (speed below ``rest_speed`` for at least
``rest_duration``) or by the end of the log.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable

import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.types import JointSample


@dataclass
class ContactConfig:
    """torque_threshold: N·m on any joint that signals contact (None: the log's meta.json value).
    rest_speed: rad/s below which the arm counts as at rest; rest_duration: s of rest that end a
    free motion."""

    torque_threshold: float | None = None
    rest_speed: float = 1e-3
    rest_duration: float = 0.2

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ContactEvent:
    """The first configuration of a contact: time t, q (n,) radians, tau_ext (n,) N·m or None.

    distal_joint: the last joint (chain order) whose |tau_ext| exceeds the threshold — the
    contact lies on a link that joint moves — or None when only the contact flag told.
    """

    t: float
    q: np.ndarray
    tau_ext: np.ndarray | None
    distal_joint: str | None


@dataclass
class Measurement:
    """One robot measurement: free_q (K, n) configurations visited free of contact (in order,
    each sample of the log), their times (K,), and the contact that ended it, if any."""

    index: int
    free_q: np.ndarray
    free_t: np.ndarray
    contact: ContactEvent | None = None

    @property
    def ended_in_contact(self) -> bool:
        return self.contact is not None


def contact_flags(tau_ext: np.ndarray | None, flag: np.ndarray | None, threshold: float, source: str) -> np.ndarray:
    """(T,) bool in-contact per sample from tau_ext (T, n) and/or the robot's flag (T,)."""
    if tau_ext is None and flag is None:
        raise ClaspError("has neither tau_ext_<joint> columns nor a contact column: cannot detect contact", source)
    in_contact = np.zeros(len(tau_ext if tau_ext is not None else flag), dtype=bool)
    if tau_ext is not None:
        in_contact |= np.any(np.abs(tau_ext) > threshold, axis=1)
    if flag is not None:
        in_contact |= flag.astype(bool)
    return in_contact


def split_measurements(
    samples: Iterable[JointSample],
    joint_names: list[str],
    threshold: float,
    config: ContactConfig | None = None,
    source: str = "joints.csv",
) -> list[Measurement]:
    """Group a joint log into measurements (module docstring). ``threshold`` is the log's contact
    torque threshold unless ``config.torque_threshold`` overrides it."""
    config = config or ContactConfig()
    threshold = config.torque_threshold if config.torque_threshold is not None else threshold
    samples = list(samples)
    if not samples:
        raise ClaspError("has no joint samples", source)
    t = np.array([s.t for s in samples])
    q = np.stack([s.positions for s in samples])
    if not np.all(np.isfinite(q)):
        row = int(np.argwhere(~np.isfinite(q))[0, 0])
        raise ClaspError(f"joint positions at t={t[row]} are not finite", source)
    tau = np.stack([s.tau_ext for s in samples]) if samples[0].tau_ext is not None else None
    flag = np.array([bool(s.contact) for s in samples]) if samples[0].contact is not None else None
    in_contact = contact_flags(tau, flag, threshold, source)
    at_rest = _at_rest(t, q, config)

    measurements: list[Measurement] = []
    start = 0  # first sample of the current measurement
    i = 0
    while i < len(samples):
        if in_contact[i]:
            event = _event(t[i], q[i], None if tau is None else tau[i], joint_names, threshold)
            measurements.append(Measurement(len(measurements), q[start:i], t[start:i], event))
            while i < len(samples) and in_contact[i]:  # the rest of this contact adds nothing
                i += 1
            start = i
            continue
        if at_rest[i] and i > start and not at_rest[i - 1]:  # came to rest: a free motion ended
            measurements.append(Measurement(len(measurements), q[start : i + 1], t[start : i + 1]))
            start = i + 1
        i += 1
    if start < len(samples) and not np.all(at_rest[start:]):
        measurements.append(Measurement(len(measurements), q[start:], t[start:]))
    return measurements


def _at_rest(t: np.ndarray, q: np.ndarray, config: ContactConfig) -> np.ndarray:
    """(T,) bool: sample i ends a stretch of at least rest_duration with joint speed < rest_speed."""
    if len(t) < 2:
        return np.zeros(len(t), dtype=bool)
    dt = np.maximum(np.diff(t), 1e-9)
    speed = np.max(np.abs(np.diff(q, axis=0)), axis=1) / dt
    still = np.concatenate([[False], speed < config.rest_speed])
    # time since the last moving sample
    last_moving = np.maximum.accumulate(np.where(~still, np.arange(len(t)), 0))
    return still & (t - t[last_moving] >= config.rest_duration)


def _event(t: float, q: np.ndarray, tau: np.ndarray | None, joint_names: list[str], threshold: float) -> ContactEvent:
    distal = None
    if tau is not None:
        over = np.flatnonzero(np.abs(tau) > threshold)
        distal = joint_names[int(over[-1])] if len(over) else None
    return ContactEvent(t=float(t), q=q.copy(), tau_ext=None if tau is None else tau.copy(), distal_joint=distal)
