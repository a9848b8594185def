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


def discover(kind: str) -> list[PluginEntry]:
    """Load every entry point of ``kind`` (a key of GROUPS), sorted by name."""
    group = GROUPS[kind]
    entries = []
    for ep in metadata.entry_points(group=group):
        package = ep.dist.name if ep.dist is not None else "?"
        entry = PluginEntry(kind=kind, name=ep.name, value=ep.value, package=package)
        try:
            entry.obj = ep.load()
        except Exception as exc:  # a broken plugin is reported, never fatal
            entry.error = f"{type(exc).__name__}: {exc}"
        entries.append(entry)
    return sorted(entries, key=lambda e: e.name)


def load(kind: str, name: str) -> Any:
    """The object registered as ``name`` in ``kind``; ClaspError listing the valid names if none."""
    from clasp_perception.errors import ClaspError

    entries = discover(kind)
    for entry in entries:
        if entry.name == name:
            if not entry.ok:
                raise ClaspError(f"{kind[:-1].replace('_', ' ')} plugin '{name}' failed to load: {entry.error}")
            return entry.obj
    valid = ", ".join(e.name for e in entries) or "none installed"
    raise ClaspError(f"unknown {kind[:-1].replace('_', ' ')} '{name}' (valid: {valid})")
