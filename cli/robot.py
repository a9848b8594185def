"""``clasp robot``: inspect a robot model (URDF or shipped name), its forward kinematics, its
voxelization R(q), and the free space and collision hypothesis sets of a recorded log."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import List, Optional

import typer

from clasp_perception.cli.common import ForceOption, LocalizeContactsOption, QuietOption, check_recording, progress
from clasp_perception.errors import ClaspError

app = typer.Typer(
    help="Robot models: links, joints and collision shapes of a URDF; forward kinematics; voxels, "
    "swept free space and collision hypothesis sets.",
    no_args_is_help=True,
)

UrdfArgument = typer.Argument(..., help="URDF file, or the name of a robot the package ships (e.g. iiwa14).")
Q_TOLERANCE = 1e-6
"""Radians (or metres) a --q value may lie outside its joint's limits (rounding when typed)."""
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

    import numpy as np

    from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings

    voxelizer = RobotVoxelizer(model, RobotVoxelSettings(voxel_size=0.01))
    voxels = voxelizer.voxel_counts(np.zeros((1, model.n_joints)))
    links = Table(title="links", title_justify="left")
    for column in ("link", "parent joint", "collision shapes (link frame)", "voxels @1cm"):
        links.add_column(column, justify="right" if column == "voxels @1cm" else "left")
    for link in model.link_names:
        shapes = "\n".join(s.describe() for s in model.collision[link]) or "[dim]none[/dim]"
        count = str(voxels[link]) if link in voxels else "[dim]-[/dim]"
        links.add_row(link, model.parent_joint_of(link) or "[dim](base)[/dim]", shapes, count)
    console.print(links)
    console.print(f"voxels @1cm: R(q) of each link at q = 0; the whole robot {voxels[None]}")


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
    values = _parse_q(q, model)
    poses = model.forward_kinematics(np.asarray(values, dtype=np.float64))
    matrices = {link: T[0].tolist() for link, T in poses.items()}
    if as_json:
        typer.echo(json.dumps(matrices))
        return
    for link, T in matrices.items():
        typer.echo(f"T_world_{link} =")
        for row in T:
            typer.echo("  " + " ".join(f"{v:10.6f}" for v in row))


@app.command("voxelize")
def voxelize(
    urdf: str = UrdfArgument,
    q: str = typer.Option(..., "--q", help="Joint values in radians (metres for prismatic), comma separated."),
    voxel_size: float = typer.Option(0.01, "--voxel-size", help="Voxel edge (m)."),
    out: Path = typer.Option(..., "--out", help="Output .npz: centers (K x 3, world frame) and voxel_size."),
    search_path: Optional[List[Path]] = SearchPathOption,
) -> None:
    """Voxels R(q) of the robot at configuration --q, on a world-axis-aligned grid whose origin is a
    multiple of the voxel size: their world-frame centres."""
    import numpy as np

    from clasp_perception.io.atomic import check_output, write_npz
    from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings

    if not (voxel_size > 0 and math.isfinite(voxel_size)):
        raise ClaspError(f"--voxel-size must be positive, got {voxel_size}")
    check_output(out, folder=False, inputs=[Path(urdf) if Path(urdf).exists() else None], suffix=".npz")
    model = _load(urdf, search_path)
    values = np.asarray([_parse_q(q, model)])
    voxelizer = RobotVoxelizer(model, RobotVoxelSettings(voxel_size=voxel_size))
    shape, T_world_grid = voxelizer.covering_grid(values, voxelizer.link_names)
    occupied = voxelizer.occupancy(values, shape, T_world_grid)[0]
    centers = (occupied.nonzero().numpy() + 0.5) * voxel_size + T_world_grid[:3, 3]
    write_npz(out, centers=centers.astype(np.float64), voxel_size=np.float64(voxel_size), q=values[0])
    typer.echo(f"{len(centers)} voxels of {voxel_size} m -> {out}")


