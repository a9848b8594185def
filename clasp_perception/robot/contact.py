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
    torque threshold unless ``config.torque_threshold`` overrides it. The samples go through a
    :class:`MeasurementSplitter` one by one, as a live stream would."""
    splitter = MeasurementSplitter(joint_names, threshold, config, source)
    measurements = [m for m in map(splitter.add, samples) if m is not None]
    if not splitter.samples:
        raise ClaspError("has no joint samples", source)
    last = splitter.finish()
    return measurements if last is None else [*measurements, last]


class MeasurementSplitter:
    """The measurements of a stream of joint samples, one sample at a time (module docstring):
    :meth:`add` returns the measurement a sample completes, :meth:`finish` the one left open at
    the end of the stream. Every decision needs only the samples so far, so feeding a log's
    samples one by one gives :func:`split_measurements`' measurements.

    It holds the free samples of the measurement in progress only. max_pending (None: no bound)
    bounds them on a stream of any length: when that many are pending, a stretch in which the
    arm moved is handed out as a free measurement of its own (the swept free space it adds is the
    same, only the measurement count differs), and a stretch entirely at rest is dropped (it
    sweeps nothing the measurement that came to rest did not: within rest_speed of its end).
    """

    def __init__(
        self,
        joint_names: list[str],
        threshold: float,
        config: ContactConfig | None = None,
        source: str = "joint states",
        max_pending: int | None = None,
    ):
        if max_pending is not None and max_pending < 2:
            raise ClaspError(f"max_pending must be at least 2 samples, got {max_pending}")
        self.config = config or ContactConfig()
        self.threshold = self.config.torque_threshold if self.config.torque_threshold is not None else threshold
        self.joint_names, self.source, self.max_pending = joint_names, source, max_pending
        self.samples = 0  # samples seen
        self.measurements = 0  # measurements handed out
        self._q: list[np.ndarray] = []  # the pending free samples: (n,) radians and their times (s)
        self._t: list[float] = []
        self._moving = False  # some pending sample is not at rest
        self._in_contact = False  # inside a contact already handed out: its later samples add nothing
        self._previous: tuple[float, np.ndarray, bool] | None = None  # t, q, at rest of the last sample
        self._last_moving_t = 0.0  # time of the last sample that moved (speed >= rest_speed)

    def add(self, sample: JointSample) -> Measurement | None:
        """The measurement that ``sample`` completes (a contact began, or the arm came to rest),
        else None. ClaspError naming the source for non-finite positions or a stream that can
        tell no contact (neither tau_ext nor a contact flag)."""
        t, q = float(sample.t), np.asarray(sample.positions)
        if not np.all(np.isfinite(q)):
            raise ClaspError(f"joint positions at t={t} are not finite", self.source)
        tau = None if sample.tau_ext is None else np.asarray(sample.tau_ext)[None]
        flag = None if sample.contact is None else np.array([bool(sample.contact)])
        in_contact = bool(contact_flags(tau, flag, self.threshold, self.source)[0])
        at_rest = self._at_rest(t, q)
        previous_at_rest = self._previous is not None and self._previous[2]
        self._previous = (t, q, at_rest)
        self.samples += 1
        if in_contact:
            if self._in_contact:
                return None
            self._in_contact = True
            event = _event(t, q, None if tau is None else tau[0], self.joint_names, self.threshold)
            return self._hand_out(event, q.shape[0])
        self._in_contact = False
        self._q.append(q)
        self._t.append(t)
        self._moving |= not at_rest
        if at_rest and len(self._q) > 1 and not previous_at_rest:  # came to rest: a free motion ended
            return self._hand_out(None, q.shape[0])
        if self.max_pending is not None and len(self._q) >= self.max_pending:
            if self._moving:
                return self._hand_out(None, q.shape[0])
            self._clear()
        return None

    def finish(self) -> Measurement | None:
        """The free motion still open at the end of the stream (None when there is none, or the
        arm stayed at rest throughout it)."""
        if not self._moving:
            self._clear()
            return None
        return self._hand_out(None, self._q[0].shape[0])

    def _at_rest(self, t: float, q: np.ndarray) -> bool:
        """Whether this sample ends a stretch of at least rest_duration with joint speed < rest_speed."""
        if self._previous is None:
            self._last_moving_t = t
            return False
        t0, q0, _ = self._previous
        still = bool(np.max(np.abs(q - q0)) / max(t - t0, 1e-9) < self.config.rest_speed)
        if not still:
            self._last_moving_t = t
        return still and t - self._last_moving_t >= self.config.rest_duration

    def _hand_out(self, contact: ContactEvent | None, n: int) -> Measurement:
        free_q = np.stack(self._q) if self._q else np.zeros((0, n))
        m = Measurement(self.measurements, free_q, np.array(self._t, dtype=np.float64), contact)
        self.measurements += 1
        self._clear()
        return m

    def _clear(self) -> None:
        self._q, self._t, self._moving = [], [], False


def _event(t: float, q: np.ndarray, tau: np.ndarray | None, joint_names: list[str], threshold: float) -> ContactEvent:
    distal = None
    if tau is not None:
        over = np.flatnonzero(np.abs(tau) > threshold)
        distal = joint_names[int(over[-1])] if len(over) else None
    return ContactEvent(t=float(t), q=q.copy(), tau_ext=None if tau is None else tau.copy(), distal_joint=distal)
