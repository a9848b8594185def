"""ChArUco calibration board: its configuration, its printable image and its pose in a camera image.

Board frame (OpenCV's): origin at the board's top-left outer corner as printed, x along the
``squares_x`` columns, y down along the ``squares_y`` rows, z into the board (away from a camera
that sees its printed face); metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.types import CameraIntrinsics, make_transform

MIN_CORNERS = 6


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board: ``squares_x`` × ``squares_y`` chessboard squares of ``square_length``
    metres, ArUco markers of ``marker_length`` metres from the OpenCV dictionary ``dictionary``
    (e.g. "DICT_5X5_100") in the white squares. Uses OpenCV's current (>= 4.6) pattern."""

    squares_x: int
    squares_y: int
    square_length: float
    marker_length: float
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self):
        for name in ("squares_x", "squares_y"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 2:
                raise ClaspError(f"board {name} must be an integer >= 2, got {value!r}")
        if not self.square_length > 0:
            raise ClaspError(f"board square_length must be positive, got {self.square_length}")
        if not 0 < self.marker_length < self.square_length:
            raise ClaspError(
                f"board marker_length must be positive and below square_length ({self.square_length}), "
                f"got {self.marker_length}"
            )
        dictionary_id = getattr(cv2.aruco, str(self.dictionary), None)
        if not str(self.dictionary).startswith("DICT_") or not isinstance(dictionary_id, int):
            raise ClaspError(f"unknown ArUco dictionary '{self.dictionary}' (e.g. DICT_4X4_50, DICT_5X5_100)")
        markers = self.squares_x * self.squares_y // 2
        available = cv2.aruco.getPredefinedDictionary(dictionary_id).bytesList.shape[0]
        if markers > available:
            raise ClaspError(
                f"a {self.squares_x}x{self.squares_y} board needs {markers} markers but dictionary "
                f"{self.dictionary} has {available}"
            )

    @cached_property
    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_length, self.marker_length, dictionary
        )

    @cached_property
    def detector(self) -> cv2.aruco.CharucoDetector:
        """An OpenCV ChArUco detector for this board (default parameters)."""
        return cv2.aruco.CharucoDetector(self.cv_board)

    def image(self, pixels_per_square: int = 100, margin: int = 0) -> np.ndarray:
        """(H, W) uint8 printable image, H = squares_y * pixels_per_square + 2 * margin (white).

        The centre of pixel (u, v) lies at board point
        ``((u + 0.5 - margin), (v + 0.5 - margin)) * square_length / pixels_per_square``.
        """
        size = (
            self.squares_x * pixels_per_square + 2 * margin,
            self.squares_y * pixels_per_square + 2 * margin,
        )
        return self.cv_board.generateImage(size, marginSize=margin, borderBits=1)

    def to_dict(self) -> dict:
        return {
            "squares_x": self.squares_x,
            "squares_y": self.squares_y,
            "square_length": self.square_length,
            "marker_length": self.marker_length,
            "dictionary": self.dictionary,
        }


def detect_board_corners(
    image: np.ndarray, board: CharucoBoard, min_corners: int = MIN_CORNERS
) -> tuple[np.ndarray, np.ndarray] | None:
    """The chessboard corners of ``board`` found in ``image`` ((H, W) grey or (H, W, 3) BGR uint8,
    undistorted): (object points (M, 3) board frame m, image points (M, 2) px) float64, or None
    when fewer than ``min_corners`` are found or they all lie on one line."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    corners, ids, _, _ = board.detector.detectBoard(grey)
    if ids is None or len(ids) < min_corners or board.cv_board.checkCharucoCornersCollinear(ids):
        return None
    object_points, image_points = board.cv_board.matchImagePoints(corners, ids)
    return object_points.reshape(-1, 3).astype(np.float64), image_points.reshape(-1, 2).astype(np.float64)


def board_pose_from_corners(object_points: np.ndarray, image_points: np.ndarray, intrinsics: CameraIntrinsics):
    """T_camera_board (4, 4) of corners (object points (M, 3), image points (M, 2)), or None when
    PnP fails."""
    # IPPE: the planar-target PnP solution (picks the better of the two planar poses); then
    # Levenberg–Marquardt on the reprojection error of all corners.
    ok, rvec, tvec = cv2.solvePnP(object_points, image_points, intrinsics.K, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, intrinsics.K, None, rvec, tvec)
    return make_transform(cv2.Rodrigues(rvec)[0], tvec)


def detect_board_pose(
    image: np.ndarray, board: CharucoBoard, intrinsics: CameraIntrinsics, min_corners: int = MIN_CORNERS
) -> np.ndarray | None:
    """T_camera_board (4, 4) of ``board`` seen in ``image`` (as :func:`detect_board_corners`
    takes it, taken with ``intrinsics``), or None where its corners are not found."""
    found = detect_board_corners(image, board, min_corners)
    return None if found is None else board_pose_from_corners(*found, intrinsics)
