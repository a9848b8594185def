"""Log format v1: writer → reader round trip, every bad-input case, lazy streaming, pose sources."""

import itertools
import json
import re
from pathlib import Path

import logfixtures
import numpy as np
import pytest
from logfixtures import BAD_LOG_CASES, INTRINSICS, JOINTS, ROBOT, T_WORLD_CAMERA

from clasp_perception.errors import ClaspError
from clasp_perception.io import LogReader, LogWriter, open_log
from clasp_perception.types import JointSample, make_transform, quaternion_to_matrix


def test_round_trip_is_exact_up_to_depth_quantisation(tmp_path):
    log = logfixtures.write_valid_log(tmp_path / "log", n_frames=3, with_groundtruth=True)
    reader = open_log(log)
    assert isinstance(reader, LogReader)
    assert reader.intrinsics == INTRINSICS
    assert isinstance(reader.intrinsics.width, int)
    np.testing.assert_array_equal(reader.T_world_camera, T_WORLD_CAMERA)
    meta = reader.meta
    assert meta.robot == ROBOT
    assert (meta.has_masks, meta.has_poses, meta.has_joints, meta.has_groundtruth) == (True, False, True, True)
    assert len(reader) == reader.num_frames() == 3

    frames = list(reader.frames())
    assert [f.index for f in frames] == [0, 1, 2]
    for frame in frames:
        expected = logfixtures.synthetic_frame(frame.index)
        assert frame.t == expected.t
        assert frame.depth.dtype == np.float32 and frame.depth.shape == (48, 64)
        np.testing.assert_allclose(frame.depth, expected.depth, atol=0.5 / INTRINSICS.depth_scale + 1e-6, rtol=0)
        assert frame.depth[0, 0] == 0.0
        assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (48, 64, 3)
        np.testing.assert_array_equal(frame.rgb, expected.rgb)
        assert frame.mask.dtype == np.uint16
        np.testing.assert_array_equal(frame.mask, expected.mask)
        np.testing.assert_array_equal(frame.T_world_camera, T_WORLD_CAMERA)
        assert frame.intrinsics == INTRINSICS

    samples = list(reader.joints())
    expected_samples = logfixtures.synthetic_joint_samples(6)
    assert len(samples) == 6
    for got, want in zip(samples, expected_samples):
        assert got.t == want.t and got.contact == want.contact
        np.testing.assert_array_equal(got.positions, want.positions)
        np.testing.assert_array_equal(got.tau_ext, want.tau_ext)

    (obj,) = reader.groundtruth()
    assert obj["mesh"].is_absolute() and obj["mesh"].read_bytes() == logfixtures.CUBE_OBJ
    assert (obj["id"], obj["name"], obj["class"]) == (1, "box", "box")
    np.testing.assert_array_equal(obj["T_world_object"], make_transform(np.eye(3), [0, 0, 0.05]))
    np.testing.assert_array_equal(obj["scale"], [0.1, 0.1, 0.1])


def test_log_without_masks_joints_or_groundtruth(tmp_path):
    reader = LogReader(logfixtures.write_valid_log(tmp_path / "log", with_masks=False, with_joints=False))
    assert reader.meta.robot is None
    assert not (reader.meta.has_masks or reader.meta.has_joints or reader.meta.has_groundtruth)
    assert all(f.mask is None for f in reader.frames())
    assert reader.groundtruth() is None
    with pytest.raises(ClaspError, match="no joints.csv"):
        list(reader.joints())


def test_empty_log_round_trips(tmp_path):
    with LogWriter(tmp_path / "log", INTRINSICS, T_WORLD_CAMERA):
        pass
    reader = LogReader(tmp_path / "log")
    assert len(reader) == 0 and list(reader.frames()) == []


@pytest.mark.parametrize("case_id, mutate, expected", BAD_LOG_CASES, ids=[c[0] for c in BAD_LOG_CASES])
def test_bad_log_is_refused_naming_the_file(tmp_path, case_id, mutate, expected):
    log = logfixtures.write_valid_log(tmp_path / "log")
    mutate(log)
    with pytest.raises(ClaspError) as info:
        list(open_log(log).frames())
    message = str(info.value)
    assert expected in message
    assert str(log) in message and "\n" not in message
    assert info.value.path is not None and info.value.path.name in message


