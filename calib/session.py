"""A calibration session: board images and robot poses in, the hand-eye calibration record out.

Inputs are files as a user gives them: a folder of board images, a CSV of gripper poses
(``image,tx,ty,tz,qx,qy,qz,qw``: per image file name, T_world_gripper in TUM order) and camera
intrinsics (a camera JSON or a clasp log's meta.json). The record is what ``clasp calibrate``
writes (:mod:`clasp_perception.io.calibration`), which the log reader applies: "mode",
"gripper_link" (the URDF link whose pose the robot-poses CSV gives; for eye-in-hand the link the
camera rides on, required there), the solved poses (refined on the pixels,
:mod:`clasp_perception.calib.refine`, unless asked not to), per-view residuals against the
solution (implied constant transform in mm and degrees, reprojection RMS in px, outlier flag),
"pose_spread" (views, largest relative rotation and axis spread in degrees), "warnings" (what
makes the pose set weak) and "refinement" (loss, overall RMS, 1σ uncertainty of the camera pose
in mm and degrees, dropped views, the closed-form pose). When the intrinsics were refined too
(``refine_intrinsics``), "intrinsics" holds the refined fx, fy, cx, cy and "refinement" has
"intrinsics": {"refined": ["fx", "fy", "cx", "cy"], "uncertainty_px": their 1σ, "given": the
intrinsics file's camera}; distortion is not modelled (the images are taken as undistorted).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import cv2
import numpy as np

from clasp_perception.calib.charuco import MIN_CORNERS, CharucoBoard, board_pose_from_corners, detect_board_corners
from clasp_perception.calib.handeye import (
    MIN_POSES,
    board_residuals,
    implied_board_poses,
    robot_side,
    rotation_spread,
    solve_hand_eye,
)
from clasp_perception.calib.refine import (
    INTRINSIC_KEYS,
    LOSSES,
    MIN_INTRINSICS_VIEWS,
    Corners,
    project,
    refine_hand_eye,
    view_poses,
)
from clasp_perception.errors import ClaspError
from clasp_perception.io.calibration import CAMERA_KEYS, calibration_record
from clasp_perception.io.files import load_json
from clasp_perception.types import CameraIntrinsics, transform_from_tum

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
POSE_COLUMNS = ["image", "tx", "ty", "tz", "qx", "qy", "qz", "qw"]
PINHOLE_KEYS = tuple(k for k in CAMERA_KEYS if k != "depth_scale")
"""The camera keys an intrinsics file must hold (depth_scale is optional)."""


WEAK_VIEWS = 10
WEAK_ROTATION_DEG = 20.0
"""A pose set with fewer views, a largest relative rotation or a spread of rotation axes below
these is reported as weak (it still solves, with a larger uncertainty)."""


def calibrate(
    images: Path,
    robot_poses: Path,
    intrinsics: Path,
    board: CharucoBoard,
    mode: str = "eye_to_hand",
    progress=lambda items: items,
    refine: bool = True,
    drop_outliers: bool = False,
    loss: str = "soft_l1",
    gripper_link: str | None = None,
    recorder=None,
    refine_intrinsics: bool = False,
) -> dict:
    """The calibration record of the board ``images`` (folder) seen at the gripper poses of
    ``robot_poses`` (CSV) through the camera of ``intrinsics`` (JSON). ``mode``: "eye_to_hand" or
    "eye_in_hand". Images where the board is not found are skipped with a warning on stderr.
    ``progress`` wraps the loop over images. ``refine``: refine the closed-form solution on every
    corner of every view (calib.refine, robust ``loss``); ``drop_outliers``: solve again without
    the views it flags. ``gripper_link``: the URDF link whose poses ``robot_poses`` gives (needed
    for eye-in-hand: the log reader places the camera on it). ``recorder``: a recording.Recorder
    that gets every view where the board was found under the final solution (camera frustum,
    board pose, detected and reprojected corners, reprojection RMS), dropped views included.
    ``refine_intrinsics``: also refine fx, fy, cx, cy in that refinement, started from the given
    ones (distortion not modelled); needs ``refine`` and the board in at least
    MIN_INTRINSICS_VIEWS images (ClaspError otherwise). A second solve after dropping outliers
    starts again from the given intrinsics."""
    if loss not in LOSSES:
        raise ClaspError(f"unknown robust loss '{loss}' (valid: {', '.join(LOSSES)})")
    if refine_intrinsics and not refine:
        raise ClaspError("--refine-intrinsics needs the refinement (it cannot go with --no-refine)")
    if gripper_link is not None and (not isinstance(gripper_link, str) or not gripper_link.strip()):
        raise ClaspError(f"--gripper-link must name a URDF link, got {gripper_link!r}")
    if mode == "eye_in_hand" and gripper_link is None:
        raise ClaspError(
            "eye-in-hand calibration needs --gripper-link: the URDF link whose pose --robot-poses gives, which the "
            "camera rides on (e.g. iiwa_flange)"
        )
    camera = read_intrinsics(intrinsics)
    gripper_poses = read_robot_poses(robot_poses)
    image_paths = list_images(images)
    names = {p.name for p in image_paths}
    for name, (_, line) in gripper_poses.items():
        if name not in names:
            raise ClaspError(f"image '{name}' is not in {images}", robot_poses, line)
    unposed = [p.name for p in image_paths if p.name not in gripper_poses]
    if unposed:
        raise ClaspError(f"no row for {', '.join(unposed)} (images in {images})", robot_poses)

    used, skipped, T_world_gripper, T_camera_board, corners, kept_images = [], [], [], [], [], []
    for path in progress(image_paths):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise ClaspError("cannot read image", path)
        if image.shape != (camera.height, camera.width):
            raise ClaspError(
                f"image is {image.shape[1]}x{image.shape[0]} but the intrinsics ({intrinsics}) are for "
                f"{camera.width}x{camera.height}",
                path,
            )
        found = detect_board_corners(image, board)
        pose = None if found is None else board_pose_from_corners(*found, camera)
        if pose is None:
            skipped.append(path.name)
            continue
        used.append(path.name)
        T_world_gripper.append(gripper_poses[path.name][0])
        T_camera_board.append(pose)
        corners.append(Corners(*found))
        if recorder is not None:
            kept_images.append(image)
    for name in skipped:
        warning = f"warning: {images / name}: board not found (fewer than {MIN_CORNERS} corners), skipped"
        print(warning, file=sys.stderr)
    if len(used) < MIN_POSES:
        raise ClaspError(
            f"the board was found in only {len(used)} of {len(image_paths)} images; need at least "
            f"{MIN_POSES} (check --squares-x/--squares-y/--dictionary against the printed board)",
            images,
        )
    if refine_intrinsics and len(used) < MIN_INTRINSICS_VIEWS:
        raise ClaspError(
            f"--refine-intrinsics needs the board in at least {MIN_INTRINSICS_VIEWS} images to constrain fx, fy, "
            f"cx, cy; it was found in {len(used)} of {len(image_paths)}",
            images,
        )

    gripper, boards = np.stack(T_world_gripper), np.stack(T_camera_board)
    keep = np.arange(len(used))
    closed = solve_hand_eye(gripper, boards, mode)
    options = {"loss": loss, "refine_intrinsics": refine_intrinsics}
    refined = (
        refine_hand_eye(mode, closed.camera_pose, closed.board_pose, gripper, corners, camera, **options)
        if refine
        else None
    )
    dropped = []
    if refined is not None and drop_outliers and refined.outlier_views:
        keep = np.setdiff1d(keep, refined.outlier_views)
        dropped = [used[i] for i in refined.outlier_views]
        closed = solve_hand_eye(gripper[keep], boards[keep], mode)
        kept_corners = [corners[i] for i in keep]
        refined = refine_hand_eye(
            mode, closed.camera_pose, closed.board_pose, gripper[keep], kept_corners, camera, **options
        )
    camera_pose = refined.camera_pose if refined is not None else closed.camera_pose
    board_pose = refined.board_pose if refined is not None else closed.board_pose
    given = camera
    if refine_intrinsics:  # the solution's camera: residuals and recording through the refined K
        camera = refined.intrinsics
        again = [board_pose_from_corners(c.object_points, c.image_points, camera) for c in corners]
        boards = np.stack([T if T is not None else B for T, B in zip(again, boards)])
    if recorder is not None:
        record_views(recorder, mode, camera, board, used, kept_images, gripper, corners, camera_pose, board_pose)
    implied = implied_board_poses(mode, camera_pose, gripper[keep], boards[keep])
    translation_mm, rotation_deg = board_residuals(implied, board_pose)
    largest, spread = rotation_spread(robot_side(mode, gripper[keep])[:, :3, :3])
    warnings = _weak_pose_warnings(len(keep), largest, spread)
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    residuals = []
    for k, (i, t, r) in enumerate(zip(keep, translation_mm, rotation_deg)):
        row = {"image": used[i], "translation_mm": float(t), "rotation_deg": float(r)}
        if refined is not None:
            row["reprojection_rms_px"] = float(refined.view_rms_px[k])
            row["outlier"] = k in refined.outlier_views
        residuals.append(row)
    record = {
        "mode": closed.mode,
        **({"gripper_link": gripper_link} if gripper_link is not None else {}),
        closed.camera_pose_name: camera_pose.tolist(),
        closed.board_pose_name: board_pose.tolist(),
        "intrinsics": camera.to_dict(),
        "board": board.to_dict(),
        "residuals": residuals,
        "mean_translation_mm": float(translation_mm.mean()),
        "mean_rotation_deg": float(rotation_deg.mean()),
        "pose_spread": {"views": len(keep), "largest_rotation_deg": largest, "axis_spread_deg": spread},
        "warnings": warnings,
    }
    if refined is not None:
        record["refinement"] = {
            "loss": loss,
            "reprojection_rms_px": refined.rms_px,
            "uncertainty_mm": refined.uncertainty_mm,
            "uncertainty_deg": refined.uncertainty_deg,
            "dropped": dropped,
            "closed_form": {closed.camera_pose_name: closed.camera_pose.tolist()},
        }
        if refine_intrinsics:
            record["refinement"]["intrinsics"] = {
                "refined": list(INTRINSIC_KEYS),
                "uncertainty_px": refined.intrinsics_uncertainty_px,
                "given": given.to_dict(),
            }
    return calibration_record(record)


def record_views(
    recorder, mode, camera, board, names, images, T_world_gripper, corners, camera_pose, board_pose
) -> None:
    """Every view into ``recorder`` under the solution camera_pose, board_pose (4, 4): the camera
    and board in the world (T_world_camera, T_world_board per view), the image with its detected
    corners and the same corners projected through the solution, and the view's RMS (px)."""
    seen = view_poses(mode, camera_pose, board_pose, T_world_gripper)  # (N, 4, 4) T_camera_board
    eye_to_hand = mode == "eye_to_hand"
    T_world_camera = np.broadcast_to(camera_pose, seen.shape) if eye_to_hand else T_world_gripper @ camera_pose
    board_corners = np.asarray(board.cv_board.getChessboardCorners(), dtype=np.float64)
    for i, (name, image, found) in enumerate(zip(names, images, corners)):
        T_wc = T_world_camera[i]
        reprojected = project(camera, seen[i], found.object_points)
        rms = float(np.sqrt(np.mean(np.sum((reprojected - found.image_points) ** 2, axis=1))))
        recorder.log_calibration_view(
            i, name, image, camera, T_wc, T_wc @ seen[i], board_corners, found.image_points, reprojected, rms
        )


