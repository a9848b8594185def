"""The active-touch experiment (``clasp explore-eval``): every policy on every (scene, seed), one
``clasp explore`` run of K probes each, in worker processes (experiments.sweep's executor).

Layout of the output folder OUT:

- ``runs/<scene>_<seed>_<policy>/``: the job's explore output (log/, metrics.csv, run.json,
  observation_<k>/), written atomically by explore;
- ``jobs/<job>.json``: its record (experiments.types.JobRecord, ``method`` holding the policy),
  written when the job ends: a failed job's one-line error, a done job's wall time and notes;
- ``experiment.json``: the settings, the command, when it started and finished;
- ``report.md``, ``cd_vs_probes.png``, ``probes.csv``: the report (active.report), from the files
  above alone.

A job is finished when its run.json holds all K rounds with the experiment's settings; rerunning
the command skips finished jobs and runs (or retries) the others.
"""

from __future__ import annotations

import json
import os
import platform
import time
import traceback
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable

from clasp_perception import checks
from clasp_perception.active.explore import ExploreSettings, explore
from clasp_perception.active.types import POLICIES
from clasp_perception.clasp.projection import DEFAULT_PRIOR_TERM
from clasp_perception.errors import ClaspError
from clasp_perception.experiments.statistics import read_json
from clasp_perception.experiments.sweep import Job, check_names, parse_checkpoints, run_in_processes, utc_now
from clasp_perception.experiments.types import JobRecord
from clasp_perception.io.atomic import mark_output, write_json
from clasp_perception.robot.chs import DEFAULT_TORQUE_TOLERANCE

EXPERIMENT_ENTRIES = frozenset("runs jobs experiment.json report.md cd_vs_probes.png probes.csv".split())
"""The names the experiment writes directly in OUT: a folder holding only these is an experiment's."""


