"""A camera riding on a robot link (eye-in-hand): its world pose at a frame's stamp from the joint
states.

``T_world_camera(t) = T_world_link(q(t)) · T_link_camera``: forward kinematics of the link at the
joint positions interpolated at the stamp, composed with the calibrated mount (``clasp calibrate
--mode eye-in-hand`` solves ``T_gripper_camera`` for the link ``--gripper-link``).

q(t) is linear per joint between the two joint samples around t (the samples at the stamp itself
are used as they are). A stamp before the first sample or after the last by at most
JOINT_STAMP_TOLERANCE takes that end sample's q (camera and joint-state drivers start and stop a
few milliseconds apart; the arm is assumed to hold still over that time); further out it is a
ClaspError naming the frame, its stamp and the end of the joint states, since the camera's pose
there is unknown.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.calibration import Calibration
from clasp_perception.io.files import located
from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.sweep import LOG_JOINT_TOLERANCE, log_joint_samples, log_robot_model
from clasp_perception.types import JointSample, as_transform

JOINT_STAMP_TOLERANCE = 0.01
"""Seconds a frame's stamp may lie outside the joint states' span (it then takes the end sample's q)."""


class JointInterpolator:
    """Joint positions at non-decreasing stamps from a time-ordered stream of joint samples, linear
    per joint (module docstring), reading the stream only as far as the latest stamp needs: two
    samples are held at a time. ``source`` names the stream in errors (e.g. LOG/joints.csv)."""

    def __init__(self, samples: Iterable[JointSample], source: str, tolerance: float = JOINT_STAMP_TOLERANCE):
        self._samples = iter(samples)
        self.source, self.tolerance = source, tolerance
        self._before: JointSample | None = None  # the last sample at or before the latest stamp
        self._after = next(self._samples, None)  # the first sample after it (None: the stream ended)
        self._t = -np.inf
        if self._after is None:
            raise ClaspError("has no joint samples: the eye-in-hand camera cannot be placed", source)

    def at(self, t: float, what: str = "stamp") -> np.ndarray:
        """(n,) joint positions at ``t`` (s), no earlier than the previous call's; ``what`` names
        the stamp's owner (e.g. "frame 3") in the ClaspError for a stamp outside the samples' span."""
        if t < self._t:
            raise ValueError(f"stamps must not decrease: {t} after {self._t}")
        self._t = t
        while self._after is not None and self._after.t <= t:
            self._before, self._after = self._after, next(self._samples, None)
        before, after = self._before, self._after
        if before is not None and (before.t == t or after is None):
            if t - before.t > self.tolerance:
                self._refuse(t, what, "after the last", before)
            return np.asarray(before.positions, dtype=np.float64)
        if before is None:
            if after.t - t > self.tolerance:
                self._refuse(t, what, "before the first", after)
            return np.asarray(after.positions, dtype=np.float64)
        w = (t - before.t) / (after.t - before.t)
        q0, q1 = (np.asarray(s.positions, dtype=np.float64) for s in (before, after))
        return q0 + w * (q1 - q0)

    def _refuse(self, t: float, what: str, where: str, end: JointSample) -> None:
        line = f", line {end.line}" if end.line is not None else ""
        raise ClaspError(
            f"{what}: stamp {t!r} s is {where} joint state (t = {end.t!r} s{line} of {self.source}) by more "
            f"than the {self.tolerance:g} s tolerance: the eye-in-hand camera's pose there is unknown"
        )


@dataclass(frozen=True, eq=False)
class MountedCamera:
    """A camera fixed on ``link`` of ``model`` at T_link_camera (4, 4), the camera (OpenCV optical
    frame) in the link's frame. ClaspError for a link the model lacks."""

    model: RobotModel
    link: str
    T_link_camera: np.ndarray

    def __post_init__(self):
        if self.link not in self.model.link_names:
            raise ClaspError(
                f"the camera rides on link '{self.link}', which robot {self.model.name} lacks "
                f"(its links: {', '.join(self.model.link_names)})"
            )
        object.__setattr__(self, "T_link_camera", as_transform(self.T_link_camera, "T_link_camera"))

    def pose(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) float64 T_world_camera at joint positions q (n,) in the model's joint order."""
        T_world_link = self.model.forward_kinematics(np.asarray(q, dtype=np.float64))[self.link][0].numpy()
        return T_world_link @ self.T_link_camera


def mounted_camera(reader, calibration: Calibration) -> MountedCamera:
    """The eye-in-hand camera of a log reader: on the calibration's gripper link of the log's robot
    (robot.sweep.log_robot_model). ClaspError naming the calibration file for a link the URDF
    lacks."""
    model = log_robot_model(reader)
    with located(calibration.path):
        return MountedCamera(model, calibration.gripper_link, calibration.T_gripper_camera)


def camera_poses(reader, camera: MountedCamera) -> Callable[[float, str], np.ndarray]:
    """``pose(t, what)``: T_world_camera (4, 4) of ``camera`` at non-decreasing stamps t (s) from
    the reader's joint states, streamed (module docstring; ``what`` names the frame in errors).
    Each joint sample read is checked against the URDF's limits (within LOG_JOINT_TOLERANCE)."""
    source = Path(reader.path) / "joints.csv"

    def checked(samples: Iterable[JointSample]) -> Iterable[JointSample]:
        for s in samples:
            camera.model.check_configurations(s.positions, str(source), LOG_JOINT_TOLERANCE, [s.line])
            yield s

    joints = JointInterpolator(checked(log_joint_samples(reader, camera.model)), str(source))
    return lambda t, what: camera.pose(joints.at(t, what))
