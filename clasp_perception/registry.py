"""Plugin discovery through entry points.

Three kinds of plugin, each an entry-point group:

- ``clasp_perception.shape_priors``: shape-prior plugins (PSSNet, VAE-GAN, third-party priors);
- ``clasp_perception.segmenters``: classes implementing :class:`clasp_perception.perception.Segmenter`;
- ``clasp_perception.commands``: typer commands or typer apps mounted under ``clasp``.

First-party plugins register exactly as a third-party package would (see pyproject.toml). Loading
never raises: a plugin that fails to import is reported with its error, so one broken package
cannot break the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from typing import Any

GROUPS = {
    "shape_priors": "clasp_perception.shape_priors",
    "segmenters": "clasp_perception.segmenters",
    "commands": "clasp_perception.commands",
}


@dataclass
class PluginEntry:
    """One entry point of a plugin group: its name, where it comes from and what it loaded to."""

    kind: str
    name: str
    value: str
    package: str
    obj: Any = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _entry(kind: str, ep: metadata.EntryPoint) -> PluginEntry:
    """The entry point, loaded; a plugin that fails to import keeps its error instead."""
    package = ep.dist.name if ep.dist is not None else "?"
    entry = PluginEntry(kind=kind, name=ep.name, value=ep.value, package=package)
    try:
        entry.obj = ep.load()
    except Exception as exc:  # a broken plugin is reported, never fatal
        entry.error = f"{type(exc).__name__}: {exc}"
    return entry


def discover(kind: str) -> list[PluginEntry]:
    """Load every entry point of ``kind`` (a key of GROUPS), sorted by name."""
    entries = [_entry(kind, ep) for ep in metadata.entry_points(group=GROUPS[kind])]
    return sorted(entries, key=lambda e: e.name)


def load(kind: str, name: str) -> Any:
    """The object registered as ``name`` in ``kind``, importing that entry point only; ClaspError
    listing the valid names if none."""
    from clasp_perception.errors import ClaspError

    points = metadata.entry_points(group=GROUPS[kind])
    label = kind[:-1].replace("_", " ")
    for ep in points:
        if ep.name == name:
            entry = _entry(kind, ep)
            if not entry.ok:
                raise ClaspError(f"{label} plugin '{name}' failed to load: {entry.error}")
            return entry.obj
    valid = ", ".join(sorted({ep.name for ep in points})) or "none installed"
    raise ClaspError(f"unknown {label} '{name}' (valid: {valid})")
