"""Per-object voxel grids of known-occupied and known-free space.

Each object gets a cubic grid (default 64³ at 7 mm) oriented the way shape priors expect: grid +x
is the viewing direction projected to the horizontal, grid +z is world up, and the object rests
on the grid's xy-plane. The grid covers the visible points and extends ``behind`` metres past
them, away from the camera, into the occluded space a prior has to complete.

Known-occupied: voxels holding measured surface points of the object. Known-free: voxels whose
centre, projected into a depth image, lies nearer than the measured depth there minus a margin
(a projective update; pixels without a reading carve nothing; the depth is min-filtered over 3×3
pixels so that no voxel is carved through a silhouette edge). Everything else is unknown. Frames
of a static scene fuse by union; a voxel seen occupied in any frame is never free.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np
import torch

from clasp_perception import checks
from clasp_perception.errors import ClaspError
from clasp_perception.types import CameraIntrinsics, VoxelGrid, invert_transform

_MAX_PROJECTIVE = 1e30  # bound on the float32 projective coordinates of known_free_from_depth


@dataclass
class GridConfig:
    """Placement and carving settings of object grids.

    resolution: voxels along each side. voxel_size: metres. behind: metres of grid left behind the
    farthest visible point (the original implementation left 0.1–0.2 m). front_margin: voxels kept
    in front of the nearest visible point at least. free_margin: metres a voxel centre must lie in
    front of the measured depth to be free (default: one voxel). floor_noise: metres below the
    grid floor within which an object's points are depth noise and dropped (default: two voxels;
    a later frame's noisy points reach below the floor that the first frame placed); points
    farther below are kept, and a prior's grid refuses them (clasp.scene.check_prior_holds).
    """

    resolution: int = 64
    voxel_size: float = 0.007
    behind: float = 0.15
    front_margin: int = 2
    free_margin: float | None = None
    floor_noise: float | None = None

    def __post_init__(self):
        if checks.count(self.resolution, "grid resolution", minimum=2) > 512:
            raise ClaspError(f"grid resolution must be at most 512, got {self.resolution}")
        checks.count(self.front_margin, "grid front_margin", minimum=0)  # voxels
        for name in ("voxel_size", "behind", "free_margin", "floor_noise"):
            value = getattr(self, name)
            if value is None and name in ("free_margin", "floor_noise"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < math.inf:
                raise ClaspError(f"grid {name} must be a finite number ≥ 0 (metres), got {value!r}")
        if self.voxel_size <= 0:
            raise ClaspError(f"grid voxel_size must be positive (metres), got {self.voxel_size!r}")

    @property
    def side(self) -> float:
        return self.resolution * self.voxel_size

    @property
    def carve_margin(self) -> float:
        return self.voxel_size if self.free_margin is None else self.free_margin

    @property
    def floor_drop(self) -> float:
        """Metres: floor_noise or its default."""
        return 2 * self.voxel_size if self.floor_noise is None else self.floor_noise

    def to_dict(self) -> dict:
        return asdict(self)


def place_object_grid(
    points_world: np.ndarray, camera_position: np.ndarray, config: GridConfig, floor_z: float | None = None
) -> np.ndarray:
    """T_world_grid (4, 4) of an object grid for the visible points (M, 3, world frame).

    x: horizontal direction from the camera to the points' centroid; z: world up; the grid floor at
    ``floor_z`` (the supporting surface) or at the lowest visible point.
    """
    by_axis = np.ascontiguousarray(points_world.T, dtype=np.float64)  # (3, M): contiguous reductions
    view = by_axis.mean(axis=1) - camera_position
    view[2] = 0.0
    if np.linalg.norm(view) < 1e-6:  # camera straight above: any horizontal x will do
        view = np.array([1.0, 0.0, 0.0])
    x = view / np.linalg.norm(view)
    z = np.array([0.0, 0.0, 1.0])
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    local = R.T @ by_axis  # (3, M) points in the rotated (not yet translated) frame
    lo, hi = local.min(axis=1), local.max(axis=1)
    side = config.side
    front = max(config.front_margin * config.voxel_size, side - (hi[0] - lo[0]) - config.behind)
    origin_local = np.array([lo[0] - front, 0.5 * (lo[1] + hi[1]) - 0.5 * side, lo[2] if floor_z is None else floor_z])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = R @ origin_local
    return T


def known_occupied_from_points(
    points_world: np.ndarray, T_world_grid: np.ndarray, resolution: int, voxel_size: float
) -> torch.Tensor:
    """(N, N, N) bool: voxels holding at least one of the points (M, 3, world frame)."""
    T_grid_world = invert_transform(T_world_grid)
    scaled = (T_grid_world[:3] / voxel_size).astype(np.float32)  # world point -> grid index units
    # (3, M) layout keeps every per-axis operation contiguous
    i, j, k = np.floor(scaled[:, :3] @ points_world.T.astype(np.float32) + scaled[:, 3:]).astype(np.int64)
    # unsigned comparisons reject both negative and too-large indices
    inside = (
        (i.astype(np.uint64) < resolution) & (j.astype(np.uint64) < resolution) & (k.astype(np.uint64) < resolution)
    )
    occupied = np.zeros(resolution**3, dtype=bool)
    occupied[((i * resolution + j) * resolution + k)[inside]] = True
    return torch.from_numpy(occupied.reshape(resolution, resolution, resolution))


def carve_limits(depth: np.ndarray, margin: float) -> torch.Tensor:
    """(H + 2, W + 2) float32: the depth (m) a voxel centre must lie in front of to be free.

    The depth is min-filtered over 3×3 pixels (pixels without a reading count as 0, so they carve
    nothing around them either), reduced by ``margin``, and -inf where nothing may be carved; a
    one-pixel -inf border catches every projection that falls outside the image.
    """
    eroded = cv2.erode(depth.astype(np.float32, copy=False), np.ones((3, 3), np.uint8))
    limits = np.full((depth.shape[0] + 2, depth.shape[1] + 2), -np.inf, dtype=np.float32)
    inner = limits[1:-1, 1:-1]
    np.subtract(eroded, np.float32(margin), out=inner)
    inner[eroded <= 0] = -np.inf
    return torch.from_numpy(limits)


def known_free_from_depth(
    limits: torch.Tensor, intrinsics: CameraIntrinsics, T_camera_grid: np.ndarray, resolution: int, voxel_size: float
) -> torch.Tensor:
    """(N, N, N) bool: voxels whose centre lies in front of the measured surface.

    limits: (H + 2, W + 2) from :func:`carve_limits`. T_camera_grid: (4, 4) pose of the grid in the
    camera frame. The projective coordinates (fx·x + cx·z, fy·y + cy·z, z) of the voxel centres
    are affine in (i, j, k), so each is built from three broadcast sums of (N,) vectors instead of
    a (N³, 3) matrix product; one division per coordinate gives the pixel. ClaspError if they
    could leave the float32 range (a camera pose or intrinsics far out of range).
    """
    device = limits.device
    P = (
        np.array([[intrinsics.fx, 0, intrinsics.cx], [0, intrinsics.fy, intrinsics.cy], [0, 0, 1.0]])
        @ T_camera_grid[:3]
    )
    reach = np.abs(P[:, 3]) + np.abs(P[:, :3]).sum(axis=1) * (resolution * voxel_size)
    if not np.all(reach < _MAX_PROJECTIVE):  # NaN fails too
        raise ClaspError(
            "the camera rays through the object grid are not finite (intrinsics or camera pose out of range)"
        )
    steps = torch.as_tensor(P[:, :3] * voxel_size, dtype=torch.float32, device=device)  # (3 rows, 3 axes)
    origin = P[:, :3].sum(axis=1) * 0.5 * voxel_size + P[:, 3]  # projective coords of voxel (0,0,0)
    n = torch.arange(resolution, dtype=torch.float32, device=device)

    def affine(row: int) -> torch.Tensor:
        return (
            (float(origin[row]) + steps[row, 0] * n)[:, None, None]
            + (steps[row, 1] * n)[None, :, None]
            + (steps[row, 2] * n)[None, None, :]
        )

    z = affine(2)
    # z is affine in (i, j, k): its minimum over the grid is at a corner
    corner_z = float(origin[2]) + sum(min(0.0, float(steps[2, a]) * (resolution - 1)) for a in range(3))
    inv_z = z.reciprocal()
    H, W = limits.shape[0] - 2, limits.shape[1] - 2
    # round(u) + 1 into the padded image; everything outside lands on the -inf border
    u = affine(0).mul_(inv_z).add_(1.5).clamp_(0, W + 1).to(torch.int32)
    v = affine(1).mul_(inv_z).add_(1.5).clamp_(0, H + 1).to(torch.int32)
    pixel = v.mul_(W + 2).add_(u)  # int32: index_select takes it as is (no int64 copy)
    free = z < limits.view(-1).index_select(0, pixel.view(-1)).view(z.shape)
    return free if corner_z > 0 else free & (z > 0)


class ObjectVolume:
    """Known-occupied and known-free grids of one object, fused over the frames it is seen in.

    The grid is placed from the first frame that sees the object and stays fixed afterwards.
    """

    def __init__(
        self, object_id: int, T_world_grid: np.ndarray, config: GridConfig, device: str | torch.device = "cpu"
    ):
        n = config.resolution
        self.object_id = object_id
        self.config = config
        self.T_world_grid = T_world_grid
        self.occupied = torch.zeros((n, n, n), dtype=torch.bool, device=device)
        self.free = torch.zeros((n, n, n), dtype=torch.bool, device=device)
        self.points: list[np.ndarray] = []
        self.frames_seen = 0

    def integrate(
        self, limits: torch.Tensor, intrinsics: CameraIntrinsics, T_world_camera: np.ndarray, points_world: np.ndarray
    ) -> None:
        """Fuse one frame: carve limits from :func:`carve_limits`, this object's points (M, 3, world)
        less those within GridConfig.floor_noise below the grid floor."""
        cfg = self.config
        height = points_world @ self.T_world_grid[:3, 2] - float(self.T_world_grid[:3, 2] @ self.T_world_grid[:3, 3])
        points_world = points_world[(height >= 0) | (height < -cfg.floor_drop)]
        T_camera_grid = invert_transform(T_world_camera) @ self.T_world_grid
        self.free |= known_free_from_depth(limits, intrinsics, T_camera_grid, cfg.resolution, cfg.voxel_size)
        self.occupied |= known_occupied_from_points(points_world, self.T_world_grid, cfg.resolution, cfg.voxel_size).to(
            self.occupied.device
        )
        self.points.append(points_world)
        self.frames_seen += 1

    @property
    def known_occupied(self) -> VoxelGrid:
        return VoxelGrid(self.occupied.clone(), self.config.voxel_size, self.T_world_grid.copy())

    @property
    def known_free(self) -> VoxelGrid:
        return VoxelGrid(self.free & ~self.occupied, self.config.voxel_size, self.T_world_grid.copy())

    @property
    def points_world(self) -> np.ndarray:
        return np.concatenate(self.points, axis=0) if self.points else np.zeros((0, 3), np.float32)


# --------------------------------------------------------------------------------------------
# Ray carving: known-free space from points and the origins they were seen from
# --------------------------------------------------------------------------------------------

_RAY_CHUNK = 16384  # rays per batch of known_free_from_rays: (chunk, 3·(N + 1)) float64 crossings


def _rays_in_grid(
    points_world: np.ndarray, origins_world: np.ndarray, T_world_grid: np.ndarray, voxel_size: float, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each ray in grid index units: start (M, 3), direction (M, 3) and length (M,) of the segment
    from its origin to its point less ``margin`` metres (0 where the point is nearer than that).

    points_world (M, 3) and origins_world (M, 3) or (3,), world frame."""
    T_grid_world = invert_transform(T_world_grid)
    scale = T_grid_world[:3, :3] / voxel_size
    offset = T_grid_world[:3, 3] / voxel_size
    points = np.asarray(points_world, dtype=np.float64) @ scale.T + offset
    start = np.broadcast_to(np.asarray(origins_world, dtype=np.float64) @ scale.T + offset, points.shape)
    delta = points - start
    distance = np.linalg.norm(delta, axis=1)
    direction = np.divide(delta, distance[:, None], out=np.zeros_like(delta), where=distance[:, None] > 0)
    return start, direction, np.maximum(distance - margin / voxel_size, 0.0)


