"""Ground-truth shapes of a simulated log's objects on any object grid, for metrics and for the
privileged baselines.

A voxel is occupied by an object when its centre is inside the object's mesh (ray parity, 3 rays)
or within SURFACE_BAND voxel sizes of its surface: the rule of the priors' training data
(:class:`clasp_perception.priors.data.MeshVoxelizer`), here for grids in any pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
import torch.nn.functional as F

from clasp_perception.errors import ClaspError
from clasp_perception.io.native import read_triangle_mesh
from clasp_perception.priors.data import SURFACE_BAND
from clasp_perception.types import ObjectObservation, invert_transform, transform_points


@dataclass(eq=False)
class GroundTruthObject:
    """One object of a log's groundtruth/objects.json: ``id`` its mask label, ``mesh`` the file,
    ``T_world_object`` (4, 4). ``scene`` holds the mesh in the object frame (scale applied), ``lo``,
    ``hi`` (3,) its bounding box there."""

    id: int
    name: str
    object_class: str
    mesh: Path
    T_world_object: np.ndarray
    scene: o3d.t.geometry.RaycastingScene
    lo: np.ndarray
    hi: np.ndarray

    def object_points(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) float64 object-frame coordinates of world points (N, 3)."""
        return transform_points(invert_transform(self.T_world_object), np.asarray(points_world, dtype=np.float64))

    def surface_distance(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) distance (m) from world points (N, 3) to the mesh surface."""
        query = o3d.core.Tensor(self.object_points(points_world).astype(np.float32))
        return self.scene.compute_distance(query).numpy()

    def occupied(self, points_object: np.ndarray, band: float) -> np.ndarray:
        """(N,) bool: object-frame points (N, 3) inside the mesh or within ``band`` (m) of its surface."""
        query = o3d.core.Tensor(points_object.astype(np.float32))
        inside = self.scene.compute_occupancy(query, nsamples=3).numpy() > 0
        return inside | (self.scene.compute_distance(query).numpy() < band)


def _load_object(entry: dict) -> GroundTruthObject:
    """A GroundTruthObject from one entry of LogReader.groundtruth(); ClaspError naming the mesh
    file if it cannot be read or has no triangles."""
    path = Path(entry["mesh"])
    mesh = read_triangle_mesh(path)
    vertices = np.asarray(mesh.vertices) * np.asarray(entry.get("scale", (1.0, 1.0, 1.0)), dtype=np.float64)
    if not np.all(np.isfinite(vertices)):
        raise ClaspError("mesh file has non-finite vertices", path)
    scene = o3d.t.geometry.RaycastingScene()
    triangles = np.asarray(mesh.triangles, dtype=np.uint32)
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles))
    return GroundTruthObject(
        id=int(entry["id"]),
        name=str(entry["name"]),
        object_class=str(entry["class"]),
        mesh=path,
        T_world_object=np.asarray(entry["T_world_object"], dtype=np.float64),
        scene=scene,
        lo=vertices.min(axis=0),
        hi=vertices.max(axis=0),
    )


class GroundTruth:
    """The ground-truth objects of a log, each mesh read once.

    ``objects``: the list LogReader.groundtruth() returns (dicts with "id", "name", "class", "mesh"
    path, optional "scale" (3,) applied to the vertices before the pose, "T_world_object" (4, 4)).
    """

    def __init__(self, objects: list[dict]):
        self.objects = [_load_object(entry) for entry in objects]

    @classmethod
    def from_log(cls, reader) -> GroundTruth | None:
        """The ground truth of a log reader; None when ``reader`` is None or its log has none (a real
        recording, a TUM folder, an empty objects.json)."""
        objects = reader.groundtruth() if reader is not None else None
        return cls(objects) if objects else None

    @property
    def ids(self) -> list[int]:
        return [obj.id for obj in self.objects]

    def object(self, object_id: int) -> GroundTruthObject:
        """The object with ground-truth id (mask label) ``object_id``; ClaspError if there is none."""
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise ClaspError(f"no ground-truth object with id {object_id!r} (ids: {self.ids})")

    def voxels(self, object_id: int, shape, voxel_size: float, T_world_grid: np.ndarray) -> torch.Tensor:
        """(X, Y, Z) torch.bool: the voxels of the grid of ``shape`` placed by T_world_grid (4, 4)
        that ground-truth object ``object_id`` occupies (centre inside or within SURFACE_BAND voxel
        sizes of the surface). Only centres near the mesh's bounding box are queried."""
        obj = self.object(object_id)
        shape = tuple(int(n) for n in shape)
        centres_grid = (np.indices(shape).reshape(3, -1).T + 0.5) * voxel_size
        centres = transform_points(invert_transform(obj.T_world_object) @ T_world_grid, centres_grid)
        band = SURFACE_BAND * voxel_size
        near = np.flatnonzero(np.all((centres > obj.lo - band) & (centres < obj.hi + band), axis=1))
        occupied = np.zeros(len(centres), dtype=bool)
        if len(near):
            occupied[near] = obj.occupied(centres[near], band)
        return torch.from_numpy(occupied.reshape(shape))


def match_objects(observations: list[ObjectObservation], groundtruth: GroundTruth) -> dict[int, int]:
    """{observation object_id: ground-truth id}.

    When every observation's id is a ground-truth id (the mask segmenter labels objects with the
    masks' ids), ids are matched as they are. Otherwise each observation is scored against each
    ground-truth object by the mean distance from its visible points (world) to the object's mesh
    surface, and pairs are taken closest first, each ground-truth object at most once; observations
    left over when ground-truth objects run out take their closest one. Observations without points
    are left out.
    """
    gt_ids = groundtruth.ids
    if all(obs.object_id in gt_ids for obs in observations):
        return {obs.object_id: obs.object_id for obs in observations}
    seen = [obs for obs in observations if len(obs.points_world)]
    if not seen or not gt_ids:
        return {}
    cost = np.array([[obj.surface_distance(obs.points_world).mean() for obj in groundtruth.objects] for obs in seen])
    mapping: dict[int, int] = {}
    used: set[int] = set()
    for flat in np.argsort(cost, axis=None, kind="stable"):
        o, g = divmod(int(flat), len(gt_ids))
        if o not in mapping and g not in used:
            mapping[o] = g
            used.add(g)
    return {obs.object_id: gt_ids[mapping.get(o, int(np.argmin(cost[o])))] for o, obs in enumerate(seen)}


def contacted_voxels(gt_voxels: torch.Tensor, chs: torch.Tensor) -> torch.Tensor:
    """(X, Y, Z) bool: the true contact voxels of a collision hypothesis set, both (X, Y, Z) bool on
    the same grid. The ground-truth voxels in the CHS; when there are none although both are
    non-empty (the CHS grazes the object between voxels), the ground-truth voxels within one voxel
    of the CHS (its 26-neighbourhood dilation); empty when those are none either."""
    contact = gt_voxels & chs
    if contact.any() or not gt_voxels.any() or not chs.any():
        return contact
    dilated = F.max_pool3d(chs[None, None].float(), kernel_size=3, stride=1, padding=1)[0, 0] > 0
    return gt_voxels & dilated
