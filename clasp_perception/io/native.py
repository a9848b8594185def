"""Calls into C libraries that print to the process's stderr themselves (RPly and the other mesh
readers inside Open3D): their output is captured at the file-descriptor level, so that a refused
file gives one error line, which quotes it."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from clasp_perception.errors import ClaspError

if TYPE_CHECKING:
    import open3d


class CapturedOutput:
    """What a :func:`captured_stderr` block wrote to file descriptor 2 (set when the block ends)."""

    text: str = ""


@contextlib.contextmanager
def captured_stderr() -> Iterator[CapturedOutput]:
    """Point file descriptor 2 at a temporary file for the block (C libraries' fprintf included);
    the yielded object's ``text`` holds what was written, stripped, once the block ends."""
    captured = CapturedOutput()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            captured.text = tmp.read().decode("utf-8", "replace").strip()


def read_triangle_mesh(path: Path, post_processing: bool = True) -> open3d.geometry.TriangleMesh:
    """The triangle mesh in the file at ``path`` (any format Open3D reads: obj, stl, ply, off,
    gltf), read silently; ClaspError naming the file and quoting the reader's last message when
    it is missing, unreadable or has no triangles."""
    import open3d as o3d

    if not Path(path).is_file():
        raise ClaspError("mesh file not found", path)
    with captured_stderr() as output, o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh = o3d.io.read_triangle_mesh(str(path), enable_post_processing=post_processing)
    if len(mesh.triangles) == 0:
        lines = output.text.splitlines()
        detail = f" ({lines[-1].strip()})" if lines else ""
        raise ClaspError(f"cannot read a triangle mesh from the file, or it has no triangles{detail}", path)
    return mesh