def test_bad_input_in_a_later_frame_does_not_stop_earlier_ones(tmp_path):
    log = logfixtures.write_valid_log(tmp_path / "log", n_frames=4)
    (log / "depth/000002.png").write_bytes(b"garbage")
    for name in ("rgb", "depth", "masks"):
        (log / name / "000003.png").unlink()
    reader = LogReader(log)
    assert len(reader) == 4  # counted without touching an image
    frames = reader.frames()
    assert [f.index for f in itertools.islice(frames, 2)] == [0, 1]
    with pytest.raises(ClaspError, match="000002.png: not a PNG"):
        next(frames)


def test_bad_csv_line_is_reached_lazily(tmp_path):
    log = logfixtures.write_valid_log(tmp_path / "log", n_frames=3)
    with open(log / "frames.csv", "a") as f:
        f.write("not,a,valid,line,at,all\n")
    frames = LogReader(log).frames()
    assert len(list(itertools.islice(frames, 3))) == 3
    with pytest.raises(ClaspError, match=r"frames.csv:5: expected 4 columns"):
        next(frames)


def _calibration(log: Path, mode: str, T: np.ndarray, **fields) -> None:
    pose = "T_world_camera" if mode == "eye_to_hand" else "T_gripper_camera"
    calib = {"format": "clasp-calibration", "version": 1, "mode": mode, pose: T.tolist(), **fields}
    (log / "calibration.json").write_text(json.dumps(calib))


T_CALIBRATED = make_transform(quaternion_to_matrix(0.0, 0.0, np.sin(0.3), np.cos(0.3)), [0.1, -0.2, 0.9])


def test_eye_to_hand_calibration_overrides_meta(tmp_path):
    log = logfixtures.write_valid_log(tmp_path / "log")
    _calibration(log, "eye_to_hand", T_CALIBRATED)
    reader = LogReader(log)
    np.testing.assert_array_equal(reader.T_world_camera, T_CALIBRATED)
    assert reader.meta.eye_in_hand is None
    for frame in reader.frames():
        np.testing.assert_array_equal(frame.T_world_camera, T_CALIBRATED)


@pytest.mark.parametrize(
    "fields, with_joints, expected",
    [
        ({}, True, "calibration.json: eye_in_hand calibration needs gripper_link, the URDF link the camera rides on"),
        ({"gripper_link": 7}, True, "needs gripper_link, the URDF link the camera rides on, got 7"),
        (
            {"gripper_link": "panda_hand"},
            False,
            "calibration.json: eye_in_hand calibration: the camera rides on link 'panda_hand', and placing it needs "
            "the robot's joint states, but the log has no joints.csv",
        ),
    ],
)
def test_an_eye_in_hand_calibration_that_cannot_be_applied_is_refused(tmp_path, fields, with_joints, expected):
    log = logfixtures.write_valid_log(tmp_path / "log", with_joints=with_joints)
    _calibration(log, "eye_in_hand", T_CALIBRATED, **fields)
    with pytest.raises(ClaspError, match=re.escape(expected)):
        LogReader(log)


def test_per_frame_poses_override_calibration_and_meta(tmp_path):
    poses = [
        make_transform(quaternion_to_matrix(np.sin(a), 0.0, 0.0, np.cos(a)), [a, 0.5, 1.0]) for a in (0.1, 0.2, 2.0)
    ]
    for mode in ("eye_to_hand", "eye_in_hand"):
        log = tmp_path / mode
        with LogWriter(log, INTRINSICS, T_WORLD_CAMERA) as writer:
            for i, T in enumerate(poses):
                frame = logfixtures.synthetic_frame(i)
                frame.T_world_camera = T
                writer.add_frame(frame, write_pose=True)
        # eye-in-hand: the pose columns win, and no robot model is loaded (this log has none)
        _calibration(log, mode, T_CALIBRATED, gripper_link="panda_hand")
        reader = LogReader(log)
        assert reader.meta.has_poses
        got = [f.T_world_camera for f in reader.frames()]
        np.testing.assert_allclose(got, poses, atol=1e-12)


