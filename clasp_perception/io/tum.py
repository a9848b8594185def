"""TUM RGB-D benchmark folders (rgb.txt, depth.txt, optional groundtruth.txt) read as RGBDFrames.

Depth PNGs are 16-bit with metres = value / 5000. groundtruth.txt holds ``timestamp tx ty tz qx
qy qz qw``: the pose of the colour camera's optical centre in the motion-capture world, i.e.
T_world_camera. Images are validated as a version-1 log's are (:mod:`clasp_perception.io.png`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.files import check_time_order, located, parse_number, resolve_inside
from clasp_perception.io.png import read_frame_images
from clasp_perception.types import CameraIntrinsics, RGBDFrame, check_camera_pose, transform_from_tum

TUM_DEPTH_SCALE = 5000.0
TUM_INTRINSICS = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5, depth_scale=TUM_DEPTH_SCALE)
"""The TUM / ROS default camera (the benchmark's uncalibrated fallback)."""


class _Entry(NamedTuple):
    line: int
    t: float
    fields: list[str]


def _read_list(path: Path, n_fields: int, what: str) -> list[_Entry]:
    """Lines ``timestamp field...`` of a TUM list file ('#' comments and blank lines skipped);
    timestamps must be numbers that never go backwards."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ClaspError("file not found", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ClaspError(f"cannot read file ({exc})", path) from None
    entries: list[_Entry] = []
    for line, raw in enumerate(text.splitlines(), start=1):
        cells = raw.split("#", 1)[0].split()
        if not cells:
            continue
        if len(cells) != n_fields + 1:
            raise ClaspError(f"expected 'timestamp {what}' ({n_fields + 1} values), got {len(cells)}", path, line)
        t = parse_number(cells[0], "timestamp", path, line)
        check_time_order(t, entries[-1].t if entries else None, path, line)
        entries.append(_Entry(line, t, cells[1:]))
    return entries


def associate(first: np.ndarray, second: np.ndarray, max_difference: float) -> list[tuple[int, int]]:
    """Match sorted timestamps (N,) and (M,) as TUM's associate.py does: candidate pairs closer
    than ``max_difference`` are taken greedily by increasing time difference, each index used at
    most once. Returns (i, j) index pairs sorted by i."""
    lo = np.searchsorted(second, first - max_difference, side="left")
    hi = np.searchsorted(second, first + max_difference, side="right")
    candidates = sorted(
        (abs(first[i] - second[j]), i, j)
        for i in range(len(first))
        for j in range(lo[i], hi[i])
        if abs(first[i] - second[j]) < max_difference
    )
    used_first, used_second, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_first and j not in used_second:
            used_first.add(i)
            used_second.add(j)
            pairs.append((i, j))
    return sorted(pairs)


class _Frame(NamedTuple):
    depth: _Entry
    rgb: _Entry
    T_world_camera: np.ndarray


class TumReader:
    """Reader of a TUM RGB-D folder.

    Each depth image is paired with the nearest rgb image closer than ``max_time_difference``
    seconds (see :func:`associate`); a frame's time is its depth timestamp. With groundtruth.txt
    a frame's T_world_camera is the pose with the nearest timestamp, and frames with no pose
    closer than ``max_time_difference`` are skipped (one warning gives the count); without it
    the pose is the identity. ``intrinsics`` defaults to :data:`TUM_INTRINSICS`; its depth_scale
    is set to 5000, the benchmark's fixed scale.
    """

    meta = None
    """No log metadata: a TUM folder has no robot, joint states or masks."""

    def __init__(self, path: str | Path, intrinsics: CameraIntrinsics | None = None, max_time_difference: float = 0.02):
        self.path = Path(path)
        if not self.path.is_dir():
            raise ClaspError("no such TUM RGB-D folder", self.path)
        if not (isinstance(max_time_difference, (int, float)) and math.isfinite(max_time_difference)) or (
            max_time_difference <= 0
        ):
            raise ClaspError(f"max_time_difference must be a positive number of seconds, got {max_time_difference!r}")
        self.intrinsics = dataclasses.replace(intrinsics or TUM_INTRINSICS, depth_scale=TUM_DEPTH_SCALE)
        depth = _read_list(self.path / "depth.txt", 1, "filename")
        rgb = _read_list(self.path / "rgb.txt", 1, "filename")
        pairs = associate(np.array([e.t for e in depth]), np.array([e.t for e in rgb]), max_time_difference)
        if not pairs:
            raise ClaspError(
                f"no depth image has an rgb image within {max_time_difference} s (depth.txt, rgb.txt)", self.path
            )
        poses = self._poses([depth[i].t for i, _ in pairs], max_time_difference)
        self._frames = [_Frame(depth[i], rgb[j], T) for (i, j), T in zip(pairs, poses) if T is not None]
        skipped = len(pairs) - len(self._frames)
        if skipped:
            warnings.warn(
                f"{self.path}: {skipped} of {len(pairs)} frames skipped (no groundtruth.txt pose within "
                f"{max_time_difference} s)",
                stacklevel=2,
            )

    def _poses(self, times: list[float], max_difference: float) -> list[np.ndarray | None]:
        """T_world_camera (4, 4) of each time from groundtruth.txt (None where no pose is close
        enough); identities without groundtruth.txt."""
        path = self.path / "groundtruth.txt"
        if not path.exists():
            return [np.eye(4) for _ in times]
        entries = _read_list(path, 7, "tx ty tz qx qy qz qw")
        if not entries:
            return [None for _ in times]
        stamps = np.array([e.t for e in entries])
        trajectory = []
        for entry in entries:
            values = [parse_number(v, "pose value", path, entry.line) for v in entry.fields]
            with located(path, entry.line):
                trajectory.append(check_camera_pose(transform_from_tum(*values), "pose"))
        poses = []
        for t in times:
            k = int(np.searchsorted(stamps, t))
            nearest = min((c for c in (k - 1, k) if 0 <= c < len(stamps)), key=lambda c: abs(stamps[c] - t))
            poses.append(trajectory[nearest] if abs(stamps[nearest] - t) < max_difference else None)
        return poses

    def num_frames(self) -> int:
        """Number of associated (and posed) frames."""
        return len(self._frames)

    __len__ = num_frames

    def frames(self) -> Iterator[RGBDFrame]:
        """Stream the frames in depth-timestamp order, one image pair at a time."""
        for index, frame in enumerate(self._frames):
            depth_path = resolve_inside(self.path, frame.depth.fields[0], self.path / "depth.txt", frame.depth.line)
            rgb_path = resolve_inside(self.path, frame.rgb.fields[0], self.path / "rgb.txt", frame.rgb.line)
            depth, rgb, _ = read_frame_images(self.intrinsics, depth_path, rgb_path)
            yield RGBDFrame(
                t=frame.depth.t,
                depth=depth,
                intrinsics=self.intrinsics,
                T_world_camera=frame.T_world_camera.copy(),
                rgb=rgb,
                index=index,
            )

    def groundtruth(self) -> None:
        """None: a TUM folder has no ground-truth objects (groundtruth.txt is the camera's trajectory)."""
        return None
