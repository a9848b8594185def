"""ROS bags (rosbag2 sqlite3 and MCAP, ROS 1) written with rosbags' own writers from v1 logs, read
back through BagReader / open_log and the CLI, and compared with the v1 LogReader's view of the
same recording."""

import csv
import shlex
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from clitools import run_cli
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation, Slerp

from clasp_perception.io import LogReader, LogWriter, open_log
from clasp_perception.io.bag import BagOptions, BagReader
from clasp_perception.types import invert_transform, make_transform, matrix_to_quaternion

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "shallow_box_log"
BASE_NS = 1_700_000_000 * 10**9  # stamps as a real recording has them
QUANT = 100.0 * 101.0  # compressed_depth_image_transport's defaults: depth_quantization 100, depth_max 10
QUANT_B = 1.0 - QUANT / 10.0
# the camera's mount: world → base (static), base → camera_link (on /tf), camera_link → optical (static)
T_WORLD_BASE = make_transform(Rotation.from_euler("z", 0.3).as_matrix(), [0.1, -0.2, 0.0])
T_LINK_OPTICAL = make_transform(Rotation.from_euler("ZYX", [-90, 0, -90], degrees=True).as_matrix(), [0, 0.02, 0])
FORMATS = ["sqlite3", "mcap", "ros1"]
DEPTHS = ["16UC1", "32FC1", "compressed 16UC1", "compressed 32FC1"]


def _ns(t: float) -> int:
    return BASE_NS + round(t * 1e9)


