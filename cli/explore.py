"""``clasp explore``: active touch on a simulated scene, in a closed loop (perceive, propose from
the belief, execute, measure, update; K rounds)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import ForceOption, QuietOption, check_recording, parse_scale, progress


def command(
    scene: str = typer.Argument(..., help="Scene name (see `clasp simulate --list`), or 'mesh' with --mesh."),
    out: Path = typer.Option(..., "--out", help="Output folder: log/, metrics.csv, run.json, observation_<k>/."),
    policy: str = typer.Option("ig", "--policy", help="ig (information gain), goal (paper A.2) or random."),
    probes: int = typer.Option(3, "--probes", help="Rounds: probes chosen and executed (K)."),
    seed: int = typer.Option(0, "--seed", help="Scene, depth and torque noise, proposals and the belief."),
    prior: str = typer.Option("pssnet", "--prior", help="Shape-prior plugin."),
    checkpoint: Optional[str] = typer.Option(None, "--checkpoint", help="Shipped name or .safetensors path."),
    particles: int = typer.Option(30, "--particles"),
    no_noise: bool = typer.Option(False, "--no-noise", help="Noise-free depth."),
    mesh: Optional[Path] = typer.Option(None, "--mesh", help="Scene 'mesh': your object (obj/ply/stl, watertight)."),
    scale: str = typer.Option("1,1,1", "--scale", help="Scene 'mesh': scale per axis, sx,sy,sz."),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="Write a rerun recording to this .rrd file."),
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """Perceive SCENE from the head camera, then K times: propose probes from the belief with
    POLICY, execute the best in the simulator (contact against the true meshes), update the
    belief with CLASP. Writes the executed log (OUT/log, replayable with `clasp run`) and the
    metrics of `clasp run`."""
    import contextlib

    from clasp_perception.active.explore import ExploreSettings, explore
    from clasp_perception.priors.interface import checkpoint_file
    from clasp_perception.recording import Recorder

    settings = ExploreSettings(
        policy=policy,
        probes=probes,
        seed=seed,
        particles=particles,
        prior=prior,
        checkpoint=checkpoint,
        noise_sigma=None if no_noise else 0.02,
    )
    settings.run_settings().check()
    mesh_file = None if mesh is None else str(mesh)
    check_recording(rrd, (mesh_file, checkpoint_file(checkpoint)), out)
    scale_xyz = parse_scale(scale, "--scale")
    with Recorder(rrd) if rrd is not None else contextlib.nullcontext() as recorder:
        result = explore(
            scene,
            out,
            settings,
            mesh_file,
            scale_xyz,
            recorder,
            progress=lambda items: progress(items, f"{policy} probes", total=len(items), quiet=quiet),
            force=force,
        )
    if quiet:
        return
    for k, r in enumerate(result.summary["explore"]["rounds"]):
        what = f"contact ({r['contact_link']})" if r["contact"] else "no contact"
        typer.echo(f"  probe {k}: {r['kind']} (score {r['score']:.3f}, {r['samples']} samples): {what}")
    final = result.summary["observations"][-1]
    if final.get("mean_chamfer_m") is not None:
        typer.echo(f"  final mean Chamfer {100 * final['mean_chamfer_m']:.2f} cm, {final['accepted']} accepted")
    typer.echo(f"{scene} ({policy}, seed {seed}) -> {out}" + (f", recording {rrd}" if rrd else ""))
