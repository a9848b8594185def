"""The simulated world as the probing planner and the closed loop (clasp_perception.active) query it:
the robot against world-frame object meshes and the table (python-fcl), seen from the head camera
(open3d ray casts), and the closest points of the objects' surfaces."""

from __future__ import annotations

from typing import TYPE_CHECKING

import fcl
import numpy as np
import open3d as o3d

from clasp_perception.robot.collision import RobotCollider, mesh_collision_object

if TYPE_CHECKING:
    from clasp_perception.robot.model import RobotModel

CLEARANCE = 0.01  # m: pre-contact and goal configurations keep this far from everything


class MeshScene:
    """The simulated world as the simulator knows it: the robot against world-frame object meshes
    and the table (fcl), seen from ``camera`` (3,) world (open3d ray casts)."""

    def __init__(self, model: RobotModel, objects, table, camera: np.ndarray):
        self.collider = RobotCollider(model)
        self.objects = [mesh_collision_object(m) for m in objects]
        self.table = mesh_collision_object(table)
        self.everything = [*self.objects, self.table]
        self.table_top = float(np.asarray(table.vertices)[:, 2].max())
        self.camera = camera
        self.rays = o3d.t.geometry.RaycastingScene()
        for mesh in objects:
            self.rays.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        self.meshes = [(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles)) for m in objects]
        self.tops = [float(v[:, 2].max()) for v, _ in self.meshes]

    def free(self, q: np.ndarray) -> bool:
        return not self.collider.in_collision(q, self.everything)

    def first_collision(self, samples: np.ndarray) -> int | None:
        """Index of the first of the samples (K, n) in collision with an object or the table, None
        when all are free."""
        return next((k for k, q in enumerate(samples) if not self.free(q)), None)

    def clear(self, q: np.ndarray) -> bool:
        """Whether q keeps CLEARANCE from objects and table."""
        return self.collider.min_distance(q, self.everything) >= CLEARANCE

    def _camera_rays(self, points: np.ndarray) -> tuple[np.ndarray, dict]:
        """Distances (N,) from the camera to world points (N, 3) and open3d's hits of their rays."""
        offset = points - self.camera
        dist = np.linalg.norm(offset, axis=1)
        rays = np.concatenate([np.broadcast_to(self.camera, points.shape), offset / dist[:, None]], axis=1)
        return dist, self.rays.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))

    def hidden_depth(self, points: np.ndarray) -> np.ndarray:
        """(N,) m of object surface in front of world points (N, 3) seen from the camera: the
        distance to the point minus the distance to the first surface its ray meets (≈ 0 visible)."""
        dist, hits = self._camera_rays(points)
        return dist - np.minimum(hits["t_hit"].numpy().astype(np.float64), dist)

    def first_seen(self, points: np.ndarray) -> np.ndarray:
        """(N,) index of the object whose surface the camera ray to each world point (N, 3) meets
        first (-1: none)."""
        _, hits = self._camera_rays(points)
        ids = hits["geometry_ids"].numpy().astype(np.int64)
        return np.where(np.isfinite(hits["t_hit"].numpy()), ids, -1)

    def outward(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """normals (N, 3) at surface points (N, 3), flipped where they point into an object."""
        probe = (points + 2e-3 * normals).astype(np.float32)
        inside = self.rays.compute_occupancy(o3d.core.Tensor(probe)).numpy() > 0
        return np.where(inside[:, None], -normals, normals)

    def closest(self, point: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Closest object surface point (3,), its outward normal (3,) and the object's index."""
        found = self.rays.compute_closest_points(o3d.core.Tensor(point[None].astype(np.float32)))
        p = found["points"].numpy()[0].astype(np.float64)
        n = found["primitive_normals"].numpy()[0].astype(np.float64)
        n = self.outward(p[None], n[None] / np.linalg.norm(n))[0]
        return p, n, int(found["geometry_ids"].numpy()[0])

    def sample_surface(self, index: int, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Area-weighted random points (count, 3) on object ``index`` and their outward normals."""
        vertices, triangles = self.meshes[index]
        corners = vertices[triangles]  # (T, 3, 3)
        cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        area = np.linalg.norm(cross, axis=1)
        pick = rng.choice(len(triangles), size=count, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
        c = corners[pick]
        points = (1 - r1)[:, None] * c[:, 0] + (r1 * (1 - r2))[:, None] * c[:, 1] + (r1 * r2)[:, None] * c[:, 2]
        normals = cross[pick] / np.maximum(area[pick], 1e-18)[:, None]
        return points, self.outward(points, normals)

    def contact(self, q: np.ndarray) -> tuple[str, np.ndarray, np.ndarray, int] | None:
        """At a configuration in collision: the most proximal link touching an object, the contact
        point on the object's surface (3,), its outward normal (3,) and the object's index; None
        when the table is touched or fcl reports no contact position."""
        if self.collider.in_collision(q, [self.table]):
            return None
        link = self.collider.colliding_links(q, self.objects)[0]
        request = fcl.CollisionRequest(num_max_contacts=32, enable_contact=True)
        positions = []
        for shape in self.collider.posed_shapes(q, [link]):
            for obj in self.objects:
                result = fcl.CollisionResult()
                fcl.collide(shape, obj, request, result)
                positions.extend(c.pos for c in result.contacts)
        if not positions:
            return None
        point, normal, index = self.closest(np.mean(positions, axis=0))
        return link, point, normal, index
