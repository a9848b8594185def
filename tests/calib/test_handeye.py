"""Hand-eye calibration against known ground truth: board images rendered at known poses, the board
detector, the solver in both set-ups, its refusals, and `clasp calibrate` end to end."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from clitools import assert_recording_holds

from clasp_perception.calib.charuco import CharucoBoard, detect_board_corners, detect_board_pose
from clasp_perception.calib.handeye import solve_hand_eye
from clasp_perception.errors import ClaspError
from clasp_perception.io.calibration import read_calibration
from clasp_perception.types import CameraIntrinsics, invert_transform, make_transform, tum_from_transform

CLASP = Path(sys.executable).parent / "clasp"
BOARD = CharucoBoard(squares_x=7, squares_y=5, square_length=0.04, marker_length=0.03)
CAMERA = CameraIntrinsics(width=640, height=480, fx=600.0, fy=600.0, cx=319.5, cy=239.5)
BOARD_ARGS = ["--squares-x", "7", "--squares-y", "5", "--square-length", "0.04", "--marker-length", "0.03"]
# Ground truth. Eye-to-hand: a fixed camera 1 m out and 0.6 m up, looking back at the robot.
T_WORLD_CAMERA = make_transform(cv2.Rodrigues(np.array([2.0, 0.3, -0.2]))[0], [1.0, 0.1, 0.6])
T_GRIPPER_BOARD = make_transform(cv2.Rodrigues(np.array([0.1, 0.2, 0.3]))[0], [0.02, -0.03, 0.08])
# Eye-in-hand: a camera 5 cm off the flange, a board lying on the table.
T_GRIPPER_CAMERA = make_transform(cv2.Rodrigues(np.array([0.05, -0.1, 1.5]))[0], [0.05, 0.0, 0.1])
T_WORLD_BOARD = make_transform(cv2.Rodrigues(np.array([np.pi, 0.0, 0.2]))[0], [0.5, -0.1, 0.0])


def rotation(rvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]


def angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R_a.T @ R_b) - 1) / 2, -1, 1))))


def board_views(n: int, seed: int = 0) -> list[np.ndarray]:
    """n T_camera_board (4, 4): the board's centre 0.45–0.6 m in front of the camera near the
    optical axis, tilted up to ~25° about x and y and turned up to ~25° about z."""
    rng = np.random.default_rng(seed)
    centre = np.array([3.5, 2.5, 0.0]) * BOARD.square_length
    views = []
    for _ in range(n):
        R = rotation(rng.uniform(-0.45, 0.45, 3))
        p = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.45, 0.6)])
        views.append(make_transform(R, p - R @ centre))
    return views


def render(T_camera_board: np.ndarray, supersample: int = 4) -> np.ndarray:
    """(H, W) uint8 image of BOARD at T_camera_board on white: the board image warped by the
    homography of its plane, rendered at ``supersample`` times the resolution and area-averaged."""
    pixels_per_square = 160
    texture = BOARD.image(pixels_per_square)
    s = BOARD.square_length / pixels_per_square
    texture_to_board = np.array([[s, 0, 0.5 * s], [0, s, 0.5 * s], [0, 0, 1]])  # pixel centres
    k = supersample
    # Fine pixel centres: u_fine = k * u + (k - 1) / 2.
    K = np.diag([k, k, 1.0]) @ CAMERA.K + np.array([[0, 0, (k - 1) / 2], [0, 0, (k - 1) / 2], [0, 0, 0]])
    H = K @ T_camera_board[:3][:, [0, 1, 3]] @ texture_to_board
    size = (k * CAMERA.width, k * CAMERA.height)
    fine = cv2.warpPerspective(texture, H, size, flags=cv2.INTER_LINEAR, borderValue=255)
    return cv2.resize(fine, (CAMERA.width, CAMERA.height), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def views() -> list[tuple[np.ndarray, np.ndarray]]:
    """12 (true T_camera_board, rendered image) pairs."""
    return [(T, render(T)) for T in board_views(12)]


def detected(views) -> list[np.ndarray]:
    poses = [detect_board_pose(image, BOARD, CAMERA) for _, image in views]
    assert all(p is not None for p in poses)
    return poses


def test_detection_recovers_the_rendered_board_pose(views):
    for T_true, image in views[:3]:
        T = detect_board_pose(image, BOARD, CAMERA)
        assert T is not None
        assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 1e-3
        assert angle_deg(T[:3, :3], T_true[:3, :3]) < 0.1
    grey = views[0][1]
    colour = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    assert np.allclose(detect_board_pose(colour, BOARD, CAMERA), detect_board_pose(grey, BOARD, CAMERA))


def test_detection_without_a_board_is_none():
    blank = np.full((CAMERA.height, CAMERA.width), 255, np.uint8)
    assert detect_board_pose(blank, BOARD, CAMERA) is None
    # Only the board's top-left 3 x 2 squares in the image's bottom-right corner: markers are found
    # but just 2 chessboard corners.
    origin_pixel = np.array([480 - CAMERA.cx, 360 - CAMERA.cy]) / [CAMERA.fx, CAMERA.fy]
    corner_in_view = make_transform(np.eye(3), [*(0.5 * origin_pixel), 0.5])
    assert detect_board_pose(render(corner_in_view), BOARD, CAMERA) is None


def test_eye_to_hand_recovers_the_fixed_camera(views):
    T_world_gripper = [T_WORLD_CAMERA @ T @ invert_transform(T_GRIPPER_BOARD) for T, _ in views]
    result = solve_hand_eye(T_world_gripper, detected(views), "eye_to_hand")
    assert result.camera_pose_name == "T_world_camera"
    assert np.linalg.norm(result.camera_pose[:3, 3] - T_WORLD_CAMERA[:3, 3]) < 2e-3
    assert angle_deg(result.camera_pose[:3, :3], T_WORLD_CAMERA[:3, :3]) < 0.2
    assert np.linalg.norm(result.board_pose[:3, 3] - T_GRIPPER_BOARD[:3, 3]) < 2e-3
    assert result.translation_residuals_mm.shape == (len(views),)
    assert result.translation_residuals_mm.max() < 2.0 and result.rotation_residuals_deg.max() < 0.2


def test_eye_in_hand_recovers_the_camera_on_the_gripper(views):
    T_camera_gripper = invert_transform(T_GRIPPER_CAMERA)
    T_world_gripper = [T_WORLD_BOARD @ invert_transform(T) @ T_camera_gripper for T, _ in views]
    result = solve_hand_eye(T_world_gripper, detected(views), "eye_in_hand")
    assert result.camera_pose_name == "T_gripper_camera"
    assert np.linalg.norm(result.camera_pose[:3, 3] - T_GRIPPER_CAMERA[:3, 3]) < 2e-3
    assert angle_deg(result.camera_pose[:3, :3], T_GRIPPER_CAMERA[:3, :3]) < 0.2
    assert np.linalg.norm(result.board_pose[:3, 3] - T_WORLD_BOARD[:3, 3]) < 2e-3


def test_noise_free_poses_are_solved_exactly():
    views = board_views(5, seed=1)
    T_world_gripper = [T_WORLD_CAMERA @ T @ invert_transform(T_GRIPPER_BOARD) for T in views]
    result = solve_hand_eye(T_world_gripper, views, "eye_to_hand")
    np.testing.assert_allclose(result.camera_pose, T_WORLD_CAMERA, atol=1e-9)
    np.testing.assert_allclose(result.board_pose, T_GRIPPER_BOARD, atol=1e-9)
    assert result.translation_residuals_mm.max() < 1e-6


def consistent_board_poses(T_world_gripper: list[np.ndarray]) -> list[np.ndarray]:
    """Eye-to-hand T_camera_board seen at each gripper pose under the ground truth."""
    return [invert_transform(T_WORLD_CAMERA) @ T @ T_GRIPPER_BOARD for T in T_world_gripper]


def test_refuses_fewer_than_three_poses():
    T_world_gripper = [T_WORLD_CAMERA @ T @ invert_transform(T_GRIPPER_BOARD) for T in board_views(2)]
    with pytest.raises(ClaspError, match="need at least 3 poses, got 2"):
        solve_hand_eye(T_world_gripper, consistent_board_poses(T_world_gripper))


def test_refuses_poses_rotating_about_one_axis():
    # A wrist turning about its own z while the arm translates: all relative rotation axes parallel.
    T_world_gripper = [
        make_transform(rotation([np.pi, 0, 0]) @ rotation([0, 0, angle]), [0.4 + 0.02 * i, 0.05 * i, 0.3])
        for i, angle in enumerate(np.linspace(-1.0, 1.0, 8))
    ]
    with pytest.raises(ClaspError, match="must rotate about at least two non-parallel axes"):
        solve_hand_eye(T_world_gripper, consistent_board_poses(T_world_gripper))
    # Pure translations (rotations of a fraction of a degree) are refused the same way.
    T_world_gripper = [make_transform(rotation([np.pi, 0.002 * i, 0]), [0.4, 0.03 * i, 0.3]) for i in range(8)]
    with pytest.raises(ClaspError, match="never rotate by more than .*two non-parallel axes"):
        solve_hand_eye(T_world_gripper, consistent_board_poses(T_world_gripper), "eye_in_hand")


def true_gripper_pose(T_camera_board: np.ndarray, mode: str = "eye_to_hand") -> np.ndarray:
    """T_world_gripper at which the ground truth of ``mode`` sees the board at T_camera_board."""
    if mode == "eye_to_hand":
        return T_WORLD_CAMERA @ T_camera_board @ invert_transform(T_GRIPPER_BOARD)
    return T_WORLD_BOARD @ invert_transform(T_camera_board) @ invert_transform(T_GRIPPER_CAMERA)


def write_dataset(root: Path, views, mode: str = "eye_to_hand") -> tuple[Path, Path, Path]:
    """Images (plus one without the board), robot-poses CSV (the ground truth of ``mode``) and
    intrinsics JSON under root."""
    images = root / "images"
    images.mkdir()
    rows = []
    for i, (T_camera_board, image) in enumerate(views):
        cv2.imwrite(str(images / f"view_{i:02d}.png"), image)
        T_world_gripper = true_gripper_pose(T_camera_board, mode)
        rows.append([f"view_{i:02d}.png", *tum_from_transform(T_world_gripper)])
    cv2.imwrite(str(images / "view_99_empty.png"), np.full((CAMERA.height, CAMERA.width), 255, np.uint8))
    rows.append(["view_99_empty.png", 0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])
    poses = root / "robot_poses.csv"
    with poses.open("w", newline="") as f:
        csv.writer(f).writerows([["image", "tx", "ty", "tz", "qx", "qy", "qz", "qw"], *rows])
    intrinsics = root / "meta.json"
    intrinsics.write_text(json.dumps({"format": "clasp-log", "version": 1, "camera": CAMERA.to_dict()}))
    return images, poses, intrinsics


def clasp_calibrate(images, poses, intrinsics, out, *extra) -> subprocess.CompletedProcess:
    args = ["--images", images, "--robot-poses", poses, "--intrinsics", intrinsics, "--out", out]
    args += [*BOARD_ARGS, *extra]
    command = [str(CLASP), "calibrate", *map(str, args)]
    return subprocess.run(command, capture_output=True, text=True, timeout=120)


def test_cli_writes_the_calibration(tmp_path, views):
    images, poses, intrinsics = write_dataset(tmp_path, views)
    out = tmp_path / "log" / "calibration.json"
    run = clasp_calibrate(images, poses, intrinsics, out, "--mode", "eye-to-hand")
    assert run.returncode == 0, run.stderr
    assert "view_99_empty.png" in run.stderr and "skipped" in run.stderr
    assert "mean" in run.stdout  # the residual table
    calibration = json.loads(out.read_text())
    assert calibration["format"] == "clasp-calibration" and calibration["version"] == 1
    assert calibration["mode"] == "eye_to_hand"
    T = np.array(calibration["T_world_camera"])
    assert np.linalg.norm(T[:3, 3] - T_WORLD_CAMERA[:3, 3]) < 2e-3
    assert angle_deg(T[:3, :3], T_WORLD_CAMERA[:3, :3]) < 0.2
    assert calibration["intrinsics"] == CAMERA.to_dict()
    assert calibration["board"] == BOARD.to_dict()
    assert [r["image"] for r in calibration["residuals"]] == [f"view_{i:02d}.png" for i in range(len(views))]
    assert calibration["mean_translation_mm"] < 2.0 and calibration["mean_rotation_deg"] < 0.2


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, views):
    images, poses, intrinsics = write_dataset(tmp_path, views[:3])
    with poses.open("a") as f:
        f.write("view_50.png,0.4,0,0.3,0,0,0,1\n")
    out = tmp_path / "calibration.json"
    run = clasp_calibrate(images, poses, intrinsics, out, "--quiet")
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {poses}:6: image 'view_50.png'"), run.stderr
    assert "Traceback" not in run.stderr
    assert not out.exists()


def _one_line_refusal(run, out, *expected: str) -> None:
    """Exit 2, one error line holding ``expected`` (beside the warnings of skipped views), no
    traceback, nothing written."""
    assert run.returncode == 2, run.stderr
    errors = [line for line in run.stderr.splitlines() if not line.startswith("warning: ")]
    assert len(errors) == 1 and errors[0].startswith("error: "), run.stderr
    assert all(text in errors[0] for text in expected), run.stderr
    assert not out.exists()


def test_cli_refuses_a_board_never_detected_in_one_line(tmp_path, views):
    images, poses, intrinsics = write_dataset(tmp_path, views[:4])
    for image in images.glob("view_0*.png"):  # every view blanked: no board anywhere
        cv2.imwrite(str(image), np.full((CAMERA.height, CAMERA.width), 255, np.uint8))
    out = tmp_path / "calibration.json"
    _one_line_refusal(clasp_calibrate(images, poses, intrinsics, out, "--quiet"), out, "board was found in only 0")


def test_cli_refuses_intrinsics_of_another_image_size_in_one_line(tmp_path, views):
    images, poses, intrinsics = write_dataset(tmp_path, views[:4])
    camera = {**CAMERA.to_dict(), "width": CAMERA.width // 2, "height": CAMERA.height // 2}
    intrinsics.write_text(json.dumps({"format": "clasp-log", "version": 1, "camera": camera}))
    out = tmp_path / "calibration.json"
    run = clasp_calibrate(images, poses, intrinsics, out, "--quiet")
    _one_line_refusal(run, out, f"{CAMERA.width}", f"{CAMERA.width // 2}")


def test_cli_refuses_degenerate_poses_in_one_line(tmp_path, views):
    images, poses, intrinsics = write_dataset(tmp_path, views[:4])
    rows = poses.read_text().splitlines()
    same = rows[1].split(",")[1:]  # every view at the first view's robot pose: no rotation between them
    poses.write_text("\n".join([rows[0], *[",".join([r.split(",")[0], *same]) for r in rows[1:]]]) + "\n")
    out = tmp_path / "calibration.json"
    _one_line_refusal(clasp_calibrate(images, poses, intrinsics, out, "--quiet"), out, "degenerate")


def test_cli_eye_in_hand_stores_the_gripper_link_and_records_every_view(tmp_path, views):
    images, poses, intrinsics = write_dataset(tmp_path, views[:6], "eye_in_hand")
    out, rrd = tmp_path / "calibration.json", tmp_path / "calibration.rrd"
    run = clasp_calibrate(images, poses, intrinsics, out, "--mode", "eye-in-hand", "--quiet")
    assert run.returncode == 2 and "eye-in-hand calibration needs --gripper-link" in run.stderr, run.stderr
    assert not out.exists()
    run = clasp_calibrate(
        images, poses, intrinsics, out, "--mode", "eye-in-hand", "--gripper-link", "iiwa_flange", "--rrd", rrd
    )
    assert run.returncode == 0, run.stderr
    assert "recording" in run.stdout and rrd.stat().st_size > 0
    calibration = read_calibration(out)
    assert calibration.mode == "eye_in_hand" and calibration.gripper_link == "iiwa_flange"
    assert np.linalg.norm(calibration.T_gripper_camera[:3, 3] - T_GRIPPER_CAMERA[:3, 3]) < 2e-3
    view = "/world/calibration/views/view_00.png"
    assert_recording_holds(
        rrd,
        {
            view: ["Transform3D", "Pinhole"],
            f"{view}/image": ["Image"],
            f"{view}/detected": ["Points2D"],
            f"{view}/reprojected": ["Points2D"],
            "/world/calibration/views/view_05.png": ["Pinhole"],
            "/world/calibration/boards/view_05.png": ["Transform3D", "Points3D"],
            "/calibration/reprojection_rms_px": ["Scalars"],
        },
    )


def test_recorded_views_reproject_through_the_solution(views):
    """The recorder gets, per view, the camera and board poses whose composition is the view's
    board pose, and reprojected corners whose RMS against the detected ones is the refinement's."""
    from clasp_perception.calib.refine import Corners, refine_hand_eye
    from clasp_perception.calib.session import record_views

    class Sink:
        def __init__(self):
            self.views = []

        def log_calibration_view(self, view, name, image, intrinsics, T_wc, T_wb, corners, detected, reprojected, rms):
            self.views.append((T_wc, T_wb, detected, reprojected, rms))

    boards = detected(views[:6])
    grippers = np.stack([true_gripper_pose(T) for T, _ in views[:6]])
    found = [Corners(*detect_board_corners(image, BOARD)) for _, image in views[:6]]
    closed = solve_hand_eye(grippers, boards, "eye_to_hand")
    refined = refine_hand_eye("eye_to_hand", closed.camera_pose, closed.board_pose, grippers, found, CAMERA)
    sink = Sink()
    names = [f"view_{i}" for i in range(6)]
    images = [image for _, image in views[:6]]
    record_views(
        sink, "eye_to_hand", CAMERA, BOARD, names, images, grippers, found, refined.camera_pose, refined.board_pose
    )
    assert len(sink.views) == 6
    for (T_wc, T_wb, _, reprojected, rms), gripper, expected_rms in zip(sink.views, grippers, refined.view_rms_px):
        np.testing.assert_allclose(T_wc, refined.camera_pose, atol=1e-12)
        np.testing.assert_allclose(T_wb, gripper @ refined.board_pose, atol=1e-9)
        assert rms == pytest.approx(expected_rms, rel=1e-9) and rms < 0.5