class BagWriter:
    """Messages of one bag in rosbags' typestores (ROS 2 Humble, or ROS 1 Noetic + tf2_msgs)."""

    def __init__(self, path: Path, fmt: str):
        self.path, self.fmt, self.ros1 = path, fmt, fmt == "ros1"
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if self.ros1:
            tf = "geometry_msgs/TransformStamped[] transforms"
            self.store.register(get_types_from_msg(tf, "tf2_msgs/msg/TFMessage"))
        self.messages: list[tuple[int, str, str, object]] = []
        self.clock: int | None = None  # receive time of the messages added (None: their stamp)

    def msg(self, msgtype: str, **fields):
        kind = self.store.types[msgtype]
        if self.ros1:  # ROS 1 spells CameraInfo's arrays upper-case; its Header has a seq
            fields = {k.upper() if k in ("d", "k", "r", "p") else k: v for k, v in fields.items()}
            if msgtype == "std_msgs/msg/Header":
                fields["seq"] = 0
        return kind(**fields)

    def header(self, stamp_ns: int, frame: str):
        time = self.msg("builtin_interfaces/msg/Time", sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        return self.msg("std_msgs/msg/Header", stamp=time, frame_id=frame)

    def add(self, topic: str, msgtype: str, stamp_ns: int, **fields) -> None:
        received = stamp_ns if self.clock is None else self.clock
        self.messages.append((received, topic, msgtype, self.msg(msgtype, **fields)))

    def image(self, topic, stamp_ns, pixels: np.ndarray, encoding: str, frame="camera_optical") -> None:
        h, w = pixels.shape[:2]
        data = np.ascontiguousarray(pixels).view(np.uint8).reshape(-1)
        header = self.header(stamp_ns, frame)
        self.add(topic, "sensor_msgs/msg/Image", stamp_ns, header=header, height=h, width=w, encoding=encoding,
                 is_bigendian=0, step=len(data) // h, data=data)  # fmt: skip

    def compressed(self, topic, stamp_ns, data: bytes, fmt: str, frame="camera_optical") -> None:
        header = self.header(stamp_ns, frame)
        data = np.frombuffer(data, np.uint8)
        self.add(topic, "sensor_msgs/msg/CompressedImage", stamp_ns, header=header, format=fmt, data=data)

    def camera_info(self, topic: str, stamp_ns: int, cam, model: str = "", d=()) -> None:
        K = [cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1]
        P = [cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0]
        roi = self.msg("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        self.add(topic, "sensor_msgs/msg/CameraInfo", stamp_ns, header=self.header(stamp_ns, "camera_optical"),
                 height=cam.height, width=cam.width, distortion_model=model, d=np.array(d, float),
                 k=np.array(K, float), r=np.eye(3).reshape(-1), p=np.array(P, float), binning_x=0, binning_y=0,
                 roi=roi)  # fmt: skip

    def transform(self, stamp_ns: int, parent: str, child: str, T: np.ndarray):
        q = matrix_to_quaternion(T[:3, :3])
        return self.msg(
            "geometry_msgs/msg/TransformStamped",
            header=self.header(stamp_ns, parent),
            child_frame_id=child,
            transform=self.msg(
                "geometry_msgs/msg/Transform",
                translation=self.msg("geometry_msgs/msg/Vector3", x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                rotation=self.msg("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    def tf(self, topic: str, stamp_ns: int, *transforms) -> None:
        self.add(topic, "tf2_msgs/msg/TFMessage", stamp_ns, transforms=list(transforms))

    def write(self) -> Path:
        serialize = self.store.serialize_ros1 if self.ros1 else self.store.serialize_cdr
        if self.ros1:
            writer = Ros1Writer(self.path)
        else:
            plugin = StoragePlugin.MCAP if self.fmt == "mcap" else StoragePlugin.SQLITE3
            writer = Ros2Writer(self.path, version=9, storage_plugin=plugin)
        with writer:
            connections = {}
            for stamp, topic, name, msg in sorted(self.messages, key=lambda m: m[0]):
                if topic not in connections:
                    connections[topic] = writer.add_connection(topic, name, typestore=self.store)
                writer.write(connections[topic], stamp + 1000, serialize(msg, name))  # received 1 µs later
        return self.path


def _depth_message(bag: BagWriter, stamp: int, raw_mm: np.ndarray, depth: str) -> None:
    """The depth image (uint16 mm, 0 = none) as ``depth`` encodes it; 32FC1 marks no reading NaN."""
    metres = np.where(raw_mm > 0, raw_mm / 1000.0, np.nan).astype(np.float32)
    if depth == "16UC1":
        bag.image("/camera/depth/image_raw", stamp, raw_mm, "16UC1")
    elif depth == "32FC1":
        bag.image("/camera/depth/image_raw", stamp, metres, "32FC1")
    else:  # as compressed_depth_image_transport's encodeCompressedDepthImage writes it
        a, b = np.float32(QUANT), np.float32(QUANT_B)
        if depth == "compressed 16UC1":
            png, params, fmt = raw_mm, (0.0, 0.0), "16UC1; compressedDepth png"
        else:
            with np.errstate(invalid="ignore"):
                png = np.where(metres < 10, a / metres + b, 0).astype(np.uint16)  # NaN < 10 is False
            params, fmt = (a, b), "32FC1; compressedDepth png"
        header = struct.pack("<iff", 0, *params)
        bag.compressed(
            "/camera/depth/image_raw/compressedDepth", stamp, header + cv2.imencode(".png", png)[1].tobytes(), fmt
        )


def bag_from_log(log: Path, out: Path, fmt="sqlite3", depth="16UC1", *, rgb="rgb8", distortion=("plumb_bob", [0.0] * 5),
                 tf=True, tf_shift=0, camera_info=True, joints=True, masks=True, depth_stamps=None,
                 depth_encoding=None, robot_description=None) -> Path:  # fmt: skip
    """A bag of the v1 log ``log``: its frames (stamps BASE + t; each frame's pose on /tf through
    T_WORLD_BASE and T_LINK_OPTICAL, 50 ms either side of the frame; a second tf tree map → odom),
    CameraInfo per frame, masks, joint states with tau_ext as effort, and ``robot_description``
    (URDF text) on /robot_description if given. Keyword arguments break it for the error tests."""
    reader = LogReader(log)
    bag = BagWriter(out, fmt)
    cam = reader.intrinsics
    if tf:
        bag.tf("/tf_static", BASE_NS, bag.transform(BASE_NS, "world", "base", T_WORLD_BASE),
               bag.transform(BASE_NS, "camera_link", "camera_optical", T_LINK_OPTICAL),
               bag.transform(BASE_NS, "map", "odom", np.eye(4)))  # fmt: skip
    for i, frame in enumerate(reader.frames()):
        stamp = _ns(frame.t) if depth_stamps is None else depth_stamps[i]
        T_base_link = invert_transform(T_WORLD_BASE) @ frame.T_world_camera @ invert_transform(T_LINK_OPTICAL)
        if tf:
            for offset in (tf_shift - 50_000_000, tf_shift + 50_000_000):
                bag.tf("/tf", stamp + offset, bag.transform(stamp + offset, "base", "camera_link", T_base_link))
        raw_mm = np.round(frame.depth * cam.depth_scale).astype(np.uint16)
        bag.clock = _ns(frame.t)  # received in the log's order, whatever the stamp
        if depth_encoding is None:
            _depth_message(bag, stamp, raw_mm, depth)
        else:
            bag.image("/camera/depth/image_raw", stamp, raw_mm, depth_encoding)
        bag.clock = None
        if rgb == "rgb8":
            bag.image("/camera/color/image_raw", stamp, frame.rgb, "rgb8")
        elif rgb == "bgr8":
            bag.image("/camera/color/image_raw", stamp, cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR), "bgr8")
        else:
            png = cv2.imencode(".png", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))[1].tobytes()
            bag.compressed("/camera/color/image_raw/compressed", stamp, png, "rgb8; png compressed bgr8")
        if masks:
            bag.image("/camera/mask", stamp, frame.mask.astype(np.uint16), "mono16")
        if camera_info:
            bag.camera_info("/camera/depth/camera_info", stamp, cam, *distortion)
    if joints:
        names = reader.meta.robot.joints
        for s in reader.joints():
            bag.add("/joint_states", "sensor_msgs/msg/JointState", _ns(s.t), header=bag.header(_ns(s.t), ""),
                    name=names, position=s.positions, velocity=np.zeros(0), effort=s.tau_ext)  # fmt: skip
    if robot_description is not None:
        bag.add("/robot_description", "std_msgs/msg/String", BASE_NS, data=robot_description)
    return bag.write()


@pytest.fixture(scope="module")
def moving_log(tmp_path_factory) -> Path:
    """The example's frame three times, 0.1 s apart, from a camera that turns and moves."""
    example = LogReader(EXAMPLE)
    frame = next(example.frames())
    out = tmp_path_factory.mktemp("moving") / "log"
    with LogWriter(out, example.intrinsics, example.T_world_camera, example.meta.robot) as log:
        for k in range(3):
            turn = make_transform(Rotation.from_euler("z", 0.05 * k).as_matrix(), [0.01 * k, 0.0, 0.002 * k])
            frame.t, frame.T_world_camera = 0.1 * k, turn @ example.T_world_camera
            log.add_frame(frame, write_pose=True)
        for sample in list(example.joints())[:50]:
            log.add_joint_sample(sample)
    return out


@pytest.mark.parametrize("depth", DEPTHS)
@pytest.mark.parametrize("fmt", FORMATS)
def test_bag_frames_and_joints_equal_the_logs(moving_log, tmp_path, fmt, depth):
    path = bag_from_log(moving_log, tmp_path / ("rec.bag" if fmt == "ros1" else "rec"), fmt, depth)
    log = LogReader(moving_log)
    reader = open_log(path, BagOptions(mask_topic="/camera/mask", urdf="iiwa14"))
    assert isinstance(reader, BagReader) and len(reader) == len(log) == 3
    assert reader.intrinsics == log.intrinsics
    assert reader.meta.has_masks and reader.meta.has_joints and reader.meta.robot.joints == log.meta.robot.joints
    for ours, theirs in zip(reader.frames(), log.frames(), strict=True):
        assert ours.index == theirs.index and ours.t == pytest.approx(BASE_NS * 1e-9 + theirs.t, abs=1e-6)
        np.testing.assert_allclose(ours.T_world_camera, theirs.T_world_camera, atol=1e-6)
        np.testing.assert_array_equal(ours.rgb, theirs.rgb)
        np.testing.assert_array_equal(ours.mask, theirs.mask)
        assert ours.depth.dtype == np.float32
        np.testing.assert_array_equal(ours.depth > 0, theirs.depth > 0)
        if depth == "compressed 32FC1":  # one inverse-depth step: d² / a metres at depth d
            tolerance = theirs.depth.astype(np.float64) ** 2 / QUANT + 1e-6
            assert np.all(np.abs(ours.depth - theirs.depth) <= tolerance)
        else:
            np.testing.assert_array_equal(ours.depth, theirs.depth)
    ours, theirs = list(reader.joints()), list(log.joints())
    assert len(ours) == len(theirs) == 50
    for a, b in zip(ours, theirs):
        assert a.t == pytest.approx(BASE_NS * 1e-9 + b.t, abs=1e-6)
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.tau_ext, b.tau_ext)


@pytest.mark.parametrize("rgb", ["bgr8", "png"])
def test_bgr8_and_png_colour_images_read_as_rgb(moving_log, tmp_path, rgb):
    reader = BagReader(bag_from_log(moving_log, tmp_path / "rec", rgb=rgb, masks=False, joints=False))
    assert not reader.meta.has_masks and not reader.meta.has_joints and reader.meta.robot is None
    for ours, theirs in zip(reader.frames(), LogReader(moving_log).frames(), strict=True):
        np.testing.assert_array_equal(ours.rgb, theirs.rgb)
        assert ours.mask is None


def test_tf_is_interpolated_by_slerp_between_the_bracketing_transforms(tmp_path):
    """A camera frame between two /tf transforms 0.2 s apart gets scipy's slerp and a linear
    translation at its stamp (30 % of the way)."""
    example = LogReader(EXAMPLE)
    frame = next(example.frames())
    T0 = example.T_world_camera
    T1 = make_transform(Rotation.from_euler("xz", [0.4, -0.7]).as_matrix() @ T0[:3, :3], T0[:3, 3] + [0.2, -0.1, 0.05])
    bag = BagWriter(tmp_path / "rec", "mcap")
    t0, t1, t = _ns(0.0), _ns(0.2), _ns(0.06)
    bag.tf("/tf", t0, bag.transform(t0, "world", "camera_optical", T0))
    bag.tf("/tf", t1, bag.transform(t1, "world", "camera_optical", T1))
    bag.image("/depth", t, np.round(frame.depth * 1000).astype(np.uint16), "16UC1")
    bag.image("/rgb", t, frame.rgb, "rgb8")
    bag.camera_info("/camera_info", t, example.intrinsics)  # no distortion: an empty D
    posed = next(BagReader(bag.write()).frames()).T_world_camera
    slerp = Slerp([0.0, 0.2], Rotation.from_matrix([T0[:3, :3], T1[:3, :3]]))
    np.testing.assert_allclose(posed[:3, :3], slerp([0.06]).as_matrix()[0], atol=1e-9)
    np.testing.assert_allclose(posed[:3, 3], 0.7 * T0[:3, 3] + 0.3 * T1[:3, 3], atol=1e-9)


def test_plumb_bob_distortion_is_undistorted_as_opencv_does(moving_log, tmp_path):
    D = [0.05, -0.02, 0.001, 0.0005, 0.0]
    reader = BagReader(bag_from_log(moving_log, tmp_path / "rec", distortion=("plumb_bob", D), joints=False))
    frame, theirs = next(reader.frames()), next(LogReader(moving_log).frames())
    cam = theirs.intrinsics
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]])
    expected = cv2.undistort(theirs.rgb, K, np.array(D))
    assert np.mean(np.abs(frame.rgb.astype(int) - expected.astype(int))) < 1.0  # same model, other resampling
    assert not np.array_equal(frame.rgb, theirs.rgb)


