"""Options and helpers shared by the CLI commands."""

from __future__ import annotations

from typing import Iterable, Iterator, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

T = TypeVar("T")

QuietOption = typer.Option(False, "--quiet", "-q", help="No progress bars or summaries.")
ForceOption = typer.Option(
    False, "--force", help="Replace an existing --out folder even if it is not a previous clasp output."
)


def check_recording(rrd, inputs, out=None) -> None:
    """Refuse an ``--rrd`` path that is no .rrd file, touches an input, or lies inside the folder
    ``out``, which is replaced as a whole (ClaspError naming it); before any work is done."""
    from pathlib import Path

    from clasp_perception.errors import ClaspError
    from clasp_perception.io.atomic import check_output

    if rrd is None:
        return
    check_output(rrd, folder=False, inputs=inputs, option="--rrd", suffix=".rrd")
    if out is not None and Path(rrd).resolve().is_relative_to(Path(out).resolve()):
        raise ClaspError("--rrd lies inside --out, which is replaced as a whole: put the recording beside it", rrd)


def progress(items: Iterable[T], description: str, total: int | None = None, quiet: bool = False) -> Iterator[T]:
    """Iterate ``items`` behind a rich progress bar on stderr (none when ``quiet``)."""
    if quiet:
        yield from items
        return
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    with Progress(*columns, transient=True, console=Console(stderr=True)) as bar:
        task = bar.add_task(description, total=total)
        for item in items:
            yield item
            bar.advance(task)


def parse_scale(text: str, option: str) -> tuple[float, float, float]:
    """ "sx,sy,sz" → three positive floats; ClaspError naming ``option`` otherwise."""
    from clasp_perception.errors import ClaspError

    try:
        scale = tuple(float(v) for v in text.split(","))
    except ValueError:
        scale = ()
    if len(scale) != 3 or min(scale) <= 0:
        raise ClaspError(f"{option} must be three positive numbers sx,sy,sz, got {text!r}")
    return scale