@dataclass
class ExperimentSettings:
    """scenes: simulator scene names; policies: names of POLICIES; seeds; probes (K), particles,
    method, prior, noise_sigma (m), torque_tolerance, prior_term, aim: each run's (ExploreSettings); checkpoints:
    scene → checkpoint name or path (empty: each scene's class prior, experiments.sweep.parse_checkpoints)."""

    scenes: list[str]
    policies: list[str]
    seeds: list[int]
    probes: int = 5
    particles: int = 30
    method: str = "clasp"
    prior: str = "pssnet"
    checkpoints: dict[str, str] = field(default_factory=dict)
    noise_sigma: float | None = 0.02
    torque_tolerance: float | None = DEFAULT_TORQUE_TOLERANCE
    prior_term: str = DEFAULT_PRIOR_TERM
    aim: float = 0.0

    def __post_init__(self):
        check_names(self.scenes, [self.method], {})
        for policy in self.policies:
            if policy not in POLICIES:
                raise ClaspError(f"--policies: unknown policy {policy!r}; valid: {', '.join(POLICIES)}")
        for name, values in (("--scenes", self.scenes), ("--policies", self.policies)):
            if not values or len(set(values)) != len(values):
                raise ClaspError(f"{name} must name distinct values, got {','.join(values) or 'none'}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ClaspError(f"--seeds must name distinct seeds, got {self.seeds}")
        for seed in self.seeds:
            checks.seed(seed, "--seeds")
        self.checkpoints = self.checkpoints or parse_checkpoints(None, self.scenes, self.prior)
        missing = [s for s in self.scenes if s not in self.checkpoints]
        if missing:
            raise ClaspError(f"no checkpoint for scene(s) {', '.join(missing)}")
        self.explore_settings(self.jobs()[0]).run_settings().check()  # probes, particles, noise

    def jobs(self) -> list[Job]:
        """Every run, scene by scene, seed by seed; Job.method holds the policy."""
        return [Job(s, seed, policy) for s in self.scenes for seed in self.seeds for policy in self.policies]

    def explore_settings(self, job: Job) -> ExploreSettings:
        return ExploreSettings(
            policy=job.method,
            probes=self.probes,
            seed=job.seed,
            particles=self.particles,
            prior=self.prior,
            checkpoint=self.checkpoints[job.scene],
            method=self.method,
            noise_sigma=self.noise_sigma,
            torque_tolerance=self.torque_tolerance,
            prior_term=self.prior_term,
            aim=self.aim,
        )

    def job_settings(self, job: Job) -> dict:
        """The run settings a JobRecord stores, its fields that RunSettings has beyond the job's own
        (experiments.sweep.failed reads them too)."""
        run = self.explore_settings(job).run_settings()
        own = asdict(job)
        return {f.name: getattr(run, f.name) for f in fields(JobRecord) if f.name not in own and hasattr(run, f.name)}

    def to_dict(self) -> dict:
        return asdict(self)


def run_job(job: Job, settings: ExperimentSettings, out: str) -> dict:
    """Run ``job`` into OUT/runs/<job>; never raises. {"record": its JobRecord, "final": (mean
    Chamfer m of the accepted particles or None, accepted, particles) after the last probe, or
    None when it failed}."""
    started = time.perf_counter()
    base = {"scene": job.scene, "seed": job.seed, "method": job.method, **settings.job_settings(job)}
    try:
        summary = explore(job.scene, Path(out) / "runs" / job.name, settings.explore_settings(job)).summary
    except Exception as exc:  # a job's failure is recorded, and the experiment goes on
        trace = None if isinstance(exc, ClaspError) else traceback.format_exc()
        error = " ".join(f"{type(exc).__name__}: {exc}".split())
        seconds = time.perf_counter() - started
        record = JobRecord(**base, status="failed", error=error, seconds=seconds, traceback=trace)
        return {"record": record, "final": None}
    last = summary["observations"][-1]
    record = JobRecord(
        **base,
        status="done",
        error=None,
        seconds=time.perf_counter() - started,
        update_seconds=summary["timings_s"]["updates"],
        notes=summary["notes"],
    )
    return {"record": record, "final": (last.get("mean_chamfer_m"), last["accepted"], settings.particles)}


class Experiment:
    """The experiment's output folder: which jobs are finished, their records, experiment.json."""

    def __init__(self, settings: ExperimentSettings, out: str | Path, command: str = "", workers: int = 1):
        checks.count(workers, "--workers")
        self.settings, self.out, self.command, self.workers = settings, Path(out), command, workers
        self.jobs = settings.jobs()
        (self.out / "jobs").mkdir(parents=True, exist_ok=True)
        mark_output(self.out)  # written in place, and marked from the start

    def finished(self, job: Job) -> bool:
        """Its run.json holds K rounds with the experiment's settings; ClaspError when it holds
        other settings (the run would be mixed into another experiment)."""
        path = self.out / "runs" / job.name / "run.json"
        try:
            explored = json.loads(path.read_text())["explore"]
            saved, rounds = explored["settings"], len(explored["rounds"])
        except (OSError, ValueError, KeyError, TypeError):
            return False  # absent or unreadable: run it (again)
        expected = json.loads(json.dumps(self.settings.explore_settings(job).to_dict()))
        defaults = json.loads(json.dumps(ExploreSettings().to_dict()))
        for name, value in saved.items():  # a run from before a nested option (probing, proposal): its default then
            if isinstance(value, dict) and isinstance(defaults.get(name), dict):
                saved[name] = {**defaults[name], **value}
        differing = [f"{k} {saved.get(k)!r} (now {v!r})" for k, v in expected.items() if saved.get(k) != v]
        if differing:
            raise ClaspError(
                f"job {job.name} finished with other settings: {', '.join(differing)}; use another --out", path
            )
        return rounds == self.settings.probes and (path.parent / "metrics.csv").is_file()

    def todo(self) -> list[Job]:
        return [job for job in self.jobs if not self.finished(job)]

    def save(self, result: dict) -> None:
        record: JobRecord = result["record"]
        write_json(self.out / "jobs" / f"{Job(record.scene, record.seed, record.method).name}.json", record.to_dict())

    def describe(self, finished: bool = False) -> None:
        """experiment.json: the settings, command, machine, workers; started (the first run into
        OUT) and finished (None while running)."""
        path = self.out / "experiment.json"
        info = read_json(path, {}, dict)
        info.setdefault("started", utc_now())
        info.update(
            settings=self.settings.to_dict(),
            command=self.command,
            workers=self.workers,
            machine=f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}",
            finished=utc_now() if finished else None,
        )
        write_json(path, info)


def run_experiment(
    experiment: Experiment, on_result: Callable[[dict], None] | None = None, runner: Callable = run_job
) -> list[JobRecord]:
    """Run the unfinished jobs with ``runner`` (a module-level function like :func:`run_job`) in
    the experiment's worker processes (one worker: in this process); returns the records of the
    jobs run now."""
    todo = experiment.todo()
    records = []

    def store(result: dict) -> None:
        experiment.save(result)
        records.append(result["record"])
        if on_result is not None:
            on_result(result)

    experiment.describe()
    if experiment.workers == 1:
        for job in todo:
            store(runner(job, experiment.settings, str(experiment.out)))
    elif todo:
        run_in_processes(todo, experiment.settings, experiment.out, experiment.workers, store, target=runner)
    experiment.describe(finished=True)
    return records
