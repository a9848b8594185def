"""The paper's simulated scenes by name (section 5.2), built from the shape library.

The robot's base is the world origin (z up). A 1.2 × 1.2 m table has its top at z = 0.25 m; the
objects stand on it about 0.6–0.7 m in front of the robot; the camera sits at the robot's head,
(0, 0, 0.43), at the objects' height, looking at them, so that it sees their front faces
(shallow_box and deep_box give nearly the same image). Objects with a handle (shape frame +y)
are turned so that the handle points away from the camera; the user's mesh (scene "mesh") is
turned so that its most informative side is hidden (:func:`hidden_side_yaw`). Each seed jitters
positions (±1 cm) and yaw (±5°) and samples the random shapes' dimensions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import open3d as o3d

from clasp_perception.errors import ClaspError
from clasp_perception.simulation import shapes
from clasp_perception.simulation.render import look_at, render_depth_and_labels
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA, SceneObject, TabletopScene
from clasp_perception.types import make_transform, transform_points

TABLE_TOP = 0.25
HEAD_CAMERA = np.array([0.0, 0.0, 0.43])
"""At the height of the objects (paper 5.1): 3 cm below the tops of the Cheez-It boxes (table top
0.25 m + 0.21 m), so that the camera does not see their top faces and a deep box looks like a
shallow one. From 0.5 m it saw the 18 cm top face of deep_box and the prior completed its depth
from vision alone: vision-only Chamfer 0.93 cm there (docs/results_session5, commit 9664089; 3
seeds, 16 particles) against 1.22 cm from here (docs/results; 5 seeds, 50 particles)."""
CHEEZIT = shapes.CHEEZIT_SIZE  # depth along the view, width, height (m)


def table_mesh() -> o3d.geometry.TriangleMesh:
    """The table: 1.2 x 1.2 x 0.05 m, top at z = TABLE_TOP, front edge 0.15 m ahead of the robot."""
    table = o3d.geometry.TriangleMesh.create_box(1.2, 1.2, 0.05)
    table.translate([0.15, -0.6, TABLE_TOP - 0.05])
    return table


def _place(rng: np.random.Generator, shape: shapes.Shape, label: int, xy, yaw: float | None = None) -> SceneObject:
    """Stand ``shape`` on the table at xy (jittered); yaw None = handle (+y) away from the camera."""
    x, y = np.asarray(xy, dtype=np.float64) + rng.uniform(-0.01, 0.01, size=2)
    if yaw is None:  # object +y along the horizontal direction from the camera to the object
        yaw = math.atan2(y - HEAD_CAMERA[1], x - HEAD_CAMERA[0]) - math.pi / 2
    yaw += math.radians(rng.uniform(-5.0, 5.0))
    return _standing(shape, label, (x, y), yaw)


def _standing(shape: shapes.Shape, label: int, xy, yaw: float) -> SceneObject:
    """``shape`` on the table, its object frame at world (x, y, TABLE_TOP) m turned by ``yaw`` rad about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = make_transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), [xy[0], xy[1], TABLE_TOP])
    mesh = o3d.geometry.TriangleMesh(shape.mesh).transform(T)
    handle = None if shape.handle_points is None else transform_points(T, shape.handle_points)
    return SceneObject(label, shape.name, mesh, shape.object_class, T, handle)


def _facing(xy) -> float:
    """Yaw that turns an object's -x face (a box's front) towards the camera."""
    return math.atan2(xy[1] - HEAD_CAMERA[1], xy[0] - HEAD_CAMERA[0])


def shallow_box(rng):
    """One Cheez-It box (6 cm deep, 16 wide, 21 tall) facing the camera."""
    return [_place(rng, shapes.box(CHEEZIT), 1, (0.62, 0.0), _facing((0.62, 0.0)))]


def deep_box(rng):
    """Three Cheez-It boxes one behind the other: the camera sees what it sees of shallow_box."""
    stack = shapes.stacked_boxes([CHEEZIT] * 3)
    return [_place(rng, stack, 1, (0.62 + CHEEZIT[0], 0.0), _facing((0.62, 0.0)))]


def mug(rng):
    """A mug (random dimensions) with its handle turned away from the camera."""
    return [_place(rng, shapes.mug(rng), 1, (0.62, 0.05))]


