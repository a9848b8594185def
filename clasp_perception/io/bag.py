"""ROS bags read as RGBDFrames and JointSamples without ROS (through the ``rosbags`` library):
rosbag2 folders (metadata.yaml) and their .db3 / .mcap files, and ROS 1 .bag files.

Messages: depth as sensor_msgs/Image 16UC1 / mono16 (mm) or 32FC1 (m), or a CompressedImage of
compressed_depth_image_transport's ``compressedDepth`` png format; colour as Image rgb8, bgr8,
rgba8, bgra8, mono8 or a jpeg/png CompressedImage; sensor_msgs/CameraInfo (K; distortion is
undistorted through OpenCV for plumb_bob and rational_polynomial, refused otherwise);
sensor_msgs/JointState (positions; effort read as the external torque tau_ext, N·m);
tf2_msgs/TFMessage on /tf and /tf_static for each frame's T_world_camera; optional 16-bit
instance masks (mono16 / 16UC1, or 8-bit); the robot from --urdf (a shipped robot's name or a
URDF file) or else the bag's /robot_description (std_msgs/String; meshes by absolute path only).
Times are header stamps in seconds, never receive times; each topic's stamps must not go
backwards. Topics are chosen by message type where that
is unambiguous, else named in :class:`BagOptions`. The camera frame (the OpenCV optical frame of
the depth image) defaults to CameraInfo's header.frame_id, the world frame to the root of its tf
tree.
"""

from __future__ import annotations

import contextlib
import math
import sqlite3
import struct
import warnings
from dataclasses import dataclass, fields
from pathlib import Path, PurePosixPath
from typing import Iterator, NamedTuple

import cv2
import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.files import load_json, located
from clasp_perception.io.groundtruth import read_objects
from clasp_perception.io.log_v1 import LogMeta, LogWriter, RobotMeta
from clasp_perception.io.ros_messages import (
    CAMERA_INFO,
    COLOUR_ENCODINGS,
    COMPRESSED,
    DEPTH_ENCODINGS,
    IMAGE,
    JOINT_STATE,
    LABEL_ENCODINGS,
    REP118_DEPTH,
    STRING,
    TF_MESSAGE,
    TF_TOPICS,
    ImageStream,
    TfTree,
    Undistort,
    check_stamp,
    decode_image,
    frame_id,
    message_field,
    stamp_ns,
    warn_gaps,
)
from clasp_perception.io.tum import associate
from clasp_perception.types import CameraIntrinsics, JointSample, RGBDFrame, check_camera_pose

