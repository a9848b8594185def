"""Joint refinement of a hand-eye calibration on the pixels: every detected ChArUco corner of every
view at once.

The closed-form solvers (:func:`clasp_perception.calib.handeye.solve_hand_eye`) fit rotation and
translation apart, on board poses that PnP made from each view alone, and never look at the pixels
again. This fits both unknown transforms (module :mod:`~clasp_perception.calib.handeye`'s
set-ups) to the corners themselves:

- eye_to_hand: corner X (board frame) of view i lands at π(K · T_camera_world · T_world_gripper_i ·
  T_gripper_board · X); unknowns T_world_camera and T_gripper_board;
- eye_in_hand: at π(K · T_camera_gripper · T_gripper_world_i · T_world_board · X); unknowns
  T_gripper_camera and T_world_board.

Each unknown is its closed-form value perturbed by a rotation vector (applied on the left) and a
translation; scipy's least_squares (trust region reflective) minimises the pixel residuals under a
robust loss (soft L1 with a 1 px scale by default, so that a bad corner pulls like a line, not a
square). The covariance of the 12 parameters is s² (JᵀJ)⁻¹ at the solution, s² the residual
variance; the camera pose's uncertainty is reported as the root of the trace of its translation
block (mm) and of its rotation block (degrees).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from clasp_perception.errors import ClaspError
from clasp_perception.types import CameraIntrinsics, invert_transform, make_transform

LOSSES = ("linear", "soft_l1", "huber", "cauchy")
OUTLIER_FACTOR = 3.0  # a view whose RMS exceeds this many times the median RMS (and 1 px) is flagged
OUTLIER_FLOOR_PX = 1.0


@dataclass(frozen=True)
class Corners:
    """The chessboard corners detected in one view: object_points (M, 3) board frame (m) and
    image_points (M, 2) pixels (undistorted image)."""

    object_points: np.ndarray
    image_points: np.ndarray


@dataclass(frozen=True)
class Refinement:
    """Result of :func:`refine_hand_eye`.

    camera_pose, board_pose: (4, 4) the refined unknowns (names as in HandEyeResult for the
    mode). view_rms_px: (N,) root-mean-square reprojection error of each view's corners (px);
    outlier_views: indices of views flagged (RMS > OUTLIER_FACTOR × the median and > 1 px).
    rms_px: over all corners. uncertainty_mm, uncertainty_deg: 1σ of the camera pose's translation
    and rotation from the covariance. cost_start, cost_end: robust cost before and after."""

    mode: str
    camera_pose: np.ndarray
    board_pose: np.ndarray
    view_rms_px: np.ndarray
    outlier_views: list[int]
    rms_px: float
    uncertainty_mm: float
    uncertainty_deg: float
    cost_start: float
    cost_end: float


def _perturbed(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """T (4, 4) turned by the rotation vector p[:3] on the left and moved by p[3:] (m)."""
    R = Rotation.from_rotvec(p[:3]).as_matrix()
    return make_transform(R @ T[:3, :3], T[:3, 3] + p[3:])


def project(intrinsics: CameraIntrinsics, T_camera_board: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(M, 2) pixels of board points X (M, 3) seen at T_camera_board (4, 4)."""
    P = X @ T_camera_board[:3, :3].T + T_camera_board[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = P[:, :2] / P[:, 2:3]
    return np.stack([intrinsics.fx * uv[:, 0] + intrinsics.cx, intrinsics.fy * uv[:, 1] + intrinsics.cy], axis=1)


def view_poses(mode: str, camera_pose: np.ndarray, board_pose: np.ndarray, T_world_gripper: np.ndarray):
    """(N, 4, 4) T_camera_board of each view given the two unknowns and the gripper poses (N, 4, 4)."""
    if mode == "eye_to_hand":  # T_camera_world · T_world_gripper · T_gripper_board
        return invert_transform(camera_pose) @ T_world_gripper @ board_pose
    # T_camera_gripper · T_gripper_world · T_world_board
    return invert_transform(camera_pose) @ invert_transform(T_world_gripper) @ board_pose


def refine_hand_eye(
    mode: str,
    camera_pose: np.ndarray,
    board_pose: np.ndarray,
    T_world_gripper: Sequence[np.ndarray],
    corners: Sequence[Corners],
    intrinsics: CameraIntrinsics,
    loss: str = "soft_l1",
    loss_scale_px: float = 1.0,
) -> Refinement:
    """Refine the closed-form camera_pose and board_pose (4, 4) on the corners of N views taken
    at the gripper poses T_world_gripper (N of (4, 4)) (module doc). ClaspError when the
    residuals become non-finite (a corner behind the camera) or the problem is singular."""
    if loss not in LOSSES:
        raise ClaspError(f"unknown robust loss '{loss}' (valid: {', '.join(LOSSES)})")
    if len(corners) != len(T_world_gripper):
        raise ClaspError(f"{len(corners)} corner sets for {len(T_world_gripper)} gripper poses")
    gripper = np.stack([np.asarray(T, dtype=np.float64) for T in T_world_gripper])
    counts = [len(c.object_points) for c in corners]
    X = [np.asarray(c.object_points, dtype=np.float64).reshape(-1, 3) for c in corners]
    observed = np.concatenate([np.asarray(c.image_points, dtype=np.float64).reshape(-1, 2) for c in corners])

    def poses(p):
        return _perturbed(camera_pose, p[:6]), _perturbed(board_pose, p[6:])

    def residuals(p):
        camera, board = poses(p)
        seen = view_poses(mode, camera, board, gripper)
        predicted = np.concatenate([project(intrinsics, T, x) for T, x in zip(seen, X)])
        return (predicted - observed).reshape(-1)

    start = residuals(np.zeros(12))
    if not np.all(np.isfinite(start)):
        raise ClaspError("the closed-form solution puts board corners behind the camera: cannot refine")
    solution = least_squares(residuals, np.zeros(12), loss=loss, f_scale=loss_scale_px, method="trf", x_scale="jac")
    r = solution.fun.reshape(-1, 2)
    if not np.all(np.isfinite(r)):
        raise ClaspError("hand-eye refinement diverged (non-finite reprojection)")
    camera, board = poses(solution.x)
    per_corner = np.sum(r * r, axis=1)
    bounds = np.cumsum([0, *counts])
    view_rms = np.array([np.sqrt(per_corner[a:b].mean()) for a, b in zip(bounds[:-1], bounds[1:])])
    threshold = max(OUTLIER_FACTOR * float(np.median(view_rms)), OUTLIER_FLOOR_PX)
    J = solution.jac
    dof = max(len(solution.fun) - 12, 1)
    variance = float(solution.fun @ solution.fun) / dof
    try:
        covariance = variance * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        raise ClaspError("hand-eye refinement is singular: the poses do not constrain the camera") from None
    return Refinement(
        mode=mode,
        camera_pose=camera,
        board_pose=board,
        view_rms_px=view_rms,
        outlier_views=[int(i) for i in np.flatnonzero(view_rms > threshold)],
        rms_px=float(np.sqrt(per_corner.mean())),
        uncertainty_mm=1000.0 * float(np.sqrt(np.trace(covariance[3:6, 3:6]))),
        uncertainty_deg=float(np.degrees(np.sqrt(np.trace(covariance[0:3, 0:3])))),
        cost_start=float(least_squares_cost(start, loss, loss_scale_px)),
        cost_end=float(solution.cost),
    )


def least_squares_cost(r: np.ndarray, loss: str, scale: float) -> float:
    """scipy least_squares' cost ½ Σ ρ(r²) of residuals r under ``loss`` with ``scale``."""
    z = (r / scale) ** 2
    rho = {
        "linear": z,
        "soft_l1": 2 * (np.sqrt(1 + z) - 1),
        "huber": np.where(z <= 1, z, 2 * np.sqrt(z) - 1),
        "cauchy": np.log1p(z),
    }[loss]
    return 0.5 * scale**2 * float(rho.sum())
