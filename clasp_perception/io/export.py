"""Planner-ready beliefs out of a ``clasp run`` folder: npz grids, OctoMap files and meshes.

A run folder (clasp.run) holds per observation k and object id ``observation_<k>/obj_<id>.npz``:
the mean occupancy and its variance over the accepted particles and the known free space, on the
object's own grid. An export takes one observation (default: the last) and either one object
(``object_id``) or the scene (all objects with a belief at that observation).

Conventions (docs/export.md says the same for users):

- frame: the world frame of the log, which is the robot's base frame (z up); every output is in
  it. A grid's ``T_world_grid`` (4, 4) maps grid-frame points (origin at the corner of voxel
  (0, 0, 0), axes along the voxel indices) into the world.
- uncertainty: ``occupancy_variance``, the population variance over the accepted particles of
  their occupancy probabilities (in [0, 0.25]): how much the particles disagree. A voxel's total
  Bernoulli variance m(1 − m) (m the mean) is that plus the particles' mean own variance
  E[p(1 − p)].
- the scene lattice: objects' grids are rotated about z and sit anywhere, so the scene (and
  every OctoMap) lives on a world-axis-aligned lattice of the objects' voxel size whose cells are
  OctoMap's own (cell i spans [i, i + 1) · voxel_size on each axis). A lattice cell takes the
  values of the object voxel that holds its centre (nearest neighbour; exact for a grid aligned
  to the lattice). Where objects' grids overlap, objects are independent: the mean is
  1 − Π(1 − m_j) (some object occupies the cell), the variance that of the same union, exactly
  Π(v_j + (1 − m_j)²) − Π(1 − m_j)², and known free space is the union (free of every object).
- OctoMap: resolution = voxel size, nodes at the lattice cells. Known free cells (camera-seen or
  robot-swept, measured) are free at the lower clamping log-odds (OctoMap's default clamping
  thresholds, 0.1192 → −2.0), whatever the belief there. Other cells whose mean m reaches
  ``occupied_above`` are occupied at log-odds clip(logit m, 0, logit 0.971 = 3.51): never below
  OctoMap's occupancy threshold 0.5, never above its upper clamping threshold. Every other cell is
  absent, which planners read as unknown: the cells of no object grid (the table, the rest of the
  workspace) and the grid cells that are neither measured free nor believed occupied. ``.ot``
  keeps those log-odds; ``.bt`` keeps only free/occupied (OctoMap's maximum likelihood).
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clasp_perception import checks
from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import atomic_file, check_output, write_npz
from clasp_perception.io.files import located
from clasp_perception.io.objects import read_arrays, read_scalar, read_voxel_size
from clasp_perception.types import VoxelGrid, as_transform, invert_transform, transform_points

SUFFIXES = {"npz": (".npz",), "octomap": (".bt", ".ot"), "ply": (".ply",)}
"""The file name endings each export format writes (OctoMap: .bt binary, .ot with probabilities)."""


def format_of(out: str | Path) -> str:
    """The export format that writes files named like ``out``; ClaspError for any other ending."""
    suffix = Path(out).suffix
    for name, suffixes in SUFFIXES.items():
        if suffix in suffixes:
            return name
    endings = ", ".join(s for suffixes in SUFFIXES.values() for s in suffixes)
    raise ClaspError(f"--out must end in one of {endings} (or pass --format)", out)


@dataclass
class ExportConfig:
    """format: a key of SUFFIXES; observation: its index k (None: the last); object_id: one object
    (None: the scene); occupied_above: the mean occupancy from which an OctoMap cell is occupied."""

    format: str
    observation: int | None = None
    object_id: int | None = None
    occupied_above: float = 0.5

    def __post_init__(self):
        if self.format not in SUFFIXES:
            raise ClaspError(f"--format must be one of {', '.join(SUFFIXES)}, got {self.format!r}")
        if self.observation is not None:
            checks.count(self.observation, "--observation", minimum=0)
        if self.object_id is not None:
            checks.count(self.object_id, "--object", minimum=0)
        above = checks.non_negative(self.occupied_above, "--occupied-above", maximum=1.0)
        if above == 0.0:
            raise ClaspError("--occupied-above must be above 0 (at 0 every cell would be occupied)")


@dataclass
class Belief:
    """Beliefs on one grid (frame T_world_grid (4, 4) world-from-grid, voxel_size m), (X, Y, Z):
    mean float32, variance float32 (None: a run folder from before it was written), known_free
    bool (None: likewise), covered bool (where the grid holds a belief; all True on an object's own
    grid); object_ids: the objects it holds; accepted: accepted particles (-1 for a scene)."""

    object_ids: list[int]
    mean: np.ndarray
    variance: np.ndarray | None
    known_free: np.ndarray | None
    covered: np.ndarray
    voxel_size: float
    T_world_grid: np.ndarray
    accepted: int

    def centres_world(self, mask: np.ndarray) -> np.ndarray:
        """(K, 3) world centres of the voxels where ``mask`` (X, Y, Z) bool is True."""
        return transform_points(self.T_world_grid, (np.argwhere(mask) + 0.5) * self.voxel_size)

    def arrays(self, observation: int) -> dict[str, np.ndarray]:
        """The npz export's arrays (those this belief has)."""
        out = {
            "mean_occupancy": self.mean.astype(np.float32),
            "voxel_size": np.float64(self.voxel_size),
            "T_world_grid": self.T_world_grid,
            "object_ids": np.asarray(self.object_ids, dtype=np.int64),
            "observation": np.int64(observation),
            "covered": self.covered,
        }
        if self.variance is not None:
            out["occupancy_variance"] = self.variance.astype(np.float32)
        if self.known_free is not None:
            out["known_free"] = self.known_free
        if self.accepted >= 0:
            out["accepted"] = np.int64(self.accepted)
        return out


