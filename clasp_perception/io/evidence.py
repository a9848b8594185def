"""Evidence from other stacks: segmented point clouds and robot point sets, read into CLASP.

A team with its own perception or robot voxelizer (GPU-Voxels, nvblox, its own segmentation)
hands CLASP an evidence folder (docs/evidence_format.md) instead of an RGBD log and a URDF:

- views: segmented world-frame point clouds with the camera origin each point was seen from.
  Each object's grid is placed from the first view that sees it (perception.voxelize's
  place_object_grid); its known-occupied voxels hold its points, its known-free voxels are
  those the rays from the origins to every point of every view pass through, up to a margin in
  front of the point (perception.voxelize.known_free_from_rays), less the occupied ones;
- measurements: per robot measurement the points the robot's body swept through and, for a
  contact, its points at contact (the collision hypothesis set before free space is removed);
  clasp.scene.Scene.add_point_evidence puts them on the objects' grids.

Frames: world = robot base, z up, metres, as everywhere in the package (clasp_perception.types).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import atomic_directory, write_json, write_npz
from clasp_perception.io.files import load_json, resolve_inside
from clasp_perception.io.groundtruth import read_objects
from clasp_perception.perception.voxelize import (
    GridConfig,
    known_free_from_rays,
    known_occupied_from_points,
    place_object_grid,
)
from clasp_perception.types import MAX_WORLD_COORDINATE, ObjectObservation, VoxelGrid

EVIDENCE_FORMAT = "clasp-evidence"
EVIDENCE_VERSION = 1
EVIDENCE_FILE = "evidence.json"
# floor_noise is the front end's (perception.voxelize.ObjectVolume): evidence points are taken as given
_GRID_CONFIG_KEYS = tuple(f.name for f in dataclasses.fields(GridConfig) if f.name != "floor_noise")


@dataclass
class EvidenceGrid:
    """How object grids are placed and carved: ``grid`` (perception.voxelize.GridConfig: its
    resolution, voxel size, behind, front margin and free_margin, the metres a voxel must lie in
    front of a point to be carved, default one voxel) and ``ray_radius``: voxels (a fraction of
    voxel_size, at most 0.5) from a voxel's centre within which a ray must pass to carve it (None:
    every voxel a ray enters). The default, a quarter voxel, comes closest to the front end's
    projective carving (which carves by voxel centre); clouds whose rays lie more than half a
    voxel apart at the objects need 0.5 or None."""

    grid: GridConfig = field(default_factory=GridConfig)
    ray_radius: float | None = 0.25

    def __post_init__(self):  # the grid's fields are checked by GridConfig itself
        r = self.ray_radius
        if r is not None and (isinstance(r, bool) or not isinstance(r, (int, float)) or not 0 <= r <= 0.5):
            raise ClaspError(f"grid ray_radius must be a number in 0..0.5 (voxels) or null, got {r!r}")

    def to_dict(self) -> dict:
        grid = self.grid.to_dict()
        return {**{k: grid[k] for k in _GRID_CONFIG_KEYS}, "ray_radius": self.ray_radius}


@dataclass
class PointView:
    """One segmented point cloud, world frame (m). points_world: (M, 3) float32; labels: (M,)
    int64, the object id of each point (0: no object, its ray still carves free space); origins:
    (3,) the camera position all points were seen from, or (M, 3) one origin per point."""

    points_world: np.ndarray
    labels: np.ndarray
    origins: np.ndarray

    def object_points(self, object_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(K, 3) points of one object and the (3,) camera position they were seen from (the mean
        origin where points carry their own)."""
        mine = self.labels == object_id
        points = self.points_world[mine]
        origin = self.origins if self.origins.ndim == 1 else self.origins[mine].mean(axis=0)
        return points, np.asarray(origin, dtype=np.float64)


