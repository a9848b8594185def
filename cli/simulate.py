"""``clasp simulate``: a named scene → a recorded log (format v1) with ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import ForceOption, QuietOption, parse_scale
from clasp_perception.errors import ClaspError


def command(
    scene: Optional[str] = typer.Argument(None, help="Scene name (see --list)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Log folder to write."),
    seed: int = typer.Option(0, "--seed", help="Scene jitter, shapes, depth noise and motions."),
    no_noise: bool = typer.Option(False, "--no-noise", help="Noise-free depth."),
    noise_sigma: float = typer.Option(0.02, "--noise-sigma", help="Depth noise along the rays (m), paper A.1."),
    motions: int = typer.Option(3, "--motions", help="Probing motions (the first sweeps free space)."),
    camera: str = typer.Option(
        "head",
        "--camera",
        help="head: one frame from the fixed head camera; wrist: 3 frames from a camera on the gripper as the arm "
        "leaves home (eye-in-hand: calibration.json places them by forward kinematics).",
    ),
    mesh: Optional[Path] = typer.Option(None, "--mesh", help="Scene 'mesh': your object (obj/ply/stl, watertight)."),
    scale: str = typer.Option("1,1,1", "--scale", help="Scene 'mesh': scale per axis, sx,sy,sz."),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="Write a rerun recording to this .rrd file."),
    list_scenes: bool = typer.Option(False, "--list", help="List the scenes and exit."),
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """Render SCENE from the robot's head camera (or its wrist camera), plan probing motions with
    exact contact, and write the log (meta.json, frames.csv, rgb/, depth/, masks/, joints.csv,
    groundtruth/; calibration.json for the wrist camera) to --out."""
    from clasp_perception.simulation.scenes import SCENES

    if list_scenes:
        for name, spec in SCENES.items():
            typer.echo(f"{name:14s} {spec.build.__doc__.strip().splitlines()[0]}")
        typer.echo(
            f"{'mesh':14s} Your own mesh (--mesh FILE [--scale sx,sy,sz]) placed with its most informative side hidden."
        )
        return
    if scene is None or out is None:
        raise ClaspError("give a SCENE and --out LOG (or --list)")
    from clasp_perception.simulation.simulator import SimulationConfig, simulate

    config = SimulationConfig(seed=seed, noise_sigma=None if no_noise else noise_sigma, motions=motions, camera=camera)
    scale_xyz = parse_scale(scale, "--scale")
    summary = simulate(scene, out, config, rrd, mesh=None if mesh is None else str(mesh), scale=scale_xyz, force=force)
    if not quiet:
        touched = [m["contact_object"] for m in summary["motions"] if m["kind"] == "contact"]
        typer.echo(
            f"{scene} (seed {seed}): {len(summary['motions'])} motions, {len(touched)} contacts"
            + (f" (objects touched: {', '.join(map(str, touched))})" if touched else "")
            + f" -> {out}"
        )
