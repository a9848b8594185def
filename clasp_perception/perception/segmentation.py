"""Segmentation of an RGBD frame into objects, behind one small interface.

Two segmenters ship (both registered in the ``clasp_perception.segmenters`` entry-point group):

- :class:`TablePlaneClusterSegmenter`: removes the supporting plane found by Open3D's RANSAC and
  splits the points above it into objects by Euclidean clustering;
- :class:`MaskSegmenter`: takes the instance masks of the log (``masks/``), e.g. from an external
  segmenter.

Object ids are stable across the frames of a static scene: mask labels are kept as they are;
clusters are matched to the objects of earlier frames by the distance between centroids.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import open3d as o3d

from clasp_perception.errors import ClaspError
from clasp_perception.types import RGBDFrame


@dataclass
class Segmentation:
    """The objects found in one frame.

    labels: (H, W) int32, the object id seen at each pixel (0 = table, background or no reading).
    object_ids: the ids present in ``labels``, ascending.
    support_height: world z (m) of the supporting surface under the objects when known, else None.
    """

    labels: np.ndarray
    object_ids: list[int]
    support_height: float | None = None


@runtime_checkable
class Segmenter(Protocol):
    """Turns frames of one static scene, in order, into :class:`Segmentation`\\ s with stable ids."""

    def segment(self, frame: RGBDFrame) -> Segmentation: ...


@dataclass
class MaskSegmenter:
    """Objects from the frame's instance mask (16-bit labels, 0 = background).

    min_pixels: labels covering fewer valid-depth pixels are dropped.
    """

    min_pixels: int = 50

    def segment(self, frame: RGBDFrame) -> Segmentation:
        if frame.mask is None:
            raise ClaspError(f"frame {frame.index} (t={frame.t}) has no instance mask; use a segmenter that needs none")
        flat = np.flatnonzero((frame.depth > 0) & (frame.mask > 0))
        seen = frame.mask.reshape(-1)[flat].astype(np.int32)
        keep = np.bincount(seen, minlength=1) >= self.min_pixels  # indexed by label
        keep[0] = False
        labels = np.zeros(frame.mask.size, dtype=np.int32)
        labels[flat] = np.where(keep[seen], seen, 0)
        return Segmentation(labels=labels.reshape(frame.mask.shape), object_ids=np.flatnonzero(keep).tolist())


@dataclass
class TablePlaneClusterSegmenter:
    """Table-plane removal (RANSAC) and Euclidean clustering of the points above it.

    plane_distance: RANSAC inlier distance (m). above_plane: points closer than this to the plane
    (or under it) belong to the table (m). cluster_tolerance: two points closer than this are in
    the same object (m). min_cluster_points: smaller clusters are dropped (noise, clutter).
    match_distance: a cluster whose centroid lies within this distance (m) of an object seen in an
    earlier frame keeps that object's id. ransac_points: RANSAC runs on this many sampled points.
    seed: for the sampling and RANSAC.
    """

    plane_distance: float = 0.01
    above_plane: float = 0.012
    cluster_tolerance: float = 0.02
    min_cluster_points: int = 200
    match_distance: float = 0.08
    ransac_points: int = 20000
    seed: int = 0
    _centroids: dict[int, np.ndarray] = field(default_factory=dict, init=False, repr=False)

    def segment(self, frame: RGBDFrame) -> Segmentation:
        points, pixels = frame.points_world()
        labels = np.zeros(frame.depth.shape, dtype=np.int32)
        if len(points) < 3:
            return Segmentation(labels=labels, object_ids=[])
        normal, offset = self._fit_plane(points)
        height = points @ normal + offset
        above = height > self.above_plane
        cluster_of_point = self._euclidean_clusters(points[above])
        ids = self._stable_ids(points[above], cluster_of_point)
        labels[pixels[above, 0], pixels[above, 1]] = ids
        object_ids = sorted(set(np.unique(ids).tolist()) - {0})
        support = None
        if abs(normal[2]) > 0.9:  # a horizontal table: its height under the objects
            support = float(-offset / normal[2])
        return Segmentation(labels=labels, object_ids=object_ids, support_height=support)

    def _fit_plane(self, points: np.ndarray) -> tuple[np.ndarray, float]:
        """Dominant plane as (unit normal pointing towards the camera side, offset): n·p + d = 0."""
        rng = np.random.default_rng(self.seed)
        sample = (
            points
            if len(points) <= self.ransac_points
            else points[rng.choice(len(points), self.ransac_points, replace=False)]
        )
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sample.astype(np.float64)))
        o3d.utility.random.seed(self.seed)
        (a, b, c, d), _ = cloud.segment_plane(self.plane_distance, ransac_n=3, num_iterations=200)
        normal = np.array([a, b, c])
        scale = np.linalg.norm(normal)
        normal, d = normal / scale, d / scale
        if normal[2] < 0:  # objects stand on the table: make "above" the world-up side
            normal, d = -normal, -d
        return normal.astype(np.float32), float(d)

    def _euclidean_clusters(self, points: np.ndarray) -> np.ndarray:
        """(M,) cluster index of each point, -1 for dropped ones.

        Points are first pooled into cells of half the tolerance; cells are linked by DBSCAN with
        min_points=1 (i.e. single-linkage Euclidean clustering) at the tolerance.
        """
        if len(points) == 0:
            return np.zeros(0, dtype=np.int64)
        cell = self.cluster_tolerance / 2
        coords = np.floor(points / cell).astype(np.int64)
        coords -= coords.min(axis=0)
        extent = coords.max(axis=0) + 1
        keys = (coords[:, 0] * extent[1] + coords[:, 1]) * extent[2] + coords[:, 2]  # one int64 per cell
        unique_keys, inverse = np.unique(keys, return_inverse=True)
        cells = np.stack(np.unravel_index(unique_keys, tuple(extent)), axis=1)
        centres = (cells + 0.5) * cell  # cell centres (offset frame: distances are what matter)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres))
        cell_cluster = np.asarray(cloud.cluster_dbscan(eps=self.cluster_tolerance, min_points=1))
        cluster = cell_cluster[inverse.ravel()]
        sizes = np.bincount(cluster, minlength=cell_cluster.max() + 1)
        cluster[sizes[cluster] < self.min_cluster_points] = -1
        return cluster

    def _stable_ids(self, points: np.ndarray, cluster: np.ndarray) -> np.ndarray:
        """(M,) object id per point (0 for dropped points), matched to earlier frames' objects."""
        ids = np.zeros(len(points), dtype=np.int32)
        clusters = [c for c in np.unique(cluster) if c >= 0]
        centroids = {c: points[cluster == c].mean(axis=0) for c in clusters}
        # Largest clusters first, each taking the nearest unclaimed earlier object.
        clusters.sort(key=lambda c: -int(np.sum(cluster == c)))
        claimed: set[int] = set()
        for c in clusters:
            best, best_d = None, self.match_distance
            for oid, centroid in self._centroids.items():
                d = float(np.linalg.norm(centroid - centroids[c]))
                if oid not in claimed and d < best_d:
                    best, best_d = oid, d
            if best is None:
                best = max(self._centroids, default=0) + 1
            claimed.add(best)
            self._centroids[best] = centroids[c]
            ids[cluster == c] = best
        return ids


def default_segmenter_name(log) -> str:
    """The segmenter a log calls for: "masks" when it carries instance masks (a format-v1 log with
    a mask column), else "table_clusters" (e.g. a TUM RGB-D folder)."""
    meta = log.meta
    return "masks" if meta is not None and meta.has_masks else "table_clusters"
