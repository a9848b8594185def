"""Training data for shape priors: complete shapes on a voxel grid and their simulated 2.5D views.

Grid conventions (as the perception front end places object grids, DESIGN.md "Grids and priors must
agree"): a cubic grid of R³ voxels indexed (i, j, k) along the grid's x, y, z; the camera looks
along +x (orthographic); grid z is up and every object rests on the grid floor (its lowest voxels at
k = 0); objects are centred in y and placed along x the way the front end does it, the visible
surface's far end 0.15 m from the back of the grid, then shifted by the augmentation. Voxel
centres are at (index + 0.5) · voxel_size in the grid frame.

A sample is made on the fly from its own seed, SeedSequence([config.seed, split, index]), so the
same index always gives the same tensors and the train and validation splits never share a seed.
Mug and pitcher shapes are drawn from a pool of ``config.shapes`` per split (split-specific shape
seeds, so validation shapes are never trained on); every shape is voxelized once per rotation and
kept in an in-memory cache, and a sample only pastes the cached block at an integer offset.
Where open3d is missing (a GPU host), a file of the blocks made beforehand (priors.blocks) serves
instead: this module imports open3d and the shape library only to voxelize.

The view (:func:`observe`): per (j, k) column the first occupied voxel along +x is known-occupied,
the voxels in front of it known-free, nothing behind it known; columns that see nothing are free
through to the back of the grid. Noise: a 16×16 field of N(0, σ²) depth offsets (voxels),
bilinearly upsampled to R×R, moves each observed column's surface along x before known-occupied and
known-free are made from it. σ is in voxels of the grid: DESIGN.md gives 2 voxels for the original
code at 64³ / 7 mm (1.4 cm); the paper's "2 cm" is the original's voxel-unit figure called
centimetres (DESIGN.md notes the original's "cm" are not metric), so we take 2 voxels at 64³ and
scale it with the resolution (1 voxel = the same 1.4 cm at 32³ / 14 mm).
"""

from __future__ import annotations

import itertools
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from clasp_perception.errors import ClaspError

if TYPE_CHECKING:
    import open3d as o3d

    from clasp_perception.priors.blocks import ShapeBlocks
    from clasp_perception.simulation.shapes import Shape

DATASETS = ("aab", "mugs", "pitchers", "meshes")
SPLITS = ("train", "val")
MESH_SUFFIXES = (".obj", ".ply", ".stl")
REFERENCE_RESOLUTION = 64  # the original's grid: 64³ at 7 mm
GRID_SIDE = 0.448  # m, 64 × 0.007
BEHIND = 0.15  # m of grid behind the visible surface (as GridConfig.behind)
FRONT_MARGIN = 2  # voxels kept in front of the object at least (as GridConfig.front_margin)
NOISE_FIELD = 16  # side of the coarse depth-noise field
CORNER_ORDER = tuple(itertools.product((0, 1), repeat=3))
"""box_corners row c = (x, y, z) with x = (lo, hi)[a], y = (lo, hi)[b], z = (lo, hi)[c'] for
(a, b, c') = CORNER_ORDER[c], i.e. itertools.product over (lo, hi) for x, y, z."""


