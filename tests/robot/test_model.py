"""RobotModel: URDF parsing, mesh resolution, tree queries, forward kinematics against an
independent numpy composition of the URDF's joint origins and axes, and the Jacobian against central
finite differences of forward kinematics."""

from __future__ import annotations

import math
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.robot.model import ASSETS, TESSELLATION_TOLERANCE, CollisionShape, RobotModel, shipped_robots

DATA = Path(__file__).resolve().parent / "data"
THREE_LINK = DATA / "three_link" / "urdf" / "three_link.urdf"
IIWA_URDF = ASSETS / "iiwa14" / "iiwa14.urdf"


# ---- independent reference: XML walk + Rodrigues in numpy ------------------------------------


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _homogeneous(R=np.eye(3), t=np.zeros(3)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def reference_fk(urdf: Path, q: dict[str, float]) -> dict[str, np.ndarray]:
    """T_world_link of every link: world = the link that is nobody's child."""
    root = ET.parse(urdf).getroot()
    children: dict[str, list] = {}
    child_links = set()
    for joint in root.findall("joint"):
        children.setdefault(joint.find("parent").get("link"), []).append(joint)
        child_links.add(joint.find("child").get("link"))
    (base,) = [link.get("name") for link in root.findall("link") if link.get("name") not in child_links]
    poses = {base: np.eye(4)}
    stack = [base]
    while stack:
        parent = stack.pop()
        for joint in children.get(parent, []):
            origin = joint.find("origin")
            xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()])
            roll, pitch, yaw = (float(v) for v in origin.get("rpy", "0 0 0").split())
            T_origin = _homogeneous(_rot("z", yaw) @ _rot("y", pitch) @ _rot("x", roll), xyz)
            axis_el = joint.find("axis")
            axis = np.array([float(v) for v in (axis_el.get("xyz") if axis_el is not None else "1 0 0").split()])
            kind, value = joint.get("type"), q.get(joint.get("name"), 0.0)
            if kind in ("revolute", "continuous"):
                motion = _homogeneous(_rodrigues(axis, value))
            elif kind == "prismatic":
                motion = _homogeneous(t=axis / np.linalg.norm(axis) * value)
            else:
                motion = np.eye(4)
            child = joint.find("child").get("link")
            poses[child] = poses[parent] @ T_origin @ motion
            stack.append(child)
    return poses


@pytest.fixture(scope="module")
def iiwa():
    return RobotModel.load("iiwa14")


@pytest.fixture(scope="module")
def three_link():
    return RobotModel.load(THREE_LINK)


@pytest.mark.parametrize("which", ["iiwa", "three_link"])
def test_fk_matches_independent_composition(which, request):
    model = request.getfixturevalue(which)
    rng = np.random.default_rng(7)
    q = rng.uniform(model.lower, model.upper, size=(64, model.n_joints))
    poses64 = model.forward_kinematics(torch.from_numpy(q))
    poses32 = model.forward_kinematics(torch.from_numpy(q).float())
    assert set(poses64) == set(model.link_names)
    worst = {torch.float64: [0.0, 0.0], torch.float32: [0.0, 0.0]}  # translation (m), rotation entries
    for b in range(len(q)):
        ref = reference_fk(model.urdf_path, dict(zip(model.joint_names, q[b])))
        for poses in (poses64, poses32):
            for link, T in poses.items():
                assert T.shape == (64, 4, 4)
                err = worst[T.dtype]
                err[0] = max(err[0], np.abs(T[b, :3, 3].double().numpy() - ref[link][:3, 3]).max())
                err[1] = max(err[1], np.abs(T[b, :3, :3].double().numpy() - ref[link][:3, :3]).max())
    assert max(worst[torch.float64]) < 1e-9, worst  # the joint origins are kept in float64
    assert max(worst[torch.float32]) < 1e-6, worst


def test_fk_dtypes_and_shapes(iiwa):
    q64 = np.random.default_rng(0).uniform(iiwa.lower, iiwa.upper, size=(5, 7))
    T64 = iiwa.forward_kinematics(q64)["gripper_tip"]
    T32 = iiwa.forward_kinematics(torch.tensor(q64, dtype=torch.float32))["gripper_tip"]
    assert T64.dtype == torch.float64 and T32.dtype == torch.float32 and T32.shape == (5, 4, 4)
    assert torch.allclose(T32.double(), T64, atol=2e-6)
    single = iiwa.forward_kinematics(q64[0])["gripper_tip"]
    assert single.shape == (1, 4, 4) and torch.allclose(single[0], T64[0])
    assert iiwa.forward_kinematics([0, 0, 0, 0, 0, 0, 0])["iiwa_link_0"].dtype == torch.float32
    with pytest.raises(ClaspError, match=r"shape \(B, 7\)"):
        iiwa.forward_kinematics(np.zeros((2, 6)))