@dataclass
class PointMeasurement:
    """One robot measurement as world-frame point sets (m). index: its place in the sequence; t:
    seconds (the contact's time, or the end of a free motion); swept_points: (N, 3) float32, points
    the robot's body passed through free of contact in this measurement (e.g. centres of the
    voxels a voxelizer swept; the union over measurements is taken); chs_points: (K, 3) float32,
    for a measurement that ended in contact the robot's points at contact, else None."""

    index: int
    t: float
    swept_points: np.ndarray
    chs_points: np.ndarray | None = None

    @property
    def ended_in_contact(self) -> bool:
        return self.chs_points is not None


@dataclass
class Evidence:
    """An evidence folder's content. objects: object id → floor z (world, m) under it, or None for
    its lowest point; groundtruth: the checked groundtruth/objects.json entries (as
    io.log_v1.LogReader.groundtruth gives them) or None; path: the folder read, or None."""

    objects: dict[int, float | None]
    views: list[PointView]
    measurements: list[PointMeasurement] = field(default_factory=list)
    grid: EvidenceGrid = field(default_factory=EvidenceGrid)
    groundtruth: list[dict] | None = None
    path: Path | None = None

    def observations(self) -> list[ObjectObservation]:
        """Per object id (ascending) its grids: placed from the first view that sees the object,
        occupied where its points of any view lie, free where the rays of every view carve (less
        occupied). ClaspError for an object no view sees."""
        config = self.grid.grid
        radius = None if self.grid.ray_radius is None else self.grid.ray_radius * config.voxel_size
        n = config.resolution
        observations = []
        for object_id, floor_z in sorted(self.objects.items()):
            seen = [view.object_points(object_id) for view in self.views]
            points = [p for p, _ in seen if len(p)]
            if not points:
                where = None if self.path is None else self.path / EVIDENCE_FILE
                raise ClaspError(f"object {object_id} has no point labelled with its id in any view", where)
            first, origin = next((p, o) for p, o in seen if len(p))
            T = place_object_grid(first, origin, config, floor_z)
            occupied = torch.zeros((n,) * 3, dtype=torch.bool)
            free = torch.zeros((n,) * 3, dtype=torch.bool)
            for view, (own, _) in zip(self.views, seen):
                occupied |= known_occupied_from_points(own, T, n, config.voxel_size)
                free |= known_free_from_rays(
                    view.points_world, view.origins, T, n, config.voxel_size, config.carve_margin, radius
                )
            observations.append(
                ObjectObservation(
                    object_id,
                    VoxelGrid(occupied, config.voxel_size, T.copy()),
                    VoxelGrid(free & ~occupied, config.voxel_size, T.copy()),
                    np.concatenate(points).astype(np.float32),
                )
            )
        return observations


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except FileNotFoundError:
        raise ClaspError("file not found", path) from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ClaspError(f"cannot read as .npz ({exc})", path) from None


def _points(arrays: dict, key: str, path: Path, rows: int | None = None) -> np.ndarray:
    """arrays[key] as finite (M, 3) float32 world points (M = ``rows`` where given)."""
    if key not in arrays:
        raise ClaspError(f"has no array '{key}'", path)
    value = arrays[key]
    if value.ndim != 2 or value.shape[1] != 3 or (rows is not None and len(value) != rows):
        want = f"({rows}, 3)" if rows is not None else "(M, 3)"
        raise ClaspError(f"'{key}' must have shape {want}, got {value.shape}", path)
    if not (np.issubdtype(value.dtype, np.floating) or np.issubdtype(value.dtype, np.integer)):
        raise ClaspError(f"'{key}' must hold numbers, got dtype {value.dtype}", path)
    if not np.all(np.isfinite(value)):
        row = int(np.argwhere(~np.isfinite(value))[0, 0])
        raise ClaspError(f"'{key}' row {row} is not finite (NaN or inf)", path)
    if len(value) and np.abs(value).max() > MAX_WORLD_COORDINATE:
        raise ClaspError(f"'{key}' has points beyond ±{MAX_WORLD_COORDINATE:g} m of the world origin", path)
    return value.astype(np.float32)