def _cli_bag(tmp_path, **broken) -> Path:
    return bag_from_log(EXAMPLE, tmp_path / "rec.bag", "ros1", joints=False, **broken)


@pytest.mark.parametrize(
    "broken, flags, message",
    [
        ({"depth_encoding": "rgb8"}, [], "no depth image topic"),
        (
            {"depth_encoding": "16SC1"},
            ["--depth-topic", "/camera/depth/image_raw"],
            "encoding '16SC1' is not supported",
        ),
        ({"camera_info": False}, [], "no sensor_msgs/msg/CameraInfo topic"),
        ({"tf": False}, [], "camera frame 'camera_optical' is not in /tf or /tf_static"),
        ({}, ["--world-frame", "map"], "no tf path from 'map' to 'camera_optical'"),
        ({"distortion": ("equidistant", [0.1, 0, 0, 0])}, [], "distortion model 'equidistant'"),
        ({"tf_shift": 10**9}, [], "no frame"),  # no tf transform at its stamp: tf2 does not extrapolate
    ],
)
def test_bad_bags_get_one_line_and_exit_2(tmp_path, capfd, broken, flags, message):
    path = _cli_bag(tmp_path, **broken)
    code, _, err = run_cli(["convert", path, "--out", tmp_path / "log", "-q", *flags], capfd)
    assert code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert not (tmp_path / "log").exists()


