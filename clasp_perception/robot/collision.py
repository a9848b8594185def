"""Exact robot–object collision and distance queries with python-fcl.

Robot shapes are fcl primitives (Box, Cylinder, Sphere) or BVH meshes placed by forward kinematics
(``T_world_shape = T_world_link @ T_link_shape``). Objects are triangle meshes in the world frame,
given as Open3D meshes or as prebuilt fcl objects (:func:`mesh_collision_object`; build them once
when querying many configurations). Object meshes are surfaces: a robot shape wholly inside a
closed object mesh, touching none of its triangles, is not reported as colliding.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence, Union

import fcl
import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.robot.model import CollisionShape, RobotModel

if TYPE_CHECKING:
    import open3d

CollisionObjects = Sequence[Union["open3d.geometry.TriangleMesh", fcl.CollisionObject]]


def mesh_collision_object(mesh: open3d.geometry.TriangleMesh) -> fcl.CollisionObject:
    """fcl BVH object of a triangle mesh whose vertices are in the world frame."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    triangles = np.asarray(mesh.triangles, dtype=np.int32)
    if len(triangles) == 0:
        raise ClaspError("collision object mesh has no triangles")
    return fcl.CollisionObject(_bvh(vertices, triangles), fcl.Transform())


def _bvh(vertices: np.ndarray, triangles: np.ndarray) -> fcl.BVHModel:
    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(triangles))
    model.addSubModel(vertices, triangles)
    model.endModel()
    return model


def _geometry(shape: CollisionShape) -> tuple[fcl.CollisionGeometry, np.ndarray]:
    """fcl geometry of a shape and its (4, 4) pose in the link frame (meshes come in the link frame)."""
    if shape.kind == "box":
        return fcl.Box(*shape.size), shape.T_link_shape
    if shape.kind == "cylinder":
        return fcl.Cylinder(shape.radius, shape.length), shape.T_link_shape
    if shape.kind == "sphere":
        return fcl.Sphere(shape.radius), shape.T_link_shape
    mesh = shape.to_mesh()
    return _bvh(np.asarray(mesh.vertices), np.asarray(mesh.triangles, dtype=np.int32)), np.eye(4)


class RobotCollider:
    """fcl collision objects for every collision shape of ``model``, posed per configuration."""

    def __init__(self, model: RobotModel):
        self.model = model
        self._shapes: list[tuple[str, np.ndarray, fcl.CollisionObject]] = []
        for link, shapes in model.collision.items():
            for shape in shapes:
                geometry, T_link_geometry = _geometry(shape)
                self._shapes.append((link, T_link_geometry, fcl.CollisionObject(geometry, fcl.Transform())))

    def _place(self, q) -> None:
        """Pose every robot shape for one configuration q ((n,) in model.joint_names order)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        self.model.check_configurations(q, "configuration")
        poses = self.model.forward_kinematics(q)
        for link, T_link_geometry, obj in self._shapes:
            T = poses[link][0].numpy() @ T_link_geometry
            obj.setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))

    def posed_shapes(self, q, links: Sequence[str] | None = None) -> list[fcl.CollisionObject]:
        """fcl objects of the shapes of ``links`` (default all) posed at q ((n,)); they stay valid
        until the next query re-poses them."""
        self._place(q)
        return [obj for link, _, obj in self._shapes if links is None or link in links]

    def _pairs(self, q, objects: CollisionObjects):
        self._place(q)
        prepared = [o if isinstance(o, fcl.CollisionObject) else mesh_collision_object(o) for o in objects]
        for link, _, robot_obj in self._shapes:
            for obj in prepared:
                yield link, robot_obj, obj

    def in_collision(self, q, objects: CollisionObjects) -> bool:
        """Whether the robot at q ((n,)) touches or intersects any of ``objects``."""
        return any(_collide(a, b) for _, a, b in self._pairs(q, objects))

    def colliding_links(self, q, objects: CollisionObjects) -> list[str]:
        """Links (in model.link_names order) that touch or intersect any of ``objects`` at q ((n,))."""
        hit = {link for link, a, b in self._pairs(q, objects) if _collide(a, b)}
        return [link for link in self.model.link_names if link in hit]

    def min_distance(self, q, objects: CollisionObjects) -> float:
        """Smallest distance (m) between the robot at q ((n,)) and ``objects``; 0.0 in collision,
        inf without robot shapes or objects."""
        best = float("inf")
        for _, a, b in self._pairs(q, objects):
            if _collide(a, b):
                return 0.0
            best = min(best, fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult()))
        return best


def _collide(a: fcl.CollisionObject, b: fcl.CollisionObject) -> bool:
    return fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
