"""``clasp robot``: inspect a robot model (URDF or shipped name) and its forward kinematics."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import List, Optional

import typer

from clasp_perception.errors import ClaspError

app = typer.Typer(
    help="Robot models: links, joints and collision shapes of a URDF; forward kinematics.",
    no_args_is_help=True,
)

UrdfArgument = typer.Argument(..., help="URDF file, or the name of a robot the package ships (e.g. iiwa14).")
SearchPathOption = typer.Option(
    None, "--search-path", help="Folder to resolve package:// and relative mesh paths against (repeatable)."
)


def _load(urdf: str, search_path: Optional[List[Path]]):
    from clasp_perception.robot.model import RobotModel

    return RobotModel.load(urdf, search_path or ())


@app.command("inspect")
def inspect(urdf: str = UrdfArgument, search_path: Optional[List[Path]] = SearchPathOption) -> None:
    """Links, joints with limits, and per-link collision shapes of URDF."""
    from rich.console import Console
    from rich.table import Table

    model = _load(urdf, search_path)
    console = Console()
    console.print(
        f"[bold]{model.name}[/bold]  {model.urdf_path}\n"
        f"base link {model.base_link}; {model.n_joints} movable joints; "
        f"end-effector links {', '.join(model.end_effector_links)}"
    )

    joints = Table(title="joints (chain order)", title_justify="left")
    for column in ("joint", "type", "parent → child", "axis", "lower", "upper"):
        joints.add_column(column, justify="right" if column in ("lower", "upper") else "left")
    for spec in model.joints.values():
        limits = ("", "")
        if spec.movable:
            if spec.type == "prismatic":
                limits = tuple(f"{v:.4g} m" for v in (spec.lower, spec.upper))
            else:
                limits = tuple(f"{math.degrees(v):.1f}°" for v in (spec.lower, spec.upper))
        axis = " ".join(f"{a:.3g}" for a in spec.axis) if spec.movable else ""
        joints.add_row(spec.name, spec.type, f"{spec.parent} → {spec.child}", axis, *limits)
    console.print(joints)

    # One row per link; a column for the link's voxel count at 1 cm ("voxels @1cm") belongs here
    # once the robot voxelizer exists.
    links = Table(title="links", title_justify="left")
    for column in ("link", "parent joint", "collision shapes (link frame)"):
        links.add_column(column)
    for link in model.link_names:
        shapes = "\n".join(s.describe() for s in model.collision[link]) or "[dim]none[/dim]"
        links.add_row(link, model.parent_joint_of(link) or "[dim](base)[/dim]", shapes)
    console.print(links)


@app.command("fk")
def fk(
    urdf: str = UrdfArgument,
    q: str = typer.Option(..., "--q", help="Joint values in radians (metres for prismatic), comma separated."),
    as_json: bool = typer.Option(False, "--json", help="Print {link: 4x4 rows} as JSON on stdout."),
    search_path: Optional[List[Path]] = SearchPathOption,
) -> None:
    """World pose (world = the base link) of every link at configuration --q, in joint order
    (see `clasp robot inspect`)."""
    import numpy as np

    model = _load(urdf, search_path)
    values = _parse_q(q, model.joint_names)
    poses = model.forward_kinematics(np.asarray(values, dtype=np.float64))
    matrices = {link: T[0].tolist() for link, T in poses.items()}
    if as_json:
        typer.echo(json.dumps(matrices))
        return
    for link, T in matrices.items():
        typer.echo(f"T_world_{link} =")
        for row in T:
            typer.echo("  " + " ".join(f"{v:10.6f}" for v in row))


def _parse_q(text: str, joint_names: list[str]) -> list[float]:
    """Joint values of a comma-separated --q; ClaspError on a wrong count or a non-finite value."""
    parts = [p.strip() for p in text.split(",")]
    values = []
    for i, part in enumerate(parts):
        try:
            value = float(part)
        except ValueError:
            raise ClaspError(f"--q value {i + 1} '{part}' is not a number") from None
        if not math.isfinite(value):
            raise ClaspError(f"--q value {i + 1} is '{part}': joint values must be finite")
        values.append(value)
    if len(values) != len(joint_names):
        raise ClaspError(
            f"--q has {len(values)} values, the robot has {len(joint_names)} joints: {', '.join(joint_names)}"
        )
    return values
