"""ROS messages as the bag reader takes them, without ROS: header stamps, sensor_msgs/Image and
CompressedImage pixels (:func:`decode_image`), the undistortion of a CameraInfo's camera and the tf
tree of /tf and /tf_static (:class:`TfTree`). Stamps are integer nanoseconds; transforms (4, 4).
"""

from __future__ import annotations

import math
import struct
import warnings
from pathlib import Path

import cv2
import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.files import located
from clasp_perception.types import invert_transform, make_transform, matrix_to_quaternion, quaternion_to_matrix

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = ("/tf", "/tf_static")
STRING = "std_msgs/msg/String"
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
REP118_DEPTH = ("16UC1", "32FC1")
"""Encodings that make an Image topic a depth topic when topics are chosen by type (REP 118's;
mono16 depth must be named with --depth-topic, as mono16 is also a mask encoding)."""
COLOUR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
LABEL_ENCODINGS = ("mono16", "16UC1", "mono8", "8UC1")
_PIXEL = {  # encoding → (numpy dtype, channels)
    "16UC1": ("u2", 1),
    "mono16": ("u2", 1),
    "32FC1": ("f4", 1),
    "mono8": ("u1", 1),
    "8UC1": ("u1", 1),
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
}
GAP_FACTOR = 5.0
"""A step between consecutive stamps longer than this many median steps is reported as a gap."""


