"""The project's exception for errors a user can cause (a bad file, a bad argument).

The CLI prints such an error on one line and exits with status 2; anything else is a bug and keeps
its traceback.
"""

from __future__ import annotations

from pathlib import Path


class ClaspError(Exception):
    """A user-caused error. The message names the file or value and what is wrong with it."""

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = Path(path) if path is not None else None
        self.line = line
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(where + message)
