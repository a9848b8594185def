"""The active-touch experiment's report: Chamfer distance against the number of probes per scene
and policy, the issue's must-shows, ``cd_vs_probes.png`` and ``probes.csv``; a pure function of
OUT's experiment.json, runs/ and jobs/ (active.experiment's layout), so that
``clasp explore-eval --report-only`` rebuilds it.

A run's CD at probe k: the mean Chamfer distance (cm) of the particles accepted at the observation
after the updates of the measurements the rounds up to k completed (run.json's explore rounds;
k = 0: vision only), none when no particle is accepted. Over seeds: the mean and population
standard deviation of those per-seed means, seeds with none left out and counted
(experiments.types.Spread).
"""

from __future__ import annotations

import csv
import io
import math
import statistics
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from clasp_perception.active.experiment import ExperimentSettings
from clasp_perception.active.types import ExperimentData, SceneChecks, SeedCurve
from clasp_perception.errors import ClaspError
from clasp_perception.experiments.report import (
    chs_text,
    code_block,
    heading,
    markdown_table,
    setting_text,
    spread_text,
    wall_time,
)
from clasp_perception.experiments.statistics import parse_cell, read_json
from clasp_perception.experiments.types import Spread
from clasp_perception.io.atomic import atomic_file
from clasp_perception.types import METRIC_COLUMNS

MIN_SEEDS = 5
MIN_SCENES = 3
REACH_RULE = (
    "ig reaches goal's final CD when, averaged over ig's seeds, the first probe k at which the seed's CD is at or "
    "below goal's mean CD after K probes is below K (goal needs K probes to get there); a seed that does not get "
    "there within K probes (no valid particle, or a failed run) counts as K + 1."
)
RANDOM_RULE = "A policy beats random when its mean CD over seeds after K probes is strictly below random's."
CSV_COLUMNS = ("scene", "policy", "seed", "probe", "observation", "accepted", "particles", "mean_chamfer_cm")
FIGURE = "cd_vs_probes.png"
COLOURS = {"ig": "tab:blue", "goal": "tab:orange", "goal_ig": "tab:green", "random": "tab:gray"}


# -- inputs ------------------------------------------------------------------------------------------------------
def probe_observations(summary: dict) -> list[int]:
    """The observation after each probe k = 0..K of a run.json's content (KeyError, TypeError or
    ValueError when it lacks its observations or explore rounds)."""
    index = {o["measurement"]: o["observation"] for o in summary["observations"] if o["measurement"] is not None}
    after = [0]
    for r in summary["explore"]["rounds"]:
        after.append(max([after[-1], *(index[m] for m in r["measurements"])]))
    return after


def _metrics(path: Path) -> dict[int, tuple[int, list[float]]]:
    """metrics.csv: observation → (particles, the accepted particles' Chamfer distances in cm)."""
    found: dict[int, tuple[int, list[float]]] = {}
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            if list(reader.fieldnames or []) != list(METRIC_COLUMNS):
                raise ClaspError(f"expected the columns {','.join(METRIC_COLUMNS)}", path)
            for row in reader:
                obs = parse_cell(row, "observation", int, path, reader.line_num)
                accepted = parse_cell(row, "accepted", int, path, reader.line_num)
                chamfer = parse_cell(row, "chamfer_m", float, path, reader.line_num)
                particles, chamfers = found.get(obs, (0, []))
                found[obs] = (particles + 1, chamfers + [100.0 * chamfer] if accepted else chamfers)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ClaspError(f"cannot read the metrics ({exc})", path) from None
    return found