def _centre_distance(index: np.ndarray, start: np.ndarray, direction: np.ndarray, length) -> np.ndarray:
    """(K,) distance (index units) from the centres of voxels (K, 3) to ray segments: starts
    (K, 3) or (3,), unit directions likewise, lengths (K,) or scalar."""
    offset = index + 0.5 - start
    along = np.clip(np.sum(offset * direction, axis=-1), 0.0, length)
    return np.linalg.norm(offset - along[..., None] * direction, axis=-1)


def known_free_from_rays(
    points_world: np.ndarray,
    origins_world: np.ndarray,
    T_world_grid: np.ndarray,
    resolution: int,
    voxel_size: float,
    margin: float,
    radius: float | None = None,
) -> torch.Tensor:
    """(N, N, N) bool: voxels that some ray passes through, from its origin up to ``margin`` metres
    in front of its point (exact traversal: every voxel the segment enters, however briefly).

    points_world: (M, 3) measured points, world frame (m). origins_world: (3,) the one camera
    position they were seen from, or (M, 3) one origin per point (several views). The voxels a
    segment passes through lie between consecutive crossings of the grid planes x, y, z = integer
    (index units); each such piece is the voxel holding its midpoint. radius (m, at most half a
    voxel): keep only voxels whose centre lies within it of the segment (None: all it enters).
    Batched over rays; :func:`known_free_from_rays_reference` steps one ray at a time
    (Amanatides–Woo) and agrees.
    """
    n = resolution
    free = np.zeros(n**3, dtype=bool)
    start, direction, length = _rays_in_grid(points_world, origins_world, T_world_grid, voxel_size, margin)
    planes = np.arange(n + 1, dtype=np.float64)
    for lo in range(0, len(start), _RAY_CHUNK):
        o, d, end = start[lo : lo + _RAY_CHUNK], direction[lo : lo + _RAY_CHUNK], length[lo : lo + _RAY_CHUNK]
        with np.errstate(divide="ignore", invalid="ignore"):
            # (rays, 3, N + 1): where each ray crosses each grid plane; parallel axes cross nowhere
            crossings = (planes[None, None, :] - o[:, :, None]) / d[:, :, None]
        crossings[~np.isfinite(crossings)] = np.inf
        # the part of the segment [0, end] inside the grid box [0, N]³ (slabs; parallel axes bound nothing)
        moving = d != 0
        near = np.where(moving, np.minimum(crossings[:, :, 0], crossings[:, :, n]), -np.inf)
        far = np.where(moving, np.maximum(crossings[:, :, 0], crossings[:, :, n]), np.inf)
        enter = np.maximum(near.max(axis=1), 0.0)
        leave = np.minimum(far.min(axis=1), end)
        leave[~np.all(moving | ((o >= 0) & (o < n)), axis=1)] = -np.inf  # parallel outside the grid
        keep = enter < leave
        if not keep.any():
            continue
        o, d, enter, leave, crossings = o[keep], d[keep], enter[keep], leave[keep], crossings[keep]
        cuts = crossings.reshape(len(o), -1)
        cuts = np.where((cuts > enter[:, None]) & (cuts < leave[:, None]), cuts, np.inf)
        cuts = np.sort(np.concatenate([enter[:, None], cuts, leave[:, None]], axis=1), axis=1)
        mid = 0.5 * (cuts[:, :-1] + cuts[:, 1:])
        valid = np.isfinite(mid) & (cuts[:, 1:] <= leave[:, None])
        ray, step = np.nonzero(valid)
        index = np.floor(o[ray] + d[ray] * mid[ray, step][:, None]).astype(np.int64)
        np.clip(index, 0, n - 1, out=index)  # midpoints lie inside; clipping only absorbs rounding
        if radius is not None:
            index = index[_centre_distance(index, o[ray], d[ray], end[keep][ray]) <= radius / voxel_size]
        free[(index[:, 0] * n + index[:, 1]) * n + index[:, 2]] = True
    return torch.from_numpy(free.reshape(n, n, n))


