"""The hand-eye calibration file (calibration.json, format "clasp-calibration", version 1) that
``clasp calibrate`` writes and the log reader applies, and the keys of a camera JSON object
(meta.json's "camera", a calibration's "intrinsics").

An eye-to-hand calibration holds ``T_world_camera``, which replaces meta.json's. An eye-in-hand
one holds ``T_gripper_camera`` and ``gripper_link``, the URDF link whose pose the calibration's
robot poses gave (and so the link the camera rides on): the reader places the camera per frame
at T_world_gripper(q(t)) · T_gripper_camera (clasp_perception.robot.camera).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.files import check_header, load_json, located
from clasp_perception.types import as_transform, check_camera_pose

CALIBRATION_FILE = "calibration.json"
CALIBRATION_FORMAT = "clasp-calibration"
CALIBRATION_VERSION = 1
MODES = ("eye_to_hand", "eye_in_hand")
CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "depth_scale")
"""The keys of a camera JSON object, as CameraIntrinsics names them."""


@dataclass(frozen=True, eq=False)
class Calibration:
    """What a calibration.json tells a log reader.

    mode: "eye_to_hand", with T_world_camera (4, 4) the fixed camera's pose, or "eye_in_hand",
    with T_gripper_camera (4, 4) the camera in the frame of the URDF link ``gripper_link``.
    path: the file it was read from (errors about applying it name it).
    """

    mode: str
    path: Path
    T_world_camera: np.ndarray | None = None
    T_gripper_camera: np.ndarray | None = None
    gripper_link: str | None = None

    def __post_init__(self):
        if self.mode not in MODES:
            raise ClaspError(f"mode is {self.mode!r}, expected {' or '.join(map(repr, MODES))}", self.path)
        needed = ("T_world_camera",) if self.mode == "eye_to_hand" else ("T_gripper_camera", "gripper_link")
        missing = [name for name in needed if getattr(self, name) is None]
        if missing:
            raise ClaspError(f"{self.mode} calibration lacks {', '.join(missing)}", self.path)


def calibration_record(fields: dict) -> dict:
    """The calibration.json record of ``fields`` ("mode", "gripper_link", the solved poses,
    "intrinsics", "board", residuals): the format header, then the fields in their order."""
    return {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, **fields}


def read_calibration(path: Path) -> Calibration:
    """The calibration.json at ``path``; ClaspError naming it for a file of another format or
    version, an unknown mode, a pose that is no rigid transform, and an eye-in-hand calibration
    without a ``gripper_link`` (a file written before ``clasp calibrate --gripper-link``)."""
    calib = check_header(
        load_json(path),
        path,
        CALIBRATION_FORMAT,
        CALIBRATION_VERSION,
        "calibration",
        foreign=f"not a calibration file (format must be {CALIBRATION_FORMAT!r})",
    )
    mode = calib.get("mode")
    with located(path):
        if mode == "eye_to_hand":
            T = check_camera_pose(as_transform(calib.get("T_world_camera"), "T_world_camera"))
            return Calibration(mode, path, T_world_camera=T)
        if mode != "eye_in_hand":
            return Calibration(mode, path)  # refused: an unknown mode
        link = calib.get("gripper_link")
        if not isinstance(link, str) or not link:
            raise ClaspError(
                f"eye_in_hand calibration needs gripper_link, the URDF link the camera rides on, got {link!r} "
                "(calibrate again with clasp calibrate --gripper-link LINK, or add it)"
            )
        T = as_transform(calib.get("T_gripper_camera"), "T_gripper_camera")
        return Calibration(mode, path, T_gripper_camera=T, gripper_link=link)
