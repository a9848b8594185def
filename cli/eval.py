"""``clasp eval``: the paper's evaluation: every method on every (scene, seed) log, one results
table, figures and a report."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import PriorTermOption, QuietOption, parse_scale


def command(
    out: Path = typer.Option(..., "--out", help="Output folder: results.csv, report.md/.html, figures/, runs/."),
    scenes: Optional[str] = typer.Option(
        None, "--scenes", help="Comma-separated scenes (default: all simulator scenes, or only --objects')."
    ),
    methods: Optional[str] = typer.Option(
        None,
        "--methods",
        help="Comma-separated methods (default: all); clasp:hinge = CLASP with that L_prior, clasp:occ=paper with "
        "that L_occ.",
    ),
    seeds: str = typer.Option("0-4", "--seeds", help="Seeds: 0-4 or 0,2,5."),
    particles: int = typer.Option(100, "--particles"),
    workers: int = typer.Option(1, "--workers", help="Local worker processes (torch threads are split)."),
    ray: Optional[str] = typer.Option(None, "--ray", help="Run the jobs as Ray tasks: cluster ADDRESS, or local."),
    objects: Optional[Path] = typer.Option(None, "--objects", help="Folder of your meshes: one scene per file."),
    mesh_scale: str = typer.Option("1,1,1", "--mesh-scale", help="--objects: scale per axis to metres, sx,sy,sz."),
    prior: str = typer.Option("pssnet", "--prior", help="Shape-prior plugin."),
    checkpoint: Optional[str] = typer.Option(
        None, "--checkpoint", help="NAME for every scene, or SCENE=NAME,... (default: the scene's class prior)."
    ),
    bf16: bool = typer.Option(
        False, "--bf16", help="Decode under bfloat16 autocast (fp32 is faster: sparse decoding)."
    ),
    prior_term: Optional[str] = PriorTermOption,
    contact_term: str = typer.Option("log", "--contact-term", help="CLASP's L_occ: log or paper (1 − max W)."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    logs: Optional[Path] = typer.Option(None, "--logs", help="Folder of (scene, seed) logs to read or fill."),
    report: bool = typer.Option(True, "--report/--no-report", help="Write report.md/.html and figures at the end."),
    quiet: bool = QuietOption,
) -> None:
    """Simulate (or read) each scene's log per seed, run every method on it and collect
    OUT/results.csv; finished jobs are kept, so rerunning the command resumes a sweep. Then write
    the figures and OUT/report.md / report.html."""
    from clasp_perception.clasp.methods import METHODS
    from clasp_perception.clasp.projection import DEFAULT_PRIOR_TERM
    from clasp_perception.experiments import sweep as sw
    from clasp_perception.simulation import scenes as simulated

    meshes = {}
    if objects is not None:
        meshes = {name: str(path) for name, path in simulated.mesh_folder_scenes(objects)}
    scene_list = _split(scenes) if scenes else ([] if meshes else list(simulated.SCENES))
    scene_list += [name for name in meshes if name not in scene_list]
    method_list = _split(methods) if methods else list(METHODS)
    settings = sw.EvalSettings(
        scenes=scene_list,
        methods=method_list,
        seeds=sw.parse_seeds(seeds),
        particles=particles,
        prior=prior,
        checkpoints=sw.parse_checkpoints(checkpoint, scene_list, prior),
        bf16=bf16,
        prior_term=prior_term or DEFAULT_PRIOR_TERM,
        contact_term=contact_term,
        device=device,
        logs=str(logs) if logs else None,
        meshes=meshes,
        mesh_scale=parse_scale(mesh_scale, "--mesh-scale"),
    )
    settings.check()
    _check_folders(out, logs, objects, settings)
    sweep = sw.Sweep(settings, out, shlex.join(["clasp", *sys.argv[1:]]), workers, ray)
    todo = sweep.todo()
    if not quiet:
        done = len(sweep.jobs) - len(todo)
        typer.echo(f"{len(sweep.jobs)} jobs ({done} already finished in {out}), {settings.particles} particles")
    count = {"n": 0}

    def show(result: dict) -> None:
        count["n"] += 1
        if not quiet:
            typer.echo(f"[{count['n']}/{len(todo)}] " + _describe(result))

    records = sw.run_sweep(sweep, show)
    failures = [r for r in records if r.status != "done"]
    if report:
        from clasp_perception.experiments.report import write_report

        path = write_report(out)
        if not quiet:
            typer.echo(f"-> {out / 'results.csv'}, {path}")
    if failures:
        first = failures[0]
        typer.echo(
            f"{len(failures)} job(s) failed, the first ({first.scene} seed {first.seed} {first.method}) "
            f"with: {first.error}; rerun the same command to retry them",
            err=True,
        )
        raise typer.Exit(1)


def _check_folders(out: Path, logs: Optional[Path], objects: Optional[Path], settings) -> None:
    """Refuse, before any job: an --out that is a file, touches an input, or holds files of
    something other than a clasp output or a sweep's layout; a --logs that is not a folder."""
    from clasp_perception.errors import ClaspError
    from clasp_perception.experiments.sweep import SWEEP_ENTRIES
    from clasp_perception.io.atomic import check_output
    from clasp_perception.priors.interface import checkpoint_file

    inputs = [objects, *(checkpoint_file(c) for c in settings.checkpoints.values())]
    own = out.is_dir() and all(entry.name in SWEEP_ENTRIES for entry in out.iterdir())  # e.g. logs/ put there
    check_output(out, folder=True, inputs=inputs, force=own)
    if logs is not None:
        if logs.exists() and not logs.is_dir():
            raise ClaspError("--logs exists and is not a folder of logs", logs)
        check_output(logs, folder=True, inputs=inputs, option="--logs", force=True)


def _split(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def _describe(result: dict) -> str:
    record, rows = result["record"], result["rows"]  # experiments.types.JobRecord and ResultRow
    name = f"{record.scene} seed {record.seed} {record.method}"
    if record.status != "done":
        return f"{name}: FAILED: {record.error}"
    last = max(r.observation for r in rows)
    at_last = [r for r in rows if r.observation == last]
    accepted = [r.chamfer_m for r in at_last if r.accepted]
    mean = f"{100 * sum(accepted) / len(accepted):.2f} cm" if accepted else "no valid particle"
    return f"{name}: {record.seconds:.0f} s; last observation {mean} ({len(accepted)}/{len(at_last)} accepted)"
