"""TUM RGB-D folders: association, depth scale 5000, groundtruth poses, validation."""

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from clasp_perception.errors import ClaspError
from clasp_perception.io import TumReader, open_log
from clasp_perception.io.tum import TUM_INTRINSICS, associate
from clasp_perception.types import CameraIntrinsics, transform_from_tum

CAMERA = CameraIntrinsics(width=32, height=24, fx=30.0, fy=30.0, cx=15.5, cy=11.5)
RGB_TIMES = [1.000, 1.033, 1.066, 1.100, 1.133]
# 1.012 competes with 1.005 for rgb 1.000 and loses; 1.300 has no rgb within 0.02 s.
DEPTH_TIMES = [1.005, 1.012, 1.031, 1.071, 1.098, 1.300]
EXPECTED_PAIRS = [(1.005, 1.000), (1.031, 1.033), (1.071, 1.066), (1.098, 1.100)]


def _gt_pose(t: float) -> list[float]:
    """tx ty tz qx qy qz qw of a camera moving along x and turning about z."""
    return [t, 0.5, 1.5, 0.0, 0.0, np.sin(t / 2), np.cos(t / 2)]


def _write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def write_tum(root: Path, gt_times=None) -> Path:
    """A TUM folder: depth image at time t holds raw value round(t * 1000) (so a frame's depth
    identifies its file), rgb images are filled with their index."""
    h, w = CAMERA.height, CAMERA.width
    lines = ["# color images", "# timestamp filename"]
    for i, t in enumerate(RGB_TIMES):
        _write_png(root / f"rgb/{t:.6f}.png", np.full((h, w, 3), i, np.uint8))
        lines.append(f"{t:.6f} rgb/{t:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    lines = ["# depth maps", ""]
    for t in DEPTH_TIMES:
        _write_png(root / f"depth/{t:.6f}.png", np.full((h, w), round(t * 1000), np.uint16))
        lines.append(f"{t:.6f} depth/{t:.6f}.png")
    (root / "depth.txt").write_text("\n".join(lines) + "\n")
    if gt_times is not None:
        rows = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
        rows += [" ".join(f"{v:.9f}" for v in [t, *_gt_pose(t)]) for t in gt_times]
        (root / "groundtruth.txt").write_text("\n".join(rows) + "\n")
    return root


def test_association_depth_scale_and_poses(tmp_path):
    gt_times = np.arange(0.9913, 1.2, 0.01)
    reader = open_log(write_tum(tmp_path, gt_times))
    assert isinstance(reader, TumReader)
    reader = TumReader(tmp_path, intrinsics=CAMERA)
    assert reader.intrinsics.depth_scale == 5000.0 and reader.intrinsics.fx == CAMERA.fx
    assert len(reader) == len(EXPECTED_PAIRS)
    frames = list(reader.frames())
    for frame, (t_depth, t_rgb) in zip(frames, EXPECTED_PAIRS):
        assert frame.t == t_depth
        np.testing.assert_array_equal(frame.depth, np.float32(round(t_depth * 1000) / 5000.0))
        assert frame.rgb[0, 0, 0] == RGB_TIMES.index(t_rgb) and frame.mask is None
        t_gt = gt_times[np.argmin(np.abs(gt_times - t_depth))]
        np.testing.assert_allclose(frame.T_world_camera, transform_from_tum(*_gt_pose(t_gt)), atol=1e-8)
    assert [f.index for f in frames] == [0, 1, 2, 3]


def test_default_intrinsics_and_identity_pose_without_groundtruth(tmp_path):
    write_tum(tmp_path)
    assert TumReader(tmp_path).intrinsics == TUM_INTRINSICS
    assert (TUM_INTRINSICS.fx, TUM_INTRINSICS.cx, TUM_INTRINSICS.width) == (525.0, 319.5, 640)
    for frame in TumReader(tmp_path, intrinsics=CAMERA).frames():
        np.testing.assert_array_equal(frame.T_world_camera, np.eye(4))


def test_frames_without_a_pose_are_skipped_with_one_warning(tmp_path):
    write_tum(tmp_path, gt_times=np.arange(0.9913, 1.05, 0.01))
    with pytest.warns(UserWarning, match="2 of 4 frames skipped") as record:
        reader = TumReader(tmp_path, intrinsics=CAMERA)
    assert len(record) == 1
    assert [f.t for f in reader.frames()] == [1.005, 1.031]


def _reference_associate(first, second, max_difference):
    """TUM's associate.py, verbatim in substance (quadratic)."""
    candidates = sorted((abs(a - b), a, b) for a in first for b in second if abs(a - b) < max_difference)
    first, second, matches = list(first), list(second), []
    for _, a, b in candidates:
        if a in first and b in second:
            first.remove(a)
            second.remove(b)
            matches.append((a, b))
    return sorted(matches)


def test_associate_matches_tum_reference():
    rng = np.random.default_rng(0)
    first = np.sort(rng.uniform(0, 3, 80))
    second = np.sort(rng.uniform(0, 3, 90))
    pairs = [(first[i], second[j]) for i, j in associate(first, second, 0.02)]
    assert pairs == _reference_associate(first, second, 0.02) and pairs


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:-20])


def _replace(path: Path, old: str, new: str) -> None:
    path.write_text(path.read_text().replace(old, new, 1))


@pytest.mark.parametrize(
    "mutate, expected",
    [
        (lambda r: (r / "depth.txt").unlink(), "depth.txt: file not found"),
        (lambda r: _replace(r / "rgb.txt", "1.033000 rgb/", "abc rgb/"), "rgb.txt:4: timestamp 'abc' is not a number"),
        (lambda r: _replace(r / "rgb.txt", "1.033000 rgb/", "0.5 rgb/"), "rgb.txt:4: timestamp 0.5 goes backwards"),
        (lambda r: _replace(r / "depth.txt", "1.005000 depth/1.005000.png", "1.005000"), "depth.txt:3: expected"),
        (lambda r: _replace(r / "groundtruth.txt", " 0.500000000 ", " x "), "groundtruth.txt:3: pose value 'x'"),
        (lambda r: _replace(r / "depth.txt", "depth/1.005000.png", "../1.005000.png"), "depth.txt:3: path '../"),
        (lambda r: _replace(r / "rgb.txt", "rgb/1.000000.png", "/etc/passwd"), "rgb.txt:3: absolute path"),
        (lambda r: _truncate(r / "depth/1.005000.png"), "1.005000.png: truncated PNG"),
        (lambda r: _write_png(r / "depth/1.005000.png", np.ones((10, 10), np.uint16)), "image is 10x10"),
        (lambda r: _write_png(r / "depth/1.005000.png", np.ones((24, 32), np.uint8)), "must be 16-bit"),
        (lambda r: _write_png(r / "rgb/1.000000.png", np.ones((24, 32, 3), np.uint16)), "rgb image must be 8-bit"),
    ],
)
def test_bad_tum_folder_is_refused_naming_the_file(tmp_path, mutate, expected):
    write_tum(tmp_path, gt_times=np.arange(0.9913, 1.2, 0.01))
    mutate(tmp_path)
    with pytest.raises(ClaspError, match=re.escape(expected)) as info:
        list(TumReader(tmp_path, intrinsics=CAMERA).frames())
    assert "\n" not in str(info.value)


def test_no_association_is_refused(tmp_path):
    write_tum(tmp_path)
    with pytest.raises(ClaspError, match="no depth image has an rgb image within 0.001 s"):
        TumReader(tmp_path, intrinsics=CAMERA, max_time_difference=0.001)
