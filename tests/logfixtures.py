"""Synthetic version-1 logs for tests, and the bad-input cases every log reader must refuse.

``write_valid_log`` builds a small valid log (64x48 camera looking down at a table plane with a
raised square labelled 1 in the masks). Each ``BAD_LOG_CASES`` entry is ``(case_id, mutate,
expected)``: ``mutate(log_path)`` breaks a log made by ``write_valid_log`` with its defaults so
that streaming its frames (``list(open_log(log_path).frames())``) raises a ClaspError whose
message contains ``expected`` (the file name, and the line where one applies, plus the fault).
Mutations break frame 1 where they can, so frame 0 still reads.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np

from clasp_perception.io import LogWriter, RobotMeta
from clasp_perception.types import CameraIntrinsics, JointSample, RGBDFrame, make_transform

INTRINSICS = CameraIntrinsics(width=64, height=48, fx=60.0, fy=60.0, cx=31.5, cy=23.5, depth_scale=1000.0)
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
ROBOT = RobotMeta(urdf="panda", joints=JOINTS, contact_torque_threshold=2.0)
# Camera 0.8 m above the world origin, looking straight down (optical z = world -z).
T_WORLD_CAMERA = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.8])
CUBE_OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def synthetic_frame(index: int, with_mask: bool = True) -> RGBDFrame:
    """Frame ``index``: a table plane 0.8 m away with a 0.1 m raised square that moves one pixel
    per frame; rgb a gradient, mask 1 on the square."""
    h, w = INTRINSICS.height, INTRINSICS.width
    depth = np.full((h, w), 0.8, dtype=np.float32)
    square = (slice(16, 32), slice(20 + index, 36 + index))
    depth[square] = 0.7
    depth[0, 0] = 0.0  # one missing reading
    v, u = np.mgrid[0:h, 0:w]
    rgb = np.stack([u * 4, v * 5, np.full_like(u, 10 * index)], axis=-1).astype(np.uint8)
    mask = None
    if with_mask:
        mask = np.zeros((h, w), dtype=np.uint16)
        mask[square] = 1
    return RGBDFrame(
        t=0.1 * index,
        depth=depth,
        intrinsics=INTRINSICS,
        T_world_camera=T_WORLD_CAMERA,
        rgb=rgb,
        mask=mask,
        index=index,
    )


def synthetic_joint_samples(n: int) -> list[JointSample]:
    """``n`` samples 0.05 s apart of the 7 JOINTS, with tau_ext and a contact flag."""
    samples = []
    for k in range(n):
        t = 0.05 * k
        positions = np.array([math.sin(t + j) for j in range(len(JOINTS))])
        tau = np.array([0.1 * j * k for j in range(len(JOINTS))])
        samples.append(JointSample(t=t, positions=positions, tau_ext=tau, contact=k % 3 == 2))
    return samples


def write_valid_log(
    path: Path, n_frames: int = 2, with_masks: bool = True, with_joints: bool = True, with_groundtruth: bool = False
) -> Path:
    """Write a valid log of ``n_frames`` synthetic frames (and 2 joint samples a frame) to ``path``."""
    path = Path(path)
    with LogWriter(path, INTRINSICS, T_WORLD_CAMERA, robot=ROBOT if with_joints else None) as log:
        for i in range(n_frames):
            log.add_frame(synthetic_frame(i, with_mask=with_masks))
        if with_joints:
            for sample in synthetic_joint_samples(2 * n_frames):
                log.add_joint_sample(sample)
        if with_groundtruth:
            T_world_object = make_transform(np.eye(3), [0.0, 0.0, 0.05])
            objects = [
                {
                    "id": 1,
                    "name": "box",
                    "class": "box",
                    "mesh": "meshes/box.obj",
                    "scale": [0.1, 0.1, 0.1],
                    "T_world_object": T_world_object,
                }
            ]
            log.add_groundtruth(objects, {"meshes/box.obj": CUBE_OBJ})
    return path


# --------------------------------------------------------------------------------------------
# Mutations
# --------------------------------------------------------------------------------------------


def _edit_meta(change):
    def mutate(log: Path) -> None:
        meta = json.loads((log / "meta.json").read_text())
        change(meta)
        (log / "meta.json").write_text(json.dumps(meta))  # json writes NaN as the literal NaN

    return mutate


def _edit_frames_csv(line: int, column: str, value: str):
    """Set ``column`` of frames.csv line ``line`` (1 = header) to ``value``."""

    def mutate(log: Path) -> None:
        lines = (log / "frames.csv").read_text().splitlines()
        header = lines[0].split(",")
        cells = lines[line - 1].split(",")
        cells[header.index(column)] = value
        lines[line - 1] = ",".join(cells)
        (log / "frames.csv").write_text("\n".join(lines) + "\n")

    return mutate


def _replace_frames_csv(transform):
    def mutate(log: Path) -> None:
        lines = (log / "frames.csv").read_text().splitlines()
        (log / "frames.csv").write_text("\n".join(transform(lines)) + "\n")

    return mutate


def _write_image(relative: str, image: np.ndarray):
    def mutate(log: Path) -> None:
        ok, data = cv2.imencode(".png", image)
        assert ok
        (log / relative).write_bytes(data.tobytes())

    return mutate


def _edit_bytes(relative: str, change):
    def mutate(log: Path) -> None:
        data = bytearray((log / relative).read_bytes())
        (log / relative).write_bytes(bytes(change(data)))

    return mutate


def _flip_idat_byte(data: bytearray) -> bytearray:
    data[data.index(b"IDAT") + 10] ^= 0xFF
    return data


def _jpeg(_: bytearray) -> bytes:
    return cv2.imencode(".jpg", np.zeros((48, 64), np.uint8))[1].tobytes()


def _path_outside(log: Path) -> None:
    shutil.copyfile(log / "depth/000001.png", log.parent / "000001.png")
    _edit_frames_csv(3, "depth", "../000001.png")(log)


def _symlink_outside(log: Path) -> None:
    outside = log.parent / "outside_000001.png"
    shutil.copyfile(log / "depth/000001.png", outside)
    (log / "depth/000001.png").unlink()
    (log / "depth/000001.png").symlink_to(outside)


def _absolute_path(log: Path) -> None:
    _edit_frames_csv(3, "depth", str((log / "depth/000001.png").resolve()))(log)


def _add_bad_pose(lines: list[str]) -> list[str]:
    pose = ["0", "0", "0.8", "1", "0", "0", "0"]
    out = [lines[0] + ",tx,ty,tz,qx,qy,qz,qw", lines[1] + "," + ",".join(pose)]
    return out + [line + ",0,0,0.8,0,0,0,2" for line in lines[2:]]


def _write_calibration(version: int):
    def mutate(log: Path) -> None:
        calib = {
            "format": "clasp-calibration",
            "version": version,
            "mode": "eye_to_hand",
            "T_world_camera": np.eye(4).tolist(),
        }
        (log / "calibration.json").write_text(json.dumps(calib))

    return mutate


def _unlink(relative: str):
    return lambda log: (log / relative).unlink()


_H, _W = INTRINSICS.height, INTRINSICS.width
_DEPTH_OK = np.full((_H, _W), 800, np.uint16)

BAD_LOG_CASES = [
    ("missing_meta", _unlink("meta.json"), "meta.json: not found"),
    ("meta_invalid_json", lambda log: (log / "meta.json").write_text("{not json"), "meta.json: invalid JSON"),
    ("unknown_format", _edit_meta(lambda m: m.update(format="other")), "meta.json: format is 'other'"),
    ("unknown_version", _edit_meta(lambda m: m.update(version=2)), "meta.json: unsupported log version 2"),
    ("nan_intrinsics", _edit_meta(lambda m: m["camera"].update(fx=float("nan"))), "meta.json: camera fx is nan"),
    ("nonpositive_intrinsics", _edit_meta(lambda m: m["camera"].update(fy=0)), "meta.json: camera fy must be positive"),
    ("missing_camera_key", _edit_meta(lambda m: m["camera"].pop("cx")), "meta.json: camera is missing cx"),
    (
        "non_rigid_T_world_camera",
        _edit_meta(lambda m: m["T_world_camera"][0].__setitem__(0, 2.0)),
        "meta.json: T_world_camera rotation part",
    ),
    ("calibration_unknown_version", _write_calibration(9), "calibration.json: unsupported calibration version 9"),
    ("missing_frames_csv", _unlink("frames.csv"), "frames.csv: file not found"),
    ("bad_frames_header", _replace_frames_csv(lambda ls: ["time,rgb,depth,mask", *ls[1:]]), "frames.csv:1: bad header"),
    (
        "wrong_column_count",
        _replace_frames_csv(lambda ls: [*ls[:2], ls[2].rsplit(",", 1)[0]]),
        "frames.csv:3: expected 4 columns",
    ),
    ("non_numeric_t", _edit_frames_csv(3, "t", "abc"), "frames.csv:3: t 'abc' is not a number"),
    ("time_backwards", _edit_frames_csv(3, "t", "-1.0"), "frames.csv:3: timestamp -1.0 goes backwards"),
    ("absolute_path", _absolute_path, "frames.csv:3: absolute path"),
    ("path_leaves_log", _path_outside, "frames.csv:3: path '../000001.png' leaves the folder"),
    ("symlink_leaves_log", _symlink_outside, "frames.csv:3: path 'depth/000001.png' leaves the folder"),
    ("bad_pose_quaternion", _replace_frames_csv(_add_bad_pose), "frames.csv:3: quaternion"),
    ("missing_depth_file", _unlink("depth/000001.png"), "depth/000001.png: image file not found"),
    ("non_png_depth", _edit_bytes("depth/000001.png", _jpeg), "depth/000001.png: not a PNG file"),
    ("truncated_depth", _edit_bytes("depth/000001.png", lambda d: d[: len(d) // 2]), "depth/000001.png: truncated PNG"),
    ("corrupt_depth", _edit_bytes("depth/000001.png", _flip_idat_byte), "depth/000001.png: corrupt PNG"),
    (
        "depth_wrong_size",
        _write_image("depth/000001.png", np.full((24, 32), 800, np.uint16)),
        "depth/000001.png: image is 32x24 but the camera is 64x48",
    ),
    (
        "depth_8bit",
        _write_image("depth/000001.png", np.full((_H, _W), 80, np.uint8)),
        "depth/000001.png: depth image must be 16-bit single-channel",
    ),
    (
        "depth_3_channels",
        _write_image("depth/000001.png", np.stack([_DEPTH_OK] * 3, axis=-1)),
        "depth/000001.png: depth image must be 16-bit single-channel",
    ),
    (
        "depth_all_zero",
        _write_image("depth/000001.png", np.zeros((_H, _W), np.uint16)),
        "depth/000001.png: no valid depth reading",
    ),
    (
        "rgb_wrong_size",
        _write_image("rgb/000001.png", np.zeros((24, 32, 3), np.uint8)),
        "rgb/000001.png: image is 32x24 but the camera is 64x48",
    ),
    (
        "rgb_16bit",
        _write_image("rgb/000001.png", np.zeros((_H, _W, 3), np.uint16)),
        "rgb/000001.png: rgb image must be 8-bit colour",
    ),
    (
        "mask_wrong_size",
        _write_image("masks/000001.png", np.zeros((24, 32), np.uint16)),
        "masks/000001.png: image is 32x24 but the camera is 64x48",
    ),
    (
        "mask_colour",
        _write_image("masks/000001.png", np.zeros((_H, _W, 3), np.uint8)),
        "masks/000001.png: mask image must be single-channel",
    ),
]