def test_stamps_going_backwards_and_truncated_bags_are_refused(tmp_path, capfd, moving_log):
    stamps = [_ns(0.2), _ns(0.1), _ns(0.0)]
    path = bag_from_log(moving_log, tmp_path / "back.bag", "ros1", joints=False, tf=False, depth_stamps=stamps)
    code, _, err = run_cli(["log", "info", path], capfd)
    assert code == 2 and "/camera/depth/image_raw: header stamp" in err and "goes backwards" in err, err
    for fmt, name, suffix in (("ros1", "rec.bag", ".bag"), ("mcap", "rec", ".mcap"), ("sqlite3", "rec", ".db3")):
        (tmp_path / fmt).mkdir()
        whole = bag_from_log(moving_log, tmp_path / fmt / name, fmt, joints=False)
        file = whole if fmt == "ros1" else next(whole.glob(f"*{suffix}"))
        cut = tmp_path / f"cut{file.suffix}"
        cut.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
        code, _, err = run_cli(["convert", cut, "--out", tmp_path / "log", "-q"], capfd)
        assert code == 2 and str(cut) in err and err.count("\n") == 1 and "Traceback" not in err, (fmt, err)


def test_log_info_lists_topics_and_what_it_would_use(tmp_path, capfd):
    path = bag_from_log(EXAMPLE, tmp_path / "rec", "mcap")
    code, out, err = run_cli(["log", "info", path, "--mask-topic", "/camera/mask", "--urdf", "iiwa14"], capfd)
    assert code == 0, err
    assert "/joint_states" in out and "sensor_msgs/msg/JointState" in out and "913" in out and "100.00 Hz" in out
    assert "depth        /camera/depth/image_raw" in out and "mask         /camera/mask" in out
    assert "world -> camera_optical" in out and "iiwa14" in out and "1 frames" in out


