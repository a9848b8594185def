"""``clasp export``: one observation of a ``clasp run`` folder as planner-ready files: an npz of
the occupancy mean, variance and known free space, an OctoMap (.bt / .ot) or a mesh (.ply)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import QuietOption


def command(
    run_dir: Path = typer.Argument(..., help="Output folder of `clasp run` (run.json, observation_<k>/)."),
    out: Path = typer.Option(..., "--out", help="Output file: .npz, .bt or .ot (OctoMap), .ply."),
    format: Optional[str] = typer.Option(
        None, "--format", help="npz, octomap or ply (default: from the --out file's ending)."
    ),
    observation: Optional[int] = typer.Option(None, "--observation", help="Observation k (default: the last)."),
    object_id: Optional[int] = typer.Option(None, "--object", help="One object's id (default: the whole scene)."),
    occupied_above: float = typer.Option(
        0.5, "--occupied-above", help="OctoMap: mean occupancy from which a cell is occupied (0 < P ≤ 1)."
    ),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
    quiet: bool = QuietOption,
) -> None:
    """Export the belief of one observation of RUN_DIR, for one object or the scene, in the world
    (robot base) frame: npz grids (mean occupancy, its variance over the accepted particles, known
    free space, T_world_grid, voxel_size), an OctoMap at the voxel size with known free space free,
    believed occupied space occupied and the rest unknown, or the mean shapes' p = 0.5 surface.
    Conventions: docs/export.md."""
    from clasp_perception.io.export import ExportConfig, export, format_of

    config = ExportConfig(format or format_of(out), observation, object_id, occupied_above)
    summary = export(run_dir, config, out, force)
    if quiet:
        return
    objects = ", ".join(map(str, summary["objects"]))
    what = f"object {objects}" if object_id is not None else f"the scene (objects: {objects})"
    line = f"{summary['format']} of {what} at observation {summary['observation']}"
    if "free" in summary:
        line += (
            f": {summary['free']} free, {summary['occupied']} occupied cells of "
            f"{1000 * summary['voxel_size']:g} mm, world frame"
        )
    typer.echo(f"{line} -> {out}")
    for note in summary["notes"]:
        typer.echo(f"  note: {note}")
