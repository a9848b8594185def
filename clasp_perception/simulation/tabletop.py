"""A small analytic tabletop scene: a table with primitive objects on it, rendered to frames.

Used by the tests (ground truth with known geometry), the perception benchmark and the example
log. The scene simulator of the project builds richer scenes on the same renderer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import open3d as o3d

from clasp_perception.simulation.render import look_at, render_depth_and_labels
from clasp_perception.types import CameraIntrinsics, RGBDFrame

DEFAULT_CAMERA = CameraIntrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5, depth_scale=1000.0)
ROBOT_LABEL = 65535
"""Render label of the robot's meshes (masked out of every frame; object labels stay below it)."""


@dataclass
class SceneObject:
    """A world-frame watertight mesh with its mask label (>= 1), name and class.

    T_world_object: (4, 4) pose of the object's own frame (``mesh`` = that pose applied to the
    object-frame mesh); identity for meshes built directly in the world frame. handle_points:
    (K, 3) world-frame points on a handle, or None.
    """

    label: int
    name: str
    mesh: o3d.geometry.TriangleMesh
    object_class: str = ""
    T_world_object: np.ndarray = field(default_factory=lambda: np.eye(4))
    handle_points: np.ndarray | None = None


@dataclass
class TabletopScene:
    """Objects on a table whose top is the plane z = table_height (world frame, z up)."""

    objects: list[SceneObject]
    table: o3d.geometry.TriangleMesh
    table_height: float
    colors: dict[int, tuple[int, int, int]] = field(default_factory=dict)

    def render(
        self,
        intrinsics: CameraIntrinsics,
        T_world_camera: np.ndarray,
        t: float = 0.0,
        index: int = 0,
        robot: Sequence[o3d.geometry.TriangleMesh] = (),
    ) -> RGBDFrame:
        """A noise-free frame: z-depth, instance mask and a flat-shaded RGB image. ``robot``: the
        robot's world-frame meshes, rendered (they hide what lies behind them) and then masked out
        as a real pipeline masks the arm by rendering its model: their pixels get no depth reading
        and label 0 (grey in RGB), so that no robot point reaches perception."""
        meshes = [(0, self.table)] + [(o.label, o.mesh) for o in self.objects] + [(ROBOT_LABEL, m) for m in robot]
        depth, labels = render_depth_and_labels(meshes, intrinsics, T_world_camera)
        arm = labels == ROBOT_LABEL
        depth[arm], labels[arm] = 0.0, 0
        rgb = np.zeros((*depth.shape, 3), dtype=np.uint8)
        rgb[depth > 0] = (150, 120, 90)
        rgb[arm] = (200, 200, 205)
        for obj in self.objects:
            rgb[labels == obj.label] = self.colors.get(obj.label, (60 + 40 * obj.label % 200, 160, 200))
        return RGBDFrame(
            t=t, depth=depth, intrinsics=intrinsics, T_world_camera=T_world_camera, rgb=rgb, mask=labels, index=index
        )


def box_mesh(size, center_xy, table_height: float, yaw: float = 0.0) -> o3d.geometry.TriangleMesh:
    """A box of size (sx, sy, sz) m standing on the table, centred at center_xy, rotated by yaw."""
    sx, sy, sz = size
    mesh = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
    mesh.translate([-sx / 2, -sy / 2, 0.0])
    mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz([0, 0, yaw]), center=[0, 0, 0])
    mesh.translate([center_xy[0], center_xy[1], table_height])
    return mesh


def cylinder_mesh(
    radius: float, height: float, center_xy, table_height: float, resolution: int = 64
) -> o3d.geometry.TriangleMesh:
    """An upright cylinder standing on the table."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=radius, height=height, resolution=resolution, split=1)
    mesh.translate([center_xy[0], center_xy[1], table_height + height / 2])
    return mesh


def box_and_cylinder_scene(table_height: float = 0.0) -> TabletopScene:
    """A 10×16×12 cm box and a 4 cm radius, 15 cm tall cylinder on a 1.2×1.2 m table, in front of a
    robot at the origin (objects about 0.7 m ahead along +x)."""
    box = box_mesh((0.10, 0.16, 0.12), (0.70, 0.15), table_height, yaw=0.3)
    cylinder = cylinder_mesh(0.04, 0.15, (0.75, -0.15), table_height)
    table = o3d.geometry.TriangleMesh.create_box(1.2, 1.2, 0.05)
    table.translate([0.2, -0.6, table_height - 0.05])
    objects = [SceneObject(1, "box", box, "box"), SceneObject(2, "cylinder", cylinder, "cylinder")]
    return TabletopScene(objects=objects, table=table, table_height=table_height)


def head_camera_pose(
    target=(0.72, 0.0, 0.05), distance: float = 0.75, elevation_deg: float = 45.0, azimuth_deg: float = 0.0
) -> np.ndarray:
    """T_world_camera of a camera looking at ``target`` from ``distance`` m, ``elevation_deg`` above
    the horizontal, from the robot side (azimuth 0 = from -x)."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    offset = distance * np.array([-np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el)])
    target = np.asarray(target, dtype=np.float64)
    return look_at(target + offset, target)
