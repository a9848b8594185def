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

With ``refine_intrinsics`` the pinhole intrinsics fx, fy, cx, cy (px) join the unknowns as four
more parameters (offsets from the given K), 16 in all; their 1σ is the root of their covariance
diagonal (px). Distortion is not modelled: the corners are taken as undistorted, as everywhere in
calib, and stay so; width, height and depth_scale are kept. Four intrinsics need tilted views of
the board (Zhang's constraint per view), so at least MIN_INTRINSICS_VIEWS views are required.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from clasp_perception.errors import ClaspError
from clasp_perception.types import CameraIntrinsics, invert_transform, make_transform

LOSSES = ("linear", "soft_l1", "huber", "cauchy")
OUTLIER_FACTOR = 3.0  # a view whose RMS exceeds this many times the median RMS (and 1 px) is flagged
OUTLIER_FLOOR_PX = 1.0
POSE_PARAMETERS = 12  # rotation vector and translation of each of the two unknown transforms
INTRINSIC_KEYS = ("fx", "fy", "cx", "cy")
MIN_INTRINSICS_VIEWS = 5
"""Fewest views with which refine_intrinsics is accepted (four intrinsics on top of the 12 pose
parameters need several differently tilted views to be well conditioned)."""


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
    and rotation from the covariance. cost_start, cost_end: robust cost before and after.
    intrinsics: the camera the solution projects through (the given one, or refined fx, fy, cx,
    cy); intrinsics_uncertainty_px: {"fx", "fy", "cx", "cy": 1σ in px} when they were refined,
    else None."""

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
    intrinsics: CameraIntrinsics | None = None
    intrinsics_uncertainty_px: dict[str, float] | None = None


def _perturbed(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """T (4, 4) turned by the rotation vector p[:3] on the left and moved by p[3:] (m)."""
    R = Rotation.from_rotvec(p[:3]).as_matrix()
    return make_transform(R @ T[:3, :3], T[:3, 3] + p[3:])


def _offset_intrinsics(intrinsics: CameraIntrinsics, p: np.ndarray) -> CameraIntrinsics:
    """``intrinsics`` with p (4,) px added to fx, fy, cx, cy (validated: ClaspError if absurd)."""
    return replace(intrinsics, **{k: getattr(intrinsics, k) + float(d) for k, d in zip(INTRINSIC_KEYS, p)})


class _Pinhole:
    """fx, fy, cx, cy of ``intrinsics`` moved by p (4,) px, unvalidated: what :func:`project`
    reads, cheap enough for every residual evaluation."""

    def __init__(self, intrinsics: CameraIntrinsics, p: np.ndarray):
        self.fx, self.fy, self.cx, self.cy = (getattr(intrinsics, k) + d for k, d in zip(INTRINSIC_KEYS, p))


def project(intrinsics: CameraIntrinsics, T_camera_board: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(M, 2) pixels of board points X (M, 3) seen at T_camera_board (4, 4) through the pinhole
    fx, fy, cx, cy of ``intrinsics`` (no distortion)."""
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
    refine_intrinsics: bool = False,
) -> Refinement:
    """Refine the closed-form camera_pose and board_pose (4, 4) on the corners of N views taken
    at the gripper poses T_world_gripper (N of (4, 4)) (module doc); with ``refine_intrinsics``
    also fx, fy, cx, cy of ``intrinsics``, started from them (distortion not modelled). ClaspError
    when the residuals become non-finite (a corner behind the camera), the problem is singular, or
    refine_intrinsics comes with fewer than MIN_INTRINSICS_VIEWS views."""
    if loss not in LOSSES:
        raise ClaspError(f"unknown robust loss '{loss}' (valid: {', '.join(LOSSES)})")
    if len(corners) != len(T_world_gripper):
        raise ClaspError(f"{len(corners)} corner sets for {len(T_world_gripper)} gripper poses")
    if refine_intrinsics and len(corners) < MIN_INTRINSICS_VIEWS:
        raise ClaspError(
            f"refining the intrinsics needs at least {MIN_INTRINSICS_VIEWS} views of the board, got {len(corners)}"
        )
    n = POSE_PARAMETERS + (len(INTRINSIC_KEYS) if refine_intrinsics else 0)
    gripper = np.stack([np.asarray(T, dtype=np.float64) for T in T_world_gripper])
    counts = [len(c.object_points) for c in corners]
    X = [np.asarray(c.object_points, dtype=np.float64).reshape(-1, 3) for c in corners]
    observed = np.concatenate([np.asarray(c.image_points, dtype=np.float64).reshape(-1, 2) for c in corners])

    def poses(p):  # p (n,): camera pose (6), board pose (6)[, fx, fy, cx, cy offsets in px]
        return _perturbed(camera_pose, p[:6]), _perturbed(board_pose, p[6:POSE_PARAMETERS])

    def residuals(p):
        camera, board = poses(p)
        seen = view_poses(mode, camera, board, gripper)
        pinhole = _Pinhole(intrinsics, p[POSE_PARAMETERS:]) if refine_intrinsics else intrinsics
        predicted = np.concatenate([project(pinhole, T, x) for T, x in zip(seen, X)])
        return (predicted - observed).reshape(-1)

    start = residuals(np.zeros(n))
    if not np.all(np.isfinite(start)):
        raise ClaspError("the closed-form solution puts board corners behind the camera: cannot refine")
    solution = least_squares(residuals, np.zeros(n), loss=loss, f_scale=loss_scale_px, method="trf", x_scale="jac")
    r = solution.fun.reshape(-1, 2)
    if not np.all(np.isfinite(r)):
        raise ClaspError("hand-eye refinement diverged (non-finite reprojection)")
    camera, board = poses(solution.x)
    try:
        camera_model = _offset_intrinsics(intrinsics, solution.x[POSE_PARAMETERS:]) if refine_intrinsics else intrinsics
    except ClaspError as exc:
        raise ClaspError(f"refining the intrinsics diverged: {exc}") from None
    per_corner = np.sum(r * r, axis=1)
    bounds = np.cumsum([0, *counts])
    view_rms = np.array([np.sqrt(per_corner[a:b].mean()) for a, b in zip(bounds[:-1], bounds[1:])])
    threshold = max(OUTLIER_FACTOR * float(np.median(view_rms)), OUTLIER_FLOOR_PX)
    J = solution.jac
    dof = max(len(solution.fun) - n, 1)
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
        intrinsics=camera_model,
        intrinsics_uncertainty_px=(
            {k: float(np.sqrt(covariance[i, i])) for i, k in enumerate(INTRINSIC_KEYS, start=POSE_PARAMETERS)}
            if refine_intrinsics
            else None
        ),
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
