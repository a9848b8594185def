"""``clasp explore``: active touch on a simulated scene, in a closed loop (perceive, propose from
the belief, execute, measure, update; K rounds)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import (
    AimOption,
    ForceOption,
    LocalizeContactsOption,
    PriorTermOption,
    QuietOption,
    check_recording,
    parse_scale,
    progress,
)

MethodOption = typer.Option(
    "clasp",
    "--method",
    help="Belief update, as clasp run's: clasp (the paper's), clasp_resample (redraws depleted), "
    "clasp_jitter (its copies jittered), clasp_weighted (clasp_jitter resampled by the torques at each contact).",
)


def command(
    scene: str = typer.Argument(..., help="Scene name (see `clasp simulate --list`), or 'mesh' with --mesh."),
    out: Path = typer.Option(..., "--out", help="Output folder: log/, metrics.csv, run.json, observation_<k>/."),
    policy: str = typer.Option(
        "ig",
        "--policy",
        help="ig (information gain), goal (towards a goal behind the objects, paper A.2), goal_ig (the paper's "
        "whole A.2: goal's until at a goal, then ig's) or random.",
    ),
    probes: int = typer.Option(3, "--probes", help="Rounds: probes chosen and executed (K)."),
    seed: int = typer.Option(0, "--seed", help="Scene, depth and torque noise, proposals and the belief."),
    prior: str = typer.Option("pssnet", "--prior", help="Shape-prior plugin."),
    checkpoint: Optional[str] = typer.Option(None, "--checkpoint", help="Shipped name or .safetensors path."),
    particles: int = typer.Option(30, "--particles"),
    method: str = MethodOption,
    localize_contacts: Optional[str] = LocalizeContactsOption,
    prior_term: Optional[str] = PriorTermOption,
    aim: float = AimOption,
    no_noise: bool = typer.Option(False, "--no-noise", help="Noise-free depth."),
    mesh: Optional[Path] = typer.Option(None, "--mesh", help="Scene 'mesh': your object (obj/ply/stl, watertight)."),
    scale: str = typer.Option("1,1,1", "--scale", help="Scene 'mesh': scale per axis, sx,sy,sz."),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="Write a rerun recording to this .rrd file."),
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """Perceive SCENE from the head camera, then K times: propose probes from the belief with
    POLICY, execute the best in the simulator (contact against the true meshes), update the
    belief with CLASP (or --method). Writes the executed log (OUT/log, replayable with
    `clasp run`) and the metrics of `clasp run`."""
    import contextlib

    from clasp_perception.active.explore import ExploreSettings, explore
    from clasp_perception.clasp.projection import DEFAULT_PRIOR_TERM
    from clasp_perception.priors.interface import checkpoint_file
    from clasp_perception.recording import Recorder
    from clasp_perception.robot.chs import parse_torque_tolerance

    settings = ExploreSettings(
        policy=policy,
        probes=probes,
        seed=seed,
        particles=particles,
        prior=prior,
        checkpoint=checkpoint,
        method=method,
        noise_sigma=None if no_noise else 0.02,
        torque_tolerance=parse_torque_tolerance(localize_contacts),
        prior_term=prior_term or DEFAULT_PRIOR_TERM,
        aim=aim,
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
        ranked = f", ranked by {r['ranked_by']}" if r.get("ranked_by") else ""
        typer.echo(f"  probe {k}: {r['kind']} (score {r['score']:.3f}{ranked}, {r['samples']} samples): {what}")
    final = result.summary["observations"][-1]
    if final.get("mean_chamfer_m") is not None:
        typer.echo(f"  final mean Chamfer {100 * final['mean_chamfer_m']:.2f} cm, {final['accepted']} accepted")
    typer.echo(f"{scene} ({policy}, seed {seed}) -> {out}" + (f", recording {rrd}" if rrd else ""))


def evaluate(
    out: Path = typer.Option(..., "--out", help="Output folder: runs/, jobs/, experiment.json, report.md."),
    scenes: Optional[str] = typer.Option(None, "--scenes", help="Comma-separated scenes (default: all)."),
    policies: str = typer.Option("ig,goal,random", "--policies", help="Comma-separated policies."),
    seeds: str = typer.Option("0-4", "--seeds", help="Seeds: 0-4 or 0,2,5."),
    probes: int = typer.Option(5, "--probes", help="Probes per run (K)."),
    particles: int = typer.Option(30, "--particles"),
    method: str = MethodOption,
    prior: str = typer.Option("pssnet", "--prior", help="Shape-prior plugin."),
    checkpoint: Optional[str] = typer.Option(
        None, "--checkpoint", help="NAME for every scene, or SCENE=NAME,... (default: the scene's class prior)."
    ),
    localize_contacts: Optional[str] = LocalizeContactsOption,
    prior_term: Optional[str] = PriorTermOption,
    aim: float = AimOption,
    no_noise: bool = typer.Option(False, "--no-noise", help="Noise-free depth."),
    workers: int = typer.Option(1, "--workers", help="Local worker processes (torch threads are split)."),
    report_only: bool = typer.Option(
        False, "--report-only", help="Only rebuild OUT's report from its runs (the other options are ignored)."
    ),
    quiet: bool = QuietOption,
) -> None:
    """Run `clasp explore` for every policy on every (scene, seed) into OUT/runs (finished runs are
    kept, so rerunning resumes), then write OUT/report.md: the Chamfer distance against the number
    of probes per policy (mean ± sd over seeds), cd_vs_probes.png, probes.csv and the checks."""
    import shlex
    import sys

    from clasp_perception.active.experiment import EXPERIMENT_ENTRIES, Experiment, ExperimentSettings, run_experiment
    from clasp_perception.active.report import write_report
    from clasp_perception.clasp.projection import DEFAULT_PRIOR_TERM
    from clasp_perception.cli.eval import _split
    from clasp_perception.experiments import sweep as sw
    from clasp_perception.io.atomic import check_output
    from clasp_perception.priors.interface import checkpoint_file
    from clasp_perception.robot.chs import parse_torque_tolerance
    from clasp_perception.simulation.scenes import SCENES

    if report_only:
        path = write_report(out)
        if not quiet:
            typer.echo(f"-> {path}")
        return
    scene_list = _split(scenes) if scenes else list(SCENES)
    settings = ExperimentSettings(
        scenes=scene_list,
        policies=_split(policies),
        seeds=sw.parse_seeds(seeds),
        probes=probes,
        particles=particles,
        method=method,
        prior=prior,
        checkpoints=sw.parse_checkpoints(checkpoint, scene_list, prior),
        noise_sigma=None if no_noise else 0.02,
        torque_tolerance=parse_torque_tolerance(localize_contacts),
        prior_term=prior_term or DEFAULT_PRIOR_TERM,
        aim=aim,
    )
    own = out.is_dir() and all(entry.name in EXPERIMENT_ENTRIES for entry in out.iterdir())
    inputs = [checkpoint_file(c) for c in settings.checkpoints.values()]
    check_output(out, folder=True, inputs=inputs, force=own)
    experiment = Experiment(settings, out, shlex.join(["clasp", *sys.argv[1:]]), workers)
    todo = experiment.todo()
    if not quiet:
        done = len(experiment.jobs) - len(todo)
        typer.echo(f"{len(experiment.jobs)} runs ({done} already finished in {out}), {probes} probes each")
    count = {"n": 0}

    def show(result: dict) -> None:
        count["n"] += 1
        if quiet:
            return
        record, final = result["record"], result.get("final")
        name = f"[{count['n']}/{len(todo)}] {record.scene} seed {record.seed} {record.method}"
        if record.status != "done":
            typer.echo(f"{name}: FAILED: {record.error}")
            return
        chamfer, accepted, total = final
        cd = "no valid particle" if chamfer is None else f"{100 * chamfer:.2f} cm"
        typer.echo(f"{name}: {record.seconds:.0f} s; after {probes} probes {cd} ({accepted}/{total} accepted)")

    records = run_experiment(experiment, show)
    path = write_report(out)
    if not quiet:
        typer.echo(f"-> {path}")
    failures = [r for r in records if r.status != "done"]
    if failures:
        first = failures[0]
        typer.echo(
            f"{len(failures)} run(s) failed, the first ({first.scene} seed {first.seed} {first.method}) "
            f"with: {first.error}; rerun the same command to retry them",
            err=True,
        )
        raise typer.Exit(1)