@dataclass
class RunFolder:
    """A ``clasp run`` output: its object ids (run.json) and number of observations."""

    path: Path
    object_ids: list[int]
    observations: int

    @classmethod
    def open(cls, path: str | Path) -> RunFolder:
        path = Path(path)
        if not path.is_dir():
            raise ClaspError("no such run folder", path)
        summary_file = path / "run.json"
        try:
            summary = json.loads(summary_file.read_text())
            object_ids = [int(o["id"]) for o in summary["objects"]]
            observations = len(summary["observations"])
        except FileNotFoundError:
            raise ClaspError("no run.json: not a `clasp run` output folder", path) from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ClaspError(f"not a readable run.json ({exc!r})", summary_file) from None
        return cls(path, object_ids, observations)

    def beliefs(self, observation: int | None, object_id: int | None) -> tuple[int, list[Belief], list[str]]:
        """(observation index, the beliefs, notes): one object's or every object's that has one
        (no accepted particle: no belief, noted) at ``observation`` (None: the last)."""
        k = self.observations - 1 if observation is None else observation
        if not 0 <= k < self.observations:
            raise ClaspError(
                f"--observation {k} is out of range: the run has observations 0 to {self.observations - 1}"
            )
        folder = self.path / f"observation_{k}"
        if not folder.is_dir():
            raise ClaspError(f"observation {k} is missing (the run folder is incomplete)", folder)
        if object_id is not None and object_id not in self.object_ids:
            raise ClaspError(
                f"--object {object_id}: no such object in the run (objects: {', '.join(map(str, self.object_ids))})"
            )
        beliefs, notes = [], []
        for i in [object_id] if object_id is not None else self.object_ids:
            file = folder / f"obj_{i}.npz"
            if file.is_file():
                beliefs.append(read_belief(file, i))
            else:
                notes.append(f"object {i} has no belief at observation {k} (no accepted particle)")
        if not beliefs:
            which = f"object {object_id} has no" if object_id is not None else "no object has a"
            raise ClaspError(f"{which} belief here: no particle is accepted at this observation", folder)
        return k, beliefs, notes


def read_belief(path: Path, object_id: int) -> Belief:
    """One object's belief from a run folder's ``obj_<id>.npz``, checked: mean_occupancy (R, R, R)
    in [0, 1], occupancy_variance (R, R, R) in [0, 0.25] and known_free (R, R, R) bool where present,
    voxel_size in VOXEL_SIZE_RANGE, T_world_grid rigid; ClaspError naming the file and the array."""
    arrays = read_arrays(path, "belief")
    for key in ("mean_occupancy", "voxel_size", "T_world_grid", "accepted"):
        if key not in arrays:
            raise ClaspError(f"missing array '{key}'", path)
    mean = arrays["mean_occupancy"]
    if mean.ndim != 3 or min(mean.shape) < 2 or mean.dtype.kind != "f":
        raise ClaspError(f"mean_occupancy must be a 3-D float grid, got {mean.dtype} {mean.shape}", path)
    ranges = {"mean_occupancy": 1.0, "occupancy_variance": 0.25 + 1e-6}
    for key, top in ranges.items():
        grid = arrays.get(key)
        if grid is None:
            continue
        if grid.shape != mean.shape or grid.dtype.kind != "f" or not np.all((grid >= 0) & (grid <= top)):
            raise ClaspError(f"{key} must be numbers in [0, {top:g}] on a {mean.shape} grid", path)
    free = arrays.get("known_free")
    if free is not None and (free.shape != mean.shape or free.dtype != bool):
        raise ClaspError(f"known_free must be a bool {mean.shape} grid, got {free.dtype} {free.shape}", path)
    voxel_size = read_voxel_size(arrays, path)
    with located(path):
        T = as_transform(arrays["T_world_grid"], "T_world_grid")
    variance = arrays.get("occupancy_variance")
    return Belief(
        [object_id],
        mean.astype(np.float32),
        None if variance is None else variance.astype(np.float32),
        free,
        np.ones(mean.shape, dtype=bool),
        voxel_size,
        T,
        int(read_scalar(arrays, "accepted", "iu", path)),
    )


