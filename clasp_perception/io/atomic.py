"""Write outputs so that nothing already there is lost or half-overwritten.

Everything is written under a temporary sibling and renamed into place once complete. The rules
for where an output may go (:func:`check_output`):

- an output is never an input, inside one, or above one (the log, the objects folder, a
  checkpoint, a mesh): a command never writes over what it reads;
- an existing output folder is replaced only when it is empty, when it holds the marker file
  :data:`OUTPUT_MARKER` that every folder written here carries (so it is a previous clasp
  output), or when the user forces it (``--force``);
- the current folder and the folders above it are never an output folder: they cannot be renamed
  away while in use.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from clasp_perception.errors import ClaspError

OUTPUT_MARKER = ".clasp-output"
"""The file that marks a folder as written by clasp-perception, and so replaceable by a later
output; its text says so to a person who finds it."""

_MARKER_TEXT = "Written by clasp-perception. A clasp command may replace this folder with a newer output.\n"


def _resolved(path: Path, option: str) -> Path:
    """The absolute, symlink-free form of ``path``; ClaspError for a path that has none (a
    symlink loop, a NUL byte)."""
    try:
        return Path(os.path.abspath(path)).resolve()
    except (OSError, RuntimeError, ValueError) as exc:
        raise ClaspError(f"{option}: not a usable path ({exc})", repr(str(path))) from None


def check_output(
    path: str | Path,
    *,
    folder: bool,
    inputs: Iterable[str | Path | None] = (),
    force: bool = False,
    option: str = "--out",
    suffix: str | None = None,
) -> Path:
    """Refuse an output ``path`` that breaks the module's rules, naming ``option`` and the input
    it would touch; returns ``path``. folder: a folder output (else a file). inputs: paths the
    command reads (None entries are skipped). suffix: the file name ending a file output needs
    (".rrd"). force: replace an existing folder that is not a previous output."""
    path = Path(path)
    target = _resolved(path, option)
    if folder:
        cwd = Path.cwd().resolve()
        if target == cwd or cwd.is_relative_to(target):
            raise ClaspError(
                f"{option} is the current folder or one above it, which cannot be replaced: name a folder inside it",
                path,
            )
        if target.exists() and not target.is_dir():
            raise ClaspError(f"{option} exists and is not a folder", path)
    else:
        if target.is_dir():
            raise ClaspError(f"{option} is a folder: name a file", path)
        if suffix is not None and path.suffix != suffix:
            raise ClaspError(f"{option} must be a {suffix} file", path)
    for item in inputs:
        if item is None:
            continue
        source = _resolved(Path(item), "input")
        if target == source:
            raise ClaspError(f"{option} is the input {item}: an output never replaces an input", path)
        if target.is_relative_to(source):
            raise ClaspError(f"{option} lies inside the input {item}: an output never goes into an input", path)
        if source.is_relative_to(target):
            raise ClaspError(f"{option} contains the input {item}: replacing it would delete the input", path)
    if folder and not force and target.is_dir() and not (target / OUTPUT_MARKER).is_file():
        try:
            occupied = any(target.iterdir())
        except OSError as exc:
            raise ClaspError(f"{option}: cannot list the folder ({exc.strerror})", path) from None
        if occupied:
            raise ClaspError(
                f"{option} holds files and is not a previous clasp output (no {OUTPUT_MARKER}): "
                "pass --force to replace it, or name a new folder",
                path,
            )
    return path


def mark_output(folder: str | Path) -> None:
    """Mark ``folder`` as a clasp output (for outputs written in place, such as a resumable sweep,
    which :func:`atomic_directory` does not write)."""
    marker = Path(folder) / OUTPUT_MARKER
    if not marker.is_file():
        marker.write_text(_MARKER_TEXT)


def current_umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_directory(
    path: str | Path, inputs: Iterable[str | Path | None] = (), force: bool = False, option: str = "--out"
) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success it replaces ``path``, marked with
    :data:`OUTPUT_MARKER`.

    ``path`` must pass :func:`check_output` (with ``inputs``, ``force`` and ``option``). On an
    exception the temporary folder is removed and ``path`` (if it existed) is untouched. An
    existing ``path`` is replaced only after the new one is complete.
    """
    shown = Path(path)
    check_output(shown, folder=True, inputs=inputs, force=force, option=option)
    path = _resolved(shown, option)  # "a/b/.." and symlinks renamed as the folder they name
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=parent))
    except OSError as exc:
        raise ClaspError(f"cannot create output folder ({exc.strerror})", shown) from None
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    (tmp / OUTPUT_MARKER).write_text(_MARKER_TEXT)
    os.chmod(tmp, 0o777 & ~current_umask())  # mkdtemp makes it private; give it a normal folder's mode
    old = None
    try:
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=parent))
            os.rename(path, old / path.name)
        os.rename(tmp, path)
    except OSError as exc:
        if old is not None and (old / path.name).exists() and not path.exists():
            os.rename(old / path.name, path)  # put the previous output back
        for leftover in (tmp, old):
            if leftover is not None:
                shutil.rmtree(leftover, ignore_errors=True)
        raise ClaspError(f"cannot replace the output folder ({exc.strerror})", shown) from None
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "w") -> Iterator:
    """Open a temporary file beside ``path`` for writing; on success rename it to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes it private; give it a normal file's mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json(path: str | Path, obj) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_file(path) as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def write_npz(path: str | Path, **arrays) -> None:
    """Write compressed arrays to ``path`` (.npz), atomically."""
    with atomic_file(path, "wb") as f:
        np.savez_compressed(f, **arrays)
