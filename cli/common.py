"""Options and helpers shared by the CLI commands."""

from __future__ import annotations

from typing import Iterable, Iterator, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

T = TypeVar("T")

QuietOption = typer.Option(False, "--quiet", "-q", help="No progress bars or summaries.")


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
