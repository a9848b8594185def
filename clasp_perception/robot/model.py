"""Robot model from a URDF: kinematic tree, joint limits, batched forward kinematics (numpy on
CPU, robot.kinematics; pytorch-kinematics for autograd, other devices and as the reference) and
per-link collision geometry.

Frames: ``world`` is the robot's base link (the root of the URDF tree). A link pose ``T_world_link``
is a (4, 4) transform, ``p_world = T_world_link @ p_link``. Collision shapes carry ``T_link_shape``
from their URDF ``<collision><origin>``; URDF ``rpy`` is fixed-axis roll about x, pitch about y,
yaw about z (``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``).
"""

from __future__ import annotations

import copy
import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from clasp_perception.errors import ClaspError
from clasp_perception.robot.kinematics import TreeKinematics
from clasp_perception.types import make_transform

if TYPE_CHECKING:
    import open3d

ASSETS = Path(__file__).resolve().parent / "assets"

# Largest radial error of a tessellated cylinder or sphere (inscribed polygon), metres: a tenth of
# the 5 mm voxel the finest robot voxelization uses.
TESSELLATION_TOLERANCE = 0.5e-3

MAX_JOINT_VALUE = 1e3
"""Largest |q| (rad or m) any joint may take, continuous joints included."""

_MOVABLE = ("revolute", "continuous", "prismatic")
_SUPPORTED_JOINTS = (*_MOVABLE, "fixed")


def shipped_robots() -> list[str]:
    """Names of the robots shipped in ``clasp_perception/robot/assets/<name>/<name>.urdf``."""
    return sorted(p.name for p in ASSETS.iterdir() if (p / f"{p.name}.urdf").is_file())


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) rotation of URDF fixed-axis roll-pitch-yaw: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    return Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()  # lower case: fixed axes


# --------------------------------------------------------------------------------------------
# Collision shapes
# --------------------------------------------------------------------------------------------


@dataclass(eq=False)
class CollisionShape:
    """One URDF ``<collision>`` element of a link.

    kind: "box" (``size`` (3,), centred), "cylinder" (``radius``, ``length`` along the shape's z,
    centred), "sphere" (``radius``) or "mesh" (``path``: resolved absolute file, ``scale`` (3,)
    applied to its vertices). T_link_shape: (4, 4) float64 pose of the shape in its link's frame.
    """

    kind: str
    T_link_shape: np.ndarray
    size: np.ndarray | None = None
    radius: float | None = None
    length: float | None = None
    path: Path | None = None
    scale: np.ndarray | None = None

    def describe(self) -> str:
        """One line: kind, parameters and the shape's position in the link frame."""
        if self.kind == "box":
            params = "size " + " x ".join(f"{s:.4g}" for s in self.size)
        elif self.kind == "cylinder":
            params = f"r {self.radius:.4g}, length {self.length:.4g}"
        elif self.kind == "sphere":
            params = f"r {self.radius:.4g}"
        else:
            scale = "" if np.allclose(self.scale, 1.0) else " scale " + " ".join(f"{s:.4g}" for s in self.scale)
            params = f"{self.path.name}{scale}"
        at = ", ".join(f"{v:.4g}" for v in self.T_link_shape[:3, 3])
        return f"{self.kind} {params} at ({at})"

    def to_mesh(self) -> open3d.geometry.TriangleMesh:
        """The shape as a triangle mesh in the link frame. Cylinders and spheres are tessellated to
        within TESSELLATION_TOLERANCE and are watertight, as are boxes; mesh files are read with
        Open3D (ClaspError naming the file when unreadable or empty)."""
        import open3d as o3d

        if self.kind == "box":
            mesh = o3d.geometry.TriangleMesh.create_box(*self.size)
            mesh.translate(-0.5 * np.asarray(self.size, dtype=np.float64))
        elif self.kind == "cylinder":
            n = max(8, math.ceil(math.pi / _half_angle(self.radius)))  # segments of 2 pi / n
            mesh = o3d.geometry.TriangleMesh.create_cylinder(self.radius, self.length, resolution=n, split=1)
        elif self.kind == "sphere":
            # resolution R: steps of pi / R along meridians and parallels; the diagonal of a split
            # quad subtends about sqrt(2) pi / R
            n = max(4, math.ceil(math.pi / (math.sqrt(2.0) * _half_angle(self.radius))))
            mesh = o3d.geometry.TriangleMesh.create_sphere(self.radius, resolution=n)
        else:
            vertices, triangles = _read_mesh_file(self.path)
            vertices = vertices * self.scale
            if np.prod(self.scale) < 0:  # a mirroring scale flips the winding
                triangles = np.ascontiguousarray(triangles[:, ::-1])
            mesh = o3d.geometry.TriangleMesh(
                o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(triangles)
            )
        return mesh.transform(self.T_link_shape)


