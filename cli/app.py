"""The ``clasp`` entry point: built-in ``plugins`` group plus every command found in the
``clasp_perception.commands`` entry-point group (first-party commands register the same way)."""

from __future__ import annotations

import sys

import typer

from clasp_perception import registry
from clasp_perception.errors import ClaspError

app = typer.Typer(
    name="clasp",
    help="Whole-shape estimates of partly seen objects from RGBD, refined by robot contact (CLASP).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
plugins_app = typer.Typer(help="Inspect installed plugins.", no_args_is_help=True)
app.add_typer(plugins_app, name="plugins")


@plugins_app.command("list")
def plugins_list() -> None:
    """List shape priors, segmenters and commands found through entry points, with their source
    package; a plugin that fails to import is shown with its error."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for kind in registry.GROUPS:
        entries = registry.discover(kind)
        table = Table(title=f"{kind.replace('_', ' ')} ({registry.GROUPS[kind]})", title_justify="left")
        table.add_column("name")
        table.add_column("package")
        table.add_column("details")
        for e in entries:
            details = f"[red]failed to load: {e.error}[/red]" if not e.ok else _describe(e.obj)
            table.add_row(e.name, e.package, details)
        if not entries:
            table.add_row("(none installed)", "", "")
        console.print(table)


def _describe(obj) -> str:
    """One line for a loaded plugin: its checkpoints if it lists any, else its docstring."""
    checkpoints = getattr(obj, "checkpoints", None)
    if callable(checkpoints):
        try:
            return "checkpoints: " + (", ".join(checkpoints()) or "none shipped")
        except Exception as exc:
            return f"checkpoints unavailable: {exc}"
    info = getattr(obj, "info", None)  # a typer.Typer sub-app: its help, not Typer's own docstring
    text = info.help if info is not None and isinstance(getattr(info, "help", None), str) else obj.__doc__
    doc = (text or "").strip().splitlines()
    return doc[0] if doc else ""


def _mount_commands() -> None:
    for entry in registry.discover("commands"):
        if not entry.ok:
            continue  # reported by `clasp plugins list`; never breaks the CLI
        if isinstance(entry.obj, typer.Typer):
            app.add_typer(entry.obj, name=entry.name)
        elif callable(entry.obj):
            app.command(name=entry.name)(entry.obj)


_mount_commands()


def main() -> None:
    """Run the CLI; a ClaspError is printed on one line to stderr with exit status 2."""
    try:
        app()
    except ClaspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