def _edit_joints(log: Path, line: int, text: str) -> None:
    lines = (log / "joints.csv").read_text().splitlines()
    lines[line - 1] = text
    (log / "joints.csv").write_text("\n".join(lines) + "\n")


JOINT_HEADER = ",".join(["t", *JOINTS, *(f"tau_ext_{j}" for j in JOINTS), "contact"])
BAD_JOINTS = [
    ("header_missing_joint", 1, JOINT_HEADER.replace("panda_joint3,", ""), "joints.csv:1: bad header"),
    ("header_partial_tau", 1, JOINT_HEADER.replace("tau_ext_panda_joint3,", ""), "joints.csv:1: bad header"),
    ("unknown_column", 1, JOINT_HEADER + ",gripper", "joints.csv:1: bad header"),
    ("backwards", 3, ",".join(["-1"] + ["0"] * 14 + ["0"]), "joints.csv:3: timestamp -1.0 goes backwards"),
    ("non_numeric", 3, ",".join(["0.05", "x"] + ["0"] * 13 + ["0"]), "joints.csv:3: panda_joint1 'x' is not a number"),
    ("nan", 3, ",".join(["0.05", "nan"] + ["0"] * 13 + ["0"]), "joints.csv:3: panda_joint1 is 'nan'"),
    ("columns", 3, ",".join(["0.05"] + ["0"] * 10), "joints.csv:3: expected 16 columns"),
    ("contact", 3, ",".join(["0.05"] + ["0"] * 14 + ["2"]), "joints.csv:3: contact must be 0 or 1"),
]


@pytest.mark.parametrize("case_id, line, text, expected", BAD_JOINTS, ids=[c[0] for c in BAD_JOINTS])
def test_bad_joints_csv_is_refused_at_its_line(tmp_path, case_id, line, text, expected):
    log = logfixtures.write_valid_log(tmp_path / "log")
    _edit_joints(log, line, text)
    with pytest.raises(ClaspError, match=expected):
        list(LogReader(log).joints())


def test_joints_columns_may_come_in_any_order(tmp_path):
    log = logfixtures.write_valid_log(tmp_path / "log")
    rows = [line.split(",") for line in (log / "joints.csv").read_text().splitlines()]
    (log / "joints.csv").write_text("\n".join(",".join(r[::-1]) for r in rows) + "\n")
    got = list(LogReader(log).joints())
    for sample, want in zip(got, logfixtures.synthetic_joint_samples(4)):
        np.testing.assert_array_equal(sample.positions, want.positions)


def test_missing_meta_hints_at_tum(tmp_path):
    with pytest.raises(ClaspError, match="meta.json: not found.*rgb.txt and depth.txt"):
        open_log(tmp_path)
    with pytest.raises(ClaspError, match="no such log folder"):
        open_log(tmp_path / "nowhere")


def test_joints_csv_without_robot_is_refused(tmp_path):
    log = logfixtures.write_valid_log(tmp_path / "log")
    meta = json.loads((log / "meta.json").read_text())
    del meta["robot"]
    (log / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ClaspError, match="meta.json: joints.csv is present but meta.json has no 'robot'"):
        LogReader(log)


def test_writer_leaves_nothing_on_error(tmp_path):
    with pytest.raises(RuntimeError):
        with LogWriter(tmp_path / "log", INTRINSICS, T_WORLD_CAMERA) as writer:
            writer.add_frame(logfixtures.synthetic_frame(0))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_replaces_an_existing_log_only_when_complete(tmp_path):
    log = logfixtures.write_valid_log(tmp_path / "log", n_frames=1)
    with pytest.raises(RuntimeError):
        with LogWriter(log, INTRINSICS, T_WORLD_CAMERA) as writer:
            writer.add_frame(logfixtures.synthetic_frame(0))
            writer.add_frame(logfixtures.synthetic_frame(1))
            raise RuntimeError("boom")
    assert len(LogReader(log)) == 1
    logfixtures.write_valid_log(log, n_frames=3)
    assert len(LogReader(log)) == 3 and sorted(p.name for p in tmp_path.iterdir()) == ["log"]


