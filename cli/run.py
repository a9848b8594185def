"""``clasp run``: a recorded log through perception, a shape prior and a belief update per robot
measurement; ``clasp demo``: the same on the bundled example."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import (
    AimOption,
    CameraFrameOption,
    CameraInfoTopicOption,
    DepthTopicOption,
    ForceOption,
    GroundtruthOption,
    JointsTopicOption,
    LocalizeContactsOption,
    MaskTopicOption,
    PriorTermOption,
    QuietOption,
    RgbTopicOption,
    UrdfOption,
    WorldFrameOption,
    bag_options,
    check_recording,
    progress,
)

EXAMPLE_LOG = Path(__file__).resolve().parents[1] / "examples" / "shallow_box_log"


def _run(log: Path, settings, out: Path, rrd: Optional[Path], quiet: bool, force: bool) -> dict:
    import contextlib

    from clasp_perception.clasp.run import run_evidence, run_log
    from clasp_perception.io.atomic import check_output
    from clasp_perception.io.evidence import EVIDENCE_FILE
    from clasp_perception.priors.interface import checkpoint_file
    from clasp_perception.recording import Recorder

    settings.check()  # before a recording file is created
    inputs = (log, checkpoint_file(settings.checkpoint), settings.bag and settings.bag.groundtruth)
    check_output(out, folder=True, inputs=inputs, force=force)
    check_recording(rrd, inputs, out)
    run = run_evidence if (log / EVIDENCE_FILE).is_file() else run_log  # an evidence folder: docs/evidence_format.md
    with Recorder(rrd) if rrd is not None else contextlib.nullcontext() as recorder:
        summary = run(
            log,
            settings,
            out,
            recorder,
            progress=lambda items: progress(items, f"{settings.method} updates", total=len(items), quiet=quiet),
            force=force,
        ).summary
    if not quiet:
        _print_summary(summary, out, rrd)
    return summary


def _print_summary(summary: dict, out: Path, rrd: Optional[Path]) -> None:
    settings = summary["settings"]
    typer.echo(
        f"{settings['method']} with {summary['prior']['name']} on {summary['log']}: "
        f"{settings['particles']} particles, {len(summary['objects'])} object(s)"
    )
    for obs in summary["observations"]:
        update = obs.get("update")
        what = "vision only" if update is None else ("contact" if update["contact"] else "free motion")
        line = f"  observation {obs['observation']} ({what}): {obs['accepted']} accepted"
        if obs.get("mean_chamfer_m") is not None:
            line += f", mean Chamfer {100 * obs['mean_chamfer_m']:.2f} cm"
        elif "mean_chamfer_m" in obs:
            line += ", no valid particle"
        if update is not None and update["candidates"]:
            feasible = [j for j in update["candidates"] if j not in update["excluded"]]
            line += f", contact candidates {update['candidates']} -> feasible {feasible}"
        if update is not None:
            line += f", {update['seconds']:.1f} s"
        typer.echo(line)
    for note in summary["notes"]:
        typer.echo(f"  note: {note}")
    typer.echo(f"-> {out}" + (f", recording {rrd}" if rrd else ""))


def command(
    log: Path = typer.Argument(
        ...,
        help="Log folder (format v1, or a TUM RGB-D folder: vision only), a ROS bag (see --depth-topic...), or an "
        "evidence folder of point clouds and robot point sets (evidence.json, docs/evidence_format.md).",
    ),
    prior: str = typer.Option("pssnet", "--prior", help="Shape-prior plugin (see `clasp plugins list`)."),
    checkpoint: Optional[str] = typer.Option(None, "--checkpoint", help="Shipped name or .safetensors path."),
    method: str = typer.Option("clasp", "--method", help="clasp, an ablation or a baseline (see the list above)."),
    particles: int = typer.Option(100, "--particles"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    bf16: bool = typer.Option(
        False, "--bf16", help="Decode under bfloat16 autocast (fp32 is faster: sparse decoding)."
    ),
    prior_term: Optional[str] = PriorTermOption,
    contact_term: str = typer.Option(
        "log", "--contact-term", help="CLASP's L_occ: log (−log max W, the default) or paper (1 − max W)."
    ),
    keep_weight: float = typer.Option(
        0.0, "--keep-weight", help="Weight of L_keep, which keeps a particle's own voxels (0: the paper's loss)."
    ),
    max_steps: int = typer.Option(100, "--max-steps", help="The projection's step limit (the paper: 100)."),
    aim: float = AimOption,
    localize_contacts: Optional[str] = LocalizeContactsOption,
    segmenter: Optional[str] = typer.Option(None, "--segmenter", help="Default: masks if the log has them."),
    out: Path = typer.Option(..., "--out", help="Output folder: metrics.csv, run.json, observation_<k>/."),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="Write a rerun recording to this .rrd file."),
    logged_particles: int = typer.Option(8, "--logged-particles", help="Particles drawn in the recording."),
    depth_topic: Optional[str] = DepthTopicOption,
    rgb_topic: Optional[str] = RgbTopicOption,
    camera_info_topic: Optional[str] = CameraInfoTopicOption,
    joints_topic: Optional[str] = JointsTopicOption,
    mask_topic: Optional[str] = MaskTopicOption,
    world_frame: Optional[str] = WorldFrameOption,
    camera_frame: Optional[str] = CameraFrameOption,
    urdf: Optional[str] = UrdfOption,
    groundtruth: Optional[Path] = GroundtruthOption,
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """Perceive LOG, sample each object's shape from the prior, and update the belief at every robot
    measurement with METHOD (clasp, ignore_prior, accept_failed, no_disambiguation, rejection,
    soft_rejection, direct_edit, ood, and beyond the paper clasp_resample, clasp_jitter, clasp_weighted,
    clasp_own_assignment)."""
    from clasp_perception.clasp.projection import DEFAULT_PRIOR_TERM
    from clasp_perception.clasp.run import RunSettings
    from clasp_perception.robot.chs import parse_torque_tolerance

    bag = bag_options(
        depth_topic,
        rgb_topic,
        camera_info_topic,
        joints_topic,
        mask_topic,
        world_frame,
        camera_frame,
        urdf,
        groundtruth,
    )
    settings = RunSettings(
        prior=prior,
        checkpoint=checkpoint,
        method=method,
        particles=particles,
        seed=seed,
        device=device,
        bf16=bf16,
        prior_term=prior_term or DEFAULT_PRIOR_TERM,
        segmenter=segmenter,
        logged_particles=logged_particles,
        contact_term=contact_term,
        keep_weight=keep_weight,
        max_steps=max_steps,
        aim=aim,
        torque_tolerance=parse_torque_tolerance(localize_contacts),
        bag=bag,
    )
    _run(log, settings, out, rrd, quiet, force)


def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", help="Output folder."),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="The rerun recording (default: OUT.rrd beside OUT)."),
    particles: int = typer.Option(8, "--particles"),
    bf16: bool = typer.Option(False, "--bf16/--no-bf16", help="bfloat16 autocast (fp32 is faster: sparse decoding)."),
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """CLASP on the bundled example (a box seen face-on, probed twice) with the shipped box prior:
    writes OUT and a recording beside it, and prints the Chamfer distance per observation."""
    from clasp_perception.clasp.run import RunSettings
    from clasp_perception.errors import ClaspError

    if not (EXAMPLE_LOG / "meta.json").is_file():
        raise ClaspError(
            "the bundled example log is not here (run from a source checkout, or `clasp run LOG`)", EXAMPLE_LOG
        )
    settings = RunSettings(checkpoint="pssnet_aab", particles=particles, bf16=bf16)
    _run(EXAMPLE_LOG, settings, out, rrd if rrd is not None else Path(f"{out}.rrd"), quiet, force)
