"""Recorded log format, version 1 (see DESIGN.md): a folder with meta.json, frames.csv, rgb/,
depth/, optional masks/, joints.csv, calibration.json and groundtruth/.

A frame's T_world_camera comes from its frames.csv pose columns, else an eye-in-hand
calibration.json (the camera on a robot link, placed by forward kinematics at the joint states
interpolated at the frame's stamp: clasp_perception.robot.camera), else an eye-to-hand
calibration.json, else meta.json.

:class:`LogReader` streams frames and joint samples one at a time and refuses bad input with a
:class:`~clasp_perception.errors.ClaspError` naming the file (and CSV line); :class:`LogWriter`
writes a log atomically. :func:`clasp_perception.io.open_log` opens this and the other formats.
"""

from __future__ import annotations

import contextlib
import csv
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import atomic_directory, write_json
from clasp_perception.io.calibration import CALIBRATION_FILE, CAMERA_KEYS, Calibration, read_calibration
from clasp_perception.io.files import (
    check_header,
    check_time_order,
    load_json,
    located,
    parse_number,
    resolve_inside,
)
from clasp_perception.io.groundtruth import parse_objects, read_objects
from clasp_perception.io.png import read_frame_images
from clasp_perception.types import (
    CameraIntrinsics,
    JointSample,
    RGBDFrame,
    as_transform,
    check_camera_pose,
    transform_from_tum,
    tum_from_transform,
)

LOG_FORMAT = "clasp-log"
LOG_VERSION = 1
POSE_COLUMNS = ("tx", "ty", "tz", "qx", "qy", "qz", "qw")

# --------------------------------------------------------------------------------------------
# Metadata
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotMeta:
    """The robot of a log: its URDF (path relative to the log or a name the package ships), the
    joint names in joints.csv order and the external-torque norm (N·m) that signals contact."""

    urdf: str
    joints: list[str]
    contact_torque_threshold: float = 2.0

    def __post_init__(self):
        if not isinstance(self.urdf, str) or not self.urdf:
            raise ClaspError(f"robot urdf must be a non-empty string, got {self.urdf!r}")
        joints = self.joints
        if not isinstance(joints, list) or not joints or not all(isinstance(j, str) and j for j in joints):
            raise ClaspError(f"robot joints must be a non-empty list of names, got {joints!r}")
        if len(set(joints)) != len(joints):
            raise ClaspError(f"robot joints has duplicate names: {joints}")
        thr = self.contact_torque_threshold
        if isinstance(thr, bool) or not isinstance(thr, (int, float)) or not math.isfinite(thr) or thr <= 0:
            raise ClaspError(f"robot contact_torque_threshold must be a positive number, got {thr!r}")

    def to_dict(self) -> dict:
        return {
            "urdf": self.urdf,
            "joints": list(self.joints),
            "contact_torque_threshold": self.contact_torque_threshold,
        }


@dataclass(frozen=True, eq=False)
class LogMeta:
    """What a log holds. ``T_world_camera`` (4, 4) is the static camera pose after any
    eye-to-hand calibration.json override; frames with pose columns (``has_poses``) carry their
    own, and without them an ``eye_in_hand`` calibration places the camera per frame from the
    joint states (meta.json's T_world_camera is then unused)."""

    intrinsics: CameraIntrinsics
    T_world_camera: np.ndarray
    robot: RobotMeta | None = None
    has_masks: bool = False
    has_poses: bool = False
    has_joints: bool = False
    has_groundtruth: bool = False
    eye_in_hand: Calibration | None = None


def _parse_meta(path: Path) -> tuple[CameraIntrinsics, np.ndarray, RobotMeta | None]:
    meta = check_header(load_json(path), path, LOG_FORMAT, LOG_VERSION, "log")
    camera = meta.get("camera")
    if not isinstance(camera, dict):
        raise ClaspError("missing 'camera' object", path)
    missing = [k for k in CAMERA_KEYS if k not in camera]
    if missing:
        raise ClaspError(f"camera is missing {', '.join(missing)}", path)
    if "T_world_camera" not in meta:
        raise ClaspError("missing 'T_world_camera'", path)
    with located(path):
        intrinsics = CameraIntrinsics(**{k: camera[k] for k in CAMERA_KEYS})
        T_world_camera = check_camera_pose(as_transform(meta["T_world_camera"], "T_world_camera"))
        robot = meta.get("robot")
        if robot is not None:
            if not isinstance(robot, dict) or not {"urdf", "joints"} <= robot.keys():
                raise ClaspError("robot must be an object with 'urdf' and 'joints'")
            keys = ("urdf", "joints", "contact_torque_threshold")
            robot = RobotMeta(**{k: robot[k] for k in keys if k in robot})
    return intrinsics, T_world_camera, robot


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