BAG_SUFFIXES = (".bag", ".mcap", ".db3")
LOG_URDF = "robot.urdf"  # where clasp convert puts a --urdf file or /robot_description in the log
ROBOT_DESCRIPTION = "/robot_description"  # std_msgs/String: the URDF, when no --urdf is given
_TO_RGB = {"bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB, "bgra8": cv2.COLOR_BGRA2RGB}
DEPTH_SCALE = 1000.0
"""The intrinsics' depth_scale: 16-bit depth is in millimetres (REP 118)."""
UNDISTORTABLE = ("plumb_bob", "rational_polynomial")


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` is a ROS bag: a .bag, .mcap or .db3 file, or a folder with metadata.yaml."""
    path = Path(path)
    return (path.is_file() and path.suffix in BAG_SUFFIXES) or (path / "metadata.yaml").is_file()


@dataclass(frozen=True)
class BagOptions:
    """Choices for reading a bag: topics (None = chosen by message type), the tf frames of the
    world and the camera (None = tf tree root, CameraInfo's frame_id), the robot's URDF (a name
    the package ships; None = vision only), a ground-truth folder holding objects.json as a v1
    log's groundtruth/ does, and the most seconds between a depth stamp and its rgb / mask."""

    depth_topic: str | None = None
    rgb_topic: str | None = None
    camera_info_topic: str | None = None
    joints_topic: str | None = None
    mask_topic: str | None = None
    world_frame: str | None = None
    camera_frame: str | None = None
    urdf: str | None = None
    groundtruth: str | None = None
    max_time_difference: float = 0.02

    def __post_init__(self):
        for f in fields(self):
            value, option = getattr(self, f.name), "--" + f.name.replace("_", "-")
            if f.name == "max_time_difference":
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
                    raise ClaspError(f"max_time_difference must be a positive number of seconds, got {value!r}")
            elif value is not None and (not isinstance(value, str) or not value.strip()):
                raise ClaspError(f"{option} must be a non-empty string, got {value!r}")
            elif f.name.endswith("_topic") and value is not None and not value.startswith("/"):
                raise ClaspError(f"{option} {value!r}: topic names start with '/'")
        if self.urdf_file is not None and not self.urdf_file.is_file():
            raise ClaspError("--urdf: URDF file not found", self.urdf_file)

    @property
    def urdf_file(self) -> Path | None:
        """--urdf as the user's URDF file (resolved; its meshes are looked up beside it), or None
        for a robot the package ships, named (e.g. iiwa14), or no --urdf."""
        if self.urdf is None or ("/" not in self.urdf and "\\" not in self.urdf and not Path(self.urdf).suffix):
            return None
        return Path(self.urdf).expanduser().resolve()

    def given(self) -> list[str]:
        """The options (as --flags) that differ from the defaults."""
        default = BagOptions()
        return [
            "--" + f.name.replace("_", "-") for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)
        ]


class TopicInfo(NamedTuple):
    topic: str
    msgtype: str
    count: int
    rate_hz: float | None  # messages per second of receive time; None for fewer than 2


@contextlib.contextmanager
def _bag_errors(path: Path) -> Iterator[None]:
    """Re-raise what rosbags raises for a bag it cannot read as a one-line ClaspError naming it."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error
    from rosbags.serde import SerdeError

    try:
        yield
    except (AnyReaderError, Ros1Error, Ros2Error, SerdeError, sqlite3.Error, struct.error, EOFError) as exc:
        raise ClaspError(f"cannot read bag ({type(exc).__name__}: {exc})", path) from None
    except OSError as exc:
        raise ClaspError(f"cannot read bag ({exc.strerror or exc})", path) from None


@contextlib.contextmanager
def open_bag(path: Path):
    """An open rosbags AnyReader of the bag at ``path`` (ClaspError if it cannot be read)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not is_bag(path):
        raise ClaspError("not a ROS bag (a .bag, .mcap or .db3 file, or a folder with metadata.yaml)", path)
    with _bag_errors(path):
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    try:
        yield reader
    finally:
        reader.close()


def bag_topics(path: str | Path) -> list[TopicInfo]:
    """Each topic of the bag at ``path`` with its type, message count and rate, by topic name."""
    path = Path(path)
    with open_bag(path) as reader, _bag_errors(path):
        times: dict[str, list[int]] = {c.topic: [] for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, timestamp, _ in reader.messages():
            times[connection.topic].append(timestamp)
    infos = []
    for topic in sorted(times):
        t = times[topic]
        span = (max(t) - min(t)) * 1e-9 if len(t) > 1 else 0.0
        infos.append(TopicInfo(topic, types[topic], len(t), (len(t) - 1) / span if span > 0 else None))
    return infos


def _choose(
    path: Path, role: str, option: str, given: str | None, candidates: list[str], types: dict, expected: tuple
) -> str | None:
    """The topic for ``role``: ``given`` (checked to exist with one of the ``expected`` types),
    else the only candidate; None without one; ClaspError if several are possible."""
    if given is not None:
        if given not in types:
            raise ClaspError(f"{option} {given}: no such topic (topics: {', '.join(sorted(types))})", path)
        if types[given] not in expected:
            raise ClaspError(f"{option} {given} is a {types[given]}, expected {' or '.join(expected)}", path)
        return given
    if len(candidates) > 1:
        raise ClaspError(f"several {role} topics ({', '.join(sorted(candidates))}): choose one with {option}", path)
    return candidates[0] if candidates else None


class _Frame(NamedTuple):
    depth: int  # header stamps (ns) of the frame's messages
    rgb: int
    mask: int | None
    T_world_camera: np.ndarray


class BagReader:
    """Reader of a ROS bag: a :class:`~clasp_perception.io.source.LogSource` with LogReader's
    ``joints()`` and ``T_world_camera``, and the robot's ``urdf_file`` or ``urdf_text``.

    Opening reads everything but the images: camera info, tf, joint states and each image
    topic's stamps. Each depth image is paired with the nearest rgb (and mask) image closer than
    ``options.max_time_difference`` seconds (:func:`~clasp_perception.io.tum.associate`); a
    frame's time is its depth stamp and its T_world_camera the tf transform at that stamp.
    Frames without rgb, mask or pose are skipped with one warning giving the counts.
    """

    def __init__(self, path: str | Path, options: BagOptions | None = None):
        self.path = Path(path)
        self.options = options = options or BagOptions()
        self._groundtruth = self._read_groundtruth()
        with open_bag(self.path) as reader, _bag_errors(self.path):
            self.types = {c.topic: c.msgtype for c in reader.connections}
            self._choose_topics(reader)
            info, tf, joints, description = self._scan(reader)
        self.intrinsics, self._undistort = self._camera(info)
        self._joint_names, self._joints = self._joint_samples(joints)
        self._frames = self._pair(tf)
        robot, self.urdf_text = None, None
        if options.urdf is not None:
            if self.topics["joints"] is None:
                raise ClaspError(f"--urdf {options.urdf}: the bag has no {JOINT_STATE} topic", self.path)
            robot = RobotMeta(options.urdf, self._joint_names)
        elif self.topics["joints"] is not None and description is not None:
            robot, self.urdf_text = RobotMeta(ROBOT_DESCRIPTION, self._joint_names), description
        elif self.topics["joints"] is not None:
            warnings.warn(
                f"{self.path}: joint states on {self.topics['joints']} are not used without --urdf or a "
                f"{ROBOT_DESCRIPTION} topic (vision only)",
                stacklevel=2,
            )
        self.meta = LogMeta(
            intrinsics=self.intrinsics,
            T_world_camera=self._frames[0].T_world_camera,
            robot=robot,
            has_masks=self.topics["mask"] is not None,
            has_poses=True,
            has_joints=robot is not None and bool(self._joints),
            has_groundtruth=self._groundtruth is not None,
        )

    # ---- opening ---------------------------------------------------------------------------

    def _read_groundtruth(self) -> list[dict] | None:
        if self.options.groundtruth is None:
            return None
        folder = Path(self.options.groundtruth)
        path = folder / "objects.json"
        if not path.is_file():
            raise ClaspError("--groundtruth: no objects.json in this folder", folder)
        return read_objects(path)

    def _choose_topics(self, reader) -> None:
        """self.topics: role → topic (None where the bag has none); self.streams: image topics."""
        o, types, path = self.options, self.types, self.path
        images = [t for t, m in types.items() if m in (IMAGE, COMPRESSED)]
        self.streams = {t: ImageStream(t, types[t]) for t in images}
        for connection, _, raw in reader.messages([c for c in reader.connections if c.topic in images]):
            stream = self.streams[connection.topic]
            if stream.encoding is None:
                stream.peek(reader.deserialize(raw, connection.msgtype))
            if all(s.encoding is not None for s in self.streams.values()):
                break
        free = [t for t in images if t not in (o.depth_topic, o.rgb_topic, o.mask_topic)]
        image_types = (IMAGE, COMPRESSED)
        depth = _choose(
            path, "depth", "--depth-topic", o.depth_topic,
            [t for t in free if self.streams[t].kind == "depth"], types, image_types,
        )  # fmt: skip
        if depth is None:
            raise ClaspError(
                f"no depth image topic (an Image of {' or '.join(REP118_DEPTH)}, or a compressedDepth "
                f"CompressedImage; mono16 depth needs --depth-topic; topics: {', '.join(sorted(types)) or 'none'})",
                path,
            )
        rgb = _choose(
            path, "rgb", "--rgb-topic", o.rgb_topic,
            [t for t in free if t != depth and self.streams[t].kind == "colour"], types, image_types,
        )  # fmt: skip
        if rgb is None:
            raise ClaspError(f"no colour image topic (an Image of {', '.join(COLOUR_ENCODINGS)} or jpeg/png)", path)
        infos = [t for t, m in types.items() if m == CAMERA_INFO]
        beside_depth = [t for t in infos if PurePosixPath(depth).is_relative_to(PurePosixPath(t).parent)]
        info = _choose(
            path, "camera info", "--camera-info-topic", o.camera_info_topic,
            beside_depth if len(beside_depth) == 1 else infos, types, (CAMERA_INFO,),
        )  # fmt: skip
        if info is None:
            raise ClaspError(f"no {CAMERA_INFO} topic: the camera's intrinsics are unknown", path)
        joints = _choose(
            path, "joint state", "--joints-topic", o.joints_topic,
            [t for t, m in types.items() if m == JOINT_STATE], types, (JOINT_STATE,),
        )  # fmt: skip
        mask = _choose(path, "mask", "--mask-topic", o.mask_topic, [], types, image_types)
        self.topics = {"depth": depth, "rgb": rgb, "mask": mask, "camera_info": info, "joints": joints}
        for role in ("depth", "rgb", "mask"):
            stream = self.streams.get(self.topics[role])
            if stream is not None:
                self._check_encoding(role, stream.topic, stream.encoding)

    def _check_encoding(self, role: str, topic: str, encoding: str) -> None:
        if self.types[topic] == COMPRESSED:
            compressed_depth = "compresseddepth" in encoding.lower()
            if compressed_depth != (role == "depth"):
                raise ClaspError(f"{topic}: CompressedImage format {encoding!r} cannot hold {role} images", self.path)
            return
        allowed = {"depth": DEPTH_ENCODINGS, "rgb": COLOUR_ENCODINGS, "mask": LABEL_ENCODINGS}[role]
        if encoding not in allowed:
            raise ClaspError(
                f"{topic}: image encoding {encoding!r} is not supported for {role} ({', '.join(allowed)})", self.path
            )

    def _scan(self, reader) -> tuple[list, TfTree, list, str | None]:
        """One pass over the bag: the CameraInfo messages, the tf tree, the JointState messages,
        the last /robot_description (None: none, or --urdf given), and the stamps of the image
        topics in use."""
        path, topics = self.path, self.topics
        used = {topics[r] for r in ("depth", "rgb", "mask")} - {None}
        wanted = used | {topics["camera_info"], topics["joints"]} | {t for t in TF_TOPICS if t in self.types}
        if self.options.urdf is None and self.types.get(ROBOT_DESCRIPTION) == STRING:
            wanted.add(ROBOT_DESCRIPTION)
        info, joints, tf, description = [], [], TfTree(path), None
        for connection, _, raw in reader.messages([c for c in reader.connections if c.topic in wanted]):
            topic, msg = connection.topic, reader.deserialize(raw, connection.msgtype)
            if topic == ROBOT_DESCRIPTION:
                description = msg.data
            elif topic in used:
                self.streams[topic].add(msg, path)
            elif topic == topics["camera_info"]:
                info.append(msg)
            elif topic == topics["joints"]:
                check_stamp(topic, [stamp_ns(joints[-1])] if joints else [], stamp_ns(msg), path)
                joints.append(msg)
            elif connection.msgtype == TF_MESSAGE:
                tf.add(topic, msg)
        for topic in used:
            warn_gaps(topic, self.streams[topic].stamps, path)
        if joints:
            warn_gaps(topics["joints"], [stamp_ns(m) for m in joints], path)
        return info, tf, joints, description

    def _camera(self, infos: list) -> tuple[CameraIntrinsics, Undistort | None]:
        """The intrinsics (depth_scale 1000) of the CameraInfo messages, which must all agree, and
        the undistortion of a distorted camera (None if D is all zero)."""
        topic, path = self.topics["camera_info"], self.path
        if not infos:
            raise ClaspError(f"{topic}: no CameraInfo message", path)
        first = infos[0]
        self._info_frame = first.header.frame_id
        K = np.asarray(message_field(first, "k"), dtype=np.float64).reshape(3, 3)
        D = np.asarray(message_field(first, "d"), dtype=np.float64)
        key = (first.width, first.height, K.tobytes(), D.tobytes(), first.distortion_model)
        for msg in infos[1:]:
            k, d = np.asarray(message_field(msg, "k"), np.float64), np.asarray(message_field(msg, "d"), np.float64)
            if (msg.width, msg.height, k.tobytes(), d.tobytes(), msg.distortion_model) != key:
                raise ClaspError(f"{topic}: the camera's size, K or D changes during the recording", path)
        if K[0, 1] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
            raise ClaspError(f"{topic}: K {K.tolist()} is not a pinhole matrix without skew", path)
        if max(first.binning_x, first.binning_y) > 1 or first.roi.width or first.roi.height:
            raise ClaspError(f"{topic}: binning and regions of interest are not supported", path)
        with located(path):
            intrinsics = CameraIntrinsics(
                int(first.width), int(first.height), K[0, 0], K[1, 1], K[0, 2], K[1, 2], depth_scale=DEPTH_SCALE
            )
        if not D.any():
            return intrinsics, None
        if first.distortion_model not in UNDISTORTABLE:
            raise ClaspError(
                f"{topic}: distortion model {first.distortion_model!r} with non-zero coefficients cannot be "
                f"undistorted (supported: {', '.join(UNDISTORTABLE)})",
                path,
            )
        return intrinsics, Undistort(K, D, (intrinsics.width, intrinsics.height))

    def _joint_samples(self, messages: list) -> tuple[list[str], list[JointSample]]:
        """Joint names (those of the first message, which every message must repeat) and the
        samples: positions (n,) and effort (n,) as tau_ext, or None where the bag has none."""
        topic, path = self.topics["joints"], self.path
        if not messages:
            if topic is not None:
                raise ClaspError(f"{topic}: no JointState message", path)
            return [], []
        names = list(messages[0].name)
        samples = []
        for msg in messages:
            t = stamp_ns(msg) * 1e-9
            if list(msg.name) != names:
                raise ClaspError(f"{topic}: joint names at t={t:.9f} s differ from the first message's {names}", path)
            positions = np.asarray(msg.position, dtype=np.float64)
            effort = np.asarray(msg.effort, dtype=np.float64)
            if len(positions) != len(names) or len(effort) not in (0, len(names)):
                raise ClaspError(f"{topic}: at t={t:.9f} s, {len(names)} names but {len(positions)} positions", path)
            samples.append(JointSample(t, positions, effort if len(effort) else None))
        if len({s.tau_ext is None for s in samples}) > 1:
            raise ClaspError(f"{topic}: some JointState messages carry efforts and some do not", path)
        return names, samples

    def _pair(self, tf: TfTree) -> list[_Frame]:
        """The frames: depth stamps paired with rgb (and mask) stamps, posed through tf."""
        o, path = self.options, self.path
        camera = frame_id(o.camera_frame) if o.camera_frame else None
        if camera is None:
            camera = frame_id(self._info_frame)
        if not camera:
            raise ClaspError("CameraInfo has no header.frame_id: give the camera frame with --camera-frame", path)
        tf_frames = {*tf.edges, *(e.parent for e in tf.edges.values())}
        for what, frame in (("camera", camera), ("world", o.world_frame and frame_id(o.world_frame))):
            if frame and frame not in tf_frames:
                known = ", ".join(sorted(tf_frames)) or "none"
                raise ClaspError(f"{what} frame {frame!r} is not in /tf or /tf_static (frames: {known})", path)
        world = frame_id(o.world_frame) if o.world_frame else tf.ancestors(camera)[-1]
        stamps = {role: np.asarray(self.streams[t].stamps) for role, t in self.topics.items() if t in self.streams}
        depth, seconds = stamps["depth"], stamps["depth"] * 1e-9
        matches = {}
        for role in ("rgb", "mask"):
            if role in stamps:
                matches[role] = dict(associate(seconds, stamps[role] * 1e-9, o.max_time_difference))
        frames, unposed = [], 0
        for i, stamp in enumerate(depth):
            if any(i not in m for m in matches.values()):
                continue
            T = tf.lookup(world, camera, int(stamp))
            if T is None:
                unposed += 1
                continue
            with located(path):
                check_camera_pose(T, f"T_{world}_{camera}")
            mask = int(stamps["mask"][matches["mask"][i]]) if "mask" in matches else None
            frames.append(_Frame(int(stamp), int(stamps["rgb"][matches["rgb"][i]]), mask, T))
        if not frames:
            raise ClaspError(
                f"no frame: {len(depth)} depth image(s) on {self.topics['depth']}, none with an rgb "
                f"{'and mask ' if 'mask' in matches else ''}image within {o.max_time_difference} s and a "
                f"tf transform {world} -> {camera} at its stamp",
                path,
            )
        skipped = len(depth) - len(frames)
        if skipped:
            warnings.warn(
                f"{path}: {skipped} of {len(depth)} depth images skipped ({unposed} without a tf transform "
                f"{world} -> {camera} at their stamp, the rest without a matching rgb or mask image)",
                stacklevel=3,
            )
        self.world_frame, self.camera_frame = world, camera
        return frames

    # ---- reading ---------------------------------------------------------------------------

    @property
    def T_world_camera(self) -> np.ndarray:
        """(4, 4) the first frame's camera pose (each frame carries its own)."""
        return self.meta.T_world_camera

    @property
    def urdf_file(self) -> Path | None:
        """The user's --urdf file (robot.sweep loads it, meshes beside it), or None."""
        return self.options.urdf_file

    def num_frames(self) -> int:
        """Number of frames (depth images with an rgb image, a mask if used, and a pose)."""
        return len(self._frames)

    __len__ = num_frames

    def frames(self) -> Iterator[RGBDFrame]:
        """Stream the frames in depth-stamp order, decoding one frame's images at a time."""
        roles = {self.topics[r]: r for r in ("depth", "rgb", "mask") if self.topics[r] is not None}
        wanted = {topic: {} for topic in roles}  # topic → {stamp: frame index}
        for index, frame in enumerate(self._frames):
            for topic, role in roles.items():
                wanted[topic][getattr(frame, role)] = index
        pending: dict[int, dict[str, np.ndarray]] = {}
        emitted = 0
        with open_bag(self.path) as reader, _bag_errors(self.path):
            for connection, _, raw in reader.messages([c for c in reader.connections if c.topic in roles]):
                msg = reader.deserialize(raw, connection.msgtype)
                index = wanted[connection.topic].get(stamp_ns(msg))
                if index is None or index < emitted:
                    continue
                pending.setdefault(index, {})[roles[connection.topic]] = self._image(connection.topic, msg)
                while len(pending.get(emitted, ())) == len(roles):
                    yield self._frame(emitted, pending.pop(emitted))
                    emitted += 1
        if emitted != len(self._frames):
            raise ClaspError(f"frame {emitted}'s images were not found on a second reading of the bag", self.path)

    def _frame(self, index: int, images: dict[str, np.ndarray]) -> RGBDFrame:
        frame = self._frames[index]
        return RGBDFrame(
            t=frame.depth * 1e-9,
            depth=images["depth"],
            intrinsics=self.intrinsics,
            T_world_camera=frame.T_world_camera.copy(),
            rgb=images["rgb"],
            mask=images.get("mask"),
            index=index,
        )

    def _image(self, topic: str, msg) -> np.ndarray:
        """A message of the depth, rgb or mask topic as the frame holds it: depth (H, W) float32
        metres (0 = no reading), rgb (H, W, 3) uint8 RGB, mask (H, W) uint16 labels; undistorted."""
        role = next(r for r in ("depth", "rgb", "mask") if self.topics[r] == topic)
        pixels, encoding = decode_image(msg, self.types[topic], topic, self.path)
        self._check_encoding(role, topic, encoding if self.types[topic] == IMAGE else msg.format)
        cam = self.intrinsics
        if pixels.shape[:2] != (cam.height, cam.width):
            h, w = pixels.shape[:2]
            raise ClaspError(
                f"{topic}: image is {w}x{h} but the camera ({self.topics['camera_info']}) is {cam.width}x{cam.height}"
                + (" (depth must be registered to the colour camera)" if role == "rgb" else ""),
                self.path,
            )
        if role == "depth":
            if pixels.dtype == np.uint16:
                image = (pixels / DEPTH_SCALE).astype(np.float32)
            else:
                image = np.where(np.isfinite(pixels) & (pixels > 0), pixels, 0).astype(np.float32)
            if not image.any():
                raise ClaspError(f"{topic}: no valid depth reading at t={stamp_ns(msg) * 1e-9:.9f} s", self.path)
        elif role == "rgb":
            image = np.repeat(pixels[:, :, None], 3, axis=2) if pixels.ndim == 2 else pixels
            image = cv2.cvtColor(image, _TO_RGB[encoding]) if encoding in _TO_RGB else image
            image = np.ascontiguousarray(image[:, :, :3])
        else:
            image = pixels.astype(np.uint16)
        return image if self._undistort is None else self._undistort(image, nearest=role != "rgb")

    def joints(self) -> Iterator[JointSample]:
        """The JointState samples, positions (n,) in meta.robot.joints order."""
        if not self.meta.has_joints:
            raise ClaspError("the bag's joint states are not used (no --urdf, or no JointState message)", self.path)
        yield from self._joints

    def groundtruth(self) -> list[dict] | None:
        """The --groundtruth folder's objects.json as LogReader.groundtruth() gives it, or None."""
        return self._groundtruth


def convert_bag(reader: BagReader, out: str | Path, force: bool = False, progress=lambda frames: frames) -> None:
    """Write the frames (with their poses), joint states and --groundtruth of ``reader`` as the
    version-1 log ``out``, atomically (io.atomic's rules; the bag and ground truth are inputs).
    A --urdf file or the bag's /robot_description is copied into the log as ``robot.urdf`` (one
    without meshes: the log would not hold them; ClaspError otherwise). ``progress`` wraps the frame iteration."""
    groundtruth = reader.options.groundtruth
    robot, urdf_text = reader.meta.robot, None
    if reader.urdf_file is not None or reader.urdf_text is not None:
        source = reader.urdf_file or f"{reader.path}:{ROBOT_DESCRIPTION}"
        urdf_text = reader.urdf_file.read_bytes() if reader.urdf_file is not None else reader.urdf_text.encode()
        if b"<mesh" in urdf_text:
            raise ClaspError(
                "clasp convert copies a URDF into the log only when it has no meshes: run on the bag "
                "itself, or copy the URDF and its meshes into the log and name it in meta.json's robot.urdf",
                source,
            )
        robot = RobotMeta(LOG_URDF, robot.joints, robot.contact_torque_threshold)
    inputs = (reader.path, groundtruth, reader.urdf_file)
    with LogWriter(out, reader.intrinsics, reader.T_world_camera, robot, inputs, force) as log:
        if urdf_text is not None:
            log.add_file(LOG_URDF, urdf_text)
        for frame in progress(reader.frames()):
            log.add_frame(frame, write_pose=True)
        if reader.meta.has_joints:
            for sample in reader.joints():
                log.add_joint_sample(sample)
        if groundtruth is not None:
            folder = Path(groundtruth)
            objects = load_json(folder / "objects.json")  # as _read_groundtruth checked it
            log.add_groundtruth(objects, {obj["mesh"]: folder / obj["mesh"] for obj in objects})