@app.command("sweep")
def sweep(
    log: Path = typer.Argument(..., help="Log folder (format v1) with a robot in meta.json and joints.csv."),
    out: Path = typer.Option(..., "--out", help="Output folder: obj_<id>.npz and summary.json."),
    objects: Optional[Path] = typer.Option(
        None, "--objects", help="A `clasp perceive` output folder (objects/obj_<id>.npz); default: perceive LOG."
    ),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="Write a rerun recording to this .rrd file."),
    no_restrict: bool = typer.Option(
        False, "--no-restrict", help="CHS from every link, not only those the most distal contact joint moves."
    ),
    localize_contacts: Optional[str] = LocalizeContactsOption,
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """Per object grid: the free space the robot swept (cumulative over measurements, paper eq. 1)
    and the collision hypothesis set of each contact (eq. 2)."""
    import numpy as np

    from clasp_perception.io.atomic import atomic_directory, check_output, write_json, write_npz
    from clasp_perception.io.log_v1 import LogReader
    from clasp_perception.robot.chs import parse_torque_tolerance
    from clasp_perception.robot.sweep import load_log_robot, sweep_objects

    torque_tolerance = parse_torque_tolerance(localize_contacts)
    inputs = [log, objects]
    check_output(out, folder=True, inputs=inputs, force=force)
    check_recording(rrd, inputs, out)
    reader = LogReader(log)
    model, measurements = load_log_robot(reader)
    observations = _read_objects(objects) if objects is not None else _perceive(reader, quiet)
    voxel_size = observations[0].voxel_size
    results, notes = sweep_objects(
        model,
        measurements,
        observations,
        restrict=not no_restrict,
        progress=lambda items: progress(items, "sweeping", total=len(items), quiet=quiet),
        torque_tolerance=torque_tolerance,
    )
    events = [m for m in measurements if m.contact is not None]

    summary_objects = []
    with atomic_directory(out, inputs, force) as tmp:
        for obs in observations:
            swept, chs = results[obs.object_id].swept_free, results[obs.object_id].chs
            n = obs.known_free.shape
            write_npz(
                tmp / f"obj_{obs.object_id}.npz",
                swept_free=_stack(swept, n),
                chs=_stack(chs, n),
                chs_measurement=np.array([m.index for m in events], dtype=np.int64),
                chs_time=np.array([m.contact.t for m in events], dtype=np.float64),
                voxel_size=np.float64(voxel_size),
                T_world_grid=obs.T_world_grid.astype(np.float64),
            )
            summary_objects.append(
                {
                    "id": obs.object_id,
                    "file": f"obj_{obs.object_id}.npz",
                    "swept_free_voxels": [int(s.sum()) for s in swept],
                    "chs_voxels": [int(c.sum()) for c in chs],
                }
            )
        write_json(
            tmp / "summary.json",
            {
                "log": str(Path(log).resolve()),
                "robot": model.name,
                "urdf": str(model.urdf_path),
                "voxel_size": voxel_size,
                "restrict": not no_restrict,
                "torque_tolerance": torque_tolerance,
                "measurements": [_describe_measurement(m) for m in measurements],
                "objects": summary_objects,
                "warnings": notes,
            },
        )
    if rrd is not None:
        _record(rrd, model, measurements, observations, results)
    if not quiet:
        for note in notes:
            typer.echo(f"warning: {note}", err=True)
        typer.echo(f"{len(measurements)} measurements ({len(events)} contacts) on {len(observations)} objects -> {out}")


def _read_objects(folder: Path) -> list:
    """The object grids of a `clasp perceive` output folder, by id."""
    from clasp_perception.io.objects import read_object

    files = sorted((folder / "objects").glob("obj_*.npz"))
    if not files:
        raise ClaspError("no objects/obj_<id>.npz files (not a `clasp perceive` output folder?)", folder)
    return sorted((read_object(f) for f in files), key=lambda o: o.object_id)


def _perceive(reader, quiet: bool) -> list:
    """Object grids of the log's frames from the perception front end (as `clasp perceive` with its
    defaults), in memory."""
    from clasp_perception.perception.pipeline import perceive_log

    def bar(frames):
        return progress(frames, "perceiving", total=len(reader), quiet=quiet)

    return perceive_log(reader, progress=bar)[0]


def _stack(grids: list, shape: tuple[int, int, int]):
    """(len(grids), *shape) bool numpy array of (X, Y, Z) bool tensors."""
    import numpy as np
    import torch

    return torch.stack(grids).numpy() if grids else np.zeros((0, *shape), dtype=bool)


def _describe_measurement(m) -> dict:
    return {
        "index": m.index,
        "free_configurations": len(m.free_q),
        "t_range": [float(m.free_t[0]), float(m.free_t[-1])] if len(m.free_t) else None,
        "contact_t": None if m.contact is None else m.contact.t,
        "distal_joint": None if m.contact is None else m.contact.distal_joint,
    }


def _record(rrd: Path, model, measurements, observations, results, max_poses: int = 50) -> None:
    """rerun recording: the robot posed along each measurement (at most ``max_poses`` samples),
    and on each object grid its swept free space and CHS at the measurement's end."""
    import numpy as np

    from clasp_perception.recording import Recorder

    with Recorder(rrd) as recorder:
        recorder.set_time(measurements[0].free_t[0] if len(measurements[0].free_t) else measurements[0].contact.t)
        for obs in observations:
            recorder.log_observation(obs)
        event = 0
        for k, m in enumerate(measurements):
            q, t = m.free_q, m.free_t
            if m.contact is not None:
                q, t = np.concatenate([q, m.contact.q[None]]), np.append(t, m.contact.t)
            keep = np.unique(np.linspace(0, len(t) - 1, min(len(t), max_poses)).round().astype(int))
            recorder.log_robot(model, q[keep], t[keep])
            recorder.set_time(t[-1])
            for obs in observations:
                swept, chs = results[obs.object_id].swept_free, results[obs.object_id].chs
                recorder.log_swept_free(obs.object_id, swept[k], obs.voxel_size, obs.T_world_grid)
                if m.contact is not None:
                    recorder.log_chs(obs.object_id, event, chs[event], obs.voxel_size, obs.T_world_grid)
            event += m.contact is not None


def _parse_q(text: str, model) -> list[float]:
    """Joint values of a comma-separated --q for ``model``; ClaspError on a wrong count, a
    non-finite value or one outside its joint's limits (beyond Q_TOLERANCE)."""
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
    joint_names = model.joint_names
    if len(values) != len(joint_names):
        raise ClaspError(
            f"--q has {len(values)} values, the robot has {len(joint_names)} joints: {', '.join(joint_names)}"
        )
    model.check_configurations(values, "--q", Q_TOLERANCE)
    return values
