"""Object files (``obj_<id>.npz``) as written by ``clasp perceive`` and read by the priors.

Arrays: ``known_occupied``, ``known_free`` (N×N×N bool), ``voxel_size`` (float), ``T_world_grid``
(4×4 float64), ``points_world`` (M×3 float32), ``object_id`` (int).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import write_npz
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


def read_object(path: str | Path) -> ObjectObservation:
    """Read and check an object file; ClaspError naming the file if it is not one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ClaspError("object file not found", path) from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ClaspError(f"not a readable .npz object file ({exc})", path) from None
    for key in ("known_occupied", "known_free", "voxel_size", "T_world_grid"):
        if key not in arrays:
            raise ClaspError(f"missing array '{key}'", path)
    occ, free = arrays["known_occupied"], arrays["known_free"]
    if occ.ndim != 3 or occ.shape != free.shape:
        raise ClaspError(f"known_occupied {occ.shape} and known_free {free.shape} must be equal 3-D grids", path)
    voxel_size = float(arrays["voxel_size"])
    if not np.isfinite(voxel_size) or voxel_size <= 0:
        raise ClaspError(f"voxel_size must be positive, got {voxel_size}", path)
    T = as_transform(arrays["T_world_grid"], f"{path}: T_world_grid")
    return ObjectObservation(
        object_id=int(arrays.get("object_id", -1)),
        known_occupied=VoxelGrid(torch.from_numpy(occ.astype(bool)), voxel_size, T),
        known_free=VoxelGrid(torch.from_numpy(free.astype(bool)), voxel_size, T),
        points_world=arrays.get("points_world", np.zeros((0, 3), np.float32)).astype(np.float32),
    )