def _lattice_range(belief: Belief) -> tuple[np.ndarray, np.ndarray]:
    """(3,) int first and one-past-last lattice cell indices whose centres may lie in the grid."""
    corners = np.indices((2, 2, 2)).reshape(3, -1).T * np.asarray(belief.mean.shape) * belief.voxel_size
    world = transform_points(belief.T_world_grid, corners) / belief.voxel_size
    tolerance = 1e-6  # a grid aligned to the lattice gains no empty slab from rounding
    return np.floor(world.min(axis=0) + tolerance).astype(np.int64), np.ceil(world.max(axis=0) - tolerance).astype(
        np.int64
    )


def on_lattice(beliefs: list[Belief]) -> Belief:
    """The beliefs together on the world-axis-aligned lattice of their voxel size (module
    docstring): nearest-neighbour samples, fused as independent objects; the result's frame is a
    pure translation to its first cell's corner."""
    voxel_size = beliefs[0].voxel_size
    if any(not math.isclose(b.voxel_size, voxel_size, rel_tol=1e-9) for b in beliefs):
        raise ClaspError(f"objects have different voxel sizes {sorted({b.voxel_size for b in beliefs})}: cannot fuse")
    ranges = [_lattice_range(b) for b in beliefs]
    lo = np.min([r[0] for r in ranges], axis=0)
    shape = tuple(int(s) for s in np.max([r[1] for r in ranges], axis=0) - lo)
    checks.memory(30 * math.prod(shape), f"a scene lattice of {shape} voxels")
    covered = np.zeros(shape, dtype=bool)
    empty = np.ones(shape)  # Π (1 − m_j): no object occupies the cell
    empty_square = np.ones(shape)  # Π E[(1 − p_j)²] = Π (v_j + (1 − m_j)²)
    with_variance = all(b.variance is not None for b in beliefs)
    with_free = all(b.known_free is not None for b in beliefs)
    known_free = np.zeros(shape, dtype=bool) if with_free else None
    for b, (first, last) in zip(beliefs, ranges):
        cells = np.indices(tuple(last - first)).reshape(3, -1).T + first
        grid = transform_points(invert_transform(b.T_world_grid), (cells + 0.5) * voxel_size) / b.voxel_size
        voxels = np.floor(grid).astype(np.int64)
        inside = np.all((voxels >= 0) & (voxels < np.asarray(b.mean.shape)), axis=1)
        target, source = tuple((cells[inside] - lo).T), tuple(voxels[inside].T)
        covered[target] = True
        m = b.mean[source].astype(np.float64)
        empty[target] *= 1.0 - m
        if with_variance:
            empty_square[target] *= b.variance[source] + (1.0 - m) ** 2
        if with_free:
            known_free[target] |= b.known_free[source]
    T = np.eye(4)
    T[:3, 3] = lo * voxel_size
    variance = np.clip(empty_square - empty**2, 0.0, 0.25).astype(np.float32) if with_variance else None
    ids = [i for b in beliefs for i in b.object_ids]
    accepted = beliefs[0].accepted if len(beliefs) == 1 else -1
    return Belief(ids, (1.0 - empty).astype(np.float32), variance, known_free, covered, voxel_size, T, accepted)


def octree(lattice: Belief, occupied_above: float = 0.5):
    """A pyoctomap.OcTree of a lattice belief (:func:`on_lattice`), by the module's conventions:
    known free cells free, cells whose mean reaches ``occupied_above`` occupied, the rest unknown;
    returns it and the counts {"free": cells, "occupied": cells}. Needs known_free (ClaspError
    otherwise)."""
    import pyoctomap

    if lattice.known_free is None:
        raise ClaspError(
            "no known_free array (written by a `clasp run` older than `clasp export`): rerun it to export an OctoMap"
        )
    tree = pyoctomap.OcTree(lattice.voxel_size)
    free = lattice.covered & lattice.known_free
    occupied = lattice.covered & ~lattice.known_free & (lattice.mean >= occupied_above)
    tree.updateNodes(lattice.centres_world(free), float(tree.getClampingThresMinLog()), True)
    p = np.clip(lattice.mean[occupied].astype(np.float64), 1e-9, 1.0 - 1e-9)
    log_odds = np.clip(np.log(p / (1.0 - p)), 0.0, tree.getClampingThresMaxLog())
    for centre, value in zip(lattice.centres_world(occupied), log_odds):
        tree.updateNode(centre, float(value), True)
    tree.updateInnerOccupancy()
    return tree, {"free": int(free.sum()), "occupied": int(occupied.sum())}


