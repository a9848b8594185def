"""Joint refinement of hand-eye calibrations on rendered views with known truth and corner noise,
its report (per-view RMS, outliers, uncertainty, weak pose sets) and `clasp calibrate` with it."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from test_handeye import (
    BOARD,
    CAMERA,
    T_GRIPPER_BOARD,
    T_GRIPPER_CAMERA,
    T_WORLD_BOARD,
    T_WORLD_CAMERA,
    angle_deg,
    board_views,
    clasp_calibrate,
    render,
    write_dataset,
)

from clasp_perception.calib.charuco import board_pose_from_corners, detect_board_corners
from clasp_perception.calib.handeye import solve_hand_eye
from clasp_perception.calib.refine import Corners, refine_hand_eye
from clasp_perception.types import invert_transform, make_transform

SIGMA_PX = 0.3


@pytest.fixture(scope="module")
def noisy_views():
    """16 views: (true T_camera_board, corners detected in the rendering + N(0, 0.3 px) noise)."""
    rng = np.random.default_rng(1)
    out = []
    for T in board_views(16, seed=3):
        object_points, image_points = detect_board_corners(render(T), BOARD)
        out.append((T, Corners(object_points, image_points + rng.normal(0.0, SIGMA_PX, image_points.shape))))
    return out


def gripper_poses(mode, views):
    if mode == "eye_to_hand":
        return [T_WORLD_CAMERA @ T @ invert_transform(T_GRIPPER_BOARD) for T, _ in views]
    return [T_WORLD_BOARD @ invert_transform(T) @ invert_transform(T_GRIPPER_CAMERA) for T, _ in views]


def errors(T, truth):
    return 1000 * np.linalg.norm(T[:3, 3] - truth[:3, 3]), angle_deg(T[:3, :3], truth[:3, :3])


@pytest.mark.parametrize("mode, truth", [("eye_to_hand", T_WORLD_CAMERA), ("eye_in_hand", T_GRIPPER_CAMERA)])
def test_refinement_reaches_a_millimetre_where_the_closed_form_does_not(noisy_views, mode, truth):
    grippers = gripper_poses(mode, noisy_views)
    boards = [board_pose_from_corners(c.object_points, c.image_points, CAMERA) for _, c in noisy_views]
    closed = solve_hand_eye(grippers, boards, mode)
    refined = refine_hand_eye(
        mode, closed.camera_pose, closed.board_pose, grippers, [c for _, c in noisy_views], CAMERA
    )
    closed_mm, closed_deg = errors(closed.camera_pose, truth)
    mm, deg = errors(refined.camera_pose, truth)
    assert mm < 1.0 and deg < 0.05  # the bar
    assert mm < closed_mm / 2 and deg < closed_deg / 2  # closed form: 1.8-3.1 mm, 0.16-0.30°
    # the noise is what the residuals say, and the stated 1σ is of the size of the error
    assert 0.8 * SIGMA_PX * np.sqrt(2) < refined.rms_px < 1.2 * SIGMA_PX * np.sqrt(2)
    assert refined.outlier_views == [] and refined.cost_end < refined.cost_start
    assert mm / 3 < refined.uncertainty_mm < 3 * mm + 0.2 and refined.uncertainty_deg < 0.1


def test_a_view_with_a_wrong_robot_pose_is_flagged(noisy_views):
    grippers = gripper_poses("eye_to_hand", noisy_views)
    grippers[5] = grippers[5] @ make_transform(np.eye(3), [0.02, 0.0, 0.0])  # 2 cm off in the robot's log
    boards = [board_pose_from_corners(c.object_points, c.image_points, CAMERA) for _, c in noisy_views]
    closed = solve_hand_eye(grippers, boards, "eye_to_hand")
    refined = refine_hand_eye(
        "eye_to_hand", closed.camera_pose, closed.board_pose, grippers, [c for _, c in noisy_views], CAMERA
    )
    assert refined.outlier_views == [5]
    assert refined.view_rms_px[5] > 10 * np.median(refined.view_rms_px)


def test_clasp_calibrate_reports_the_refinement_and_drops_outliers(tmp_path, noisy_views):
    views = [(T, render(T)) for T, _ in noisy_views[:12]]
    images, poses, intrinsics = write_dataset(tmp_path, views)
    rows = list(csv.reader(poses.open()))
    rows[4][1] = str(float(rows[4][1]) + 0.03)  # view_03's pose 3 cm off
    with poses.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    out = tmp_path / "calibration.json"
    run = clasp_calibrate(images, poses, intrinsics, out, "--drop-outliers")
    assert run.returncode == 0, run.stderr
    calibration = json.loads(out.read_text())
    refinement = calibration["refinement"]
    assert refinement["dropped"] == ["view_03.png"] and refinement["loss"] == "soft_l1"
    assert "view_03.png" not in [r["image"] for r in calibration["residuals"]]
    assert all(r["reprojection_rms_px"] < 0.5 and not r["outlier"] for r in calibration["residuals"])
    mm, deg = errors(np.array(calibration["T_world_camera"]), T_WORLD_CAMERA)
    assert mm < 1.0 and deg < 0.05
    assert 0 < refinement["uncertainty_mm"] < 1.0 and "T_world_camera" in refinement["closed_form"]
    assert calibration["pose_spread"]["views"] == 11 and calibration["warnings"] == []
    assert "reprojection RMS" in run.stdout and "dropped view_03.png" in run.stdout


def test_a_weak_pose_set_is_named(tmp_path, noisy_views):
    views = [(T, render(T)) for T, _ in noisy_views[:4]]
    images, poses, intrinsics = write_dataset(tmp_path, views)
    out = tmp_path / "calibration.json"
    run = clasp_calibrate(images, poses, intrinsics, out, "--quiet", "--no-refine")
    assert run.returncode == 0, run.stderr
    calibration = json.loads(out.read_text())
    assert "refinement" not in calibration
    assert calibration["warnings"][0] == "weak pose set: 4 views (use at least 10)"
    assert "warning: weak pose set: 4 views" in run.stderr
    bad = clasp_calibrate(images, poses, intrinsics, tmp_path / "c2.json", "--quiet", "--loss", "l7")
    assert bad.returncode == 2 and "unknown robust loss 'l7'" in bad.stderr and "Traceback" not in bad.stderr