def known_free_from_rays_reference(
    points_world: np.ndarray,
    origins_world: np.ndarray,
    T_world_grid: np.ndarray,
    resolution: int,
    voxel_size: float,
    margin: float,
    radius: float | None = None,
) -> torch.Tensor:
    """:func:`known_free_from_rays` one ray at a time by 3D DDA (Amanatides & Woo 1987): from the
    voxel where the segment enters the grid, step into the neighbour whose boundary it crosses
    first until the segment ends or leaves the grid. Slow; the batched kernel's check."""
    n = resolution
    free = torch.zeros((n, n, n), dtype=torch.bool)
    start, direction, length = _rays_in_grid(points_world, origins_world, T_world_grid, voxel_size, margin)
    for o, d, end in zip(start, direction, length):
        enter, leave = 0.0, float(end)
        for a in range(3):  # clip the segment to the box [0, n]³
            if d[a] == 0:
                if not 0 <= o[a] < n:
                    leave = -1.0
                continue
            t0, t1 = sorted(((0 - o[a]) / d[a], (n - o[a]) / d[a]))
            enter, leave = max(enter, t0), min(leave, t1)
        if enter >= leave:
            continue
        voxel = [min(max(int(np.floor(o[a] + d[a] * enter)), 0), n - 1) for a in range(3)]
        # the next boundary crossing along each axis, and the parameter between two crossings
        step = [1 if d[a] > 0 else -1 for a in range(3)]
        next_t = [((voxel[a] + (step[a] > 0) - o[a]) / d[a]) if d[a] != 0 else np.inf for a in range(3)]
        delta = [abs(1.0 / d[a]) if d[a] != 0 else np.inf for a in range(3)]
        t = enter
        while t < leave and all(0 <= v < n for v in voxel):
            if radius is None or _centre_distance(np.array([voxel]), o, d, end)[0] <= radius / voxel_size:
                free[voxel[0], voxel[1], voxel[2]] = True
            a = int(np.argmin(next_t))
            t = next_t[a]
            next_t[a] += delta[a]
            voxel[a] += step[a]
    return free
