"""The voxelized robot R(q) and the free space it sweeps.

Two kernels compute R(q) of the same collision geometry on any voxel grid, batched over
configurations; ``erosion`` (a fraction of the voxel size, negative to grow the robot) sets how
deep inside the geometry a voxel must be in both.

- Columns (the default): a voxel is in R(q) iff its centre c satisfies
  ``d(c) < (CENTRE_MARGIN − erosion) × voxel_size`` for some collision primitive (box, cylinder,
  sphere), d being the primitive's face distance ``max`` over its faces of the signed distance to
  the face's plane (a cylinder: radial and axial). Inside a primitive, where every threshold of
  ``erosion`` ≥ CENTRE_MARGIN lies, d is the exact signed distance (``shape_signed_distance``);
  outside it is at most that, so a grown robot (negative erosion, robot.chs's candidates) takes
  the primitive grown face-wise, a superset of the rounded growth. A primitive grown or eroded
  face-wise is a primitive again, convex, so each grid row along x meets it in one interval of
  voxel centres: per configuration and primitive the kernel solves that interval in closed form
  for the rows of a window covering the primitive's bounding sphere (slabs for box faces and
  cylinder caps, a quadratic for the cylinder mantle and the sphere). A row's interval
  [start, end) is recorded as ``ends[start] = max(ends[start], end)`` (one scatter); after a
  running maximum along x voxel i is covered iff ends[i] > i. No point is moved per
  configuration, and R(q) is exact at voxel centres: nothing aliases, and counts follow the
  volume as the robot moves. CENTRE_MARGIN = 0.3 makes the default erosion (0.3) the geometry
  itself; its voxel counts are 1-2% below the sample kernel's.
- Samples (the reference, and the kernel of links with mesh geometry): each link's geometry is
  sampled once, in the link frame, on a lattice of spacing ``sample_spacing × voxel_size``
  keeping the samples that lie inside the geometry by at least ``erosion × voxel_size``; at q the
  samples are moved by batched forward kinematics into the grid, and R(q) is the set of voxels
  holding at least one sample. A lattice finer than 1/√3 of the voxel (default 0.55) puts a
  sample in every voxel wholly inside the eroded geometry, and no sample lies in a voxel wholly
  outside it, so a voxel whose centre lies deeper than √3/2 voxel inside the eroded geometry is
  in R(q), one whose centre lies farther than √3/2 voxel outside it is not.

For erosion ≥ CENTRE_MARGIN the kernels therefore agree except in voxels whose centre's signed
distance s to the geometry has |s + erosion × voxel_size| < √3/2 voxel (``AGREEMENT_BAND``):
centres within √3/2 voxel of the eroded surface (tests/robot/test_voxelize.py checks this, and
that such voxels are few). For a grown robot the column kernel holds every voxel that touches the
geometry once the growth exceeds √3/2 − CENTRE_MARGIN voxel (robot.chs grows it by 1.5). Links
that no joint moves are voxelized once per call.

Swept free space over a trajectory is the union of R(q) over its samples, after inserting joint-
space samples so that no point of any link moves more than half a voxel between two of them: a
voxel centre half a voxel deep inside a link at any instant is then at least a quarter voxel deep
at the nearest sample, so the union has no holes while CENTRE_MARGIN − erosion > −0.25 (the
default erosion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import open3d as o3d
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.types import invert_transform

CENTRE_MARGIN = 0.3
"""Voxels: the column kernel keeps centres whose face distance is below (CENTRE_MARGIN − erosion)."""

AGREEMENT_BAND = math.sqrt(3) / 2
"""Voxels: the kernels differ only where the centre's |signed distance + erosion| is below this."""

PRIMITIVES = ("box", "cylinder", "sphere")

_CHUNK_CELLS = 1 << 24
"""Row-end cells the column kernel fills at once for per-configuration grids (2 bytes each)."""