def test_bag_flags_on_a_log_that_is_no_bag_are_refused(tmp_path, capfd):
    code, _, err = run_cli(["perceive", EXAMPLE, "--out", tmp_path / "out", "--depth-topic", "/d", "-q"], capfd)
    assert code == 2 and "--depth-topic: for ROS bags only" in err, err


def _metrics(folder: Path) -> list[dict]:
    with open(folder / "metrics.csv") as f:
        return list(csv.DictReader(f))


def assert_same_metrics(a: Path, b: Path) -> None:
    ours, theirs = _metrics(a), _metrics(b)
    assert len(ours) == len(theirs) > 2
    for x, y in zip(ours, theirs):
        assert {k: x[k] for k in ("method", "observation", "particle", "accepted")} == {
            k: y[k] for k in ("method", "observation", "particle", "accepted")
        }
        assert float(x["chamfer_m"]) == pytest.approx(float(y["chamfer_m"]), abs=2e-6)


def readme_bag_commands() -> list[list[str]]:
    """The `clasp` command lines of README's "From a ROS bag" section, as argument lists."""
    section = (REPO / "README.md").read_text().split("### From a ROS bag", 1)[1].split("\n#", 1)[0]
    block = section.split("```bash\n", 1)[1].split("```", 1)[0]
    return [shlex.split(line.split("#", 1)[0])[1:] for line in block.splitlines() if line.startswith("clasp ")]