@dataclass
class DataConfig:
    """What a training set holds and how its views are simulated.

    dataset: "aab" (the paper's random axis-aligned boxes), "mugs", "pitchers" (the shape
    library's), or "meshes" (every readable watertight .obj/.ply/.stl under ``mesh_folder``, e.g.
    YCB or ShapeNet models, scaled by ``mesh_scale`` to metres). resolution: R. voxel_size: m
    (default: the 0.448 m side of the original's 64³ / 7 mm grid divided by R). translation: the
    largest shift in x and y, voxels (default 10 at 64³, scaled with R). noise_sigma: σ of the
    depth-noise field, voxels (default 2 at 64³, scaled with R; 0 for none). slit: blank a random
    vertical or horizontal band of columns (unknown) in every view. yaw_step, tilt_step: degrees
    between the rotations about z and about the grid's y axis (defaults: yaw 5° for mugs and
    pitchers as ShapeNet in the paper's A.1, 15° yaw and 15° tilt for meshes as YCB; boxes are not
    rotated). shapes: mug / pitcher shapes per split. box_voxels: (min, max) AAB side in voxels at
    64³ (the paper's 2–41), scaled with R. seed: base seed of every sample.
    """

    dataset: str = "aab"
    resolution: int = 64
    voxel_size: float | None = None
    mesh_folder: str | Path | None = None
    mesh_scale: float = 1.0
    translation: int | None = None
    noise_sigma: float | None = None
    slit: bool = False
    yaw_step: float | None = None
    tilt_step: float | None = None
    shapes: int = 256
    box_voxels: tuple[int, int] = (2, 41)
    seed: int = 0

    def __post_init__(self):
        if self.dataset not in DATASETS:
            raise ClaspError(f"unknown dataset {self.dataset!r}: use one of {', '.join(DATASETS)}")
        if int(self.resolution) < 8:
            raise ClaspError(f"resolution must be at least 8 voxels, got {self.resolution!r}")
        if self.dataset == "meshes" and self.mesh_folder is None:
            raise ClaspError('dataset "meshes" needs a mesh_folder of .obj/.ply/.stl files')

    @property
    def scale(self) -> float:
        """R / 64: how voxel counts of the original's grid scale to this one."""
        return self.resolution / REFERENCE_RESOLUTION

    @property
    def voxel(self) -> float:
        return self.voxel_size if self.voxel_size is not None else GRID_SIDE / self.resolution

    @property
    def max_shift(self) -> int:
        return int(self.translation) if self.translation is not None else round(10 * self.scale)

    @property
    def sigma(self) -> float:
        return float(self.noise_sigma) if self.noise_sigma is not None else 2.0 * self.scale

    def rotations(self) -> np.ndarray:
        """(N, 3, 3) rotations applied to the shape in its object frame: R_y(tilt) @ R_z(yaw)."""
        if self.dataset == "aab":
            return np.eye(3)[None]
        yaw = self.yaw_step if self.yaw_step is not None else (15.0 if self.dataset == "meshes" else 5.0)
        tilt = self.tilt_step if self.tilt_step is not None else (15.0 if self.dataset == "meshes" else 0.0)
        yaws = np.radians(np.arange(0.0, 360.0, yaw)) if yaw > 0 else np.zeros(1)
        tilts = np.radians(np.arange(0.0, 360.0, tilt)) if tilt > 0 else np.zeros(1)
        t, y = np.meshgrid(tilts, yaws, indexing="ij")
        t, y = t.ravel(), y.ravel()
        ct, st, cy, sy = np.cos(t), np.sin(t), np.cos(y), np.sin(y)
        Rz = np.zeros((len(y), 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = cy, -sy, sy, cy, 1.0
        Ry = np.zeros((len(t), 3, 3))
        Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 2, 0], Ry[:, 2, 2], Ry[:, 1, 1] = ct, st, -st, ct, 1.0
        return Ry @ Rz


# --- ground truth ---------------------------------------------------------------------------------


SURFACE_BAND = 0.45
"""Voxels whose centre lies within this many voxel sizes of the surface count as occupied, so that
walls thinner than a voxel (a mug's 3–6 mm at 7 mm) stay closed, as binvox's surface voxels keep
them; under half a voxel, so that a box of whole voxels gets exactly its own voxels."""


class MeshVoxelizer:
    """Ground-truth voxels of one watertight mesh (its frame, m) on any axis-aligned lattice.

    A voxel is occupied when its centre is inside the mesh (RaycastingScene.compute_occupancy, 3
    rays a point) or within SURFACE_BAND voxels of the surface; one vectorised call over all
    centres. The scene is built once and serves every rotation.
    """

    def __init__(self, mesh: o3d.geometry.TriangleMesh):
        import open3d as o3d

        self.vertices = np.asarray(mesh.vertices).copy()
        self._points = o3d.core.Tensor  # query points for the scene
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))

    def occupancy(self, origin, dims, voxel_size: float, rotation=None) -> np.ndarray:
        """(nx, ny, nz) bool at the centres origin + (index + 0.5) · voxel_size of the frame in
        which the mesh is rotated by ``rotation`` (3, 3) about its origin (the centres are rotated
        back instead)."""
        axes = [origin[a] + (np.arange(dims[a]) + 0.5) * voxel_size for a in range(3)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        if rotation is not None:
            centres = centres @ np.asarray(rotation)  # R^T p, row-wise
        query = self._points(centres.astype(np.float32))
        inside = self.scene.compute_occupancy(query, nsamples=3).numpy() > 0
        near = self.scene.compute_distance(query).numpy() < SURFACE_BAND * voxel_size
        return (inside | near).reshape(tuple(dims))

    def block(self, voxel_size: float, rotation=None) -> np.ndarray:
        """(nx, ny, nz) bool: the rotated mesh on a tight lattice whose corner (0, 0, 0) is the
        rotated mesh's bounding-box minimum (so a mesh resting on z = 0 rests on k = 0)."""
        vertices = self.vertices if rotation is None else self.vertices @ np.asarray(rotation).T
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        dims = np.maximum(np.ceil((hi - lo) / voxel_size - 1e-6).astype(int), 1)
        return self.occupancy(lo, dims, voxel_size, rotation)


def box_block(voxels) -> np.ndarray:
    """(sx, sy, sz) bool, all True: an axis-aligned box of whole voxels, voxelized analytically."""
    return np.ones(tuple(int(v) for v in voxels), dtype=bool)


def place(block: np.ndarray, resolution: int, offset) -> np.ndarray:
    """(R, R, R) bool grid with ``block`` pasted so that its voxel (0, 0, 0) is grid voxel ``offset``."""
    grid = np.zeros((resolution,) * 3, dtype=bool)
    i, j, k = (int(v) for v in offset)
    grid[i : i + block.shape[0], j : j + block.shape[1], k : k + block.shape[2]] = block
    return grid


def box_corners(target: np.ndarray) -> np.ndarray:
    """(8, 3) float32: corners of the occupied voxels' axis-aligned bounding box in grid index units
    (min index and max index + 1 per axis), rows in CORNER_ORDER; all zeros for an empty grid."""
    bounds = np.zeros((3, 2))
    for a in range(3):
        hit = np.flatnonzero(target.any(axis=tuple(b for b in range(3) if b != a)))
        if len(hit):
            bounds[a] = hit[0], hit[-1] + 1
    return np.array([[bounds[0, a], bounds[1, b], bounds[2, c]] for a, b, c in CORNER_ORDER], dtype=np.float32)


# --- the 2.5D view --------------------------------------------------------------------------------


def first_hit(target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per (j, k) column of an (R, R, R) grid: the index i of its first occupied voxel along +x
    (R, R) int, and whether it has one (R, R) bool."""
    seen = target.any(axis=0)
    return np.where(seen, target.argmax(axis=0), target.shape[0]), seen


def noise_field(rng: np.random.Generator, resolution: int, sigma: float) -> np.ndarray:
    """(R, R) depth offsets (voxels) over the (j, k) columns: a 16×16 N(0, σ²) field, bilinearly
    upsampled."""
    coarse = torch.from_numpy(rng.normal(0.0, sigma, (1, 1, NOISE_FIELD, NOISE_FIELD)).astype(np.float32))
    return F.interpolate(coarse, size=(resolution, resolution), mode="bilinear", align_corners=False)[0, 0].numpy()


def observe(
    target: np.ndarray, rng: np.random.Generator | None = None, noise_sigma: float = 0.0, slit: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """The orthographic 2.5D view along +x of an (R, R, R) bool grid: (known_occupied, known_free),
    both (R, R, R) bool.

    Each observed column's surface index d (first occupied voxel) becomes round(d + n) clipped to
    the grid, n the column's noise offset (voxels): that voxel is known-occupied, those before it
    known-free, those behind unknown; so free voxel centres always lie in front of the noisy surface
    d + n + 0.5. Columns that see nothing are known-free throughout. With ``slit``, a band of
    columns, a random range of j (vertical) or of k (horizontal), 1/16 to 1/4 of the grid wide, is
    unknown entirely. ``rng`` is needed for noise or a slit.
    """
    R = target.shape[0]
    depth, seen = first_hit(target)
    if noise_sigma > 0:
        depth = np.clip(np.rint(depth + noise_field(rng, R, noise_sigma)), 0, R - 1).astype(np.int64)
    depth = np.where(seen, depth, R)
    i = np.arange(R)[:, None, None]
    known_occupied = i == depth[None]
    known_free = i < depth[None]
    if slit:
        width = int(rng.integers(max(1, R // 16), max(1, R // 4) + 1))
        start = int(rng.integers(0, R - width + 1))
        cut = slice(start, start + width)
        band = (slice(None), cut) if rng.random() < 0.5 else (slice(None), slice(None), cut)
        known_occupied[band] = False
        known_free[band] = False
    return known_occupied, known_free


# --- the dataset ----------------------------------------------------------------------------------


def _cached(cache: OrderedDict, key, make, size: int):
    """cache[key], made by make() on a miss; the least recently used entry goes past ``size``."""
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = cache[key] = make()
    if len(cache) > size:
        cache.popitem(last=False)
    return value


def load_meshes(folder, scale: float = 1.0) -> list[Shape]:
    """Every readable watertight .obj/.ply/.stl under ``folder`` (recursively, sorted by path),
    scaled by ``scale``; ClaspError naming the folder if it is missing or none can be read."""
    from clasp_perception.simulation.shapes import mesh_file

    folder = Path(folder)
    if not folder.is_dir():
        raise ClaspError("mesh folder not found", folder)
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    loaded, reasons = [], []
    for path in files:
        try:
            loaded.append(mesh_file(path, (scale,) * 3))
        except ClaspError as error:
            reasons.append(str(error))
    if not loaded:
        why = f"; e.g. {reasons[0]}" if reasons else ""
        raise ClaspError(f"no readable watertight mesh (.obj, .ply, .stl) among {len(files)} files{why}", folder)
    return loaded


class ShapeDataset(torch.utils.data.Dataset):
    """``length`` samples of a DataConfig's split, each made on the fly from its own seed.

    A sample is a dict of float32 tensors: "known_occupied", "known_free", "target" (R, R, R) on
    the grid (i, j, k along x, y, z; view along +x) and "box_corners" (8, 3), the target's
    axis-aligned bounding box in grid index units (see :func:`box_corners`, CORNER_ORDER).
    Voxelized shapes are cached bit-packed per (shape, rotation) (``cache_size`` blocks, least
    recently used out; 256 mugs × 72 yaws at 64³ take about 15 MB, pitchers about 150 MB).
    ``blocks``: a priors.blocks file made for this config, read instead of voxelizing.
    """

    def __init__(
        self,
        config: DataConfig,
        split: str = "train",
        length: int = 10_000,
        cache_size: int = 100_000,
        blocks: ShapeBlocks | None = None,
    ):
        if split not in SPLITS:
            raise ClaspError(f"unknown split {split!r}: use one of {', '.join(SPLITS)}")
        self.config = config
        self.split = split
        self.length = int(length)
        self.cache_size = cache_size
        self._split_id = SPLITS.index(split)
        self._rotations = config.rotations()
        self._meshes = load_meshes(config.mesh_folder, config.mesh_scale) if config.dataset == "meshes" else None
        self._blocks: OrderedDict = OrderedDict()
        self._voxelizers: dict[int, tuple[str, MeshVoxelizer]] = {}
        self._shape_blocks = blocks
        if blocks is not None:
            blocks.check(config)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < self.length:
            raise IndexError(f"sample {index} of a {self.split} set of {self.length}")
        return self.sample(index)

    def sample(self, index: int) -> dict[str, torch.Tensor]:
        """Sample ``index`` (any non-negative int, also past ``length``)."""
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, self._split_id, 0, int(index)])
        block = self._block(rng)
        target = place(block, cfg.resolution, self._offset(block, rng))
        known_occupied, known_free = observe(target, rng, cfg.sigma, cfg.slit)
        return {
            "known_occupied": torch.from_numpy(known_occupied.astype(np.float32)),
            "known_free": torch.from_numpy(known_free.astype(np.float32)),
            "target": torch.from_numpy(target.astype(np.float32)),
            "box_corners": torch.from_numpy(box_corners(target)),
        }

    def batch(self, indices) -> dict[str, torch.Tensor]:
        """Samples ``indices`` stacked: (B, R, R, R) grids and (B, 8, 3) corners."""
        samples = [self.sample(int(i)) for i in indices]
        return {key: torch.stack([s[key] for s in samples]) for key in samples[0]}

    def _block(self, rng: np.random.Generator) -> np.ndarray:
        """The sample's shape, voxelized on a tight lattice resting on k = 0."""
        cfg = self.config
        R = cfg.resolution
        if cfg.dataset == "aab":
            lo = max(1, round(cfg.box_voxels[0] * cfg.scale))
            hi = min(R, max(lo, round(cfg.box_voxels[1] * cfg.scale)))
            return box_block(rng.integers(lo, hi + 1, size=3))
        count = cfg.shapes if self._meshes is None else len(self._meshes)
        shape_id, rot_id = int(rng.integers(count)), int(rng.integers(len(self._rotations)))
        if self._shape_blocks is not None:
            bits, dims = self._shape_blocks.get(self._split_id, shape_id, rot_id)
        else:
            bits, dims = _cached(
                self._blocks, (shape_id, rot_id), lambda: self.packed_block(shape_id, rot_id), self.cache_size
            )
        return np.unpackbits(bits, count=int(np.prod(dims))).reshape(dims).astype(bool)

    def packed_block(self, shape_id: int, rot_id: int) -> tuple[np.ndarray, tuple[int, int, int]]:
        """Shape ``shape_id`` of the split at rotation ``rot_id``, voxelized on a tight lattice
        resting on k = 0: np.packbits of the (nx, ny, nz) bool block, and its dims; ClaspError if
        it does not fit the grid."""
        cfg, r = self.config, self.config.resolution
        name, voxelizer = self._voxelizer(shape_id)
        block = voxelizer.block(cfg.voxel, self._rotations[rot_id])
        if max(block.shape) > r:
            raise ClaspError(
                f"{name}: the shape ({block.shape} voxels) does not fit a {r}³ grid of {cfg.voxel} m voxels"
            )
        return np.packbits(block), block.shape

    def _voxelizer(self, shape_id: int) -> tuple[str, MeshVoxelizer]:
        """The shape's name (its file for meshes) and voxelizer, kept for every shape."""
        if shape_id not in self._voxelizers:
            if self._meshes is not None:
                shape = self._meshes[shape_id]
                name = shape.params["path"]
            else:
                from clasp_perception.simulation import shapes

                factory = shapes.mug if self.config.dataset == "mugs" else shapes.pitcher
                shape = factory(np.random.default_rng([self.config.seed, self._split_id, 1, shape_id]))
                name = f"{shape.name} {shape_id}"
            self._voxelizers[shape_id] = name, MeshVoxelizer(shape.mesh)
        return self._voxelizers[shape_id]

    def _offset(self, block: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Grid index of the block's voxel (0, 0, 0): :func:`front_end_offset`, shifted by up to
        ±translation in x and y and clamped so that the whole block stays inside."""
        cfg = self.config
        x, y, _ = front_end_offset(block, cfg.resolution, cfg.voxel)
        shift = rng.integers(-cfg.max_shift, cfg.max_shift + 1, size=2)
        room = cfg.resolution - np.array(block.shape)
        return np.array([np.clip(x + shift[0], 0, room[0]), np.clip(y + shift[1], 0, room[1]), 0])


def front_end_offset(block: np.ndarray, resolution: int, voxel_size: float) -> np.ndarray:
    """Grid index (3,) of a block's voxel (0, 0, 0) as the perception front end would place it:
    ``BEHIND`` m of grid behind its farthest visible voxel (at least FRONT_MARGIN in front of its
    nearest), centred in y, on the floor."""
    depth, seen = first_hit(block)
    near, far = depth[seen].min(), depth[seen].max()
    behind = round(BEHIND / voxel_size)
    x = max(FRONT_MARGIN, resolution - behind - 1 - (far - near)) - near
    return np.array([x, (resolution - block.shape[1]) // 2, 0])


_DATASETS: OrderedDict = OrderedDict()


def make_batch(config: DataConfig, indices, split: str = "train", blocks=None) -> dict[str, torch.Tensor]:
    """Samples ``indices`` of ``config``'s split stacked: "known_occupied", "known_free", "target"
    (B, R, R, R) and "box_corners" (B, 8, 3) float32; ``blocks``: the path of a priors.blocks file
    to read the shapes from (None: voxelize them). Datasets (and their shape caches) are kept per
    (config, split, blocks) between calls."""

    def make() -> ShapeDataset:
        from clasp_perception.priors.blocks import open_blocks

        return ShapeDataset(config, split, blocks=open_blocks(str(blocks)) if blocks is not None else None)

    key = (repr(config), split, None if blocks is None else str(blocks))
    return _cached(_DATASETS, key, make, 4).batch(indices)