def _weak_pose_warnings(views: int, largest_deg: float, spread_deg: float) -> list[str]:
    """What makes a pose set weak, each naming its figure (WEAK_VIEWS, WEAK_ROTATION_DEG)."""
    out = []
    if views < WEAK_VIEWS:
        out.append(f"weak pose set: {views} views (use at least {WEAK_VIEWS})")
    if largest_deg < WEAK_ROTATION_DEG:
        out.append(
            f"weak pose set: the largest relative rotation is {largest_deg:.1f}° (tilt the board or the "
            f"camera by at least {WEAK_ROTATION_DEG:g}° between views)"
        )
    if spread_deg < WEAK_ROTATION_DEG:
        out.append(
            f"weak pose set: relative rotation axes within {spread_deg:.1f}° of each other (rotate about "
            f"axes at least {WEAK_ROTATION_DEG:g}° apart)"
        )
    return out


def read_intrinsics(path: Path) -> CameraIntrinsics:
    """CameraIntrinsics from a camera JSON or a clasp log's meta.json (its "camera" key)."""
    data = _load(path)
    camera = data.get("camera", data) if isinstance(data, dict) else None
    if not isinstance(camera, dict):
        raise ClaspError('expected a JSON object with width,height,fx,fy,cx,cy or a "camera" object', path)
    missing = [k for k in PINHOLE_KEYS if k not in camera]
    if missing:
        raise ClaspError(f"camera intrinsics lack {', '.join(missing)}", path)
    keys = [k for k in CAMERA_KEYS if k in camera]
    try:
        return CameraIntrinsics(**{k: camera[k] for k in keys})
    except ClaspError as exc:
        raise ClaspError(str(exc), path) from None