def stamp_ns(msg) -> int:
    """A message's header stamp in nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def message_field(msg, name: str):
    """A field spelt lower-case in ROS 2 and upper-case in ROS 1 (CameraInfo's d, k)."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def frame_id(name: str) -> str:
    """A tf frame id as tf2 spells it: ROS 1 ids may start with '/', tf2's never do."""
    return name.lstrip("/")


def _transform(translation, rotation) -> np.ndarray:
    R = quaternion_to_matrix(rotation.x, rotation.y, rotation.z, rotation.w)
    return make_transform(R, [translation.x, translation.y, translation.z])


def _slerp(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """The transform a fraction ``alpha`` of the way from T0 to T1 (4, 4): translation linear,
    rotation by spherical linear interpolation."""
    q0, q1 = matrix_to_quaternion(T0[:3, :3]), matrix_to_quaternion(T1[:3, :3])
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    theta = math.acos(min(dot, 1.0))
    if theta < 1e-9:
        q = q0
    else:
        q = (math.sin((1 - alpha) * theta) * q0 + math.sin(alpha * theta) * q1) / math.sin(theta)
    return make_transform(quaternion_to_matrix(*(q / np.linalg.norm(q))), (1 - alpha) * T0[:3, 3] + alpha * T1[:3, 3])


class _Edge:
    """The transforms T_parent_child of one tf edge: one static, or stamped ones in time order."""

    def __init__(self, parent: str, static: bool):
        self.parent, self.static = parent, static
        self.stamps: list[int] = []
        self.transforms: list[np.ndarray] = []

    def at(self, t_ns: int) -> np.ndarray | None:
        """T_parent_child (4, 4) at ``t_ns``, interpolated between the bracketing transforms; None
        outside their time span (tf2 does not extrapolate)."""
        if self.static:
            return self.transforms[-1]
        k = int(np.searchsorted(self.stamps, t_ns, side="right"))
        if k and self.stamps[k - 1] == t_ns:
            return self.transforms[k - 1]
        if k == 0 or k == len(self.stamps):
            return None
        s0, s1 = self.stamps[k - 1], self.stamps[k]
        return _slerp(self.transforms[k - 1], self.transforms[k], (t_ns - s0) / (s1 - s0))


class TfTree:
    """The tf tree of a bag's /tf and /tf_static messages."""

    def __init__(self, path: Path):
        self.path = path
        self.edges: dict[str, _Edge] = {}  # by child frame

    def add(self, topic: str, msg) -> None:
        static = topic == "/tf_static"
        for ts in msg.transforms:
            parent, child = frame_id(ts.header.frame_id), frame_id(ts.child_frame_id)
            edge = self.edges.setdefault(child, _Edge(parent, static))
            if edge.parent != parent:
                raise ClaspError(f"{topic}: frame {child!r} has two parents, {edge.parent!r} and {parent!r}", self.path)
            with located(self.path):
                T = _transform(ts.transform.translation, ts.transform.rotation)
            stamp = stamp_ns(ts)
            if not edge.static and edge.stamps and stamp < edge.stamps[-1]:
                raise ClaspError(
                    f"{topic}: header stamp {stamp * 1e-9:.9f} s of {parent} -> {child} goes backwards "
                    f"(previous {edge.stamps[-1] * 1e-9:.9f} s)",
                    self.path,
                )
            edge.stamps.append(stamp)
            edge.transforms.append(T)

    def ancestors(self, frame: str) -> list[str]:
        """``frame`` and its parents up to the root of its tree."""
        chain = [frame]
        while chain[-1] in self.edges:
            chain.append(self.edges[chain[-1]].parent)
            if len(chain) > len(self.edges) + 1:
                raise ClaspError(f"the tf tree has a cycle through {frame!r}", self.path)
        return chain

    def lookup(self, target: str, source: str, t_ns: int) -> np.ndarray | None:
        """T_target_source (4, 4) at ``t_ns`` chained through the tree; None where an edge has no
        transform at that time. ClaspError if no path joins the frames."""
        up_source, up_target = self.ancestors(source), self.ancestors(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            known = ", ".join(sorted({*self.edges, *(e.parent for e in self.edges.values())})) or "none"
            raise ClaspError(
                f"no tf path from {target!r} to {source!r} (frames in /tf, /tf_static: {known})", self.path
            )

        def to_common(chain: list[str]) -> np.ndarray | None:
            T = np.eye(4)
            for frame in chain[: chain.index(common)]:
                T_parent_frame = self.edges[frame].at(t_ns)
                if T_parent_frame is None:
                    return None
                T = T_parent_frame @ T
            return T

        T_common_source, T_common_target = to_common(up_source), to_common(up_target)
        if T_common_source is None or T_common_target is None:
            return None
        return invert_transform(T_common_target) @ T_common_source


class ImageStream:
    """One image topic's header stamps (ns, bag order) and its first message's encoding."""

    def __init__(self, topic: str, msgtype: str):
        self.topic, self.msgtype = topic, msgtype
        self.stamps: list[int] = []
        self.encoding: str | None = None

    def peek(self, msg) -> None:
        """Take the encoding (Image) or format (CompressedImage) of a message of the topic."""
        self.encoding = msg.encoding if self.msgtype == IMAGE else msg.format

    def add(self, msg, path: Path) -> None:
        check_stamp(self.topic, self.stamps, stamp_ns(msg), path, repeat=False)
        self.stamps.append(stamp_ns(msg))

    @property
    def kind(self) -> str:
        """ "depth", "colour" or "other", from the encoding (or CompressedImage format)."""
        if self.msgtype == COMPRESSED:
            return "depth" if "compresseddepth" in (self.encoding or "").lower() else "colour"
        return "depth" if self.encoding in REP118_DEPTH else "colour" if self.encoding in COLOUR_ENCODINGS else "other"


def check_stamp(topic: str, stamps: list[int], stamp: int, path: Path, repeat: bool = True) -> None:
    """Refuse a header stamp (ns) of 0, one earlier than the topic's previous one and, unless
    ``repeat``, one equal to it."""
    if stamp == 0:
        raise ClaspError(f"{topic}: message without a header stamp (0): it cannot be timed", path)
    if stamps and (stamp < stamps[-1] or (stamp == stamps[-1] and not repeat)):
        went = "goes backwards" if stamp < stamps[-1] else "repeats"
        raise ClaspError(
            f"{topic}: header stamp {stamp * 1e-9:.9f} s {went} (previous {stamps[-1] * 1e-9:.9f} s)", path
        )


def warn_gaps(topic: str, stamps: list[int], path: Path) -> None:
    """Warn (for the caller's caller) of steps longer than GAP_FACTOR median steps in a topic's
    stamps (ns)."""
    steps = np.diff(np.asarray(stamps, dtype=np.int64)) * 1e-9
    if len(steps) < 2:
        return
    median = float(np.median(steps))
    gaps = steps > GAP_FACTOR * median
    if median > 0 and gaps.any():
        warnings.warn(
            f"{path}: {topic}: {int(gaps.sum())} gap(s) in the header stamps, the longest {steps.max():.3f} s "
            f"(median step {median:.3f} s)",
            stacklevel=3,
        )


def decode_image(msg, msgtype: str, topic: str, path: Path) -> tuple[np.ndarray, str]:
    """Pixels of an Image or CompressedImage message as stored: (H, W) or (H, W, C) array (uint8,
    uint16, or float32 metres for a 32FC1 compressedDepth image) and its encoding."""
    if msgtype == IMAGE:
        encoding = msg.encoding
        if encoding not in _PIXEL:
            raise ClaspError(f"{topic}: image encoding {encoding!r} is not supported ({', '.join(_PIXEL)})", path)
        kind, channels = _PIXEL[encoding]
        dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
        h, w, step, data = int(msg.height), int(msg.width), int(msg.step), np.asarray(msg.data, dtype=np.uint8)
        row = w * channels * dtype.itemsize
        if h < 1 or w < 1 or step < row or len(data) < step * h:
            raise ClaspError(f"{topic}: {w}x{h} {encoding} image holds {len(data)} bytes (step {step})", path)
        pixels = data[: step * h].reshape(h, step)[:, :row].copy().view(dtype).reshape(h, w, channels)
        pixels = pixels.astype(dtype.newbyteorder("="))
        return (pixels[:, :, 0] if channels == 1 else pixels), encoding
    fmt = msg.format
    data = np.asarray(msg.data, dtype=np.uint8)
    if "compresseddepth" in fmt.lower():
        encoding = fmt.split(";")[0].strip()
        if "rvl" in fmt.lower():
            raise ClaspError(f"{topic}: compressedDepth format {fmt!r}: only png is supported, not rvl", path)
        if encoding not in ("16UC1", "32FC1") or len(data) <= 12:
            raise ClaspError(f"{topic}: compressedDepth format {fmt!r} is not supported (16UC1 or 32FC1 png)", path)
        # compressed_depth_image_transport's ConfigHeader: int32 format, float32 depthParam[2]
        _, quant_a, quant_b = struct.unpack("<iff", data[:12].tobytes())
        raw = cv2.imdecode(data[12:], cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise ClaspError(f"{topic}: compressedDepth data is not a 16-bit single-channel PNG", path)
        if encoding == "16UC1":
            return raw, encoding
        # 32FC1 is stored as quantised inverse depth: depth = a / (value - b), 0 = no reading
        # (decodeCompressedDepthImage in compressed_depth_image_transport/src/codec.cpp)
        valid = raw > 0
        depth = np.zeros(raw.shape, np.float32)
        depth[valid] = np.float32(quant_a) / (raw[valid].astype(np.float32) - np.float32(quant_b))
        return depth, encoding
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ClaspError(f"{topic}: compressed image (format {fmt!r}) cannot be decoded", path)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB if image.shape[2] == 3 else cv2.COLOR_BGRA2RGB)
        return image, "rgb8"
    return image, "mono16" if image.dtype == np.uint16 else "mono8"


class Undistort:
    """Remaps images of a CameraInfo's distorted camera onto the pinhole camera of its K."""

    def __init__(self, K: np.ndarray, D: np.ndarray, size: tuple[int, int]):
        self.maps = cv2.initUndistortRectifyMap(K, D, None, K, size, cv2.CV_32FC1)

    def __call__(self, image: np.ndarray, nearest: bool) -> np.ndarray:
        interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, *self.maps, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