def _csv_rows(path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, cells) of each non-blank line of a CSV file, the header included."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            for cells in reader:
                if cells and any(c.strip() for c in cells):
                    yield reader.line_num, [c.strip() for c in cells]
    except FileNotFoundError:
        raise ClaspError("file not found", path) from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ClaspError(f"cannot read CSV ({exc})", path) from None


def _open_csv(path: Path) -> tuple[tuple[int, list[str]], Iterator[tuple[int, list[str]]]]:
    """(line number, cells) of a CSV file's header and an iterator over the remaining lines'."""
    rows = _csv_rows(path)
    header = next(rows, None)
    if header is None:
        raise ClaspError("empty file (expected a header line)", path)
    return header, rows


def _check_columns(cells: list[str], header: list[str], path: Path, line: int) -> None:
    if len(cells) != len(header):
        raise ClaspError(f"expected {len(header)} columns ({','.join(header)}), got {len(cells)}", path, line)


def _frames_layout(header: list[str], path: Path, line: int) -> tuple[bool, bool]:
    """(has mask column, has pose columns) of a frames.csv header; ClaspError if it is invalid."""
    expected = "t,rgb,depth[,mask][,tx,ty,tz,qx,qy,qz,qw]"
    names = set(header)
    unknown = names - {"t", "rgb", "depth", "mask", *POSE_COLUMNS}
    pose = names & set(POSE_COLUMNS)
    if (
        len(names) != len(header)
        or unknown
        or not {"t", "rgb", "depth"} <= names
        or pose not in (set(), set(POSE_COLUMNS))
    ):
        raise ClaspError(f"bad header {','.join(header)!r}, expected {expected}", path, line)
    return "mask" in names, bool(pose)


def _joints_layout(header: list[str], joints: list[str], path: Path, line: int) -> tuple[bool, bool]:
    """(has tau_ext columns, has contact column) of a joints.csv header; ClaspError if invalid."""
    tau = [f"tau_ext_{j}" for j in joints]
    names = set(header)
    has_tau = bool(names & set(tau))
    allowed = {"t", *joints, *tau, "contact"}
    if (
        len(names) != len(header)
        or not names <= allowed
        or not {"t", *joints} <= names
        or (has_tau and not set(tau) <= names)
    ):
        raise ClaspError(
            f"bad header {','.join(header)!r}, expected t,{','.join(joints)}[,tau_ext_<joint>...][,contact] "
            "with the joints of meta.json",
            path,
            line,
        )
    return has_tau, "contact" in names


