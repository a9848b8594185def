"""Format-independent checks of what a log's files hold: paths named in a file, numbers in a
cell, JSON files and their format header, errors located at a file and line. Every refusal is a
:class:`~clasp_perception.errors.ClaspError` naming the file (and line).
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path
from typing import Iterator

from clasp_perception.errors import ClaspError


@contextlib.contextmanager
def located(path: Path, line: int | None = None) -> Iterator[None]:
    """Re-raise a ClaspError that names no file as one located at ``path`` (and ``line``)."""
    try:
        yield
    except ClaspError as exc:
        if exc.path is not None:
            raise
        raise ClaspError(str(exc), path, line) from None


def resolve_inside(root: Path, name: str, listed_in: Path, line: int | None) -> Path:
    """``root / name`` for a file named on ``line`` of ``listed_in``; refuses an empty name, an
    absolute path and one that leaves ``root`` (through ``..`` or a symlink)."""
    if not name:
        raise ClaspError("empty file name", listed_in, line)
    if "\0" in name:
        raise ClaspError(f"path {name!r} holds a NUL character", listed_in, line)
    relative = Path(name)
    if relative.is_absolute():
        raise ClaspError(f"absolute path {name!r} (paths must be relative to {root})", listed_in, line)
    try:
        inside = (root / relative).resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop
        raise ClaspError(f"path {name!r} cannot be resolved ({exc})", listed_in, line) from None
    if not inside:
        raise ClaspError(f"path {name!r} leaves the folder {root}", listed_in, line)
    return root / relative


def parse_number(text: str, what: str, path: Path, line: int) -> float:
    """``text`` as a finite float; ClaspError naming ``what`` at ``path:line`` otherwise."""
    try:
        value = float(text)
    except ValueError:
        raise ClaspError(f"{what} {text!r} is not a number", path, line) from None
    if not math.isfinite(value):
        raise ClaspError(f"{what} is {text!r} (must be finite)", path, line)
    return value


def check_time_order(t: float, previous: float | None, path: Path, line: int) -> None:
    """Refuse a timestamp ``t`` earlier than the ``previous`` line's."""
    if previous is not None and t < previous:
        raise ClaspError(f"timestamp {t!r} goes backwards (previous line has {previous!r})", path, line)


def load_json(path: Path):
    """Parsed contents of the JSON file at ``path``; ClaspError if it cannot be read or parsed."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ClaspError(f"cannot read file ({exc.strerror})", path) from None
    except (UnicodeDecodeError, ValueError) as exc:  # ValueError: JSONDecodeError, or an over-long integer
        raise ClaspError(f"invalid JSON ({exc})", path) from None


def check_header(data, path: Path, fmt: str, version: int, kind: str, foreign: str | None = None) -> dict:
    """``data``, the parsed JSON of ``path``, as an object whose "format" is ``fmt`` and whose
    "version" is ``version`` (an int, never a bool); ``kind`` ("log", "calibration") names the file
    in the version error, ``foreign`` is the error for JSON of another format (None: one saying
    what was found)."""
    if foreign is not None and (not isinstance(data, dict) or data.get("format") != fmt):
        raise ClaspError(foreign, path)
    if not isinstance(data, dict):
        raise ClaspError("must hold a JSON object", path)
    if data.get("format") != fmt:
        raise ClaspError(f"format is {data.get('format')!r}, expected {fmt!r}", path)
    found = data.get("version")
    if found != version or isinstance(found, bool):
        raise ClaspError(f"unsupported {kind} version {found!r} (this reader supports version {version})", path)
    return data