def mean_mesh(beliefs: list[Belief]):
    """The p = 0.5 surface of each belief's mean (world frame, occupancy_mesh), all in
    one open3d TriangleMesh; ClaspError if no mean reaches 0.5."""
    import torch

    meshes = [occupancy_mesh(VoxelGrid(torch.from_numpy(b.mean), b.voxel_size, b.T_world_grid)) for b in beliefs]
    meshes = [m for m in meshes if m is not None]
    if not meshes:
        raise ClaspError("no voxel's mean occupancy reaches 0.5: there is no surface to write")
    mesh = meshes[0]
    for other in meshes[1:]:
        mesh += other
    return mesh


def _write_mesh(out: Path, mesh) -> None:
    import open3d as o3d

    with tempfile.TemporaryDirectory() as folder, atomic_file(out, "wb") as f:
        ply = Path(folder) / "mesh.ply"
        if not o3d.io.write_triangle_mesh(str(ply), mesh):
            raise ClaspError("open3d could not write the mesh", out)
        f.write(ply.read_bytes())


def check_export_output(run_dir: str | Path, config: ExportConfig, out: str | Path, force: bool) -> Path:
    """Refuse an ``out`` that touches the run folder, does not end as ``config.format`` writes,
    or exists without ``force``; before any work."""
    out = check_output(out, folder=False, inputs=[run_dir])
    if out.suffix not in SUFFIXES[config.format]:
        raise ClaspError(f"--format {config.format} writes {' or '.join(SUFFIXES[config.format])} files", out)
    if out.exists() and not force:
        raise ClaspError("--out exists: pass --force to replace it, or name a new file", out)
    return out


def export(run_dir: str | Path, config: ExportConfig, out: str | Path, force: bool = False) -> dict:
    """Export one observation of the run folder ``run_dir`` to the file ``out`` (see the module
    docstring); returns a summary: format, observation, objects, notes and, for OctoMap, the free
    and occupied cell counts."""
    out = check_export_output(run_dir, config, out, force)
    run = RunFolder.open(run_dir)
    k, beliefs, notes = run.beliefs(config.observation, config.object_id)
    summary = {"format": config.format, "observation": k, "objects": [i for b in beliefs for i in b.object_ids]}
    if config.format == "ply":
        _write_mesh(out, mean_mesh(beliefs))
    elif config.format == "npz":
        belief = beliefs[0] if config.object_id is not None else on_lattice(beliefs)
        arrays = belief.arrays(k)
        write_npz(out, **arrays)
        missing = [key for key in ("occupancy_variance", "known_free") if key not in arrays]
        if missing:
            notes.append(f"the run folder has no {' or '.join(missing)} (written before `clasp export`): not exported")
    else:
        with located(run.path / f"observation_{k}"):
            tree, counts = octree(on_lattice(beliefs), config.occupied_above)
        data = tree.write() if out.suffix == ".ot" else tree.writeBinary()
        if data is False:
            raise ClaspError("pyoctomap could not serialise the map", out)
        with atomic_file(out, "wb") as f:
            f.write(data)
        summary.update(counts, voxel_size=beliefs[0].voxel_size)
    summary["notes"] = notes
    return summary


def occupancy_mesh(grid: VoxelGrid, level: float = 0.5):
    """The ``level`` iso-surface (world frame) of an occupancy grid, closed at the grid's border, as
    an open3d TriangleMesh; None if no voxel reaches it."""
    import open3d as o3d
    from skimage.measure import marching_cubes

    values = grid.values.float().cpu().numpy()
    if values.max() < level:
        return None
    padded = np.pad(values, 1)
    vertices, faces, _, _ = marching_cubes(padded, level)
    vertices = (vertices - 1 + 0.5) * grid.voxel_size  # padded index → grid frame (voxel centres)
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(transform_points(grid.T_world_grid, vertices)),
        o3d.utility.Vector3iVector(faces[:, ::-1].astype(np.int32)),  # outward normals
    )
    mesh.compute_vertex_normals()
    return mesh