def read_run(folder: Path, probes: int) -> SeedCurve:
    """The curve of the explore run in ``folder`` (ClaspError naming the file when it is bad or
    does not hold ``probes`` rounds). A run that stopped early (no safe probe) keeps its last
    belief for the probes it did not make: the robot did nothing more."""
    path = folder / "run.json"
    summary = read_json(path, None, dict)
    try:
        after = probe_observations(summary)
        stopped = summary["explore"].get("stopped_after")
        rounds = summary["explore"]["rounds"]
        contacts = sum(bool(r["contact"]) for r in rounds) if all("contact" in r for r in rounds) else None
    except (KeyError, TypeError, ValueError, AttributeError):
        raise ClaspError("not an explore run.json: no observations or explore rounds", path) from None
    if stopped is not None and stopped == len(after) - 1 <= probes:
        after += [after[-1]] * (probes + 1 - len(after))
    elif len(after) != probes + 1:
        raise ClaspError(f"holds {len(after) - 1} probes, the experiment {probes}", path)
    metrics = _metrics(folder / "metrics.csv")
    missing = [o for o in after if o not in metrics]
    if missing:
        raise ClaspError(f"has no rows for observation(s) {', '.join(map(str, missing))}", folder / "metrics.csv")
    chamfers = [metrics[o][1] for o in after]
    return SeedCurve(
        observations=after,
        mean_cm=[float(np.mean(c)) if c else None for c in chamfers],
        accepted=[len(c) for c in chamfers],
        particles=metrics[0][0],
        stopped_after=stopped,
        contacts=contacts,
    )


def experiment_settings(out: Path) -> ExperimentSettings:
    """experiment.json's settings (ClaspError naming the file when it is missing or bad). One
    written before torque_tolerance was a setting ran with the paper's CHS."""
    path = out / "experiment.json"
    if not path.is_file():
        raise ClaspError("no experiment here (missing experiment.json): run clasp explore-eval first", path)
    info = read_json(path, {}, dict)
    try:
        return ExperimentSettings(**{"torque_tolerance": None, **info["settings"]})
    except (KeyError, TypeError) as exc:
        raise ClaspError(f"bad settings ({exc})", path) from None
    except ClaspError as exc:
        raise ClaspError(f"bad settings ({exc})", path) from None


def load(out: str | Path) -> ExperimentData:
    """OUT's runs and job records for the jobs of its experiment.json."""
    out = Path(out)
    settings = experiment_settings(out)
    data = ExperimentData(settings, read_json(out / "experiment.json", {}, dict), {}, {}, {})
    for job in settings.jobs():
        key = (job.scene, job.method, job.seed)
        record = read_json(out / "jobs" / f"{job.name}.json", {}, dict)
        if isinstance(record.get("seconds"), (int, float)):
            data.seconds[key] = float(record["seconds"])
        if (out / "runs" / job.name / "run.json").is_file():
            data.curves[key] = read_run(out / "runs" / job.name, settings.probes)
        elif record.get("status") == "failed":
            data.errors[key] = str(record.get("error"))
    return data


# -- numbers -----------------------------------------------------------------------------------------------------
def curves_of(data: ExperimentData, scene: str, policy: str) -> list[SeedCurve]:
    """The policy's finished runs on ``scene``, by seed."""
    return [c for (s, p, _), c in data.curves.items() if (s, p) == (scene, policy)]


def spreads(data: ExperimentData, scene: str, policy: str) -> list[Spread] | None:
    """Per probe 0..K, the CD over the policy's finished seeds on ``scene`` (None: none finished)."""
    curves = curves_of(data, scene, policy)
    if not curves:
        return None
    return [Spread.of([c.mean_cm[k] for c in curves]) for k in range(len(curves[0].mean_cm))]


