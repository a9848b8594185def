"""A log's ground-truth objects (groundtruth/objects.json): a JSON list of objects with "id" (their
mask label), "name", "class", "mesh" (a file relative to the folder of objects.json),
"T_world_object" (4, 4) and an optional "scale" (3,) applied to the mesh before the pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.files import load_json, located, resolve_inside
from clasp_perception.types import as_transform


def read_objects(path: Path) -> list[dict]:
    """The objects of the objects.json file at ``path``, checked (see :func:`parse_objects`)."""
    return parse_objects(load_json(path), path.parent, path)


def parse_objects(raw, groundtruth_dir: Path, path: Path) -> list[dict]:
    """Checked copy of an objects.json list: "mesh" as an absolute Path (the file must exist),
    "T_world_object" as (4, 4) float64, optional "scale" as (3,) float64."""
    if not isinstance(raw, list):
        raise ClaspError("must hold a JSON list of objects", path)
    objects = []
    for i, obj in enumerate(raw):
        where = f"object {i}"
        if not isinstance(obj, dict):
            raise ClaspError(f"{where} is not a JSON object", path)
        missing = [k for k in ("id", "name", "class", "mesh", "T_world_object") if k not in obj]
        if missing:
            raise ClaspError(f"{where} is missing {', '.join(missing)}", path)
        if not isinstance(obj["id"], int) or isinstance(obj["id"], bool) or not 0 < obj["id"] <= 65535:
            raise ClaspError(f"{where} id must be a mask label in 1..65535, got {obj['id']!r}", path)
        if not isinstance(obj["mesh"], str):
            raise ClaspError(f"{where} mesh must be a path, got {obj['mesh']!r}", path)
        mesh = resolve_inside(groundtruth_dir, obj["mesh"], path, None).absolute()
        if not mesh.is_file():
            raise ClaspError(f"{where} mesh file {obj['mesh']!r} not found", path)
        parsed = {**obj, "mesh": mesh}
        with located(path):
            parsed["T_world_object"] = as_transform(obj["T_world_object"], f"{where} T_world_object")
        if "scale" in obj:
            scale = np.asarray(obj["scale"], dtype=np.float64) if _is_numeric_list(obj["scale"]) else None
            if scale is None or scale.shape != (3,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
                raise ClaspError(f"{where} scale must be 3 positive numbers, got {obj['scale']!r}", path)
            parsed["scale"] = scale
        objects.append(parsed)
    return objects


def _is_numeric_list(value) -> bool:
    return isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
