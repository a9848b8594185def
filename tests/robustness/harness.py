"""Checks shared by the malformed-input corpus: a refused command exits 2 with one line on stderr
naming the culprit, leaves its inputs byte-identical and writes nothing under its outputs."""

from __future__ import annotations

from pathlib import Path

from clitools import run_cli


def snapshot(paths) -> dict[str, bytes | None]:
    """Every file under each of ``paths`` (a file or a folder) by path, with its bytes; a missing
    path maps to None, so that its later creation shows."""
    state: dict[str, bytes | None] = {}
    for root in map(Path, paths):
        if root.is_symlink() and not root.exists():
            state[str(root)] = b"<dangling link>"
        elif root.is_file():
            state[str(root)] = root.read_bytes()
        elif root.is_dir():
            state[str(root)] = b"<folder>"
            for path in sorted(root.rglob("*")):
                if path.is_file() and not path.is_symlink():
                    state[str(path)] = path.read_bytes()
                else:
                    state[str(path)] = b"<folder>" if path.is_dir() else b"<other>"
        else:
            state[str(root)] = None
    return state


def assert_refused(args, capfd, inputs=(), outputs=(), mentions=()) -> str:
    """Run ``clasp ARGS``: exit status 2, exactly one stderr line ``error: ...`` containing each of
    ``mentions``, no traceback, ``inputs`` byte-identical and ``outputs`` (files or folders, and
    their parents' other entries) unchanged. Returns the error line."""
    watched = [*inputs, *outputs, *{Path(o).parent for o in outputs}]
    before = snapshot(watched)
    code, _, err = run_cli(args, capfd)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, f"exit {code}, stderr:\n{err}"
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("error: "), f"expected one error line, got:\n{err}"
    for text in mentions:
        assert str(text) in lines[0], f"{text!r} not named in: {lines[0]}"
    after = snapshot(watched)
    changed = sorted(k for k in set(before) | set(after) if before.get(k, "absent") != after.get(k, "absent"))
    assert not changed, f"changed by a refused command: {changed}"
    return lines[0]
