"""Hand-eye calibration: where the camera is, from gripper poses and the board poses seen at them.

Two set-ups:

- ``eye_to_hand``: the camera is fixed, the board rides on the gripper. Solves T_world_camera; the
  constant transform is T_gripper_board.
- ``eye_in_hand``: the camera rides on the gripper, the board is fixed. Solves T_gripper_camera;
  the constant transform is T_world_board.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.types import as_transform, invert_transform, make_transform

MODES = ("eye_to_hand", "eye_in_hand")
MIN_POSES = 3
# A relative rotation smaller than this says little about its axis; axes within this angle of the
# dominant axis count as parallel.
MIN_ROTATION_DEG = 5.0
MIN_AXIS_SPREAD_DEG = 5.0


@dataclass(frozen=True)
class HandEyeResult:
    """Solution of :func:`solve_hand_eye`.

    camera_pose: (4, 4) T_world_camera (eye_to_hand) or T_gripper_camera (eye_in_hand).
    board_pose: (4, 4) T_gripper_board (eye_to_hand) or T_world_board (eye_in_hand), the mean of
    the constant transform implied by each pose.
    translation_residuals_mm, rotation_residuals_deg: (N,) distance and angle between each pose's
    implied constant transform and ``board_pose``.
    """

    mode: str
    camera_pose: np.ndarray
    board_pose: np.ndarray
    translation_residuals_mm: np.ndarray
    rotation_residuals_deg: np.ndarray

    @property
    def camera_pose_name(self) -> str:
        return "T_world_camera" if self.mode == "eye_to_hand" else "T_gripper_camera"

    @property
    def board_pose_name(self) -> str:
        return "T_gripper_board" if self.mode == "eye_to_hand" else "T_world_board"


def solve_hand_eye(
    T_world_gripper: Sequence[np.ndarray], T_camera_board: Sequence[np.ndarray], mode: str = "eye_to_hand"
) -> HandEyeResult:
    """Solve the camera pose from N >= 3 pairs of gripper pose T_world_gripper (4, 4) and board pose
    T_camera_board (4, 4) seen at it; ``mode`` is "eye_to_hand" or "eye_in_hand" (module doc).

    Raises ClaspError for fewer than 3 poses or poses that do not rotate about at least two
    non-parallel axes (the problem then has no unique solution).
    """
    if mode not in MODES:
        raise ClaspError(f"unknown hand-eye mode '{mode}' (valid: {', '.join(MODES)})")
    if len(T_world_gripper) != len(T_camera_board):
        raise ClaspError(
            f"got {len(T_world_gripper)} gripper poses but {len(T_camera_board)} board poses (need one each)"
        )
    n = len(T_world_gripper)
    if n < MIN_POSES:
        raise ClaspError(f"need at least {MIN_POSES} poses, got {n}")
    gripper = np.stack([as_transform(T, f"T_world_gripper[{i}]") for i, T in enumerate(T_world_gripper)])
    board = np.stack([as_transform(T, f"T_camera_board[{i}]") for i, T in enumerate(T_camera_board)])
    # OpenCV's "gripper2base" input: T_world_gripper for eye-in-hand; for eye-to-hand the inverse,
    # T_gripper_world, which turns its "cam2gripper" output into T_world_camera.
    robot = robot_side(mode, gripper)
    _check_rotations(robot[:, :3, :3])
    # Park & Martin: rotation by closed-form least squares on SO(3) over all pose pairs, then
    # translation by linear least squares; deterministic, no initial guess. Simulated with 15 poses
    # and board poses off by 1 mm / 0.2°, it had the smallest error of OpenCV's five methods (Tsai
    # and Horaud within 10 %, Daniilidis 35 % and Andreff 5x worse in translation).
    R, t = cv2.calibrateHandEye(
        list(robot[:, :3, :3]),
        list(robot[:, :3, 3:]),
        list(board[:, :3, :3]),
        list(board[:, :3, 3:]),
        method=cv2.CALIB_HAND_EYE_PARK,
    )
    camera_pose = make_transform(R, t)
    implied = implied_board_poses(mode, camera_pose, gripper, board)
    board_pose = make_transform(_mean_rotation(implied[:, :3, :3]), implied[:, :3, 3].mean(axis=0))
    return HandEyeResult(mode, camera_pose, board_pose, *board_residuals(implied, board_pose))


def implied_board_poses(mode: str, camera_pose: np.ndarray, T_world_gripper: np.ndarray, T_camera_board: np.ndarray):
    """(N, 4, 4) the constant transform each pose implies for a camera pose: T_gripper_board =
    T_gripper_world T_world_camera T_camera_board (eye-to-hand), T_world_board = T_world_gripper
    T_gripper_camera T_camera_board (eye-in-hand). T_world_gripper, T_camera_board (N, 4, 4)."""
    return robot_side(mode, T_world_gripper) @ camera_pose @ T_camera_board


def robot_side(mode: str, T_world_gripper: np.ndarray) -> np.ndarray:
    """(N, 4, 4) the robot-side transforms of the set-up: T_world_gripper (eye-in-hand), its
    inverse T_gripper_world (eye-to-hand; OpenCV's "gripper2base" input either way)."""
    return T_world_gripper if mode == "eye_in_hand" else invert_transform(T_world_gripper)


def board_residuals(implied: np.ndarray, board_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) mm and (N,) degrees between each implied constant transform (N, 4, 4) and board_pose."""
    return (
        1000.0 * np.linalg.norm(implied[:, :3, 3] - board_pose[:3, 3], axis=1),
        np.degrees(_rotation_angles(board_pose[:3, :3].T @ implied[:, :3, :3])),
    )


def _rotation_angles(R: np.ndarray) -> np.ndarray:
    """(N,) rotation angles in radians of (N, 3, 3) rotations."""
    return np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))


def _mean_rotation(R: np.ndarray) -> np.ndarray:
    """Chordal L2 mean (3, 3) of (N, 3, 3) rotations: the rotation nearest their arithmetic mean."""
    U, _, Vt = np.linalg.svd(R.sum(axis=0))
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def rotation_spread(R: np.ndarray) -> tuple[float, float]:
    """(largest relative rotation, axis spread) in degrees of (N, 3, 3) robot-side rotations: the
    largest angle of R_i^T R_j over pairs, and the largest angle between the axis of a relative
    rotation of more than MIN_ROTATION_DEG and their dominant axis (0 when there is none)."""
    i, j = np.triu_indices(len(R), k=1)
    relative = np.einsum("nba,nbc->nac", R[i], R[j])
    angles = _rotation_angles(relative)
    large = relative[angles > np.radians(MIN_ROTATION_DEG)]
    if len(large) == 0:
        return float(np.degrees(angles.max(initial=0.0))), 0.0
    # Rotation axis = null vector of R - I (up to sign); spread = largest angle from the dominant axis.
    axes = np.linalg.svd(large - np.eye(3))[2][:, -1]
    dominant = np.linalg.eigh(axes.T @ axes)[1][:, -1]
    spread = np.degrees(np.arcsin(np.clip(np.linalg.norm(np.cross(axes, dominant), axis=1).max(), 0.0, 1.0)))
    return float(np.degrees(angles.max())), float(spread)


def _check_rotations(R: np.ndarray) -> None:
    """Refuse (N, 3, 3) robot-side rotations whose relative motions R_i^T R_j do not rotate about at
    least two non-parallel axes by more than MIN_ROTATION_DEG."""
    largest, spread = rotation_spread(R)
    hint = "the poses must rotate about at least two non-parallel axes"
    if largest <= MIN_ROTATION_DEG:
        raise ClaspError(
            f"hand-eye calibration is degenerate: the {len(R)} poses never rotate by more than "
            f"{MIN_ROTATION_DEG:g}° relative to each other; {hint}"
        )
    if spread < MIN_AXIS_SPREAD_DEG:
        raise ClaspError(
            f"hand-eye calibration is degenerate: the {len(R)} poses all rotate about one axis "
            f"(relative rotation axes within {spread:.1f}° of each other); {hint}"
        )