def _read_view(path: Path) -> PointView:
    arrays = _load_npz(path)
    points = _points(arrays, "points_world", path)
    if "labels" not in arrays:
        raise ClaspError("has no array 'labels'", path)
    labels = arrays["labels"]
    if labels.shape != (len(points),) or not np.issubdtype(labels.dtype, np.integer):
        raise ClaspError(f"'labels' must be ({len(points)},) integers, got {labels.shape} {labels.dtype}", path)
    if len(labels) and labels.min() < 0:
        raise ClaspError("'labels' must be ≥ 0 (0: no object)", path)
    if ("camera_origin" in arrays) == ("origins" in arrays):
        raise ClaspError("needs exactly one of 'camera_origin' (3,) and 'origins' (M, 3)", path)
    if "camera_origin" in arrays:
        origin = arrays["camera_origin"]
        if origin.shape != (3,):
            raise ClaspError(f"'camera_origin' must have shape (3,), got {origin.shape}", path)
        origins = _points({"camera_origin": origin[None]}, "camera_origin", path)[0].astype(np.float64)
    else:
        origins = _points(arrays, "origins", path, rows=len(points)).astype(np.float64)
    return PointView(points, labels.astype(np.int64), origins)


def _read_measurement(path: Path, index: int) -> PointMeasurement:
    arrays = _load_npz(path)
    if "t" not in arrays:
        raise ClaspError("has no array 't'", path)
    t = arrays["t"]
    if t.shape != () or not np.issubdtype(t.dtype, np.number) or not np.isfinite(t):
        raise ClaspError(f"'t' must be one finite number (seconds), got {t!r}", path)
    chs = _points(arrays, "chs_points", path) if "chs_points" in arrays else None
    return PointMeasurement(index, float(t), _points(arrays, "swept_points", path), chs)


def _file_list(raw: dict, key: str, folder: Path, path: Path, required: bool) -> list[Path]:
    names = raw.get(key, None if required else [])
    if names is None:
        raise ClaspError(f"is missing '{key}'", path)
    if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
        raise ClaspError(f"'{key}' must be a list of file names, got {names!r}", path)
    if required and not names:
        raise ClaspError(f"'{key}' is empty: at least one is needed", path)
    return [resolve_inside(folder, name, path, None) for name in names]


def _parse_grid(raw, path: Path) -> EvidenceGrid:
    keys = (*_GRID_CONFIG_KEYS, "ray_radius")
    if not isinstance(raw, dict) or set(raw) - set(keys):
        unknown = sorted(set(raw) - set(keys)) if isinstance(raw, dict) else raw
        raise ClaspError(f"'grid' may hold {', '.join(keys)}; got {unknown!r}", path)
    try:
        grid = GridConfig(**{k: raw[k] for k in _GRID_CONFIG_KEYS if k in raw})
        return EvidenceGrid(grid, raw["ray_radius"]) if "ray_radius" in raw else EvidenceGrid(grid)
    except ClaspError as exc:
        raise ClaspError(str(exc), path) from None


def _parse_objects_list(raw, path: Path) -> dict[int, float | None]:
    if not isinstance(raw, list) or not raw:
        raise ClaspError('\'objects\' must be a non-empty list of {"id": ..., "floor_z": ...}', path)
    objects: dict[int, float | None] = {}
    for i, entry in enumerate(raw):
        if not isinstance(entry, dict) or set(entry) - {"id", "floor_z"} or "id" not in entry:
            raise ClaspError(f'object {i} must be {{"id": int[, "floor_z": metres]}}, got {entry!r}', path)
        object_id, floor_z = entry["id"], entry.get("floor_z")
        if isinstance(object_id, bool) or not isinstance(object_id, int) or not 0 < object_id <= 65535:
            raise ClaspError(f"object {i} id must be an integer in 1..65535, got {object_id!r}", path)
        if object_id in objects:
            raise ClaspError(f"object id {object_id} is listed twice", path)
        if floor_z is not None and (
            isinstance(floor_z, bool) or not isinstance(floor_z, (int, float)) or not math.isfinite(floor_z)
        ):
            raise ClaspError(f"object {i} floor_z must be a finite number (world z, m), got {floor_z!r}", path)
        objects[object_id] = None if floor_z is None else float(floor_z)
    return objects


