"""Object files (``obj_<id>.npz``) as written by ``clasp perceive`` and read by the priors.

Arrays: ``known_occupied``, ``known_free`` (N×N×N bool), ``voxel_size`` (float), ``T_world_grid``
(4×4 float64), ``points_world`` (M×3 float32), ``object_id`` (int).
"""

from __future__ import annotations

import lzma
import math
import zipfile
import zlib
from pathlib import Path

import numpy as np
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import write_npz
from clasp_perception.io.files import located
from clasp_perception.types import ObjectObservation, VoxelGrid, as_transform


def write_object(path: str | Path, obj: ObjectObservation) -> None:
    """Write one object file atomically."""
    write_npz(
        path,
        object_id=np.int64(obj.object_id),
        known_occupied=obj.known_occupied.values.cpu().numpy(),
        known_free=obj.known_free.values.cpu().numpy(),
        voxel_size=np.float64(obj.voxel_size),
        T_world_grid=obj.T_world_grid.astype(np.float64),
        points_world=obj.points_world.astype(np.float32),
    )


MIN_RESOLUTION, MAX_RESOLUTION = 2, 512
"""Smallest and largest N of an object file's N×N×N grids."""
VOXEL_SIZE_RANGE = (1e-4, 1.0)
"""Metres an object grid's voxel edge may span."""
MAX_ARRAY_BYTES = 1 << 28
"""Largest array an object file may hold (a 512³ bool grid is 128 MiB), checked before reading it."""


_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}


def read_arrays(path: Path, what: str = "object") -> dict[str, np.ndarray]:
    """Every array of an .npz file; each one's header (shape, dtype) is checked against
    MAX_ARRAY_BYTES before its data is read. ClaspError naming the file if it is missing ("``what``
    file not found") or not a readable archive ("not a readable .npz ``what`` file")."""
    try:
        return _read_arrays(path)
    except FileNotFoundError:
        raise ClaspError(f"{what} file not found", path) from None
    # what zipfile and numpy raise on a damaged archive: bad headers, CRCs, compressed data, an
    # unsupported zip version (NotImplementedError) or encryption (RuntimeError)
    except (
        OSError,
        ValueError,
        EOFError,
        zipfile.BadZipFile,
        zlib.error,
        lzma.LZMAError,
        NotImplementedError,
        RuntimeError,
    ) as exc:
        raise ClaspError(f"not a readable .npz {what} file ({exc})", path) from None


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    arrays = {}
    with zipfile.ZipFile(path) as archive:
        for member in archive.namelist():
            name = member.removesuffix(".npy")
            with archive.open(member) as f:
                version = np.lib.format.read_magic(f)
                if version not in _HEADER_READERS:
                    raise ClaspError(f"array '{name}' has unsupported .npy version {version}", path)
                shape, _, dtype = _HEADER_READERS[version](f)
                if dtype.hasobject:
                    raise ClaspError(f"array '{name}' holds Python objects", path)
                if math.prod(shape) * dtype.itemsize > MAX_ARRAY_BYTES:
                    raise ClaspError(f"array '{name}' of shape {shape} {dtype} is too large", path)
            with archive.open(member) as f:
                arrays[name] = np.lib.format.read_array(f, allow_pickle=False)
    return arrays


def read_scalar(arrays: dict, key: str, kinds: str, path: Path):
    """The single number ``arrays[key]`` (dtype kind in ``kinds``) as a Python int or float."""
    value = arrays[key]
    if value.size != 1 or value.ndim > 1 or value.dtype.kind not in kinds:
        raise ClaspError(
            f"{key} must be a single {'integer' if kinds == 'iu' else 'number'}, got {value.dtype} "
            f"of shape {value.shape}",
            path,
        )
    return value.reshape(()).item()


def read_voxel_size(arrays: dict, path: Path) -> float:
    """``arrays["voxel_size"]``, a single number in VOXEL_SIZE_RANGE (m)."""
    voxel_size = float(read_scalar(arrays, "voxel_size", "iuf", path))
    lo, hi = VOXEL_SIZE_RANGE
    if not lo <= voxel_size <= hi:
        raise ClaspError(f"voxel_size {voxel_size!r} m is outside {lo:g}..{hi:g}", path)
    return voxel_size


def read_object(path: str | Path) -> ObjectObservation:
    """Read and check an object file; ClaspError naming the file and the array if it is not one:
    grids must be bool N×N×N (N in MIN_RESOLUTION..MAX_RESOLUTION), voxel_size a number in
    VOXEL_SIZE_RANGE, T_world_grid rigid, points_world (M, 3) finite, object_id an integer."""
    path = Path(path)
    arrays = read_arrays(path)
    for key in ("known_occupied", "known_free", "voxel_size", "T_world_grid"):
        if key not in arrays:
            raise ClaspError(f"missing array '{key}'", path)
    occ, free = arrays["known_occupied"], arrays["known_free"]
    for key, grid in (("known_occupied", occ), ("known_free", free)):
        if grid.dtype != bool:
            raise ClaspError(f"{key} must be a bool grid, got {grid.dtype}", path)
    n = occ.shape[0] if occ.ndim else 0
    if occ.shape != (n, n, n) or free.shape != occ.shape or not MIN_RESOLUTION <= n <= MAX_RESOLUTION:
        raise ClaspError(
            f"known_occupied {occ.shape} and known_free {free.shape} must be equal N×N×N grids with N in "
            f"{MIN_RESOLUTION}..{MAX_RESOLUTION}",
            path,
        )
    voxel_size = read_voxel_size(arrays, path)
    object_id = read_scalar(arrays, "object_id", "iu", path) if "object_id" in arrays else -1
    with located(path):
        T = as_transform(arrays["T_world_grid"], "T_world_grid")
    points = arrays.get("points_world", np.zeros((0, 3), np.float32))
    if points.ndim != 2 or points.shape[1] != 3 or points.dtype.kind not in "iuf" or not np.all(np.isfinite(points)):
        raise ClaspError(f"points_world must be finite (M, 3) numbers, got {points.dtype} {points.shape}", path)
    return ObjectObservation(
        object_id=int(object_id),
        known_occupied=VoxelGrid(torch.from_numpy(occ), voxel_size, T),
        known_free=VoxelGrid(torch.from_numpy(free), voxel_size, T),
        points_world=points.astype(np.float32),
    )
