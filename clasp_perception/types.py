"""Data types shared by every stage: camera intrinsics, rigid transforms, voxel grids, RGBD
frames and joint samples.

Conventions (see DESIGN.md): metres, seconds, radians. A transform ``T_a_b`` is a (4, 4) float64
homogeneous matrix mapping points in frame b into frame a (``p_a = T_a_b @ p_b``). Frames:
``world`` (= robot base), ``camera`` (OpenCV optical frame: x right, y down, z forward), ``grid``
(an object's voxel grid, origin at the corner of voxel (0, 0, 0)). Voxel ``(i, j, k)`` indexes the
grid's x, y, z; its centre is at ``(index + 0.5) * voxel_size`` in the grid frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from clasp_perception.errors import ClaspError

# --------------------------------------------------------------------------------------------
# Rigid transforms
# --------------------------------------------------------------------------------------------


def as_transform(value, name: str = "transform") -> np.ndarray:
    """Check and return ``value`` as a (4, 4) float64 rigid transform.

    Raises ClaspError naming ``name`` if the shape is wrong, an entry is not finite, the last row
    is not (0, 0, 0, 1) or the rotation part is not orthonormal with determinant +1.
    """
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ClaspError(f"{name} is not a numeric 4x4 matrix ({exc})") from None
    if T.shape != (4, 4):
        raise ClaspError(f"{name} must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ClaspError(f"{name} has non-finite entries")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ClaspError(f"{name} last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ClaspError(f"{name} rotation part is not a proper rotation matrix")
    return T


MAX_WORLD_COORDINATE = 1e4
"""Metres a camera may lie from the world origin along each axis (float32 points keep about a
millimetre at 10 km)."""


def check_camera_pose(T_world_camera: np.ndarray, name: str = "T_world_camera") -> np.ndarray:
    """``T_world_camera`` (4, 4), refused (ClaspError naming ``name``) if the camera lies beyond
    ±MAX_WORLD_COORDINATE along an axis."""
    position = T_world_camera[:3, 3]
    if not np.all(np.abs(position) <= MAX_WORLD_COORDINATE):
        raise ClaspError(
            f"{name} puts the camera at {position.tolist()}, beyond ±{MAX_WORLD_COORDINATE:g} m of the world origin"
        )
    return T_world_camera


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4): ``T_b_a`` from ``T_a_b``."""
    R_inv = np.swapaxes(T[..., :3, :3], -1, -2)
    inverse = np.zeros_like(T, dtype=np.float64)
    inverse[..., :3, :3] = R_inv
    inverse[..., :3, 3] = -np.einsum("...ab,...b->...a", R_inv, T[..., :3, 3])
    inverse[..., 3, 3] = 1.0
    return inverse


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply ``T_a_b`` (4, 4) to points (..., 3) in frame b; returns (..., 3) in frame a."""
    return points @ T[:3, :3].T + T[:3, 3]


def quaternion_to_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """(3, 3) rotation from a unit quaternion in TUM / ROS order (x, y, z, w)."""
    q = np.array([qx, qy, qz, qw], dtype=np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or abs(n - 1.0) > 1e-3:
        raise ClaspError(f"quaternion {q.tolist()} is not a unit quaternion (norm {n:.6g})")
    return Rotation.from_quat(q).as_matrix()  # scipy's order is (x, y, z, w) too; it normalises


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a (3, 3) rotation, with w >= 0. ClaspError for a matrix
    of another shape, with a non-finite entry or with a determinant <= 0 (no rotation)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or np.linalg.det(R) <= 0:
        raise ClaspError(f"matrix {R.tolist()} is not a rotation (3 x 3, finite, determinant > 0)")
    q = Rotation.from_matrix(R).as_quat()
    return -q if q[3] < 0 else q


def transform_from_tum(tx, ty, tz, qx, qy, qz, qw) -> np.ndarray:
    """(4, 4) transform from a translation and quaternion in TUM order."""
    return make_transform(quaternion_to_matrix(qx, qy, qz, qw), [tx, ty, tz])


def tum_from_transform(T: np.ndarray) -> list[float]:
    """[tx, ty, tz, qx, qy, qz, qw] of a (4, 4) transform."""
    return [*T[:3, 3].tolist(), *matrix_to_quaternion(T[:3, :3]).tolist()]


# --------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------


MAX_IMAGE_SIDE = 100_000
"""Largest camera width or height, pixels."""
MAX_FOCAL_LENGTH = 1e6
"""Largest fx, fy, pixels (the smallest is 1)."""
DEPTH_SCALE_RANGE = (65535 / 1000.0, 1e4)
"""depth_scale bounds: the largest 16-bit value is at most 1000 m, one step at least 0.1 mm."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole model of a depth camera, OpenCV optical frame.

    A pixel (u, v) (u along the width, v down the height, pixel centres at integers) sees the ray
    ``((u - cx) / fx, (v - cy) / fy, 1)`` in the camera frame. ``depth_scale`` converts the
    16-bit depth PNG values to metres: ``metres = value / depth_scale``.

    Construction refuses implausible values: width and height must be integers (integral floats
    are converted) in 1..MAX_IMAGE_SIDE, fx and fy in 1..MAX_FOCAL_LENGTH pixels, cx and cy within
    10 image widths / heights of 0, depth_scale within DEPTH_SCALE_RANGE.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 1000.0

    def __post_init__(self):
        for name in ("width", "height", "fx", "fy", "cx", "cy", "depth_scale"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ClaspError(f"camera {name} must be a number, got {value!r}")
            if isinstance(value, int) and abs(value) > 2**53:  # 10**400 would overflow a float
                raise ClaspError(f"camera {name} is a {value.bit_length()}-bit integer, far out of range")
            if not math.isfinite(value):
                raise ClaspError(f"camera {name} is {value} (must be finite)")
            if name not in ("cx", "cy") and value <= 0:
                raise ClaspError(f"camera {name} must be positive, got {value}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or not 1 <= value <= MAX_IMAGE_SIDE:
                raise ClaspError(f"camera {name} must be an integer in 1..{MAX_IMAGE_SIDE}, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("fx", "fy", "cx", "cy", "depth_scale"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("fx", "fy"):
            if not 1.0 <= getattr(self, name) <= MAX_FOCAL_LENGTH:
                raise ClaspError(f"camera {name} {getattr(self, name)!r} is outside 1..{MAX_FOCAL_LENGTH:g} pixels")
        for name, side in (("cx", self.width), ("cy", self.height)):
            if abs(getattr(self, name)) > 10 * side:
                raise ClaspError(
                    f"camera {name} {getattr(self, name)!r} is more than 10 image sizes ({10 * side} pixels) "
                    "from the image"
                )
        lo, hi = DEPTH_SCALE_RANGE
        if not lo <= self.depth_scale <= hi:
            raise ClaspError(
                f"camera depth_scale {self.depth_scale!r} is outside {lo:g}..{hi:g} (one 16-bit depth step "
                "must be at least 0.1 mm and 65535 steps at most 1000 m)"
            )

    @property
    def K(self) -> np.ndarray:
        """(3, 3) camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("width", "height", "fx", "fy", "cx", "cy", "depth_scale")}


# --------------------------------------------------------------------------------------------
# Frames and joint samples
# --------------------------------------------------------------------------------------------


@dataclass
class RGBDFrame:
    """One camera frame.

    depth: (H, W) float32 metres along the optical axis (z), 0 = no reading.
    rgb: (H, W, 3) uint8 or None. mask: (H, W) uint16 instance labels (0 = background) or None.
    T_world_camera: (4, 4) float64 pose of the camera for this frame.
    """

    t: float
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_camera: np.ndarray
    rgb: np.ndarray | None = None
    mask: np.ndarray | None = None
    index: int = 0

    def points_camera(self, pixel_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels with a reading (and in the optional (H, W) bool ``pixel_mask``):
        (M, 3) float32 points in the camera frame and the (M, 2) int pixel coordinates (v, u)."""
        valid = self.depth > 0
        flat = np.flatnonzero(valid if pixel_mask is None else valid & pixel_mask)
        v, u = np.divmod(flat, self.depth.shape[1])
        z = self.depth.reshape(-1)[flat].astype(np.float32, copy=False)
        cam = self.intrinsics
        x = (u.astype(np.float32) - np.float32(cam.cx)) * (z / np.float32(cam.fx))
        y = (v.astype(np.float32) - np.float32(cam.cy)) * (z / np.float32(cam.fy))
        return np.stack([x, y, z], axis=1), np.stack([v, u], axis=1)

    def points_world(self, pixel_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`points_camera` but in the world frame."""
        pts, pix = self.points_camera(pixel_mask)
        T = self.T_world_camera.astype(np.float32)
        return pts @ T[:3, :3].T + T[:3, 3], pix

    @property
    def camera_position(self) -> np.ndarray:
        """(3,) camera centre in the world frame."""
        return self.T_world_camera[:3, 3].copy()


@dataclass
class JointSample:
    """Joint state at time t, in the order of the log's ``robot.joints``.

    positions: (n,) radians. tau_ext: (n,) estimated external torques in N·m, or None when the log
    has none. contact: the robot's own contact flag, or None when the log has none. line: the
    sample's joints.csv line, None when it was not read from a file.
    """

    t: float
    positions: np.ndarray
    tau_ext: np.ndarray | None = None
    contact: bool | None = None
    line: int | None = None


# --------------------------------------------------------------------------------------------
# Voxel grids
# --------------------------------------------------------------------------------------------


@dataclass
class VoxelGrid:
    """A dense voxel grid placed in the world.

    values: (X, Y, Z) tensor (bool for known-occupied / known-free, float32 probabilities for
    occupancy), index (i, j, k) along the grid's x, y, z. voxel_size: edge length in metres.
    T_world_grid: (4, 4) float64, maps grid-frame points (origin at the corner of voxel (0,0,0))
    into the world.
    """

    values: torch.Tensor
    voxel_size: float
    T_world_grid: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.values.shape)

    def centers_grid(self, indices: np.ndarray | None = None) -> np.ndarray:
        """Voxel centres in the grid frame: (X*Y*Z, 3) for every voxel in C order, or (K, 3) for
        the given (K, 3) integer indices."""
        if indices is None:
            indices = np.indices(self.shape).reshape(3, -1).T
        return (np.asarray(indices, dtype=np.float64) + 0.5) * self.voxel_size

    def centers_world(self, indices: np.ndarray | None = None) -> np.ndarray:
        """Voxel centres in the world frame, as :meth:`centers_grid`."""
        return transform_points(self.T_world_grid, self.centers_grid(indices))

    def occupied_indices(self, threshold: float = 0.5) -> np.ndarray:
        """(K, 3) int indices of voxels that are True (bool) or above ``threshold`` (float)."""
        v = self.values
        mask = v if v.dtype == torch.bool else v > threshold
        return torch.nonzero(mask).cpu().numpy()

    def world_to_index(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel indices (K, 3) int64 of world points (K, 3) and a (K,) bool mask of those inside."""
        g = transform_points(invert_transform(self.T_world_grid), points_world)
        idx = np.floor(g / self.voxel_size).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < np.asarray(self.shape)), axis=1)
        return idx, inside


@dataclass
class ObjectObservation:
    """What the cameras saw of one object: the input of a shape prior.

    known_occupied, known_free: bool grids on the same (N, N, N) voxels, sharing voxel_size and
    T_world_grid. points_world: (M, 3) float32 measured surface points of the object, world frame.
    """

    object_id: int
    known_occupied: VoxelGrid
    known_free: VoxelGrid
    points_world: np.ndarray

    @property
    def voxel_size(self) -> float:
        return self.known_occupied.voxel_size

    @property
    def T_world_grid(self) -> np.ndarray:
        return self.known_occupied.T_world_grid


@dataclass(frozen=True)
class MetricRow:
    """One row of a run's metrics.csv: a particle's Chamfer distance to the ground truth (m, inf
    for an empty shape) at an observation (0 = vision only), and whether it was accepted then."""

    method: str
    observation: int
    particle: int
    accepted: bool
    chamfer_m: float

    def csv_cells(self) -> list:
        """The row as metrics.csv writes it (accepted 0/1, chamfer 6 decimals or "inf")."""
        chamfer = "inf" if math.isinf(self.chamfer_m) else f"{self.chamfer_m:.6f}"
        return [self.method, self.observation, self.particle, int(self.accepted), chamfer]


METRIC_COLUMNS = tuple(f.name for f in fields(MetricRow))
"""metrics.csv's header: MetricRow's fields."""