def scene_checks(data: ExperimentData, scene: str) -> SceneChecks:
    """The scene's must-shows (REACH_RULE, RANDOM_RULE)."""
    settings = data.settings
    K = settings.probes
    finals = {}
    for policy in settings.policies:
        s = spreads(data, scene, policy)
        finals[policy] = None if s is None else s[-1].mean
    goal = finals.get("goal")
    reach: dict[int, int | None] = {}
    for seed in settings.seeds:
        curve = data.curves.get((scene, "ig", seed))
        if curve is not None and goal is not None:
            reach[seed] = next((k for k, cd in enumerate(curve.mean_cm) if cd is not None and cd <= goal), None)
        elif (scene, "ig", seed) in data.errors and goal is not None:
            reach[seed] = None
    mean_reach = float(np.mean([K + 1 if k is None else k for k in reach.values()])) if reach else None
    random = finals.get("random")
    beats = {
        p: None if finals.get(p) is None or random is None else bool(finals[p] < random)
        for p in ("ig", "goal", "goal_ig")
        if p in finals
    }
    runs = {p: sum((scene, p, seed) in data.curves for seed in settings.seeds) for p in settings.policies}
    return SceneChecks(
        runs=runs,
        goal_final_cm=goal,
        reach=reach,
        mean_reach=mean_reach,
        reaches=None if mean_reach is None else mean_reach < K,
        finals_cm=finals,
        beats_random=beats,
    )