class LogReader:
    """Reader of a version-1 log folder.

    Opening validates meta.json (and calibration.json, frames.csv's header) at once; frames and
    joint samples are validated as they are streamed, so an error surfaces at the bad line.
    ``T_world_camera`` precedence: frames.csv pose columns, then calibration.json (eye-in-hand:
    per frame from the joint states; eye-to-hand: fixed), then meta.json. An eye-in-hand
    calibration loads the robot model at opening, so that a link its URDF lacks is refused then.
    """

    urdf_file: Path | None = None
    """A URDF file named outside the log (a bag's --urdf); a v1 log names its own in meta.json."""
    urdf_text: str | None = None
    """A URDF the log holds as text (a bag's /robot_description)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        meta_path = self.path / "meta.json"
        if not meta_path.is_file():
            raise _missing_meta(self.path)
        intrinsics, T_world_camera, robot = _parse_meta(meta_path)
        calibration = None
        if (self.path / CALIBRATION_FILE).is_file():
            calibration = read_calibration(self.path / CALIBRATION_FILE)
            if calibration.mode == "eye_to_hand":
                T_world_camera = calibration.T_world_camera
        (line, header), rows = _open_csv(self._frames_csv)
        rows.close()
        has_masks, has_poses = _frames_layout(header, self._frames_csv, line)
        joints_csv = self.path / "joints.csv"
        if joints_csv.exists() and robot is None:
            raise ClaspError("joints.csv is present but meta.json has no 'robot'", meta_path)
        eye_in_hand = calibration if calibration is not None and calibration.mode == "eye_in_hand" else None
        self.meta = LogMeta(
            intrinsics=intrinsics,
            T_world_camera=T_world_camera,
            robot=robot,
            has_masks=has_masks,
            has_poses=has_poses,
            has_joints=joints_csv.exists(),
            has_groundtruth=(self.path / "groundtruth" / "objects.json").exists(),
            eye_in_hand=eye_in_hand,
        )
        self._camera = None  # robot.camera.MountedCamera placing the frames: eye-in-hand, no pose columns
        if eye_in_hand is not None and not has_poses:
            if not self.meta.has_joints:
                raise ClaspError(
                    f"eye_in_hand calibration: the camera rides on link '{eye_in_hand.gripper_link}', and placing it "
                    "needs the robot's joint states, but the log has no joints.csv",
                    eye_in_hand.path,
                )
            from clasp_perception.robot.camera import mounted_camera

            self._camera = mounted_camera(self, eye_in_hand)

    @property
    def _frames_csv(self) -> Path:
        return self.path / "frames.csv"

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.meta.intrinsics

    @property
    def T_world_camera(self) -> np.ndarray:
        """(4, 4) static camera pose (before any per-frame pose; unused by an eye-in-hand log's frames)."""
        return self.meta.T_world_camera

    def num_frames(self) -> int:
        """Number of frames in frames.csv, counted without reading any image."""
        _, rows = _open_csv(self._frames_csv)
        return sum(1 for _ in rows)

    __len__ = num_frames

    def frames(self) -> Iterator[RGBDFrame]:
        """Stream the frames in frames.csv order, one image set at a time (an eye-in-hand camera's
        poses from the joint states, streamed alongside)."""
        path = self._frames_csv
        (line, header), rows = _open_csv(path)
        _, has_pose = _frames_layout(header, path, line)
        col = {name: i for i, name in enumerate(header)}
        previous = None
        wrist = None
        if self._camera is not None:
            from clasp_perception.robot.camera import camera_poses

            wrist = camera_poses(self, self._camera)
        for index, (line, cells) in enumerate(rows):
            _check_columns(cells, header, path, line)
            t = parse_number(cells[col["t"]], "t", path, line)
            check_time_order(t, previous, path, line)
            previous = t
            T_world_camera = self.meta.T_world_camera
            if has_pose:
                pose = [parse_number(cells[col[c]], c, path, line) for c in POSE_COLUMNS]
                with located(path, line):
                    T_world_camera = check_camera_pose(transform_from_tum(*pose), "pose")
            elif wrist is not None:
                with located(path, line):
                    T_world_camera = check_camera_pose(wrist(t, f"frame {index}"), f"frame {index}: eye-in-hand pose")
            files = {
                name: resolve_inside(self.path, cells[col[name]], path, line)
                for name in ("depth", "rgb", "mask")
                if name in col
            }
            depth, rgb, mask = read_frame_images(self.intrinsics, files["depth"], files["rgb"], files.get("mask"))
            yield RGBDFrame(
                t=t,
                depth=depth,
                intrinsics=self.intrinsics,
                T_world_camera=T_world_camera.copy(),
                rgb=rgb,
                mask=mask,
                index=index,
            )

    def joints(self) -> Iterator[JointSample]:
        """Stream joints.csv as JointSamples, positions (n,) in meta.json's joint order."""
        path = self.path / "joints.csv"
        if not self.meta.has_joints:
            raise ClaspError("log has no joints.csv", path)
        names = self.meta.robot.joints
        (line, header), rows = _open_csv(path)
        has_tau, has_contact = _joints_layout(header, names, path, line)
        col = {name: i for i, name in enumerate(header)}
        previous = None
        for line, cells in rows:
            _check_columns(cells, header, path, line)
            t = parse_number(cells[col["t"]], "t", path, line)
            check_time_order(t, previous, path, line)
            previous = t
            positions = np.array([parse_number(cells[col[j]], j, path, line) for j in names])
            tau = None
            if has_tau:
                tau = np.array([parse_number(cells[col[f"tau_ext_{j}"]], f"tau_ext_{j}", path, line) for j in names])
            contact = None
            if has_contact:
                flag = parse_number(cells[col["contact"]], "contact", path, line)
                if flag not in (0.0, 1.0):
                    raise ClaspError(f"contact must be 0 or 1, got {cells[col['contact']]!r}", path, line)
                contact = flag == 1.0
            yield JointSample(t=t, positions=positions, tau_ext=tau, contact=contact, line=line)

    def groundtruth(self) -> list[dict] | None:
        """groundtruth/objects.json as a list of dicts (see io.groundtruth.parse_objects), or None."""
        path = self.path / "groundtruth" / "objects.json"
        if not path.exists():
            return None
        return read_objects(path)


def _missing_meta(path: Path) -> ClaspError:
    if not path.is_dir():
        return ClaspError("not a folder" if path.exists() else "no such log folder", path)
    return ClaspError(
        "not found (not a clasp log; a TUM RGB-D folder would have rgb.txt and depth.txt instead)",
        path / "meta.json",
    )


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


def _csv_number(x: float) -> str:
    return repr(float(x))


@dataclass
class _CsvStream:
    """A CSV file kept open in the log being written; its header comes with the first line."""

    path: Path
    header: list[str] = field(default_factory=list)
    file: object = None
    last_t: float | None = None

    def append(self, stack: contextlib.ExitStack, header: list[str], cells: list[str], t: float) -> None:
        if self.file is None:
            self.header = header
            self.file = stack.enter_context(open(self.path, "w", newline="", encoding="utf-8"))
            self.file.write(",".join(header) + "\n")
        elif header != self.header:
            raise ClaspError(f"{self.path.name}: columns {header} differ from the earlier lines' {self.header}")
        if self.last_t is not None and t < self.last_t:
            raise ClaspError(f"{self.path.name}: timestamp {t!r} goes backwards (previous {self.last_t!r})")
        self.last_t = t
        self.file.write(",".join(cells) + "\n")
        self.file.flush()


class LogWriter:
    """Write a version-1 log atomically: everything goes to a temporary folder beside ``path``
    that replaces ``path`` on a clean exit of the ``with`` block (nothing is left on an error).
    ``path`` follows io.atomic's rules, with ``inputs`` (paths it must not touch) and ``force``.

    >>> with LogWriter(out, intrinsics, T_world_camera) as log:   # doctest: +SKIP
    ...     log.add_frame(frame)
    """

    def __init__(
        self,
        path: str | Path,
        intrinsics: CameraIntrinsics,
        T_world_camera: np.ndarray,
        robot: RobotMeta | None = None,
        inputs=(),
        force: bool = False,
    ):
        self.path = Path(path)
        self.inputs, self.force = tuple(inputs), force  # io.atomic's output rules
        self.intrinsics = intrinsics
        self.T_world_camera = as_transform(T_world_camera, "T_world_camera")
        self.robot = robot
        self._stack: contextlib.ExitStack | None = None
        self._root: Path | None = None
        self._count = 0
        self._groundtruth_written = False

    def __enter__(self) -> LogWriter:
        with contextlib.ExitStack() as stack:
            self._root = stack.enter_context(atomic_directory(self.path, self.inputs, self.force))
            meta = {
                "format": LOG_FORMAT,
                "version": LOG_VERSION,
                "camera": self.intrinsics.to_dict(),
                "T_world_camera": self.T_world_camera.tolist(),
            }
            if self.robot is not None:
                meta["robot"] = self.robot.to_dict()
            write_json(self._root / "meta.json", meta)
            for sub in ("rgb", "depth"):
                (self._root / sub).mkdir()
            self._stack = stack.pop_all()
        self._frames = _CsvStream(self._root / "frames.csv")
        self._joints = _CsvStream(self._root / "joints.csv")
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None and self._frames.file is None:
            with open(self._frames.path, "w", encoding="utf-8") as f:
                f.write("t,rgb,depth\n")
        stack, self._stack = self._stack, None
        return stack.__exit__(exc_type, exc, tb)

    def _require_open(self) -> Path:
        if self._stack is None:
            raise RuntimeError("LogWriter must be used inside a `with` block")
        return self._root

    def _write_png(self, relative: str, image: np.ndarray) -> None:
        ok, data = cv2.imencode(".png", image)
        if not ok:
            raise RuntimeError(f"PNG encoding failed for {relative}")
        (self._root / relative).write_bytes(data.tobytes())

    def add_frame(self, frame: RGBDFrame, write_pose: bool = False) -> None:
        """Append a frame: rgb/, depth/ (uint16, round(depth * depth_scale)) and masks/ PNGs plus a
        frames.csv line; ``write_pose`` adds the frame's T_world_camera as pose columns (all
        frames of a log must agree on pose columns and on having a mask)."""
        root = self._require_open()
        cam = self.intrinsics
        name = f"{self._count:06d}.png"
        where = f"frame {self._count}"
        shape = (cam.height, cam.width)
        depth = np.asarray(frame.depth, dtype=np.float64)
        if not math.isfinite(frame.t):
            raise ClaspError(f"{where}: t must be finite, got {frame.t}")
        if depth.shape != shape:
            raise ClaspError(f"{where}: depth is {depth.shape}, camera is {shape}")
        if not np.all(np.isfinite(depth)) or np.any(depth < 0):
            raise ClaspError(f"{where}: depth must be finite and >= 0 (0 = no reading)")
        raw = np.round(depth * cam.depth_scale)
        if raw.max() > 65535:
            raise ClaspError(
                f"{where}: depth {depth.max():.4g} m exceeds the 16-bit range at depth_scale {cam.depth_scale}"
            )
        if not raw.any():
            raise ClaspError(f"{where}: no valid depth reading (every pixel is 0)")
        rgb = None if frame.rgb is None else np.asarray(frame.rgb)
        if rgb is None or rgb.dtype != np.uint8 or rgb.shape != (*shape, 3):
            got = None if rgb is None else f"{rgb.dtype} {rgb.shape}"
            raise ClaspError(f"{where}: rgb must be uint8 {(*shape, 3)}, got {got}")
        header, cells = ["t", "rgb", "depth"], [_csv_number(frame.t), f"rgb/{name}", f"depth/{name}"]
        images = {f"rgb/{name}": cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), f"depth/{name}": raw.astype(np.uint16)}
        if frame.mask is not None:
            mask = np.asarray(frame.mask)
            if mask.shape != shape or not (np.issubdtype(mask.dtype, np.integer) or mask.dtype == bool):
                raise ClaspError(
                    f"{where}: mask must be integer labels of shape {shape}, got {mask.dtype} {mask.shape}"
                )
            if mask.size and (mask.min() < 0 or mask.max() > 65535):
                raise ClaspError(f"{where}: mask labels must be in 0..65535")
            (root / "masks").mkdir(exist_ok=True)
            header.append("mask")
            cells.append(f"masks/{name}")
            images[f"masks/{name}"] = mask.astype(np.uint16)
        if write_pose:
            header += POSE_COLUMNS
            T = as_transform(frame.T_world_camera, f"{where} T_world_camera")
            cells += [_csv_number(v) for v in tum_from_transform(T)]
        self._frames.append(self._stack, header, cells, float(frame.t))
        for relative, image in images.items():
            self._write_png(relative, image)
        self._count += 1

    def add_joint_sample(self, sample: JointSample) -> None:
        """Append a joints.csv line (positions in the robot's joint order; the first sample decides
        whether tau_ext and contact columns exist)."""
        self._require_open()
        if self.robot is None:
            raise ClaspError("joint samples need a robot (LogWriter(..., robot=RobotMeta(...)))")
        joints = self.robot.joints
        n = len(joints)
        values = [np.asarray(sample.positions, dtype=np.float64).reshape(-1)]
        header = ["t", *joints]
        if sample.tau_ext is not None:
            values.append(np.asarray(sample.tau_ext, dtype=np.float64).reshape(-1))
            header += [f"tau_ext_{j}" for j in joints]
        if any(v.shape != (n,) for v in values):
            raise ClaspError(f"joint sample at t={sample.t}: expected {n} values per column group ({joints})")
        if not all(np.all(np.isfinite(v)) for v in values) or not math.isfinite(sample.t):
            raise ClaspError(f"joint sample at t={sample.t}: values must be finite")
        cells = [_csv_number(sample.t), *(_csv_number(x) for v in values for x in v)]
        if sample.contact is not None:
            header.append("contact")
            cells.append("1" if sample.contact else "0")
        self._joints.append(self._stack, header, cells, float(sample.t))

    def add_file(self, relative: str, data: bytes) -> None:
        """Write ``data`` as the log's file ``relative`` (a name in the log folder, e.g. the URDF
        meta.json's robot.urdf names); ValueError for a name with a folder in it."""
        if Path(relative).name != relative or relative in ("", ".", ".."):
            raise ValueError(f"not a file name in the log folder: {relative!r}")
        (self._require_open() / relative).write_bytes(data)

    def add_groundtruth(self, objects: list[dict], files: dict[str, bytes | Path]) -> None:
        """Write groundtruth/objects.json and its meshes. ``files`` maps names relative to
        groundtruth/ to their bytes or a file to copy; numpy arrays in ``objects`` are stored as
        lists. The objects are checked as the reader checks them."""
        root = self._require_open()
        if self._groundtruth_written:
            raise RuntimeError("add_groundtruth may be called once per log")
        gt = root / "groundtruth"
        gt.mkdir()
        objects_json = gt / "objects.json"
        for name, content in files.items():
            target = resolve_inside(gt, name, objects_json, None)
            target.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, bytes):
                target.write_bytes(content)
                continue
            try:
                shutil.copyfile(content, target)
            except OSError as exc:
                raise ClaspError(f"cannot copy ground-truth file ({exc.strerror})", content) from None
        plain = [{k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in obj.items()} for obj in objects]
        parse_objects(plain, gt, objects_json)
        write_json(objects_json, plain)
        self._groundtruth_written = True
