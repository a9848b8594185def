"""The hand-eye calibration file (calibration.json, format "clasp-calibration", version 1) that
``clasp calibrate`` writes and the log reader applies, and the keys of a camera JSON object
(meta.json's "camera", a calibration's "intrinsics").
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.files import check_header, load_json, located
from clasp_perception.types import as_transform, check_camera_pose

CALIBRATION_FILE = "calibration.json"
CALIBRATION_FORMAT = "clasp-calibration"
CALIBRATION_VERSION = 1
CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "depth_scale")
"""The keys of a camera JSON object, as CameraIntrinsics names them."""


def calibration_record(fields: dict) -> dict:
    """The calibration.json record of ``fields`` ("mode", the solved poses, "intrinsics", "board",
    residuals): the format header, then the fields in their order."""
    return {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, **fields}


def read_camera_pose(path: Path) -> np.ndarray | None:
    """T_world_camera (4, 4) of the eye-to-hand calibration.json at ``path``; None (with a warning)
    for an eye-in-hand one, which needs forward kinematics to apply."""
    calib = check_header(
        load_json(path),
        path,
        CALIBRATION_FORMAT,
        CALIBRATION_VERSION,
        "calibration",
        foreign=f"not a calibration file (format must be {CALIBRATION_FORMAT!r})",
    )
    mode = calib.get("mode")
    if mode == "eye_in_hand":
        warnings.warn(
            f"{path}: eye_in_hand calibration ignored (applying it needs forward kinematics); "
            "using meta.json's T_world_camera",
            stacklevel=3,
        )
        return None
    if mode != "eye_to_hand":
        raise ClaspError(f"mode is {mode!r}, expected 'eye_to_hand' or 'eye_in_hand'", path)
    with located(path):
        return check_camera_pose(as_transform(calib.get("T_world_camera"), "T_world_camera"))
