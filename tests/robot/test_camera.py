"""Eye-in-hand camera poses: joint states interpolated at a stamp against analytic answers, the
stream read only as far as needed, stamps outside the joint states, and a camera on a planar arm
against its closed-form pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clasp_perception.errors import ClaspError
from clasp_perception.robot.camera import JOINT_STAMP_TOLERANCE, JointInterpolator, MountedCamera
from clasp_perception.robot.model import RobotModel
from clasp_perception.types import JointSample, make_transform


def samples_of(q, times) -> list[JointSample]:
    """Joint samples of q(t) -> (n,) at ``times``, on lines 2, 3, ... of a CSV."""
    return [
        JointSample(t=float(t), positions=np.asarray(q(t), dtype=np.float64), line=k + 2) for k, t in enumerate(times)
    ]


def test_a_linear_motion_is_recovered_exactly_between_irregular_samples():
    a, b = np.array([0.3, -1.2, 2.0]), np.array([0.5, 0.25, -2.0])
    times = [0.0, 0.013, 0.1, 0.35, 0.36, 1.0]
    joints = JointInterpolator(samples_of(lambda t: a + b * t, times), "joints.csv")
    for t in np.linspace(0.0, 1.0, 41):
        np.testing.assert_allclose(joints.at(t), a + b * t, atol=1e-12)


def test_a_kink_is_interpolated_linearly_on_each_side():
    # q(t) = |t - 0.5| sampled at 0, 0.5 and 1: the interpolant is exact on both segments.
    joints = JointInterpolator(samples_of(lambda t: [abs(t - 0.5), 2 * t], [0.0, 0.5, 1.0]), "joints.csv")
    np.testing.assert_allclose(joints.at(0.2), [0.3, 0.4], atol=1e-15)
    np.testing.assert_array_equal(joints.at(0.5), [0.0, 1.0])  # a sample's own stamp: its values as they are
    np.testing.assert_allclose(joints.at(0.9), [0.4, 1.8], atol=1e-15)


def test_the_stream_is_read_only_as_far_as_the_stamp_needs():
    read = []

    def stream():
        for s in samples_of(lambda t: [t], np.arange(100) * 0.01):
            read.append(s.t)
            yield s

    joints = JointInterpolator(stream(), "joints.csv")
    assert joints.at(0.055) == pytest.approx([0.055])
    assert max(read) == pytest.approx(0.06)  # the first sample after the stamp, no further
    with pytest.raises(ValueError, match="must not decrease"):
        joints.at(0.01)


def test_stamps_just_outside_the_samples_take_the_end_values():
    joints = JointInterpolator(samples_of(lambda t: [t, -t], [1.0, 2.0]), "joints.csv")
    np.testing.assert_array_equal(joints.at(1.0 - 0.9 * JOINT_STAMP_TOLERANCE), [1.0, -1.0])
    np.testing.assert_array_equal(joints.at(2.0 + 0.9 * JOINT_STAMP_TOLERANCE), [2.0, -2.0])


@pytest.mark.parametrize(
    "stamp, expected",
    [
        (0.5, r"frame 4: stamp 0.5 s is before the first joint state \(t = 1.0 s, line 2 of LOG/joints.csv\)"),
        (2.5, r"frame 4: stamp 2.5 s is after the last joint state \(t = 2.0 s, line 3 of LOG/joints.csv\)"),
    ],
)
def test_stamps_outside_the_joint_states_are_refused(stamp, expected):
    joints = JointInterpolator(samples_of(lambda t: [t], [1.0, 2.0]), "LOG/joints.csv")
    with pytest.raises(ClaspError, match=expected + r" by more than the 0.01 s tolerance"):
        joints.at(stamp, "frame 4")


def test_no_joint_samples_is_refused():
    with pytest.raises(ClaspError, match="LOG/joints.csv: has no joint samples"):
        JointInterpolator(iter(()), "LOG/joints.csv")


PLANAR_ARM = """<robot name="planar">
  <link name="base"/><link name="upper"/><link name="fore"/><link name="tool"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="1 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3"/></joint>
  <joint name="wrist" type="fixed"><parent link="fore"/><child link="tool"/><origin xyz="0.5 0 0"/></joint>
</robot>"""


def rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_camera_on_a_planar_arm_is_where_the_closed_form_puts_it(tmp_path):
    model = RobotModel.from_text(PLANAR_ARM, tmp_path / "planar.urdf")
    T_tool_camera = make_transform(rz(0.4) @ np.diag([1.0, -1.0, -1.0]), [0.02, -0.03, 0.1])
    camera = MountedCamera(model, "tool", T_tool_camera)
    for q1, q2 in [(0.0, 0.0), (0.7, -1.1), (-2.5, 2.9)]:
        T_world_tool = make_transform(
            rz(q1 + q2), [math.cos(q1) + 0.5 * math.cos(q1 + q2), math.sin(q1) + 0.5 * math.sin(q1 + q2), 0.0]
        )
        np.testing.assert_allclose(camera.pose(np.array([q1, q2])), T_world_tool @ T_tool_camera, atol=1e-12)


def test_a_camera_on_a_link_the_robot_lacks_is_refused(tmp_path):
    model = RobotModel.from_text(PLANAR_ARM, tmp_path / "planar.urdf")
    with pytest.raises(ClaspError, match=r"link 'flange', which robot planar lacks \(its links: base, upper"):
        MountedCamera(model, "flange", np.eye(4))