@pytest.mark.slow
def test_readmes_bag_commands_give_the_logs_metrics(tmp_path, capfd):
    """README's "From a ROS bag" commands on a bag of the example log: `clasp run` on the bag and on
    its `clasp convert`ed log give the metrics.csv of `clasp run` on the example log itself."""
    fast = ["--particles", "2", "--bf16", "-q", "--method", "rejection"]
    bag = bag_from_log(EXAMPLE, tmp_path / "rec", "sqlite3", "compressed 16UC1")
    code, _, err = run_cli(["run", EXAMPLE, "--out", tmp_path / "ref", *fast], capfd)
    assert code == 0, err

    def where(token: str) -> str:
        if token == "rec":
            return str(bag)
        return str(
            REPO / token if token.startswith("examples/") else tmp_path / token if token.startswith("out/") else token
        )

    commands = readme_bag_commands()
    assert [c[0] for c in commands] == ["log", "run", "convert", "run"]
    for command in commands:
        code, out, err = run_cli([where(t) for t in command] + (fast if command[0] == "run" else []), capfd)
        assert code == 0, (command, err)
        if command[0] == "log":
            assert "1 frames" in out and "913" in out
        if command[0] == "convert":
            assert "1 frames, 913 joint states" in out
    assert_same_metrics(tmp_path / "out" / "rec_run", tmp_path / "ref")
    assert_same_metrics(tmp_path / "out" / "rec_log_run", tmp_path / "ref")


def test_perceive_on_a_bag_gives_the_logs_grids(tmp_path, capfd):
    bag = bag_from_log(EXAMPLE, tmp_path / "rec", "mcap", "32FC1", joints=False)
    for log, flags, out in ((EXAMPLE, [], "log"), (bag, ["--mask-topic", "/camera/mask"], "bag")):
        code, _, err = run_cli(["perceive", log, "--out", tmp_path / out, "-q", *flags], capfd)
        assert code == 0, err
    ours, theirs = (np.load(tmp_path / out / "objects" / "obj_1.npz") for out in ("bag", "log"))
    for key in ("known_occupied", "known_free", "T_world_grid", "points_world"):
        np.testing.assert_allclose(ours[key], theirs[key], atol=1e-6, err_msg=key)


IIWA_URDF = REPO / "clasp_perception" / "robot" / "assets" / "iiwa14" / "iiwa14.urdf"