def test_fk_is_differentiable(iiwa):
    q = torch.zeros(1, 7, dtype=torch.float64, requires_grad=True)
    iiwa.forward_kinematics(q)["iiwa_flange"][0, 0, 3].backward()
    # straight up: turning joint 2 (axis world +y) by dq moves the flange by 0.946 dq along +x
    assert q.grad[0, 1].item() == pytest.approx(1.306 - 0.36, abs=1e-9)


def _finite_difference_jacobian(model, q: np.ndarray, link: str, point: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """(6, n) central differences of forward kinematics: the world position of ``point`` (link
    frame) and the link's world angular velocity (from dR/dq R^T)."""
    R = model.forward_kinematics(q)[link][0, :3, :3].numpy()
    J = np.zeros((6, model.n_joints))
    for j in range(model.n_joints):
        dq = np.zeros(model.n_joints)
        dq[j] = h
        T_plus, T_minus = (model.forward_kinematics(q + s * dq)[link][0].numpy() for s in (1.0, -1.0))
        J[:3, j] = (T_plus[:3, :3] @ point + T_plus[:3, 3] - T_minus[:3, :3] @ point - T_minus[:3, 3]) / (2 * h)
        W = (T_plus[:3, :3] - T_minus[:3, :3]) / (2 * h) @ R.T  # skew matrix of the angular velocity
        J[3:, j] = W[2, 1], W[0, 2], W[1, 0]
    return J


@pytest.mark.parametrize("which", ["iiwa", "three_link"])
def test_jacobian_matches_finite_differences_of_fk(which, request):
    """Every link (base, branches, the prismatic joint of three_link), one point per configuration."""
    model = request.getfixturevalue(which)
    rng = np.random.default_rng(3)
    q = rng.uniform(model.lower, model.upper, size=(3, model.n_joints))
    points = rng.normal(scale=0.1, size=(3, 3))
    for link in model.link_names:
        J = model.jacobian(q, link, points)
        assert J.shape == (3, 6, model.n_joints) and J.dtype == torch.float64
        moves = np.array([link in model.links_from_joint(j) for j in model.joint_names])
        for b in range(len(q)):
            expected = _finite_difference_jacobian(model, q[b], link, points[b])
            np.testing.assert_allclose(J[b].numpy(), expected, rtol=0, atol=2e-9, err_msg=link)
            assert not J[b][:, ~moves].any(), link


def test_jacobian_shapes_dtypes_and_errors(iiwa):
    q = np.random.default_rng(5).uniform(iiwa.lower, iiwa.upper, size=(4, 7))
    point = np.array([0.0, 0.051, 0.10])
    shared = iiwa.jacobian(q, "gripper_palm", point)
    assert torch.equal(shared, iiwa.jacobian(q, "gripper_palm", np.tile(point, (4, 1))))
    single = iiwa.jacobian(q[1], "gripper_palm", point)
    assert single.shape == (1, 6, 7) and torch.allclose(single[0], shared[1], rtol=0, atol=1e-14)
    J32 = iiwa.jacobian(torch.tensor(q, dtype=torch.float32), "gripper_palm", point)
    assert J32.dtype == torch.float32 and torch.allclose(J32.double(), shared, rtol=0, atol=1e-5)
    assert not iiwa.jacobian(q, "iiwa_link_0", point).any()  # nothing moves the base
    J, T = iiwa.jacobian(q, "gripper_palm", point, with_pose=True)
    T_palm = iiwa.forward_kinematics(q)["gripper_palm"]
    assert torch.equal(J, shared) and torch.allclose(T[:, :3, :3], T_palm[:, :3, :3], rtol=0, atol=1e-15)
    assert torch.allclose(T[:, :3, 3], T_palm[:, :3, :3] @ torch.from_numpy(point) + T_palm[:, :3, 3], atol=1e-15)
    with pytest.raises(ClaspError, match=r"shape \(3,\) or \(4, 3\), got \(2, 3\)"):
        iiwa.jacobian(q, "gripper_palm", np.zeros((2, 3)))
    with pytest.raises(ClaspError, match="unknown link 'nope'"):
        iiwa.jacobian(q, "nope", point)
    with pytest.raises(ClaspError, match=r"shape \(B, 7\)"):
        iiwa.jacobian(np.zeros((2, 6)), "gripper_palm", point)


def test_iiwa14_structure(iiwa):
    assert shipped_robots() == ["iiwa14"] and iiwa.urdf_path == IIWA_URDF
    assert iiwa.joint_names == [f"iiwa_joint_{i}" for i in range(1, 8)]
    assert np.allclose(np.degrees(iiwa.upper), [170, 120, 170, 120, 170, 120, 175])
    assert np.allclose(iiwa.lower, -iiwa.upper)
    assert iiwa.base_link == "iiwa_link_0" and "gripper_tip" in iiwa.end_effector_links
    assert iiwa.parent_joint_of("iiwa_link_3") == "iiwa_joint_3" and iiwa.parent_joint_of("iiwa_link_0") is None
    assert iiwa.links_from_joint("iiwa_joint_7") == [
        "iiwa_link_7",
        "iiwa_flange",
        "gripper_palm",
        "gripper_left_finger",
        "gripper_right_finger",
        "gripper_tip",
    ]
    assert iiwa.links_from_joint("iiwa_joint_1") == iiwa.link_names[1:]
    with pytest.raises(ClaspError, match="unknown joint 'nope'"):
        iiwa.links_from_joint("nope")
    kinds = {s.kind for shapes in iiwa.collision.values() for s in shapes}
    assert kinds == {"box", "cylinder", "sphere"}
    for link in [f"iiwa_link_{i}" for i in range(8)] + ["gripper_palm", "gripper_left_finger"]:
        assert iiwa.collision[link], link
    T = iiwa.forward_kinematics(np.zeros(7))
    assert T["iiwa_flange"][0, 2, 3].item() == pytest.approx(1.306, abs=1e-12)


def test_three_link_meshes_resolved(three_link):
    mesh_dir = DATA / "three_link" / "meshes"
    (obj,) = three_link.collision["link_1"]
    (stl,) = three_link.collision["link_2"]
    assert obj.kind == stl.kind == "mesh"
    assert obj.path == (mesh_dir / "link_1.obj").resolve() and stl.path == (mesh_dir / "link_2.stl").resolve()
    assert np.allclose(stl.scale, [1, 2, 1])
    assert three_link.joint_names == ["j1", "j2", "j3"] and three_link.end_effector_links == ["tip"]
    assert np.allclose(three_link.joints["j2"].axis, [0, 0.6, 0.8])


def test_mesh_to_mesh_applies_scale_and_origin(three_link):
    (stl,) = three_link.collision["link_2"]
    mesh = stl.to_mesh()
    # the file's box spans x 0.01..0.04, y -0.025..0.025, z 0..0.25; scaled y x2, then T_link_shape
    corners = np.array([[x, y, z] for x in (0.01, 0.04) for y in (-0.05, 0.05) for z in (0.0, 0.25)])
    expected = corners @ stl.T_link_shape[:3, :3].T + stl.T_link_shape[:3, 3]
    assert np.allclose(np.sort(np.asarray(mesh.vertices), axis=0), np.sort(expected, axis=0))
    assert mesh.is_watertight()


def test_primitive_meshes_are_watertight_and_tight():
    shapes = [
        CollisionShape("box", np.eye(4), size=np.array([0.1, 0.2, 0.3])),
        CollisionShape("cylinder", np.eye(4), radius=0.075, length=0.2),
        CollisionShape("sphere", np.eye(4), radius=0.07),
    ]
    for shape in shapes:
        mesh = shape.to_mesh()
        assert mesh.is_watertight(), shape.kind
        v = np.asarray(mesh.vertices)
        if shape.kind == "box":
            assert np.allclose(v.min(0), [-0.05, -0.1, -0.15]) and np.allclose(v.max(0), [0.05, 0.1, 0.15])
            continue
        # vertices on the surface (cylinder: rims and cap centres); the inscribed mesh hugs it
        radial = np.linalg.norm(v[:, :2] if shape.kind == "cylinder" else v, axis=1)
        assert np.allclose(radial[radial > 1e-9], shape.radius)
        # barycentric grid on every triangle (edge midpoints and centroid included)
        w = np.array([(a, b, 4 - a - b) for a in range(5) for b in range(5 - a)], dtype=np.float64) / 4
        sampled = np.einsum("wk,tkd->twd", w, v[np.asarray(mesh.triangles)]).reshape(-1, 3)
        r = np.linalg.norm(sampled[:, :2] if shape.kind == "cylinder" else sampled, axis=1)
        if shape.kind == "cylinder":
            r = r[np.abs(sampled[:, 2]) < 0.0999]  # side wall only
        assert r.max() <= shape.radius + 1e-9 and r.min() >= shape.radius - TESSELLATION_TOLERANCE - 1e-9


def test_package_paths_found_through_search_paths(tmp_path):
    meshes = tmp_path / "elsewhere" / "my_pkg" / "meshes"
    meshes.mkdir(parents=True)
    shutil.copy(DATA / "three_link" / "meshes" / "link_2.stl", meshes / "part.stl")
    urdf = tmp_path / "robot" / "r.urdf"
    urdf.parent.mkdir()
    urdf.write_text(_two_link_urdf('<mesh filename="package://my_pkg/meshes/part.stl"/>'))
    with pytest.raises(ClaspError, match=r"mesh 'package://my_pkg/meshes/part.stl' of link 'b' not found") as exc:
        RobotModel.load(urdf)
    assert str(urdf) in str(exc.value)
    model = RobotModel.load(urdf, search_paths=[tmp_path / "elsewhere"])
    assert model.collision["b"][0].path == (meshes / "part.stl").resolve()
    # <search_path>/rel also works when the search path is the package folder itself
    assert RobotModel.load(urdf, search_paths=[tmp_path / "elsewhere" / "my_pkg"]).collision["b"][0].path.is_file()


def _two_link_urdf(geometry: str, joint_extra: str = '<axis xyz="0 0 1"/>') -> str:
    return f"""<robot name="two">
      <link name="a"/>
      <link name="b"><collision><geometry>{geometry}</geometry></collision></link>
      <joint name="j" type="revolute"><parent link="a"/><child link="b"/>
        <origin xyz="0 0 0.5"/>{joint_extra}<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
    </robot>"""


def test_missing_axis_is_the_urdf_default_x(tmp_path):
    urdf = tmp_path / "r.urdf"
    urdf.write_text(_two_link_urdf('<sphere radius="0.1"/>', joint_extra=""))
    model = RobotModel.load(urdf)
    R = model.forward_kinematics(np.array([0.5]))["b"][0, :3, :3].numpy()
    assert np.allclose(R, _rot("x", 0.5))


@pytest.mark.parametrize(
    "text, message",
    [
        ("<robot name='x'><link name='a'>", "not well-formed XML"),
        ("<robot name='x'><link name='a'/></robot>", "no <joint>"),
        ("<robt/>", "root element is <robt>"),
        (_two_link_urdf('<sphere radius="-1"/>'), "radius must be positive"),
        (_two_link_urdf('<box size="1 2"/>'), "is not 3 finite numbers"),
        (_two_link_urdf('<mesh filename="nowhere.stl"/>'), "mesh 'nowhere.stl' of link 'b' not found"),
        (_two_link_urdf('<sphere radius="0.1"/>', joint_extra=""), None),
        (_two_link_urdf('<sphere radius="0.1"/>').replace('type="revolute"', 'type="planar"'), "type 'planar'"),
        (_two_link_urdf('<sphere radius="0.1"/>').replace('<child link="b"/>', '<child link="c"/>'), "link 'c'"),
    ],
)
def test_bad_urdfs_name_the_file(tmp_path, text, message):
    urdf = tmp_path / "bad.urdf"
    urdf.write_text(text)
    if message is None:
        RobotModel.load(urdf)
        return
    with pytest.raises(ClaspError, match=message) as exc:
        RobotModel.load(urdf)
    assert str(exc.value).startswith(str(urdf))


def test_a_joint_cycle_beside_the_tree_is_refused(tmp_path):
    urdf = tmp_path / "cycle.urdf"
    urdf.write_text(
        """<robot name="cycle">
          <link name="a"/><link name="b"/><link name="c"/><link name="d"/>
          <joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>
          <joint name="cd" type="fixed"><parent link="c"/><child link="d"/></joint>
          <joint name="dc" type="fixed"><parent link="d"/><child link="c"/></joint>
        </robot>"""
    )
    with pytest.raises(ClaspError, match=r"do not form one tree \(a cycle through 'c'\)") as exc:
        RobotModel.load(urdf)
    assert str(exc.value).startswith(str(urdf))


def test_unknown_robot_and_missing_file():
    with pytest.raises(ClaspError, match=r"no shipped robot of that name \(shipped: iiwa14\)"):
        RobotModel.load("panda")
    with pytest.raises(ClaspError, match="URDF file not found"):
        RobotModel.load("/no/such/robot.urdf")


def test_check_joint_names(iiwa):
    names = list(reversed(iiwa.joint_names))
    idx = iiwa.check_joint_names(names, "log/meta.json")
    q_log = np.arange(7.0)[None]
    assert np.array_equal(q_log[:, idx][0], np.arange(7.0)[::-1])
    with pytest.raises(ClaspError, match=r"log/meta.json: unknown joints 'j8'.*its joints: iiwa_joint_1, "):
        iiwa.check_joint_names([*iiwa.joint_names[:6], "j8"], "log/meta.json")


def test_check_configurations(iiwa):
    q = np.zeros((4, 7))
    iiwa.check_configurations(q, "joints.csv")
    q[2, 3] = np.nan
    with pytest.raises(ClaspError, match=r"joints.csv: configuration row 2 .* iiwa_joint_4"):
        iiwa.check_configurations(q, "joints.csv")
    with pytest.raises(ClaspError, match="7 joint values"):
        iiwa.check_configurations(torch.zeros(3, 5), "joints.csv")