def mug_handle(rng):
    """A mug whose hidden handle is turned 20–25° from straight away, probed at the handle.

    The turn goes either way, then the ±5° jitter: the handle stays hidden, but not where a
    prior's samples put it by default. The probes aim at the handle (SceneSpec.probe_handles), so
    contact has handle hypotheses to choose among."""
    x, y = 0.62, 0.05
    away = math.atan2(y - HEAD_CAMERA[1], x - HEAD_CAMERA[0]) - math.pi / 2
    turn = math.radians(rng.uniform(20.0, 25.0)) * rng.choice([-1.0, 1.0])
    return [_place(rng, shapes.mug(rng), 1, (x, y), away + turn)]


def pitcher(rng):
    """A YCB-like pitcher with its handle turned away from the camera."""
    return [_place(rng, shapes.pitcher(rng), 1, (0.68, 0.0))]


def multi_object(rng):
    """A Cheez-It box and a drill-like object side by side."""
    box_xy, drill_xy = (0.64, 0.13), (0.62, -0.12)
    return [_place(rng, shapes.box(CHEEZIT), 1, box_xy, _facing(box_xy)), _place(rng, shapes.drill(rng), 2, drill_xy)]


def occluded_pair(rng):
    """Two Cheez-It boxes, one 4 cm behind the other and 10 cm to its right, both facing the
    camera: the front box hides a 6 cm strip of the back box. What lies behind the front box could
    be either (a deep front box or a wider back box), so a touch there has two candidates (the
    paper's multi-object ambiguity, section 4.3)."""
    front_xy = (0.56, 0.05)
    back_xy = (front_xy[0] + CHEEZIT[0] + 0.04, front_xy[1] - 0.10)
    yaw = _facing(((front_xy[0] + back_xy[0]) / 2, (front_xy[1] + back_xy[1]) / 2))
    return [_place(rng, shapes.box(CHEEZIT), 1, front_xy, yaw), _place(rng, shapes.box(CHEEZIT), 2, back_xy, yaw)]


MESH_SCENE = "mesh"
MESH_SCENE_PREFIX = "mesh:"


@dataclass(frozen=True)
class SceneSpec:
    """A simulated scene: its name, its builder (rng -> objects), whether the report checks that CLASP's
    Chamfer distance falls after each contact (``contact_checks``), and the training set of its
    objects' class (``object_class``, a priors.data dataset: "aab", "mugs", "pitchers"), whose
    checkpoint (PRIOR_CLASS, e.g. pssnet_mugs) a sweep uses by default where the prior ships it.
    ``probe_handles``: the simulator's probes aim at the objects' handles first
    (motions.ProbingConfig.target_handles)."""

    name: str
    build: Callable[[np.random.Generator], list[SceneObject]]
    contact_checks: bool = False
    object_class: str = "aab"
    probe_handles: bool = False

    def __post_init__(self):
        if not self.name or self.name == MESH_SCENE or self.name.startswith(MESH_SCENE_PREFIX):
            raise ClaspError(f"scene name {self.name!r} is empty or reserved for mesh scenes")


SCENES: dict[str, SceneSpec] = {
    spec.name: spec
    for spec in (
        SceneSpec("shallow_box", shallow_box, contact_checks=True),
        SceneSpec("deep_box", deep_box, contact_checks=True),
        SceneSpec("mug", mug, object_class="mugs"),
        SceneSpec("mug_handle", mug_handle, object_class="mugs", probe_handles=True),
        SceneSpec("pitcher", pitcher, object_class="pitchers"),
        SceneSpec("multi_object", multi_object),
        SceneSpec("occluded_pair", occluded_pair),
    )
}
"""The simulated scenes by name."""


MESH_SUFFIXES = (".obj", ".ply", ".stl")
MESH_XY = (0.65, 0.0)
HIDDEN_SIDE_YAWS = np.radians(np.arange(0.0, 360.0, 15.0))
SILHOUETTE_CAMERA = replace(  # DEFAULT_CAMERA at a quarter of its resolution (the same field of view)
    DEFAULT_CAMERA,
    width=DEFAULT_CAMERA.width // 4,
    height=DEFAULT_CAMERA.height // 4,
    fx=DEFAULT_CAMERA.fx / 4,
    fy=DEFAULT_CAMERA.fy / 4,
    cx=(DEFAULT_CAMERA.cx + 0.5) / 4 - 0.5,
    cy=(DEFAULT_CAMERA.cy + 0.5) / 4 - 0.5,
)