@dataclass
class RobotVoxelSettings:
    """voxel_size: m. sample_spacing, erosion: fractions of the voxel size (module docstring).
    max_step: largest allowed motion of any robot point between swept samples, in voxels.
    chunk_points: samples the sample kernel transforms at once (12 bytes each); chunk_columns:
    grid rows the column kernel solves at once (about 40 bytes each)."""

    voxel_size: float = 0.01
    sample_spacing: float = 0.55
    erosion: float = 0.3
    max_step: float = 0.5
    chunk_points: int = 4_000_000
    chunk_columns: int = 1_000_000

    def __post_init__(self):
        for name in ("voxel_size", "sample_spacing", "max_step"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ClaspError(f"RobotVoxelSettings.{name} must be a positive number, got {value!r}")
        if not math.isfinite(self.erosion):
            raise ClaspError(f"RobotVoxelSettings.erosion must be finite, got {self.erosion!r}")
        for name in ("chunk_points", "chunk_columns"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ClaspError(f"RobotVoxelSettings.{name} must be a positive integer, got {value!r}")


def shape_signed_distance(shape, points: np.ndarray) -> np.ndarray:
    """(M,) signed distance (m, negative inside) of link-frame points (M, 3) to a CollisionShape:
    exact formulas for boxes, cylinders (axis z) and spheres, Open3D's for meshes."""
    if shape.kind == "mesh":
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(shape.to_mesh()))
        return scene.compute_signed_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    local = (points - shape.T_link_shape[:3, 3]) @ shape.T_link_shape[:3, :3]  # into the shape frame
    if shape.kind == "sphere":
        return np.linalg.norm(local, axis=1) - shape.radius
    if shape.kind == "box":
        q = np.abs(local) - np.asarray(shape.size) / 2
    else:  # cylinder: a 2-D box in (radial, axial)
        q = np.stack([np.linalg.norm(local[:, :2], axis=1) - shape.radius, np.abs(local[:, 2]) - shape.length / 2], 1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def link_samples(shapes, spacing: float, erosion: float) -> np.ndarray:
    """(P, 3) float32 lattice points (link frame) inside the union of a link's CollisionShapes by
    at least ``erosion`` metres (a negative erosion grows the shapes)."""
    if not shapes:
        return np.zeros((0, 3), np.float32)
    meshes = [shape.to_mesh() for shape in shapes]
    grow = max(0.0, -erosion)
    lo = np.min([np.asarray(m.get_min_bound()) for m in meshes], axis=0) - grow
    hi = np.max([np.asarray(m.get_max_bound()) for m in meshes], axis=0) + grow
    counts = np.maximum(np.ceil((hi - lo) / spacing).astype(int), 1)
    start = (lo + hi) / 2 - (counts - 1) / 2 * spacing  # lattice centred on the bounds
    axes = [start[a] + spacing * np.arange(counts[a]) for a in range(3)]
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.zeros(len(lattice), dtype=bool)
    for shape in shapes:
        inside |= shape_signed_distance(shape, lattice) < -erosion
    return lattice[inside].astype(np.float32)


@dataclass
class PrimitiveGroup:
    """Collision primitives of one kind, grown face-wise by the column kernel's
    threshold (module docstring), in voxel units.

    kind: "box", "cylinder" or "sphere". links: (S,) the link of each primitive. T_link_shape:
    (S, 4, 4) float64 (m, link frame). dims: (S, 3) float64 voxels: box half sizes, cylinder
    (radius, half length, 0), sphere (radius, 0, 0). window: W, the rows per side of the (W, W)
    window of grid rows (along y, z) that covers each primitive's bounding sphere (radius
    ``reach``, voxels) wherever it is.
    """

    kind: str
    links: list[str]
    T_link_shape: torch.Tensor
    dims: torch.Tensor
    reach: float
    window: int

    @staticmethod
    def build(collision: dict, links, threshold: float, voxel_size: float) -> list[PrimitiveGroup]:
        """Groups of the primitives of ``links`` (collision: {link: [CollisionShape]}) with the
        face distance threshold ``threshold`` (voxels); primitives it erodes away are left out."""
        found: dict[str, list] = {}
        for link in links:
            for shape in collision[link]:
                if shape.kind == "box":
                    dims = np.asarray(shape.size, dtype=np.float64) / 2
                elif shape.kind == "cylinder":
                    dims = np.array([shape.radius, shape.length / 2, np.inf])
                else:
                    dims = np.array([shape.radius, np.inf, np.inf])
                dims = dims / voxel_size + threshold
                if np.any(dims <= 0):
                    continue
                dims[~np.isfinite(dims)] = 0.0
                reach = float(np.linalg.norm(dims))
                found.setdefault(shape.kind, []).append((link, shape.T_link_shape, dims, reach))
        return [
            PrimitiveGroup(
                kind,
                [m[0] for m in members],
                torch.as_tensor(np.stack([m[1] for m in members]), dtype=torch.float64),
                torch.as_tensor(np.stack([m[2] for m in members]), dtype=torch.float64),
                max(m[3] for m in members),
                math.floor(2 * max(m[3] for m in members)) + 1,
            )
            for kind, members in found.items()
        ]

    def rows(self, T_grid_link: dict[str, torch.Tensor], voxel_size: float) -> tuple[torch.Tensor, ...]:
        """The rows along grid x that meet each primitive, for b link poses T_grid_link {link:
        (b, 4, 4) float64, m, grid frame}: (lo, hi) (b, S, W, W) float32, the x interval of the
        row's voxels inside (voxel i is inside iff ceil(lo) <= i < ceil(hi)), and j, k (b, S, W)
        float32, the grid indices of the window's rows along y and z."""
        T = torch.stack([T_grid_link[link] for link in self.links], 1) @ self.T_link_shape  # (b, S, 4, 4)
        a = T[..., :3, :3].float()  # columns: the primitive's axes in the grid frame
        t = T[..., :3, 3] / voxel_size  # its centre, index units
        first = torch.ceil(t[..., 1:] - self.reach - 0.5)  # (b, S, 2) window's first row along y, z
        steps = torch.arange(self.window, dtype=torch.float32, device=T.device)
        j, k = (first[..., i, None].float() + steps for i in range(2))  # (b, S, W)
        eta, zeta = ((first[..., i] + 0.5 - t[..., i + 1]).float()[..., None] + steps for i in range(2))
        x0 = (t[..., 0:1] - 0.5).float()  # lo, hi less one half: the bounds of the voxel indices
        dims = self.dims.float()
        if self.kind == "sphere":
            half = _outer(dims[:, 0:1] ** 2 - eta**2, -(zeta**2)).clamp_(min=0).sqrt_()
            return x0[..., None] - half, half.add_(x0[..., None]), j, k
        if self.kind == "box":
            lo, hi = _slab(a[..., 0], dims[:, 0:1], x0, eta, zeta)
            for axis in (1, 2):
                lo_axis, hi_axis = _slab(a[..., axis], dims[:, axis, None], x0, eta, zeta)
                torch.maximum(lo, lo_axis, out=lo)
                torch.minimum(hi, hi_axis, out=hi)
            return lo, hi, j, k
        # cylinder (axis: the shape's z): the mantle |w|^2 - (w.axis)^2 < r^2 is a quadratic in x
        axis = a[..., 2]
        ax, ay, az = (axis[..., i, None] for i in range(3))
        A = (ay**2 + az**2).clamp_(min=1e-12)  # 1 - ax^2
        s_eta, s_zeta = ay * eta / A, az * zeta / A  # (w.axis - x ax) / A
        half = _outer(s_eta, s_zeta).square_().add_(_outer((dims[:, 0:1] ** 2 - eta**2) / A, -(zeta**2) / A))
        half.clamp_(min=0).sqrt_()
        centre = _outer(x0 + ax * s_eta, ax * s_zeta)
        lo, hi = _slab(axis, dims[:, 1:2], x0, eta, zeta)
        torch.maximum(lo, centre - half, out=lo)
        torch.minimum(hi, centre.add_(half), out=hi)
        return lo, hi, j, k


def _outer(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(b, S, W, W) u[..., :, None] + v[..., None, :] of (b, S, W) (or broadcastable) u, v."""
    return u[..., :, None] + v[..., None, :]


def _slab(normal, half, x0, eta, zeta) -> tuple[torch.Tensor, torch.Tensor]:
    """(lo, hi) (b, S, W, W): x-interval of the window's rows where |w . normal| < half, w the
    offset from the primitive's centre; normal (b, S, 3), half (S, 1), x0, eta, zeta (b, S, W)."""
    nx, ny, nz = (normal[..., i, None] for i in range(3))
    nx = torch.where(nx < 0, -1.0, 1.0) * nx.abs().clamp(min=1e-9)  # a row parallel to the faces
    width = half / nx.abs()
    offset_eta, offset_zeta = x0 - ny / nx * eta, -nz / nx * zeta
    return _outer(offset_eta - width, offset_zeta), _outer(offset_eta + width, offset_zeta)


class RobotVoxelizer:
    """R(q) of a robot model on any voxel grid (module docstring: the column and sample kernels).

    model: a RobotModel (``joint_names``, ``collision`` {link: [CollisionShape]},
    ``forward_kinematics(q) -> {link: (B, 4, 4)}``). Links with collision geometry that the
    sample kernel keeps any sample of take part; those with a mesh shape use the sample kernel in
    ``occupancy`` too.
    """

    def __init__(self, model, settings: RobotVoxelSettings | None = None, device: str | torch.device = "cpu"):
        self.model = model
        self.settings = settings or RobotVoxelSettings()
        self.device = torch.device(device)
        s = self.settings
        self.samples: dict[str, torch.Tensor] = {}  # (P, 3) per link, link frame
        self.samples_h: dict[str, torch.Tensor] = {}  # the same as homogeneous columns (4, P)
        self.corners: dict[str, torch.Tensor] = {}
        for link, shapes in model.collision.items():
            pts = link_samples(shapes, s.sample_spacing * s.voxel_size, s.erosion * s.voxel_size)
            if len(pts) == 0:
                continue
            self.samples[link] = torch.from_numpy(pts).to(self.device)
            self.samples_h[link] = torch.cat([self.samples[link].T, torch.ones(1, len(pts), device=self.device)])
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            corners = np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), axis=-1).reshape(8, 3)
            self.corners[link] = torch.from_numpy(corners.astype(np.float32)).to(self.device)
        self.mesh_links = {
            link for link in self.samples if any(shape.kind not in PRIMITIVES for shape in model.collision[link])
        }
        self.primitives = PrimitiveGroup.build(
            model.collision,
            [link for link in self.samples if link not in self.mesh_links],
            CENTRE_MARGIN - s.erosion,
            s.voxel_size,
        )

        # links whose pose no joint changes (e.g. the base): poses equal at the joint limits
        probe = torch.as_tensor(
            np.stack([model.lower, model.upper, (model.lower + model.upper) / 2]), dtype=torch.float64
        )
        fk = model.forward_kinematics(probe)
        self.static_links = {
            link
            for link in self.samples
            if torch.allclose(fk[link][0], fk[link][1]) and torch.allclose(fk[link][0], fk[link][2])
        }

    @property
    def link_names(self) -> list[str]:
        return list(self.samples)

    def sample_counts(self) -> dict[str, int]:
        return {link: len(p) for link, p in self.samples.items()}

    def occupancy(
        self,
        q,
        shape: tuple[int, int, int],
        T_world_grid: np.ndarray,
        links: list[str] | None = None,
        union: bool = False,
        reference: bool = False,
    ) -> torch.Tensor:
        """R(q) for configurations q (B, n): (B, X, Y, Z) bool, or (X, Y, Z) their union.

        shape, T_world_grid: the grid (voxel size from the settings). links: only these links.
        reference: every link by the sample kernel (the reference the column kernel is tested
        against); by default links of primitives take the column kernel.
        """
        q = torch.as_tensor(q, dtype=torch.float32).reshape(-1, self.model.n_joints).to(self.device)
        links = self.link_names if links is None else [link for link in links if link in self.samples]
        sampled = [link for link in links if reference or link in self.mesh_links]
        columns = [link for link in links if link not in sampled]
        out = self._column_occupancy(q, shape, T_world_grid, columns, union)
        if sampled:
            out |= self._sample_occupancy(q, shape, T_world_grid, sampled, union)
        return out

    def _column_occupancy(self, q: torch.Tensor, shape, T_world_grid: np.ndarray, links: list[str], union: bool):
        """The column kernel's R(q) of ``links`` (occupancy's arguments and result). Per chunk of
        configurations each primitive's row (j, k) with voxels [start, end) along x raises
        ends[start, j, k] to ``end`` in a grid (b, X + 1, Y + 2, Z + 2) (rows outside the grid
        land in the one-voxel border of y and z, cut off at the end); after a running maximum
        along x, voxel i is covered iff ends[i] > i. In a union the static links are added once."""
        X, Y, Z = shape
        cells = (X + 1) * (Y + 2) * (Z + 2)
        T_grid_world = torch.as_tensor(invert_transform(T_world_grid), dtype=torch.float64, device=self.device)
        dtype = torch.int16 if X < 2**15 else torch.int32
        moving = self._groups([link for link in links if not union or link not in self.static_links])
        rows = sum(len(g.links) * g.window**2 for g in moving)
        batch = max(1, self.settings.chunk_columns // max(rows, 1))
        if union:
            ends = torch.zeros(cells, dtype=dtype, device=self.device)
            for start in range(0, len(q), batch):
                self._add_rows(ends, q[start : start + batch], T_grid_world, moving, shape, per_config=False)
            static = self._groups([link for link in links if link in self.static_links])
            self._add_rows(ends, q[:1], T_grid_world, static, shape, per_config=False)
            return self._covered(ends.view(1, X + 1, Y + 2, Z + 2))[0]
        out = torch.empty((len(q), X, Y, Z), dtype=torch.bool, device=self.device)
        batch = max(1, min(batch, _CHUNK_CELLS // cells))
        for start in range(0, len(q), batch):
            chunk = q[start : start + batch]
            ends = torch.zeros(len(chunk) * cells, dtype=dtype, device=self.device)
            self._add_rows(ends, chunk, T_grid_world, moving, shape, per_config=True)
            out[start : start + len(chunk)] = self._covered(ends.view(len(chunk), X + 1, Y + 2, Z + 2))
        return out

    def _groups(self, links: list[str]) -> list[PrimitiveGroup]:
        """The primitive groups restricted to ``links``."""
        chosen = set(links)
        out = []
        for g in self.primitives:
            keep = [i for i, link in enumerate(g.links) if link in chosen]
            if keep:
                index = torch.as_tensor(keep)
                out.append(
                    replace(g, links=[g.links[i] for i in keep], T_link_shape=g.T_link_shape[index], dims=g.dims[index])
                )
        return out

    def _add_rows(self, ends, q, T_grid_world, groups, shape, per_config: bool) -> None:
        """Adds the rows of ``groups`` at configurations q (b, n) to the flat grid of row ends
        (``_column_occupancy``; one (X + 1, Y + 2, Z + 2) grid per configuration, or one for all)."""
        if not groups or not len(q):
            return
        X, Y, Z = shape
        plane = (Y + 2) * (Z + 2)
        fk = self.model.forward_kinematics(q)
        T_grid_link = {link: T_grid_world @ fk[link].to(torch.float64) for g in groups for link in g.links}
        # the flat index is accumulated in floating point: exact while it stays below 2^24 (float32)
        exact = torch.float32 if ends.numel() <= 2**24 else torch.float64
        config = torch.arange(len(q), dtype=exact, device=self.device)[:, None, None] * (X + 1) * plane
        for g in groups:
            lo, hi, j, k = g.rows(T_grid_link, self.settings.voxel_size)
            row_j = (j + 1).clamp_(0, Y + 1).to(exact).mul_(Z + 2)
            if per_config:
                row_j += config
            flat = _outer(row_j, (k + 1).clamp_(0, Z + 1).to(exact))  # (b, S, W, W) flat index at x = 0
            flat.add_(lo.ceil_().clamp_(0, X), alpha=plane)
            end = hi.ceil_().clamp_(0, X).to(ends.dtype)  # end <= start (an empty row) covers nothing
            ends.scatter_reduce_(0, flat.view(-1).to(torch.int64), end.view(-1), "amax")

    @staticmethod
    def _covered(ends: torch.Tensor) -> torch.Tensor:
        """(b, X, Y, Z) bool: voxels a row covers, from row-end grids ends (b, X + 1, Y + 2, Z + 2)
        (running maximum along x taken in place)."""
        X = ends.shape[1] - 1
        rows = ends.view(len(ends), X + 1, -1)
        for i in range(1, X):
            torch.maximum(rows[:, i], rows[:, i - 1], out=rows[:, i])
        index = torch.arange(X, dtype=ends.dtype, device=ends.device)[:, None, None]
        return ends[:, :X, 1:-1, 1:-1] > index

    def _sample_occupancy(self, q: torch.Tensor, shape, T_world_grid: np.ndarray, links: list[str], union: bool):
        """The sample kernel's R(q) of ``links`` (occupancy's arguments and result). Samples are
        written into a grid padded by one voxel on every side, with coordinates clamped into it,
        so that nothing outside needs masking; the border is cut off at the end."""
        X, Y, Z = shape
        Xp, Yp, Zp = X + 2, Y + 2, Z + 2
        cells = Xp * Yp * Zp
        out = torch.zeros(((1 if union else len(q)) * cells,), dtype=torch.bool, device=self.device)
        # world -> padded grid index units
        to_index = np.diag([1 / self.settings.voxel_size] * 3 + [1.0]) @ invert_transform(T_world_grid)
        to_index[:3, 3] += 1.0
        T_index_world = torch.as_tensor(to_index, dtype=torch.float32, device=self.device)
        # the flat index is accumulated in floating point: exact while it stays below 2^24 (float32)
        dtype = torch.float32 if cells <= 2**24 else torch.float64
        T_index_world = T_index_world.to(dtype)
        bounds = (Xp - 1, Yp - 1, Zp - 1)
        strides = torch.tensor([[Yp * Zp, Zp, 1]], dtype=dtype, device=self.device)
        samples = {link: self.samples_h[link].to(dtype) for link in links}
        moving = [link for link in links if link not in self.static_links]
        static = [link for link in links if link in self.static_links]
        points = sum(len(self.samples[link]) for link in moving)
        batch = max(1, self.settings.chunk_points // max(points, 1))
        for start in range(0, len(q), batch):
            chunk = q[start : start + batch]
            fk = self.model.forward_kinematics(chunk)
            offset = None if union else (start + torch.arange(len(chunk), device=self.device))[:, None] * cells
            for link in moving:
                T = (T_index_world @ fk[link].to(dtype))[:, :3]  # (b, 3, 4) link frame -> index units
                flat = self._flat_indices(samples[link], T, bounds, strides)
                out.index_fill_(0, (flat if offset is None else flat + offset).view(-1), True)
        if static:  # links that no joint moves: voxelized once, added to every configuration
            fk = self.model.forward_kinematics(q[:1])
            base = torch.zeros(cells, dtype=torch.bool, device=self.device)
            for link in static:
                T = (T_index_world @ fk[link].to(dtype))[:, :3]
                base.index_fill_(0, self._flat_indices(samples[link], T, bounds, strides).view(-1), True)
            out.view(-1, cells).logical_or_(base)
        grid = out.view(-1, Xp, Yp, Zp)[:, 1:-1, 1:-1, 1:-1]
        return grid[0].contiguous() if union else grid.contiguous()

    @staticmethod
    def _flat_indices(
        samples_h: torch.Tensor, T: torch.Tensor, bounds: torch.Tensor, strides: torch.Tensor
    ) -> torch.Tensor:
        """(b, P) int64 flat padded-grid index of homogeneous link samples (4, P) under poses T
        (b, 3, 4) in index units: one (3b, 4) x (4, P) product, floor, clamp each coordinate into
        the padded grid (bounds: largest index per axis), and the strides (1, 3) applied by a
        second product."""
        b = len(T)
        v = (T.reshape(3 * b, 4) @ samples_h).view(b, 3, -1)
        v.floor_()
        for axis, bound in enumerate(bounds):
            v[:, axis].clamp_(0, bound)
        return torch.matmul(strides, v).view(b, -1).to(torch.int64)

    def covering_grid(self, q: np.ndarray, links: list[str]) -> tuple[tuple[int, int, int], np.ndarray]:
        """(shape, T_world_grid) of a world-axis-aligned grid whose origin is a multiple of the
        voxel size and that covers ``links`` at configuration q (1, n), a voxel to spare per side."""
        size = self.settings.voxel_size
        fk = self.model.forward_kinematics(torch.as_tensor(q, dtype=torch.float64))
        corners = np.concatenate(
            [(self.corners[link].double() @ fk[link][0, :3, :3].T + fk[link][0, :3, 3]).numpy() for link in links]
        )
        lo = (np.floor(corners.min(axis=0) / size) - 1) * size
        shape = tuple(int(n) for n in np.ceil((corners.max(axis=0) - lo) / size) + 1)
        T_world_grid = np.eye(4)
        T_world_grid[:3, 3] = lo
        return shape, T_world_grid

    def voxel_counts(self, q: np.ndarray) -> dict[str | None, int]:
        """Voxels of R(q) (q: (1, n)) per link, and of the whole robot (key None)."""
        counts = {}
        for link in [*self.link_names, None]:
            links = self.link_names if link is None else [link]
            shape, T_world_grid = self.covering_grid(q, links)
            counts[link] = int(self.occupancy(q, shape, T_world_grid, links=links).sum())
        return counts

    def _link_steps(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """(K - 1,) largest displacement (m) of any point of each link between consecutive samples
        of q (K, n). A rigid body's largest point displacement between two poses is attained at a
        vertex of its convex hull, so the link's sample bounding-box corners bound it."""
        fk = self.model.forward_kinematics(torch.as_tensor(q, dtype=torch.float64))
        steps = {}
        for link, corners in self.corners.items():
            T = fk[link].to(torch.float64)
            world = corners.to(torch.float64) @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]  # (K, 8, 3)
            steps[link] = torch.linalg.norm(world[1:] - world[:-1], dim=-1).amax(dim=-1).cpu().numpy()
        return steps

    def may_meet(self, q, T_world_grid: np.ndarray, lo, hi) -> np.ndarray:
        """(K,) bool: for each configuration of q (K, n), whether R(q) may hold a voxel of the
        index box [lo, hi) (3,) of the grid T_world_grid (occupancy's voxel size). False means it
        holds none: each link's primitive lies farther than its bounding sphere (the column
        kernel's ``reach``) from every voxel centre of the box, and a link with a mesh has its
        samples' bounding box outside the box's voxels. A cheap filter for callers that voxelize
        only the configurations near a region (active.policies' safety check)."""
        q = torch.as_tensor(q, dtype=torch.float64).reshape(-1, self.model.n_joints).to(self.device)
        to_index = np.diag([1 / self.settings.voxel_size] * 3 + [1.0]) @ invert_transform(T_world_grid)
        T_index_world = torch.as_tensor(to_index, dtype=torch.float64, device=self.device)
        lo = torch.as_tensor(np.asarray(lo, dtype=np.float64), device=self.device)
        hi = torch.as_tensor(np.asarray(hi, dtype=np.float64), device=self.device)
        fk = self.model.forward_kinematics(q)
        near = torch.zeros(len(q), dtype=torch.bool, device=self.device)
        for g in self.primitives:
            for s, link in enumerate(g.links):
                centre = (T_index_world @ fk[link].to(torch.float64) @ g.T_link_shape[s])[:, :3, 3]  # (K, 3)
                outside = torch.maximum(lo + 0.5 - centre, centre - (hi - 0.5)).clamp(min=0)
                near |= torch.linalg.norm(outside, dim=1) <= g.reach
        for link in self.mesh_links:
            T = T_index_world @ fk[link].to(torch.float64)
            corners = self.corners[link].to(torch.float64) @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
            near |= ((corners.amin(dim=1) < hi) & (corners.amax(dim=1) >= lo)).all(dim=1)
        return near.cpu().numpy()

    def travel(self, q: np.ndarray) -> np.ndarray:
        """(K,) m: for each sample of the path q (K, n), a bound on how far any link point lies from
        where it was at q[0] (the links' bounding-box corners' straight steps, summed along q)."""
        q = np.asarray(q, dtype=np.float64)
        if len(q) < 2:
            return np.zeros(len(q))
        steps = np.stack(list(self._link_steps(q).values()))  # (links, K − 1)
        return np.concatenate([[0.0], np.cumsum(steps, axis=1).max(axis=0)])

    def densify(self, q: np.ndarray) -> np.ndarray:
        """Insert joint-space samples into the path q (K, n) so that no link point moves more than
        ``max_step`` voxels between consecutive samples; returns (K', n), K' >= K."""
        q = np.asarray(q, dtype=np.float64)
        if len(q) < 2:
            return q
        limit = self.settings.max_step * self.settings.voxel_size
        step = np.max(np.stack(list(self._link_steps(q).values())), axis=0)
        # joint-space interpolation bends point paths slightly: one extra subdivision as margin
        pieces = np.ceil(step / limit).astype(int) + 1
        out = [q[:1]]
        for k in range(len(q) - 1):
            f = np.arange(1, pieces[k] + 1)[:, None] / pieces[k]
            out.append(q[k] + f * (q[k + 1] - q[k]))
        return np.concatenate(out)

    def swept(
        self, q: np.ndarray, shape: tuple[int, int, int], T_world_grid: np.ndarray, reference: bool = False
    ) -> torch.Tensor:
        """(X, Y, Z) bool: union of R(q) along the path q (K, n) (reference: as in occupancy).

        The path is densified for its fastest link; each link is then voxelized only at the
        samples it needs: a new one whenever it has travelled about ``max_step`` voxels since the
        last (links near the base move little and are sampled far less often than the hand).
        """
        dense = self.densify(q)
        if len(dense) < 2:
            return self.occupancy(dense, shape, T_world_grid, union=True, reference=reference)
        limit = self.settings.max_step * self.settings.voxel_size
        out = torch.zeros(shape, dtype=torch.bool, device=self.device)
        for link, step in self._link_steps(dense).items():
            if link in self.static_links:
                keep = np.array([0])
            else:
                # a new sample each time the travel crosses a multiple of h: consecutive kept
                # samples are then at most h + one step <= limit apart
                h = max(limit - float(step.max()), 0.0)
                travel = np.concatenate([[0.0], np.cumsum(step)])
                bucket = np.floor(travel / h) if h > 0 else np.arange(len(travel))
                keep = np.flatnonzero(np.diff(bucket, prepend=-1.0) != 0)
                keep = np.union1d(keep, [len(dense) - 1])
            out |= self.occupancy(dense[keep], shape, T_world_grid, links=[link], union=True, reference=reference)
        return out