def read_evidence(folder: str | Path) -> Evidence:
    """The evidence folder ``folder`` (docs/evidence_format.md), checked: ClaspError naming the file
    for a missing file, a wrong format or version, an array of the wrong shape, a non-finite point,
    a label no object lists."""
    folder = Path(folder)
    path = folder / EVIDENCE_FILE
    if not path.is_file():
        raise ClaspError("not found (not an evidence folder)" if folder.is_dir() else "no such evidence folder", path)
    raw = load_json(path)
    if not isinstance(raw, dict) or raw.get("format") != EVIDENCE_FORMAT:
        raise ClaspError(f"is not a clasp evidence file (format must be {EVIDENCE_FORMAT!r})", path)
    if raw.get("version") != EVIDENCE_VERSION:
        raise ClaspError(
            f"version {raw.get('version')!r} is not supported (this reader reads {EVIDENCE_VERSION})", path
        )
    grid = _parse_grid(raw.get("grid", {}), path)
    objects = _parse_objects_list(raw.get("objects"), path)
    views = []
    for view_path in _file_list(raw, "views", folder, path, required=True):
        view = _read_view(view_path)
        unknown = sorted(set(np.unique(view.labels).tolist()) - set(objects) - {0})
        if unknown:
            raise ClaspError(f"labels {unknown} are no object listed in {EVIDENCE_FILE}", view_path)
        views.append(view)
    measurements = [
        _read_measurement(p, i) for i, p in enumerate(_file_list(raw, "measurements", folder, path, required=False))
    ]
    gt_path = folder / "groundtruth" / "objects.json"
    groundtruth = read_objects(gt_path) if gt_path.exists() else None
    return Evidence(objects, views, measurements, grid, groundtruth, folder)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def write_evidence(
    out: str | Path, evidence: Evidence, groundtruth_dir: str | Path | None = None, force: bool = False
) -> None:
    """Write ``evidence`` as an evidence folder ``out`` (atomically; io.atomic's rules, ``force``
    replaces a folder that is no previous output): views/view_<k>.npz, measurements/m_<k>.npz and
    evidence.json; groundtruth_dir (a log's groundtruth/ folder: objects.json and its meshes) is
    copied to groundtruth/ when given."""
    with atomic_directory(out, (groundtruth_dir,), force) as tmp:
        views, measurements = [], []
        for k, view in enumerate(evidence.views):
            name = f"views/view_{k}.npz"
            origin = {"camera_origin" if view.origins.ndim == 1 else "origins": view.origins}
            write_npz(tmp / name, points_world=view.points_world, labels=view.labels, **origin)
            views.append(name)
        for m in evidence.measurements:
            name = f"measurements/m_{m.index:03d}.npz"
            chs = {} if m.chs_points is None else {"chs_points": m.chs_points}
            write_npz(tmp / name, swept_points=m.swept_points, t=np.float64(m.t), **chs)
            measurements.append(name)
        if groundtruth_dir is not None:
            shutil.copytree(groundtruth_dir, tmp / "groundtruth")
        objects = [
            {"id": i} if floor_z is None else {"id": i, "floor_z": floor_z} for i, floor_z in evidence.objects.items()
        ]
        write_json(
            tmp / EVIDENCE_FILE,
            {
                "format": EVIDENCE_FORMAT,
                "version": EVIDENCE_VERSION,
                "frame": "world: the robot base, z up, metres",
                "grid": evidence.grid.to_dict(),
                "objects": objects,
                "views": views,
                "measurements": measurements,
            },
        )