def hidden_side_yaw(shape: shapes.Shape, xy) -> float:
    """The yaw (rad, about world z, one of 0°, 15°, ..., 345°) at which ``shape``, standing with its
    object frame at world ``xy`` (m) on the table, hides its most informative side from the head
    camera (aimed by :func:`camera_pose` at the placed object, as in the scene).

    The view axis is the one with the smallest silhouette: object pixels in SILHOUETTE_CAMERA,
    summed over the yaw and its opposite (which see the same outline but for perspective). Of its
    two yaws, the one that turns the object's volume centroid towards the camera, so that what
    sticks out (a mug's handle) is behind the rest; then (a symmetric object) the smaller
    silhouette; then the smaller yaw.
    """
    pixels = np.array([_silhouette(_standing(shape, 1, xy, yaw)) for yaw in HIDDEN_SIDE_YAWS])
    axis = pixels + np.roll(pixels, -len(pixels) // 2)
    cx, cy = _volume_centroid(shape.mesh)[:2]  # from the object frame's origin (m)
    centroid_distance = np.zeros(len(pixels))
    if math.hypot(cx, cy) >= 1e-3:
        c, s = np.cos(HIDDEN_SIDE_YAWS), np.sin(HIDDEN_SIDE_YAWS)
        centroid = np.stack([xy[0] + c * cx - s * cy, xy[1] + s * cx + c * cy], axis=1)
        centroid_distance = np.linalg.norm(centroid - HEAD_CAMERA[:2], axis=1)
    return float(HIDDEN_SIDE_YAWS[np.lexsort((HIDDEN_SIDE_YAWS, pixels, centroid_distance, axis))[0]])


def _silhouette(obj: SceneObject) -> int:
    """Pixels of ``obj`` alone in SILHOUETTE_CAMERA at the head camera aimed at it."""
    _, labels = render_depth_and_labels([(obj.label, obj.mesh)], SILHOUETTE_CAMERA, camera_pose([obj]))
    return int(np.count_nonzero(labels))


def _volume_centroid(mesh: o3d.geometry.TriangleMesh) -> np.ndarray:
    """(3,) centroid of the solid bounded by a closed, consistently oriented mesh (mesh frame)."""
    corners = np.asarray(mesh.vertices)[np.asarray(mesh.triangles)]  # (T, 3, 3)
    volumes = np.linalg.det(corners)  # 6 × the signed volumes of the tetrahedra (origin, triangle)
    return (volumes @ corners.sum(axis=1)) / (4 * volumes.sum())


def mesh_folder_scenes(folder) -> list[tuple[str, Path]]:
    """The mesh files (.obj, .ply, .stl) directly in ``folder``, sorted by name, as
    ("mesh:<stem>", path) pairs. Raises ClaspError naming the folder if it is missing, is not a
    folder, holds no mesh file or holds two with the same stem."""
    folder = Path(folder)
    if not folder.exists():
        raise ClaspError("mesh folder not found", folder)
    if not folder.is_dir():
        raise ClaspError("not a folder (expected a folder of .obj, .ply or .stl meshes)", folder)
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise ClaspError("the folder holds no mesh file (.obj, .ply or .stl)", folder)
    seen: dict[str, Path] = {}
    for path in files:
        if path.stem in seen:
            raise ClaspError(f"two mesh files have the name '{path.stem}': {seen[path.stem].name}, {path.name}", folder)
        seen[path.stem] = path
    return [(MESH_SCENE_PREFIX + path.stem, path) for path in files]


def build_scene(
    name: str, seed: int = 0, mesh: str | None = None, scale=(1.0, 1.0, 1.0)
) -> tuple[TabletopScene, np.ndarray]:
    """The named scene and its camera pose T_world_camera (4, 4) looking at the objects.

    name "mesh": one object from the user's mesh file ``mesh`` (obj/ply/stl, scaled by ``scale``
    per axis), standing at MESH_XY with its most informative side hidden (:func:`hidden_side_yaw`,
    then the seed's jitter).
    """
    rng = np.random.default_rng(seed)
    if name == MESH_SCENE:
        if mesh is None:
            raise ClaspError("scene 'mesh' needs a mesh file (--mesh FILE)")
        shape = shapes.mesh_file(mesh, scale)
        objects = [_place(rng, shape, 1, MESH_XY, hidden_side_yaw(shape, MESH_XY))]
    elif name in SCENES:
        objects = SCENES[name].build(rng)
    else:
        raise ClaspError(f"unknown scene '{name}' (valid: {', '.join([*SCENES, MESH_SCENE])})")
    return TabletopScene(objects=objects, table=table_mesh(), table_height=TABLE_TOP), camera_pose(objects)


def camera_pose(objects: list[SceneObject]) -> np.ndarray:
    """T_world_camera of the head camera looking at the middle of the objects."""
    centres = np.array([np.asarray(o.mesh.get_axis_aligned_bounding_box().get_center()) for o in objects])
    return look_at(HEAD_CAMERA, centres.mean(axis=0))
