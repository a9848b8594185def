"""RobotCollider against boxes moved towards the robot along a line: the first colliding position
matches the link geometry of the URDF, and the right links are named."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from clasp_perception.robot.collision import RobotCollider, mesh_collision_object
from clasp_perception.robot.model import RobotModel

THREE_LINK = Path(__file__).resolve().parent / "data" / "three_link" / "urdf" / "three_link.urdf"
STEP = 0.001  # m
FINGERS = ["gripper_left_finger", "gripper_right_finger"]
TIP_ABOVE_BASE = 1.306 + 0.12  # flange height + fingertips above the flange (iiwa14.urdf)


def box_mesh(center, size) -> o3d.geometry.TriangleMesh:
    """Axis-aligned box mesh in the world frame."""
    box = o3d.geometry.TriangleMesh.create_box(*size)
    return box.translate(np.asarray(center, dtype=np.float64) - 0.5 * np.asarray(size))


@pytest.fixture(scope="module")
def iiwa():
    model = RobotModel.load("iiwa14")
    return model, RobotCollider(model)


def first_contact(collider, q, face_positions, make_box):
    """Walk a box face through ``face_positions``; the first position in collision and its links."""
    for face in face_positions:
        obj = mesh_collision_object(make_box(face))
        if collider.in_collision(q, [obj]):
            return face, collider.colliding_links(q, [obj])
    raise AssertionError("no collision along the path")


def assert_first_step_past(found: float, edge: float) -> None:
    """The box moves towards lower values: the first colliding step lies within one step past the
    robot's surface (touching exactly at the surface may count either way)."""
    assert edge - STEP - 1e-9 <= found <= edge + 1e-9, (found, edge)


def test_box_lowered_onto_straight_arm_touches_the_fingertips(iiwa):
    _, collider = iiwa
    size = np.array([0.2, 0.2, 0.05])
    z, links = first_contact(
        collider,
        np.zeros(7),
        np.arange(1.6, 1.3, -STEP),
        lambda bottom: box_mesh([0.0, 0.0, bottom + size[2] / 2], size),
    )
    assert_first_step_past(z, TIP_ABOVE_BASE)
    assert links == FINGERS


def test_slab_pushed_against_link_2(iiwa):
    _, collider = iiwa
    # world z 0.44-0.46 at q = 0 meets only link 2's cylinder (r 0.075 from z 0.36 to 0.5645)
    size = np.array([0.1, 0.4, 0.02])
    x, links = first_contact(
        collider,
        np.zeros(7),
        np.arange(0.3, 0.0, -STEP),
        lambda face: box_mesh([face + size[0] / 2, 0.0, 0.45], size),
    )
    assert_first_step_past(x, 0.075)
    assert links == ["iiwa_link_2"]


def test_arm_bent_at_joint_2_reaches_along_x(iiwa):
    _, collider = iiwa
    q = np.array([0.0, math.pi / 2, 0, 0, 0, 0, 0])  # joint 2 turns about world +y: the arm points along +x
    size = np.array([0.05, 0.3, 0.3])
    x, links = first_contact(
        collider,
        q,
        np.arange(1.2, 0.9, -STEP),
        lambda face: box_mesh([face + size[0] / 2, 0.0, 0.36], size),
    )
    assert_first_step_past(x, TIP_ABOVE_BASE - 0.36)
    assert links == FINGERS
    gap = 0.02
    wall = box_mesh([TIP_ABOVE_BASE - 0.36 + gap + size[0] / 2, 0.0, 0.36], size)
    assert collider.min_distance(q, [wall]) == pytest.approx(gap, abs=1e-6)
    assert not collider.in_collision(q, [wall]) and collider.colliding_links(q, [wall]) == []


def test_min_distance_and_empty_scene(iiwa):
    _, collider = iiwa
    q = np.zeros(7)
    far = box_mesh([2.0, 0.0, 0.05], [0.1, 0.1, 0.1])
    assert collider.min_distance(q, [far]) == pytest.approx(2.0 - 0.05 - 0.1, abs=1e-6)  # base cylinder r 0.1
    touching = box_mesh([0.0, 0.0, 1.0], [0.3, 0.3, 0.05])
    assert collider.min_distance(q, [far, touching]) == 0.0
    assert not collider.in_collision(q, []) and collider.min_distance(q, []) == math.inf


def test_mesh_links_collide_where_forward_kinematics_puts_them():
    model = RobotModel.load(THREE_LINK)
    collider = RobotCollider(model)
    q = np.array([0.4, -0.7, 0.1])
    T_world_link_2 = model.forward_kinematics(q)["link_2"][0].numpy()
    surface = np.asarray(model.collision["link_2"][0].to_mesh().transform(T_world_link_2).vertices)
    # a 1 cm cube around one corner of link 2's (scaled, posed) mesh straddles its surface
    probe = box_mesh(surface[np.argmax(surface[:, 2])], [0.01, 0.01, 0.01])
    assert "link_2" in collider.colliding_links(q, [probe])
    moved = box_mesh(surface[np.argmax(surface[:, 2])] + [0.0, 0.0, 0.05], [0.01, 0.01, 0.01])
    assert "link_2" not in collider.colliding_links(q, [moved])
