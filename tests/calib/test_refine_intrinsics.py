"""`--refine-intrinsics`: the joint refinement with fx, fy, cx, cy among its unknowns, on rendered
views with known truth started from perturbed intrinsics, its record and its refusals."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_handeye import (
    CAMERA,
    T_GRIPPER_CAMERA,
    T_WORLD_CAMERA,
    _one_line_refusal,
    clasp_calibrate,
    render,
    write_dataset,
)
from test_refine import errors, gripper_poses, noisy_views  # noqa: F401 (noisy_views: the fixture)

from clasp_perception.calib.charuco import board_pose_from_corners
from clasp_perception.calib.handeye import solve_hand_eye
from clasp_perception.calib.refine import MIN_INTRINSICS_VIEWS, refine_hand_eye
from clasp_perception.errors import ClaspError

# The start: +1.5 % fx, -1 % fy, +4 px cx, -3 px cy off the camera that rendered the views.
START = dataclasses.replace(CAMERA, fx=CAMERA.fx * 1.015, fy=CAMERA.fy * 0.99, cx=CAMERA.cx + 4, cy=CAMERA.cy - 3)


def assert_near_truth(intrinsics):
    assert abs(intrinsics.fx / CAMERA.fx - 1) < 0.003 and abs(intrinsics.fy / CAMERA.fy - 1) < 0.003
    assert abs(intrinsics.cx - CAMERA.cx) < 1.0 and abs(intrinsics.cy - CAMERA.cy) < 1.0


@pytest.mark.parametrize("mode, truth", [("eye_to_hand", T_WORLD_CAMERA), ("eye_in_hand", T_GRIPPER_CAMERA)])
def test_refining_the_intrinsics_recovers_them_and_the_hand_eye(noisy_views, mode, truth):  # noqa: F811
    grippers = gripper_poses(mode, noisy_views)
    corners = [c for _, c in noisy_views]
    boards = [board_pose_from_corners(c.object_points, c.image_points, START) for c in corners]
    closed = solve_hand_eye(grippers, boards, mode)
    fixed = refine_hand_eye(mode, closed.camera_pose, closed.board_pose, grippers, corners, START)
    free = refine_hand_eye(
        mode, closed.camera_pose, closed.board_pose, grippers, corners, START, refine_intrinsics=True
    )
    assert fixed.intrinsics == START and fixed.intrinsics_uncertainty_px is None
    assert_near_truth(free.intrinsics)
    assert (free.intrinsics.width, free.intrinsics.height) == (CAMERA.width, CAMERA.height)
    sigma = free.intrinsics_uncertainty_px
    assert set(sigma) == {"fx", "fy", "cx", "cy"} and all(0 < s < 2.0 for s in sigma.values())
    mm, deg = errors(free.camera_pose, truth)
    fixed_mm, fixed_deg = errors(fixed.camera_pose, truth)
    # Within the refinement's 1 mm; the rotation trades against the principal point (1σ ≈ 1 px ≈
    # 0.1° at f = 600 px), so 0.1°, not the 0.05° of fixed, correct intrinsics (measured: 0.74 mm,
    # 0.087°; stated 1σ 1.05 mm).
    assert mm < 1.0 and deg < 0.1 and deg < 3 * free.uncertainty_deg
    assert fixed_mm > 3 * mm and fixed_deg > 3 * deg  # wrong intrinsics held fixed: 4.2 mm, 0.45°
    assert 0.8 * 0.3 * np.sqrt(2) < free.rms_px < 1.2 * 0.3 * np.sqrt(2) < fixed.rms_px


def test_refining_the_intrinsics_refuses_too_few_views(noisy_views):  # noqa: F811
    few = noisy_views[: MIN_INTRINSICS_VIEWS - 1]
    grippers = gripper_poses("eye_to_hand", few)
    boards = [board_pose_from_corners(c.object_points, c.image_points, CAMERA) for _, c in few]
    closed = solve_hand_eye(grippers, boards, "eye_to_hand")
    args = ("eye_to_hand", closed.camera_pose, closed.board_pose, grippers, [c for _, c in few], CAMERA)
    with pytest.raises(ClaspError, match="at least 5 views of the board, got 4"):
        refine_hand_eye(*args, refine_intrinsics=True)
    refine_hand_eye(*args)  # without the flag 4 views still refine


@pytest.mark.slow  # three CLI runs' worth of rendering and solving: ~10-20 s
def test_clasp_calibrate_refine_intrinsics(tmp_path, noisy_views):  # noqa: F811
    views = [(T, render(T)) for T, _ in noisy_views[:12]]
    images, poses, intrinsics = write_dataset(tmp_path, views)
    intrinsics.write_text(json.dumps({"format": "clasp-log", "version": 1, "camera": START.to_dict()}))
    out = tmp_path / "calibration.json"
    run = clasp_calibrate(images, poses, intrinsics, out, "--refine-intrinsics")
    assert run.returncode == 0, run.stderr
    calibration = json.loads(out.read_text())
    refined = dataclasses.replace(CAMERA, **{k: calibration["intrinsics"][k] for k in ("fx", "fy", "cx", "cy")})
    assert_near_truth(refined)
    record = calibration["refinement"]["intrinsics"]
    assert record["refined"] == ["fx", "fy", "cx", "cy"] and record["given"] == START.to_dict()
    assert all(0 < s < 2.0 for s in record["uncertainty_px"].values())
    mm, deg = errors(np.array(calibration["T_world_camera"]), T_WORLD_CAMERA)
    assert mm < 1.0 and deg < 0.1
    assert all(r["reprojection_rms_px"] < 0.5 for r in calibration["residuals"])
    assert "refined intrinsics (px, ±1σ): fx" in run.stdout


def test_clasp_calibrate_refine_intrinsics_refusals(tmp_path, noisy_views):  # noqa: F811
    views = [(T, render(T)) for T, _ in noisy_views[:4]]
    four = tmp_path / "four"
    four.mkdir()
    images, poses, intrinsics = write_dataset(four, views)
    run = clasp_calibrate(images, poses, intrinsics, four / "c.json", "--quiet", "--refine-intrinsics")
    _one_line_refusal(run, four / "c.json", str(images), "--refine-intrinsics needs the board in at least 5 images")
    run = clasp_calibrate(images, poses, intrinsics, four / "c.json", "--quiet", "--refine-intrinsics", "--no-refine")
    _one_line_refusal(run, four / "c.json", "--refine-intrinsics needs the refinement")