def _half_angle(radius: float) -> float:
    """Largest half-angle a chord of a circle of ``radius`` may subtend within the tolerance."""
    return math.acos(max(-1.0, 1.0 - TESSELLATION_TOLERANCE / radius))


@functools.lru_cache(maxsize=64)
def _read_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (T, 3) int32 triangles of a mesh file, duplicate vertices merged."""
    from clasp_perception.io.native import read_triangle_mesh

    mesh = read_triangle_mesh(path, post_processing=False)
    mesh.remove_duplicated_vertices()
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.all(np.isfinite(vertices)):
        raise ClaspError("mesh file has non-finite vertices", path)
    return vertices, np.asarray(mesh.triangles, dtype=np.int32)


# --------------------------------------------------------------------------------------------
# Joints and the model
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class JointSpec:
    """One URDF joint. T_parent_child: (4, 4) pose of the child link in the parent link's frame at
    joint value 0 (the joint's ``<origin>``); axis: (3,) unit vector in the child frame. lower and
    upper: limits (rad or m); a continuous joint gets [-pi, pi], a fixed joint [0, 0]."""

    name: str
    type: str
    parent: str
    child: str
    T_parent_child: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float

    @property
    def movable(self) -> bool:
        return self.type in _MOVABLE


class RobotModel:
    """A URDF robot: tree, limits, collision shapes and batched forward kinematics.

    joint_names: movable joints in chain order (the order of q). lower, upper: (n,) float64 limits
    in that order. link_names: every link, base first. collision: link name → its shapes (empty
    list for links without). joints: every URDF joint (fixed ones too) by name.
    """

    def __init__(
        self,
        name: str,
        urdf_path: Path,
        joints: dict[str, JointSpec],
        collision: dict[str, list[CollisionShape]],
    ):
        self.name = name
        self.urdf_path = urdf_path
        self.joints = joints
        chain = _build_chain(joints)
        self._chains = {(torch.float64, torch.device("cpu")): chain}
        self._serial_chains = {}  # (link, dtype, device) → (SerialChain, its joints' columns in q)
        self.joint_names: list[str] = list(chain.get_joint_parameter_names())
        self.link_names: list[str] = [chain.idx_to_frame[i] for i in range(len(chain.idx_to_frame))]
        self._kinematics = TreeKinematics(joints, self.link_names, self.joint_names)
        self.base_link = self.link_names[0]
        self.lower = np.array([joints[j].lower for j in self.joint_names])
        self.upper = np.array([joints[j].upper for j in self.joint_names])
        self.collision = {link: collision.get(link, []) for link in self.link_names}
        self._parent_joint = {j.child: j.name for j in joints.values()}
        self._child_links: dict[str, list[str]] = {link: [] for link in self.link_names}
        for j in joints.values():
            self._child_links[j.parent].append(j.child)
        self.end_effector_links = [link for link in self.link_names if not self._child_links[link]]

    def __repr__(self) -> str:
        return f"RobotModel({self.name!r}, {len(self.joint_names)} joints, {len(self.link_names)} links)"

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    # ---- loading ---------------------------------------------------------------------------

    @classmethod
    def load(cls, urdf: str | Path, search_paths: Sequence[Path] = ()) -> RobotModel:
        """Read a URDF file, or the shipped robot of that name (see :func:`shipped_robots`).

        Mesh filenames (``package://pkg/rel``, relative or absolute paths, ``file://``) are resolved
        against the URDF's folder, each of its parents, then ``search_paths``; for
        ``package://pkg/rel`` each folder is tried as ``<folder>/pkg/rel`` and ``<folder>/rel``.
        Raises ClaspError naming the file for a missing or malformed URDF or a missing mesh.
        """
        path = _locate_urdf(urdf)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ClaspError(f"cannot read URDF ({exc})", path) from None
        return cls.from_text(text, path, [path.parent, *path.parent.parents, *search_paths])

    @classmethod
    def from_text(cls, text: str, path: str | Path, search_paths: Sequence[Path] = ()) -> RobotModel:
        """A URDF given as text (e.g. a bag's /robot_description); ``path`` names it in errors and
        gives the model its name; mesh filenames resolve against ``search_paths`` only (as
        :meth:`load` says)."""
        path = Path(path)
        roots = []
        for folder in search_paths:
            folder = Path(folder).expanduser()
            if not folder.is_dir():
                raise ClaspError("search path is not a folder", folder)
            roots.append(folder.resolve())
        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ClaspError(f"URDF is not well-formed XML ({exc})", path, line=exc.position[0]) from None
        if root.tag != "robot":
            raise ClaspError(f"root element is <{root.tag}>, a URDF's is <robot>", path)
        links = [_attr(el, "name", path, "<link>") for el in root.findall("link")]
        joints = _parse_joints(root, links, path)
        collision = {
            _attr(el, "name", path, "<link>"): [
                _parse_collision(col, el.get("name"), path, roots) for col in el.findall("collision")
            ]
            for el in root.findall("link")
        }
        return cls(root.get("name") or path.stem, path, joints, collision)

    # ---- tree queries ----------------------------------------------------------------------

    def parent_joint_of(self, link: str) -> str | None:
        """Name of the URDF joint (fixed or movable) whose child is ``link``; None for the base."""
        self._check_link(link)
        return self._parent_joint.get(link)

    def links_from_joint(self, joint_name: str) -> list[str]:
        """Every link moved by ``joint_name``: its child link and all descendants, in link_names order."""
        if joint_name not in self.joints:
            raise ClaspError(f"unknown joint '{joint_name}' (joints of {self.name}: {', '.join(self.joints)})")
        moved, stack = set(), [self.joints[joint_name].child]
        while stack:
            link = stack.pop()
            moved.add(link)
            stack.extend(self._child_links[link])
        return [link for link in self.link_names if link in moved]

    def _check_link(self, link: str) -> None:
        if link not in self._child_links:
            raise ClaspError(f"unknown link '{link}' (links of {self.name}: {', '.join(self.link_names)})")

    # ---- kinematics ------------------------------------------------------------------------

    def forward_kinematics(self, q) -> dict[str, torch.Tensor]:
        """World pose ``T_world_link`` of every link for configurations q.

        q: (B, n) or (n,) torch tensor or numpy array in ``joint_names`` order ((n,) is B = 1).
        Returns link name → (B, 4, 4) tensor on q's device, float64 if q is float64, else float32.
        Differentiable in q. On CPU without autograd: robot.kinematics (computed in float64), else
        :meth:`forward_kinematics_reference`.
        """
        q = self._configurations(q)
        if not _numpy_path(q):
            return self.forward_kinematics_reference(q)
        T = torch.from_numpy(self._kinematics.poses(q.detach().double().numpy())).to(q.dtype)
        return dict(zip(self.link_names, T.unbind(0)))

    def forward_kinematics_reference(self, q) -> dict[str, torch.Tensor]:
        """:meth:`forward_kinematics` by pytorch-kinematics (any device, autograd)."""
        q = self._configurations(q)
        T = self._chain(q.dtype, q.device).forward_kinematics_tensor(q)  # (links, B, 4, 4)
        return dict(zip(self.link_names, T.unbind(0)))

    def jacobian(self, q, link: str, points, with_pose: bool = False):
        """Geometric Jacobian of points fixed on ``link``, expressed in the world frame (base link).

        q: (B, n) or (n,) as in :meth:`forward_kinematics`. points: (3,) one point, or (B, 3) one per
        configuration, in ``link``'s frame (m). Returns J (B, 6, n), device and dtype as
        forward_kinematics: rows 0-2 the points' world velocity per joint velocity (m/rad; m/m for
        prismatic joints), rows 3-5 the link's world angular velocity (rad/rad); columns in
        joint_names order, zero for joints that do not move ``link``. with_pose: (J, T) with T
        (B, 4, 4) the link's world pose moved to the points (``T[:, :3, 3]`` their world positions),
        from the same forward kinematics. ClaspError for points of another shape or an unknown link.
        On CPU without autograd: robot.kinematics, else :meth:`jacobian_reference`.
        """
        q, points = self._jacobian_inputs(q, link, points)
        if not _numpy_path(q, points):
            return self.jacobian_reference(q, link, points, with_pose)
        index = self.link_names.index(link)
        J, T = self._kinematics.jacobian(q.detach().double().numpy(), index, points.detach().double().numpy())
        J, T = torch.from_numpy(J).to(q.dtype), torch.from_numpy(T).to(q.dtype)
        return (J, T) if with_pose else J

    def jacobian_reference(self, q, link: str, points, with_pose: bool = False):
        """:meth:`jacobian` by pytorch-kinematics (any device, autograd)."""
        q, points = self._jacobian_inputs(q, link, points)
        serial, columns = self._serial_chain(link, q.dtype, q.device)
        J_serial, T = serial.jacobian(q[:, columns], locations=points, ret_eef_pose=True)
        J = q.new_zeros(len(q), 6, self.n_joints)
        J[:, :, columns] = J_serial
        return (J, T) if with_pose else J

    def _jacobian_inputs(self, q, link: str, points) -> tuple[torch.Tensor, torch.Tensor]:
        """q (B, n) and points as tensors of q's dtype; ClaspError for an unknown link or points of
        another shape than (3,) or (B, 3)."""
        q = self._configurations(q)
        self._check_link(link)
        points = torch.as_tensor(points, dtype=q.dtype, device=q.device)
        if points.shape not in ((3,), (len(q), 3)):
            raise ClaspError(f"Jacobian points must have shape (3,) or ({len(q)}, 3), got {tuple(points.shape)}")
        return q, points

    def _configurations(self, q) -> torch.Tensor:
        """q as a (B, n) float64 (if float64) or float32 tensor; ClaspError for another shape."""
        q = torch.as_tensor(q)
        q = torch.atleast_2d(q.to(torch.float64 if q.dtype == torch.float64 else torch.float32))
        if q.ndim != 2 or q.shape[1] != self.n_joints:
            raise ClaspError(
                f"configurations must have shape (B, {self.n_joints}) for {self.name}, got {tuple(q.shape)}"
            )
        return q

    def _chain(self, dtype: torch.dtype, device: torch.device):
        key = (dtype, device)
        if key not in self._chains:
            exact = self._chains[(torch.float64, torch.device("cpu"))]
            self._chains[key] = copy.deepcopy(exact).to(dtype=dtype, device=device)
        return self._chains[key]

    def _serial_chain(self, link: str, dtype: torch.dtype, device: torch.device):
        """pytorch-kinematics SerialChain from the base to ``link`` and the (k,) columns of q it takes."""
        key = (link, dtype, device)
        if key not in self._serial_chains:
            import pytorch_kinematics as pk

            serial = pk.SerialChain(self._chain(dtype, device), link, dtype=dtype, device=device)
            columns = [self.joint_names.index(name) for name in serial.get_joint_parameter_names()]
            self._serial_chains[key] = serial, torch.tensor(columns, dtype=torch.long, device=device)
        return self._serial_chains[key]

    # ---- checks on external data -----------------------------------------------------------

    def check_joint_names(self, names: list[str], source: str) -> np.ndarray:
        """Check that ``names`` (e.g. a log's robot.joints) are exactly this robot's movable joints,
        in any order. Returns the (n,) int index array ``idx`` with ``q_model = q_source[..., idx]``.
        ClaspError naming ``source`` lists unknown, missing or repeated names and the valid ones."""
        problems = []
        unknown = [n for n in names if n not in self.joint_names]
        if unknown:
            problems.append(f"unknown joints {', '.join(map(repr, unknown))}")
        missing = [n for n in self.joint_names if n not in names]
        if missing:
            problems.append(f"missing joints {', '.join(map(repr, missing))}")
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            problems.append(f"repeated joints {', '.join(map(repr, repeated))}")
        if problems:
            valid = ", ".join(self.joint_names)
            raise ClaspError(f"{'; '.join(problems)} for robot {self.name} (its joints: {valid})", source)
        return np.array([names.index(n) for n in self.joint_names], dtype=np.int64)

    def check_configurations(self, q, source: str, tolerance: float | None = None, lines=None) -> None:
        """ClaspError naming ``source``, the first offending row, joint and value if q ((B, n) or
        (n,), numpy or torch) has the wrong width, a NaN / infinite value or one beyond
        ±MAX_JOINT_VALUE; with ``tolerance`` (rad or m) also a value more than that outside its
        joint's limits (continuous joints have none). ``lines``: (B,) line numbers of the rows in
        ``source``, named instead of the row index."""
        values = q.detach().cpu().numpy() if isinstance(q, torch.Tensor) else np.asarray(q, dtype=np.float64)
        values = np.atleast_2d(values)
        if values.ndim != 2 or values.shape[1] != self.n_joints:
            raise ClaspError(f"configurations must have {self.n_joints} joint values, got shape {values.shape}", source)
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(values) <= MAX_JOINT_VALUE)  # NaN too
            if tolerance is not None:
                limited = np.array([self.joints[j].type != "continuous" for j in self.joint_names])
                bad |= limited & ((values < self.lower - tolerance) | (values > self.upper + tolerance))
        bad_rows = np.flatnonzero(bad.any(axis=1))
        if not len(bad_rows):
            return
        row = int(bad_rows[0])
        j = int(np.flatnonzero(bad[row])[0])
        name, value = self.joint_names[j], float(values[row, j])
        if not math.isfinite(value):
            problem = f"{name} is {value} (must be finite)"
        elif abs(value) > MAX_JOINT_VALUE:
            problem = f"{name} = {value:g} is beyond ±{MAX_JOINT_VALUE:g}"
        else:
            problem = (
                f"{name} = {value:g} is outside its limits [{self.lower[j]:.6g}, {self.upper[j]:.6g}]"
                f" (tolerance {tolerance:g})"
            )
        where = f"configuration row {row} (0-based): " if lines is None and len(values) > 1 else ""
        more = f" ({len(bad_rows)} bad rows in all)" if len(bad_rows) > 1 else ""
        raise ClaspError(f"{where}{problem}{more}", source, None if lines is None else lines[row])


# --------------------------------------------------------------------------------------------
# URDF parsing
# --------------------------------------------------------------------------------------------


def _numpy_path(*tensors: torch.Tensor) -> bool:
    """Whether kinematics of these inputs may go through robot.kinematics: on CPU, none of them
    recording autograd."""
    recording = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    return all(t.device.type == "cpu" for t in tensors) and not recording


def _build_chain(joints: dict[str, JointSpec]):
    """float64 pytorch-kinematics chain of the parsed joints, their origins and axes kept in float64
    (its URDF reader turns ``rpy`` into rotations in float32, errors ~1e-7, and would apply a
    ``<link><origin>``, which URDF does not define). Children in URDF joint order, as that reader."""
    import pytorch_kinematics as pk

    children: dict[str, list[JointSpec]] = {}
    for spec in joints.values():
        children.setdefault(spec.parent, []).append(spec)

    def frame(link: str, spec: JointSpec | None) -> pk.Frame:
        node = pk.Frame(link, link=pk.Link(link))
        if spec is not None:
            node.joint = pk.Joint(
                spec.name,
                offset=pk.Transform3d(matrix=torch.from_numpy(spec.T_parent_child)),
                joint_type="revolute" if spec.type == "continuous" else spec.type,
                axis=torch.from_numpy(spec.axis),
                dtype=torch.float64,
                limits=(spec.lower, spec.upper),
            )
        node.children = [frame(child.child, child) for child in children.get(link, [])]
        return node

    (root,) = set(children) - {spec.child for spec in joints.values()}  # _parse_joints checked one tree
    return pk.Chain(frame(root, None), dtype=torch.float64)


def _locate_urdf(urdf: str | Path) -> Path:
    path = Path(urdf).expanduser()
    if path.is_file():
        return path.resolve()
    name = str(urdf)
    looks_like_name = isinstance(urdf, str) and "/" not in name and "\\" not in name and path.suffix == ""
    if looks_like_name:
        shipped = ASSETS / name / f"{name}.urdf"
        if shipped.is_file():
            return shipped
        shipped_names = ", ".join(shipped_robots())
        raise ClaspError(f"no URDF file '{name}' and no shipped robot of that name (shipped: {shipped_names})")
    if path.is_dir():
        raise ClaspError("is a folder, not a URDF file", path)
    raise ClaspError("URDF file not found", path)


def _attr(el: ET.Element, name: str, path: Path, what: str) -> str:
    value = el.get(name)
    if value is None or not value.strip():
        raise ClaspError(f"{what} without a '{name}' attribute", path)
    return value.strip()


def _floats(el: ET.Element | None, name: str, count: int, default: str | None, path: Path, what: str) -> np.ndarray:
    text = default if el is None or el.get(name) is None else el.get(name)
    if text is None:
        raise ClaspError(f"{what} has no '{name}' attribute", path)
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise ClaspError(f"{what} {name}='{text}' is not {count} numbers", path) from None
    if len(values) != count or not np.all(np.isfinite(values)):
        raise ClaspError(f"{what} {name}='{text}' is not {count} finite numbers", path)
    return values


def _origin(el: ET.Element, path: Path, what: str) -> np.ndarray:
    """(4, 4) transform of the ``<origin xyz rpy>`` child of ``el`` (identity when absent)."""
    origin = el.find("origin")
    xyz = _floats(origin, "xyz", 3, "0 0 0", path, f"{what} <origin>")
    rpy = _floats(origin, "rpy", 3, "0 0 0", path, f"{what} <origin>")
    return make_transform(rpy_to_matrix(*rpy), xyz)


def _parse_joints(root: ET.Element, links: list[str], path: Path) -> dict[str, JointSpec]:
    """Every ``<joint>``, checked to form one tree over ``links``. Movable joints without ``<axis>``
    get the URDF default (1, 0, 0)."""
    if not links:
        raise ClaspError("URDF has no <link>", path)
    if len(set(links)) != len(links):
        raise ClaspError(f"URDF repeats link names {sorted({n for n in links if links.count(n) > 1})}", path)
    joints: dict[str, JointSpec] = {}
    parent_of: dict[str, str] = {}
    for el in root.findall("joint"):
        name = _attr(el, "name", path, "<joint>")
        what = f"joint '{name}'"
        kind = _attr(el, "type", path, what)
        if kind not in _SUPPORTED_JOINTS:
            raise ClaspError(f"{what} has type '{kind}' (supported: {', '.join(_SUPPORTED_JOINTS)})", path)
        if name in joints:
            raise ClaspError(f"joint name '{name}' is used twice", path)
        ends = []
        for tag in ("parent", "child"):
            end = el.find(tag)
            if end is None:
                raise ClaspError(f"{what} has no <{tag}>", path)
            link = _attr(end, "link", path, f"{what} <{tag}>")
            if link not in links:
                raise ClaspError(f"{what} names {tag} link '{link}', which the URDF does not define", path)
            ends.append(link)
        parent, child = ends
        if child in parent_of:
            raise ClaspError(f"link '{child}' is the child of two joints ({parent_of[child]}, {name})", path)
        parent_of[child] = name
        axis = np.array([1.0, 0.0, 0.0])
        lower = upper = 0.0
        if kind in _MOVABLE:
            axis = _floats(el.find("axis"), "xyz", 3, "1 0 0", path, f"{what} <axis>")
            norm = np.linalg.norm(axis)
            if norm < 1e-9:
                raise ClaspError(f"{what} has a zero <axis>", path)
            axis = axis / norm
            if kind == "continuous":
                lower, upper = -math.pi, math.pi
            else:
                limit = el.find("limit")
                if limit is None:
                    raise ClaspError(f"{kind} {what} has no <limit lower upper>", path)
                lower = float(_floats(limit, "lower", 1, "0", path, f"{what} <limit>")[0])
                upper = float(_floats(limit, "upper", 1, "0", path, f"{what} <limit>")[0])
                if lower > upper:
                    raise ClaspError(f"{what} has lower limit {lower} above upper limit {upper}", path)
        joints[name] = JointSpec(name, kind, parent, child, _origin(el, path, what), axis, lower, upper)
    if not joints:
        raise ClaspError("URDF has no <joint>: nothing to build a kinematic chain from", path)
    roots = [link for link in links if link not in parent_of]
    if len(roots) != 1:
        detail = f"roots {', '.join(roots)}" if roots else "no root (a cycle)"
        raise ClaspError(f"URDF links do not form one tree ({detail})", path)
    for link in links:  # every link must lead up to the root
        above = {link}
        while link in parent_of:
            link = joints[parent_of[link]].parent
            if link in above:
                raise ClaspError(f"URDF links do not form one tree (a cycle through '{link}')", path)
            above.add(link)
    return joints


def _parse_collision(col: ET.Element, link: str, path: Path, roots: list[Path]) -> CollisionShape:
    what = f"link '{link}' <collision>"
    T = _origin(col, path, what)
    geometry = col.find("geometry")
    shapes = list(geometry) if geometry is not None else []
    if len(shapes) != 1:
        raise ClaspError(f"{what} needs exactly one shape inside <geometry>", path)
    shape = shapes[0]
    what = f"{what} <{shape.tag}>"

    def positive(name: str, count: int) -> np.ndarray:
        values = _floats(shape, name, count, None, path, what)
        if np.any(values <= 0):
            raise ClaspError(f"{what} {name} must be positive, got {shape.get(name)}", path)
        return values

    if shape.tag == "box":
        return CollisionShape("box", T, size=positive("size", 3))
    if shape.tag == "cylinder":
        return CollisionShape("cylinder", T, radius=positive("radius", 1).item(), length=positive("length", 1).item())
    if shape.tag == "sphere":
        return CollisionShape("sphere", T, radius=positive("radius", 1).item())
    if shape.tag == "mesh":
        filename = _attr(shape, "filename", path, what)
        scale = _floats(shape, "scale", 3, "1 1 1", path, what)
        if np.any(scale == 0):
            raise ClaspError(f"{what} scale has a zero entry", path)
        return CollisionShape("mesh", T, path=_resolve_mesh(filename, roots, path, link), scale=scale)
    raise ClaspError(f"{what}: unsupported shape (box, cylinder, sphere, mesh)", path)


def _resolve_mesh(filename: str, roots: list[Path], urdf: Path, link: str) -> Path:
    """Absolute path of a URDF mesh filename; ClaspError naming it and the URDF when not found."""
    if filename.startswith("file://"):
        candidates = [Path(filename[len("file://") :])]
    elif filename.startswith("package://"):
        package, _, rel = filename[len("package://") :].partition("/")
        candidates = [c for root in roots for c in (root / package / rel, root / rel)]
    elif Path(filename).is_absolute():
        candidates = [Path(filename)]
    else:
        candidates = [root / filename for root in roots]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    if len(candidates) == 1:
        searched = "no such file"
    else:
        n_search = len(roots) - len(urdf.parent.parents) - 1
        searched = f"searched the URDF's folder, its parents and {n_search} search paths; add a search path"
    raise ClaspError(f"mesh '{filename}' of link '{link}' not found ({searched})", urdf)