# -- outputs -----------------------------------------------------------------------------------------------------
def probes_csv(data: ExperimentData) -> str:
    """probes.csv: one row per finished run and probe (CSV_COLUMNS; mean_chamfer_cm empty when none
    is accepted), in the experiment's job order."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for job in data.settings.jobs():
        curve = data.curves.get((job.scene, job.method, job.seed))
        for k, (obs, cd, n) in enumerate(zip(curve.observations, curve.mean_cm, curve.accepted)) if curve else ():
            writer.writerow(
                [job.scene, job.method, job.seed, k, obs, n, curve.particles, "" if cd is None else f"{cd:.4f}"]
            )
    return buffer.getvalue()


def _figure(data: ExperimentData, path: Path) -> None:
    """One panel per scene: each policy's mean CD over seeds against probes, ± sd shaded."""
    settings = data.settings
    cols = min(3, len(settings.scenes))
    rows = math.ceil(len(settings.scenes) / cols)
    fig = Figure(figsize=(max(6.0, 4.2 * cols), 3.3 * rows), layout="constrained")
    probes = np.arange(settings.probes + 1)
    for i, scene in enumerate(settings.scenes):
        ax = fig.add_subplot(rows, cols, i + 1)
        for policy in settings.policies:
            s = spreads(data, scene, policy)
            if s is None:
                continue
            mean = np.array([np.nan if x.mean is None else x.mean for x in s])
            sd = np.array([np.nan if x.std is None else x.std for x in s])
            colour = COLOURS.get(policy)
            ax.plot(probes, mean, marker="o", markersize=3, color=colour, label=f"{policy} (n={s[0].seeds})")
            ax.fill_between(probes, mean - sd, mean + sd, color=colour, alpha=0.2, linewidth=0)
        ax.set_title(scene, fontsize=10)
        ax.set_xticks(probes)
        ax.set_xlabel("probes")
        ax.set_ylabel("mean CD (cm)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7)
    fig.suptitle(f"Mean CD of the accepted particles against probes, ± sd over seeds ({settings.method})", fontsize=10)
    with atomic_file(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)


def _cell(s: Spread | None, failed: int, seeds: int) -> str:
    if s is None:
        return f"failed ({failed}/{seeds})" if failed else "not run"
    return spread_text(s) + (f"; failed ({failed}/{seeds})" if failed else "")


def _scene_blocks(data: ExperimentData) -> list[str]:
    settings = data.settings
    header = ["policy", "0 (vision)", *map(str, range(1, settings.probes + 1))]
    blocks = [heading(f"Mean Chamfer distance (cm) against probes, K = {settings.probes}")]
    blocks.append(
        "Each cell: the mean over seeds of the seed's mean Chamfer distance of its accepted particles after that "
        "many probes ± the population standard deviation over seeds. Seeds with no valid (accepted) particle are "
        'left out of the mean and counted as "none (k/n seeds)"; failed runs as "failed (k/n)". '
        f"Figure: [{FIGURE}]({FIGURE}); per-seed values: [probes.csv](probes.csv)."
    )
    for scene in settings.scenes:
        rows = []
        for policy in settings.policies:
            s = spreads(data, scene, policy)
            failed = sum((scene, policy, seed) in data.errors for seed in settings.seeds)
            cells = (
                [_cell(x, failed, len(settings.seeds)) for x in s] if s else [_cell(None, failed, len(settings.seeds))]
            )
            rows.append([policy, *cells, *[""] * (len(header) - 1 - len(cells))])
        blocks += [heading(scene, 3), markdown_table(header, rows)]
    blocks.append(f"![CD against probes per scene]({FIGURE})")
    return blocks


def _contact_blocks(data: ExperimentData) -> list[str]:
    """Per scene and policy, the probes that ended in contact of those made, over the finished runs."""
    settings = data.settings
    rows = []
    for scene in settings.scenes:
        cells = []
        for policy in settings.policies:
            known = [c for c in curves_of(data, scene, policy) if c.contacts is not None]
            made = sum(settings.probes if c.stopped_after is None else c.stopped_after for c in known)
            cells.append(f"{sum(c.contacts for c in known)}/{made}" if known else "n/a")
        rows.append([scene, *cells])
    return [
        heading("Probes that ended in contact"),
        "Of the probes the finished runs made, per scene and policy, over seeds (the others only carved free space).",
        markdown_table(["scene", *settings.policies], rows),
    ]


def _verdict(value: bool | None) -> str:
    return "n/a" if value is None else ("met" if value else "not met")


def _number(value: float | None, digits: int = 3) -> str:
    """A check's number; 3 decimals by default, so that a near tie of the finals (cm) shows."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def _checks_blocks(data: ExperimentData) -> list[str]:
    settings = data.settings
    checks = {scene: scene_checks(data, scene) for scene in settings.scenes}
    rows = []
    for scene, c in checks.items():
        reach = ", ".join(f"{seed}: {'>' + str(settings.probes) if k is None else k}" for seed, k in c.reach.items())
        pair = [c.beats_random.get(p) for p in ("ig", "goal")]
        both = None if None in pair else all(pair)
        rows.append(
            [
                scene,
                "/".join(str(n) for n in c.runs.values()),
                _number(c.goal_final_cm),
                reach or "n/a",
                _number(c.mean_reach, 2),
                _verdict(c.reaches),
                *(
                    f"{_number(c.finals_cm.get(p))} vs {_number(c.finals_cm.get('random'))}: "
                    f"{_verdict(c.beats_random.get(p))}"
                    for p in ("ig", "goal")
                ),  # fmt: skip
                _verdict(both),
            ]
        )
    header = [
        "scene",
        f"finished runs ({'/'.join(settings.policies)})",
        "goal's final CD (cm)",
        "ig: probes to reach it, by seed",
        "ig: mean probes",
        f"ig reaches it in < {settings.probes} probes",
        "ig final vs random (cm)",
        "goal final vs random (cm)",
        "both beat random",
    ]
    enough = [s for s, c in checks.items() if c.runs and min(c.runs.values()) >= MIN_SEEDS]
    reached = [s for s, c in checks.items() if c.reaches]
    beat = {p: [s for s, c in checks.items() if c.beats_random.get(p)] for p in ("ig", "goal", "goal_ig")}
    both = [s for s in settings.scenes if s in beat["ig"] and s in beat["goal"]]
    n = len(settings.scenes)

    def listed(scenes: list[str]) -> str:
        return f"{len(scenes)} of {n}" + (f" ({', '.join(scenes)})" if scenes else "")

    verdicts = [
        f"At least {MIN_SEEDS} seeds with a finished run of every policy on every scene: "
        f"**{_verdict(len(enough) == n)}**, {listed(enough)} scenes.",
        f"ig reaches goal's final CD in fewer than {settings.probes} probes on average on at least "
        f"{MIN_SCENES} scenes: "
        f"**{_verdict(len(reached) >= MIN_SCENES)}**, {listed(reached)} scenes.",
        f"Both ig and goal beat random on at least {MIN_SCENES} scenes: **{_verdict(len(both) >= MIN_SCENES)}**, "
        f"{listed(both)} scenes; on every scene: **{_verdict(len(both) == n)}**. ig beats random on "
        f"{listed(beat['ig'])}, goal on {listed(beat['goal'])}.",
    ]
    if "goal_ig" in settings.policies:
        verdicts.append(f"goal_ig (the paper's whole A.2, not a must-show) beats random on {listed(beat['goal_ig'])}.")
    return [
        heading("Checks"),
        REACH_RULE + " " + RANDOM_RULE,
        markdown_table(header, rows),
        "\n".join(f"- {v}" for v in verdicts),
    ]


def _job_blocks(data: ExperimentData) -> list[str]:
    settings = data.settings
    jobs = settings.jobs()
    blocks = []
    if data.errors:
        rows = [[s, str(seed), p, e] for (s, p, seed), e in data.errors.items()]
        blocks += [heading("Failed jobs"), markdown_table(["scene", "seed", "policy", "error"], rows)]
    stopped = [
        [s, str(seed), p, str(c.stopped_after)]
        for (s, p, seed), c in data.curves.items()
        if c.stopped_after is not None
    ]
    if stopped:
        blocks += [
            heading("Runs that stopped early"),
            "No safe probe was left (the run's notes say why); the belief after the last probe stands for the rest.",
            markdown_table(["scene", "seed", "policy", "probes made"], stopped),
        ]
    keys = {j.name: (j.scene, j.method, j.seed) for j in jobs}
    missing = [name for name, key in keys.items() if key not in data.curves and key not in data.errors]
    if missing:
        blocks += [heading("Not run yet"), f"{len(missing)} of {len(jobs)} jobs: {', '.join(missing)}."]
    rows = []
    for policy in settings.policies:
        seconds = [t for key, t in data.seconds.items() if key[1] == policy and key in data.curves]
        median, most = (f"{statistics.median(seconds):.0f}", f"{max(seconds):.0f}") if seconds else ("n/a", "n/a")
        rows.append([policy, median, most, str(len(seconds))])
    return [
        *blocks,
        heading("Wall time per job"),
        markdown_table(["policy", "median (s)", "max (s)", "finished jobs"], rows),
    ]


def report_markdown(data: ExperimentData) -> str:
    settings = data.settings
    rows = [
        ["scenes", setting_text(settings.scenes)],
        ["policies", setting_text(settings.policies)],
        ["seeds", setting_text(settings.seeds)],
        ["probes (K)", str(settings.probes)],
        ["particles", str(settings.particles)],
        ["method", settings.method],
        ["contacts' CHS", chs_text(settings.torque_tolerance)],
        ["prior", f"{settings.prior}; " + setting_text(settings.checkpoints)],
        ["depth noise (m)", setting_text(settings.noise_sigma)],
        ["workers", setting_text(data.info.get("workers"))],
        ["machine", setting_text(data.info.get("machine"))],
        ["wall time", wall_time(data.info)],
    ]
    blocks = [
        heading("Active touch: Chamfer distance against the number of probes", 1),
        code_block(setting_text(data.info.get("command"))),
        heading("Settings"),
        markdown_table(["setting", "value"], rows),
        *_scene_blocks(data),
        *_contact_blocks(data),
        *_checks_blocks(data),
        *_job_blocks(data),
    ]
    return "\n\n".join(blocks) + "\n"


def write_report(out: str | Path) -> Path:
    """Write report.md, cd_vs_probes.png and probes.csv into ``out`` from its files; returns the
    report.md path. ClaspError naming the file when one is bad."""
    out = Path(out)
    data = load(out)
    _figure(data, out / FIGURE)
    with atomic_file(out / "probes.csv") as f:
        f.write(probes_csv(data))
    report = out / "report.md"
    with atomic_file(report, "wb") as f:
        f.write(report_markdown(data).encode("utf-8"))
    return report