def test_writer_streams_frames_csv(tmp_path):
    with LogWriter(tmp_path / "log", INTRINSICS, T_WORLD_CAMERA) as writer:
        writer.add_frame(logfixtures.synthetic_frame(0))
        (tmp_dir,) = [p for p in tmp_path.iterdir() if p.name.startswith(".log.tmp-")]
        assert (tmp_dir / "frames.csv").read_text().splitlines()[1].startswith("0.0,rgb/000000.png")


@pytest.mark.parametrize(
    "change, expected",
    [
        (lambda f: setattr(f, "depth", np.full((48, 64), 70.0, np.float32)), "exceeds the 16-bit range"),
        (lambda f: setattr(f, "depth", np.zeros((48, 64), np.float32)), "no valid depth reading"),
        (lambda f: f.depth.__setitem__((1, 1), np.nan), "finite"),
        (lambda f: f.depth.__setitem__((1, 1), -0.5), ">= 0"),
        (lambda f: setattr(f, "depth", np.ones((10, 10), np.float32)), "depth is"),
        (lambda f: setattr(f, "rgb", None), "rgb must be uint8"),
        (lambda f: setattr(f, "mask", np.full((48, 64), 70000, np.int64)), "0..65535"),
    ],
)
def test_writer_refuses_unrepresentable_frames(tmp_path, change, expected):
    frame = logfixtures.synthetic_frame(0)
    change(frame)
    with pytest.raises(ClaspError, match=expected):
        with LogWriter(tmp_path / "log", INTRINSICS, T_WORLD_CAMERA) as writer:
            writer.add_frame(frame)
    assert not (tmp_path / "log").exists()


def test_writer_refuses_inconsistent_streams(tmp_path):
    with pytest.raises(ClaspError, match="frames.csv: columns"):
        with LogWriter(tmp_path / "a", INTRINSICS, T_WORLD_CAMERA) as writer:
            writer.add_frame(logfixtures.synthetic_frame(0))
            writer.add_frame(logfixtures.synthetic_frame(1, with_mask=False))
    with pytest.raises(ClaspError, match="joints.csv: timestamp 0.0 goes backwards"):
        with LogWriter(tmp_path / "b", INTRINSICS, T_WORLD_CAMERA, robot=ROBOT) as writer:
            writer.add_joint_sample(JointSample(t=1.0, positions=np.zeros(7)))
            writer.add_joint_sample(JointSample(t=0.0, positions=np.zeros(7)))
    with pytest.raises(ClaspError, match="need a robot"):
        with LogWriter(tmp_path / "c", INTRINSICS, T_WORLD_CAMERA) as writer:
            writer.add_joint_sample(JointSample(t=1.0, positions=np.zeros(7)))


def test_groundtruth_mesh_must_exist_and_stay_inside(tmp_path):
    log = logfixtures.write_valid_log(tmp_path / "log", with_groundtruth=True)
    objects_json = log / "groundtruth" / "objects.json"
    objects = json.loads(objects_json.read_text())
    objects[0]["mesh"] = "../../outside.obj"
    objects_json.write_text(json.dumps(objects))
    with pytest.raises(ClaspError, match="objects.json: path '../../outside.obj' leaves the folder"):
        LogReader(log).groundtruth()
    objects[0]["mesh"] = "meshes/missing.obj"
    objects_json.write_text(json.dumps(objects))
    with pytest.raises(ClaspError, match="objects.json: object 0 mesh file 'meshes/missing.obj' not found"):
        LogReader(log).groundtruth()


def test_atomic_outputs_get_ordinary_permissions(tmp_path):
    """Outputs are written under private temporary names but end with the umask's usual modes."""
    import os
    import stat

    from clasp_perception.io.atomic import atomic_directory, write_json

    old = os.umask(0o022)
    try:
        with atomic_directory(tmp_path / "out") as tmp:
            write_json(tmp / "summary.json", {"a": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "out").stat().st_mode) == 0o755
    assert stat.S_IMODE((tmp_path / "out" / "summary.json").stat().st_mode) == 0o644