def _load(path: Path):
    if not path.is_file():
        raise ClaspError("no such file", path)
    return load_json(path)


def read_robot_poses(path: Path) -> dict:
    """{image name: ((4, 4) T_world_gripper, CSV line)} from the robot-poses CSV."""
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise ClaspError("no such file", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ClaspError(f"cannot read ({getattr(exc, 'strerror', None) or exc})", path) from None
    if not rows or [c.strip() for c in rows[0]] != POSE_COLUMNS:
        header = ",".join(rows[0]) if rows else "nothing"
        raise ClaspError(f"header must be {','.join(POSE_COLUMNS)}, got {header}", path, 1)
    poses = {}
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(POSE_COLUMNS):
            raise ClaspError(f"expected {len(POSE_COLUMNS)} columns, got {len(row)}", path, line)
        name = row[0].strip()
        if not name:
            raise ClaspError("empty image name", path, line)
        if name in poses:
            raise ClaspError(f"image '{name}' already has a pose on line {poses[name][1]}", path, line)
        try:
            values = [float(v) for v in row[1:]]
        except ValueError:
            raise ClaspError(f"pose values must be numbers, got {','.join(row[1:])}", path, line) from None
        try:
            poses[name] = (transform_from_tum(*values), line)
        except ClaspError as exc:
            raise ClaspError(str(exc), path, line) from None
    if not poses:
        raise ClaspError("no poses", path)
    return poses


def list_images(folder: Path) -> list[Path]:
    """PNG/JPG files of ``folder``, sorted by name."""
    if not folder.is_dir():
        raise ClaspError("no such folder" if not folder.exists() else "not a folder", folder)
    paths = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise ClaspError("no PNG/JPG images", folder)
    return paths