def test_a_urdf_file_drives_run_as_the_named_robot_and_convert_copies_it(tmp_path, capfd):
    """--urdf FILE (the user's own URDF, here a copy of the shipped iiwa14's under another name)
    gives the same metrics as the shipped robot's name, and clasp convert copies it into the log."""
    bag = bag_from_log(EXAMPLE, tmp_path / "rec.bag", "ros1")
    urdf = tmp_path / "robots" / "my_arm.urdf"
    urdf.parent.mkdir()
    urdf.write_bytes(IIWA_URDF.read_bytes())
    truth = ["--groundtruth", EXAMPLE / "groundtruth", "--mask-topic", "/camera/mask"]
    fast = ["--particles", 2, "--bf16", "-q", "--method", "rejection"]
    for name, robot in (("named", "iiwa14"), ("file", urdf)):
        code, _, err = run_cli(["run", bag, "--out", tmp_path / name, "--urdf", robot, *truth, *fast], capfd)
        assert code == 0, err
    assert (tmp_path / "file" / "metrics.csv").read_text() == (tmp_path / "named" / "metrics.csv").read_text()
    code, _, err = run_cli(["convert", bag, "--out", tmp_path / "log", "--urdf", urdf, *truth, "-q"], capfd)
    assert code == 0, err
    log = LogReader(tmp_path / "log")
    assert log.meta.robot.urdf == "robot.urdf"
    assert (tmp_path / "log" / "robot.urdf").read_bytes() == urdf.read_bytes()


def test_the_bags_robot_description_is_the_robot_without_urdf_and_convert_copies_it(tmp_path, capfd):
    """No --urdf: the URDF published on /robot_description drives the run (the same metrics as
    --urdf with the shipped robot it holds), and clasp convert writes it into the log."""
    bag = bag_from_log(EXAMPLE, tmp_path / "rec.bag", "ros1", robot_description=IIWA_URDF.read_text())
    truth = ["--groundtruth", EXAMPLE / "groundtruth", "--mask-topic", "/camera/mask"]
    fast = ["--particles", 2, "--bf16", "-q", "--method", "rejection"]
    for name, robot in (("named", ["--urdf", "iiwa14"]), ("described", [])):
        code, _, err = run_cli(["run", bag, "--out", tmp_path / name, *robot, *truth, *fast], capfd)
        assert code == 0, err
    assert (tmp_path / "described" / "metrics.csv").read_text() == (tmp_path / "named" / "metrics.csv").read_text()
    code, _, err = run_cli(["convert", bag, "--out", tmp_path / "log", *truth, "-q"], capfd)
    assert code == 0, err
    assert (tmp_path / "log" / "robot.urdf").read_text() == IIWA_URDF.read_text()


def test_a_missing_or_meshed_urdf_file_is_refused_with_one_line(tmp_path, capfd):
    bag = bag_from_log(EXAMPLE, tmp_path / "rec.bag", "ros1")
    code, _, err = run_cli(["convert", bag, "--out", tmp_path / "log", "--urdf", "robots/arm.urdf"], capfd)
    assert code == 2 and "URDF file not found" in err and "arm.urdf" in err and err.count("\n") == 1, err
    meshed = tmp_path / "meshed.urdf"
    meshed.write_text(IIWA_URDF.read_text().replace("<collision>", '<collision><!-- <mesh filename="a.stl"/> -->', 1))
    code, _, err = run_cli(
        ["convert", bag, "--out", tmp_path / "log", "--urdf", meshed, "--mask-topic", "/camera/mask"], capfd
    )
    assert code == 2 and "has no meshes" in err and err.count("\n") == 1, err
    assert not (tmp_path / "log").exists()


def test_run_on_a_single_file_bag_with_a_robot(tmp_path, capfd):
    """A ROS 1 .bag file (no folder to search for meshes) with a shipped robot: the same metrics
    as the source log."""
    bag = bag_from_log(EXAMPLE, tmp_path / "rec.bag", "ros1")
    fast = ["--particles", 2, "--bf16", "-q", "--method", "rejection"]
    bag_flags = ["--mask-topic", "/camera/mask", "--urdf", "iiwa14", "--groundtruth", EXAMPLE / "groundtruth"]
    code, _, err = run_cli(["run", bag, "--out", tmp_path / "out", *bag_flags, *fast], capfd)
    assert code == 0, err
    code, _, err = run_cli(["run", EXAMPLE, "--out", tmp_path / "ref", *fast], capfd)
    assert code == 0, err
    assert_same_metrics(tmp_path / "out", tmp_path / "ref")
