"""The voxelized robot R(q) and the free space it sweeps.

Each link's collision geometry is sampled once, in the link frame, on a lattice of spacing
``sample_spacing × voxel_size`` keeping the samples that lie inside the geometry by at least
``erosion × voxel_size`` (the erosion cancels most of the half-voxel a boundary sample adds, so
voxel counts track the true volume). At a configuration q the samples are moved by batched
forward kinematics into a grid, and R(q) is the set of voxels holding at least one sample. A
lattice finer than 1/√3 of the voxel (default 0.55) puts a sample in every voxel wholly inside a
link whatever its orientation: R(q) has no aliasing holes and its voxel count stays stable as the
robot moves. Links that no joint moves are voxelized once per call.

Swept free space over a trajectory is the union of R(q) over its samples, after inserting joint-
space samples so that no point of any link moves more than half a voxel between two of them; for
free space (robot.sweep) R(q) keeps only samples ``free_erosion`` deep inside the links, so that
every voxel it frees has its centre inside the robot.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import open3d as o3d
import torch

from clasp_perception.types import invert_transform


@dataclass
class RobotVoxelSettings:
    """voxel_size: m. sample_spacing, erosion: fractions of the voxel size (module docstring).
    free_erosion: the erosion of the samples whose voxels count as swept free space (``free``), a
    fraction of the voxel size: 0.9 puts every such voxel's centre inside a link, so a link that
    grazes an object does not free the voxels its surface passes through (at 0.3 a probe's path
    freed up to 12 true voxels of shallow_box and deep_box, and CLASP then carved good particles
    out of them). max_step: largest allowed motion of any robot point between swept samples, in
    voxels. chunk_points: samples transformed at once (bounds memory: 12 bytes each)."""

    voxel_size: float = 0.01
    sample_spacing: float = 0.55
    erosion: float = 0.3
    free_erosion: float = 0.9
    max_step: float = 0.5
    chunk_points: int = 4_000_000

    def free(self) -> RobotVoxelSettings:
        """These settings with ``erosion`` = ``free_erosion``: R(q) as free space."""
        return replace(self, erosion=self.free_erosion)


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


class RobotVoxelizer:
    """R(q) of a robot model on any voxel grid.

    model: a RobotModel (``joint_names``, ``collision`` {link: [CollisionShape]},
    ``forward_kinematics(q) -> {link: (B, 4, 4)}``). links: restrict to these links (default all
    with collision geometry).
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

    def _poses(self, q: torch.Tensor, T_grid_world: torch.Tensor, links: list[str]) -> dict[str, torch.Tensor]:
        """Link poses in grid index units: (B, 3, 4) mapping link points to (i, j, k) + fraction."""
        fk = self.model.forward_kinematics(q)
        return {link: (T_grid_world @ fk[link].to(T_grid_world))[:, :3] for link in links}

    def occupancy(
        self,
        q,
        shape: tuple[int, int, int],
        T_world_grid: np.ndarray,
        links: list[str] | None = None,
        union: bool = False,
    ) -> torch.Tensor:
        """R(q) for configurations q (B, n): (B, X, Y, Z) bool, or (X, Y, Z) their union.

        shape, T_world_grid: the grid (voxel size from the settings). links: only these links.
        Samples are written into a grid padded by one voxel on every side, with coordinates
        clamped into it, so that nothing outside needs masking; the border is cut off at the end.
        """
        q = torch.as_tensor(q, dtype=torch.float32).reshape(-1, self.model.n_joints).to(self.device)
        links = self.link_names if links is None else [link for link in links if link in self.samples]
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

    def swept(self, q: np.ndarray, shape: tuple[int, int, int], T_world_grid: np.ndarray) -> torch.Tensor:
        """(X, Y, Z) bool: union of R(q) along the path q (K, n).

        The path is densified for its fastest link; each link is then voxelized only at the
        samples it needs: a new one whenever it has travelled about ``max_step`` voxels since the
        last (links near the base move little and are sampled far less often than the hand).
        """
        dense = self.densify(q)
        if len(dense) < 2:
            return self.occupancy(dense, shape, T_world_grid, union=True)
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
            out |= self.occupancy(dense[keep], shape, T_world_grid, links=[link], union=True)
        return out
