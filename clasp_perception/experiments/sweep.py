"""Experiment sweeps: every (scene, seed, method) job on a simulated (or given) log, run in worker
processes or as Ray tasks, collected into one results table.

Layout of the output folder OUT:

- ``logs/<scene>_<seed>/``: the simulated logs (reused when present; ``logs`` can point elsewhere);
- ``runs/<job>/``: each job's ``clasp run`` output (metrics.csv, run.json, observation_<k>/);
- ``jobs/<job>.json`` (its record: :class:`~.types.JobRecord`) and ``jobs/<job>.csv`` (its rows
  of results.csv), written when the job ends, so an interrupted sweep resumes where it stopped: a
  job whose record says "done" with the same settings is not run again, a failed one is;
- ``results.csv``: scene,seed,method,prior,observation,event,particle,accepted,chamfer_m,likelihood
  (one row per particle and observation; event: vision, free or contact; chamfer_m metric, inf for
  an empty shape; likelihood: the paper's A.4 kernel likelihood of the ground truth over the
  observation's accepted particles, 0 when none), sorted by scene, seed, method, observation and
  particle in the sweep's order, so it does not depend on the order jobs finished in;
- ``jobs.json``: every job's record; ``eval.json``: the sweep's settings.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import platform
import signal
import sys
import threading
import time
import traceback
from collections import deque
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterable

from clasp_perception.clasp.projection import DEFAULT_PRIOR_TERM
from clasp_perception.errors import ClaspError
from clasp_perception.experiments.types import RESULT_COLUMNS, JobRecord, ResultRow
from clasp_perception.io.atomic import atomic_file, mark_output, write_json


@dataclass(frozen=True)
class Job:
    """One method on one (scene, seed) log."""

    scene: str
    seed: int
    method: str

    @property
    def name(self) -> str:
        return f"{log_name(self.scene, self.seed)}_{self.method.replace(':', '-')}"


def split_method(label: str) -> tuple[str, str | None]:
    """A sweep's method label → (method, variant): "clasp" → ("clasp", None); "clasp:hinge" →
    ("clasp", "hinge"); the variant's terms are read by :func:`label_terms`."""
    method, _, variant = label.partition(":")
    return method, variant or None


def label_terms(label: str) -> dict:
    """The projection settings a method label sets, by RunSettings field: "clasp:hinge" (or
    "clasp:prior=hinge") sets prior_term, "clasp:occ=paper" contact_term, "clasp:keep=50"
    keep_weight, "clasp:steps=400" max_steps, "clasp:localize=0.05" torque_tolerance (the CHS
    localized by joint torques; "clasp:localize=off": the paper's CHS) and "clasp:aim=0.01" aim
    (L_occ aimed by the torques, clasp.projection); several join, as
    "clasp:hinge:keep=50". ClaspError naming the label and the valid values otherwise."""
    from clasp_perception.clasp.projection import CONTACT_TERMS, PRIOR_TERMS

    def among(valid):
        def parse(name):
            if name not in valid:
                raise ValueError(name)
            return name

        return parse

    def number(kind, off: bool = False):
        def parse(text):
            if off and text == "off":
                return None
            value = kind(text)
            if not (math.isfinite(value) and value >= (0 if kind is float else 1)):
                raise ValueError(text)
            return value

        return parse

    kinds = {
        "prior": ("prior_term", "prior term", among(PRIOR_TERMS), ", ".join(PRIOR_TERMS)),
        "occ": ("contact_term", "contact term", among(CONTACT_TERMS), ", ".join(CONTACT_TERMS)),
        "keep": ("keep_weight", "keep weight", number(float), "a number ≥ 0"),
        "steps": ("max_steps", "step limit", number(int), "a whole number ≥ 1"),
        "localize": ("torque_tolerance", "torque tolerance", number(float, off=True), "a number ≥ 0 or off"),
        "aim": ("aim", "aim scale", number(float), "a number ≥ 0"),
    }
    terms: dict = {}
    variant = split_method(label)[1]
    for part in variant.split(":") if variant else []:
        key, eq, name = part.partition("=")
        if not eq:
            key, name = "prior", key
        if key not in kinds:
            raise ClaspError(
                f"method {label!r}: unknown variant {part!r}; use a prior term, prior=NAME, occ=NAME, keep=W, steps=N, "
                "localize=TOL|off or aim=S"
            )
        field_name, what, parse, valid = kinds[key]
        try:
            value = parse(name)
        except ValueError:
            raise ClaspError(f"method {label!r}: unknown {what} {name!r}; valid: {valid}") from None
        if field_name in terms:
            raise ClaspError(f"method {label!r}: the {what} is given twice")
        terms[field_name] = value
    return terms


SWEEP_ENTRIES = frozenset(
    "logs runs jobs figures results.csv jobs.json eval.json checks.json report.md report.html".split()
)
"""The names a sweep writes directly in OUT (the layout above, the report's files): a folder that
holds nothing else is a sweep's, or one a user filled with ``logs/`` to be read."""


def log_name(scene: str, seed: int) -> str:
    return f"{scene.replace(':', '_')}_{seed}"


@dataclass
class EvalSettings:
    """scenes: simulator scene names and "mesh:<stem>" scenes (their files in ``meshes``); methods:
    names of clasp.methods.METHODS, each optionally with projection terms (:func:`label_terms`);
    seeds; particles per method; prior: the plugin; checkpoints: scene → checkpoint name or path;
    bf16, prior_term, contact_term, device: as ``clasp run``; logs: folder of the (scene, seed) logs (None:
    OUT/logs); mesh_scale: scale of the mesh files per axis."""

    scenes: list[str]
    methods: list[str]
    seeds: list[int]
    particles: int = 100
    prior: str = "pssnet"
    checkpoints: dict[str, str] = field(default_factory=dict)
    bf16: bool = False
    prior_term: str = DEFAULT_PRIOR_TERM
    contact_term: str = "log"
    device: str = "cpu"
    logs: str | None = None
    meshes: dict[str, str] = field(default_factory=dict)
    mesh_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def check(self) -> None:
        """ClaspError for a setting no job could run with, before any starts: an unknown scene,
        method or prior term lists the valid ones."""
        from clasp_perception.clasp.projection import CONTACT_TERMS, PRIOR_TERMS
        from clasp_perception.clasp.run import RunSettings

        check_names(self.scenes, self.methods, self.meshes)
        if self.prior_term not in PRIOR_TERMS:
            raise ClaspError(f"--prior-term must be one of {', '.join(PRIOR_TERMS)}, got {self.prior_term!r}")
        if self.contact_term not in CONTACT_TERMS:
            raise ClaspError(f"--contact-term must be one of {', '.join(CONTACT_TERMS)}, got {self.contact_term!r}")
        RunSettings(prior=self.prior, particles=self.particles, device=self.device).check()

    def jobs(self) -> list[Job]:
        return [Job(s, seed, m) for s in self.scenes for seed in self.seeds for m in self.methods]

    def job_settings(self, job: Job) -> dict:
        """The settings a job's record stores (and a resumed sweep compares): the sweep's, with
        what the method label sets; keep_weight, max_steps, torque_tolerance and aim default as in
        RunSettings."""
        from clasp_perception.clasp.run import RunSettings

        terms = label_terms(job.method)
        return {
            "prior": self.prior,
            "checkpoint": self.checkpoints[job.scene],
            "particles": self.particles,
            "bf16": self.bf16,
            "prior_term": terms.get("prior_term", self.prior_term),
            "contact_term": terms.get("contact_term", self.contact_term),
            "keep_weight": float(terms.get("keep_weight", RunSettings.keep_weight)),
            "max_steps": terms.get("max_steps", RunSettings.max_steps),
            "torque_tolerance": terms.get("torque_tolerance", RunSettings.torque_tolerance),
            "aim": float(terms.get("aim", RunSettings.aim)),
            "device": self.device,
        }


def parse_seeds(text: str) -> list[int]:
    """ "0-4" → [0, 1, 2, 3, 4]; "0,3,7" → [0, 3, 7]; ClaspError on anything else."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, dash, hi = part.strip().partition("-")
            seeds += list(range(int(lo), int(hi) + 1)) if dash else [int(lo)]
    except ValueError:
        raise ClaspError(f"--seeds must look like 0-4 or 0,2,5, got {text!r}") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ClaspError(f"--seeds must name distinct non-negative seeds, got {text!r}")
    return seeds


def parse_checkpoints(text: str | None, scenes: list[str], prior: str) -> dict[str, str]:
    """Scene → checkpoint. ``text``: None (defaults), "NAME" (every scene) or
    "scene=NAME,scene=NAME" (those scenes; defaults elsewhere). The default is the checkpoint of
    the scene's object class (SceneSpec.object_class): the one the prior names for the class
    (ShapePrior.class_checkpoints, e.g. pssnet_mugs_7mm), else PRIOR_CLASS (e.g. pssnet_aab,
    vae_gan_mugs), where ``prior`` ships it, else the prior's first shipped checkpoint (user meshes:
    the class "aab")."""
    from clasp_perception.registry import load
    from clasp_perception.simulation.scenes import SCENES

    plugin = load("shape_priors", prior)
    shipped = plugin.checkpoints()
    if not shipped and not text:
        raise ClaspError(f"shape prior '{prior}' ships no checkpoint: give --checkpoint")

    def default(scene: str) -> str:
        object_class = SCENES[scene].object_class if scene in SCENES else "aab"
        for wanted in (getattr(plugin, "class_checkpoints", {}).get(object_class), f"{prior}_{object_class}"):
            if wanted in shipped:
                return wanted
        return shipped[0]

    chosen = {s: default(s) for s in scenes} if shipped else {}
    if not text:
        return chosen
    if "=" not in text:
        return {s: text for s in scenes}
    for item in text.split(","):
        scene, eq, name = item.partition("=")
        if not eq or scene not in scenes or not name:
            raise ClaspError(f"--checkpoint item {item!r}: expected SCENE=NAME with SCENE one of {', '.join(scenes)}")
        chosen[scene] = name
    missing = [s for s in scenes if s not in chosen]
    if missing:
        raise ClaspError(f"--checkpoint names no checkpoint for {', '.join(missing)} and '{prior}' ships none")
    return chosen


def check_names(scenes: list[str], methods: list[str], meshes: dict[str, str]) -> None:
    """ClaspError listing the valid names for an unknown scene or method."""
    from clasp_perception.clasp.methods import METHODS
    from clasp_perception.simulation.scenes import SCENES

    for scene in scenes:
        if scene not in SCENES and scene not in meshes:
            valid = [*SCENES, *meshes] if meshes else [*SCENES, "(or --objects DIR for your meshes)"]
            raise ClaspError(f"unknown scene {scene!r}; valid: {', '.join(valid)}")
    for label in methods:
        method = split_method(label)[0]
        if method not in METHODS:
            raise ClaspError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
        label_terms(label)
    if not scenes or not methods:
        raise ClaspError("the sweep needs at least one scene and one method")


# --- one job (runs in a worker process or a Ray task) ---------------------------------------------


def execute(job: Job, settings: EvalSettings, out: str) -> dict:
    """Run ``job``; never raises. Returns {"record": the job's JobRecord, "rows": its results.csv rows
    (ResultRow)}; a failed job has status "failed", its error and no rows."""
    started = time.perf_counter()
    try:
        log = ensure_log(job.scene, job.seed, settings, Path(out))
        summary, rows = _run(job, settings, log, Path(out) / "runs" / job.name)
        update = summary["timings_s"]["updates"]
        record = replace(_record(job, settings, None, "done"), update_seconds=update, notes=summary["notes"])
    except Exception as exc:  # a job's failure is reported, and the sweep goes on
        rows = []
        trace = None if isinstance(exc, ClaspError) else traceback.format_exc()
        record = replace(_record(job, settings, f"{type(exc).__name__}: {exc}"), traceback=trace)
    return {"record": replace(record, seconds=time.perf_counter() - started), "rows": rows}


def ensure_log(scene: str, seed: int, settings: EvalSettings, out: Path) -> Path:
    """The (scene, seed) log, simulated on first use; a lock file keeps two workers from
    simulating the same log at once."""
    from clasp_perception.simulation.simulator import SimulationConfig, simulate

    folder = Path(settings.logs) if settings.logs else out / "logs"
    log = folder / log_name(scene, seed)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f".{log.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (log / "meta.json").is_file():
            mesh = settings.meshes.get(scene)
            name = "mesh" if mesh else scene
            simulate(name, log, SimulationConfig(seed=seed), mesh=mesh, scale=settings.mesh_scale)
    return log


def _run(job: Job, settings: EvalSettings, log: Path, run_dir: Path) -> tuple[dict, list[ResultRow]]:
    from clasp_perception.clasp.run import RunSettings, run_log

    terms = settings.job_settings(job)
    run = RunSettings(
        prior=settings.prior,
        checkpoint=settings.checkpoints[job.scene],
        method=split_method(job.method)[0],
        particles=settings.particles,
        seed=job.seed,
        device=settings.device,
        bf16=settings.bf16,
        prior_term=terms["prior_term"],
        contact_term=terms["contact_term"],
        keep_weight=terms["keep_weight"],
        max_steps=terms["max_steps"],
        torque_tolerance=terms["torque_tolerance"],
        aim=terms["aim"],
    )
    result = run_log(log, run, run_dir)
    if not result.rows:
        raise ClaspError("the log has no ground truth, so the run has no metrics", log)
    observations = result.summary["observations"]
    prior = f"{settings.prior}:{settings.checkpoints[job.scene]}"
    rows = []
    for row in result.rows:
        obs = observations[row.observation]
        update = obs.get("update")
        event = "vision" if update is None else ("contact" if update["contact"] else "free")
        rows.append(
            ResultRow(
                job.scene, job.seed, job.method, prior, row.observation, event, row.particle, row.accepted,
                row.chamfer_m, obs["likelihood"],
            )
        )  # fmt: skip
    return result.summary, rows


# --- executors --------------------------------------------------------------------------------------


def _worker(conn, threads: int, target: Callable) -> None:
    """Worker process: run the jobs the parent sends through ``target`` until it sends None."""
    import torch

    torch.set_num_threads(threads)
    while (message := conn.recv()) is not None:
        conn.send(target(*message))


def run_in_processes(
    jobs: Iterable[Job],
    settings: EvalSettings,
    out: Path,
    workers: int,
    on_result: Callable[[dict], None],
    target: Callable = execute,
) -> None:
    """Run ``jobs`` in ``workers`` spawned processes (this process's torch threads split between
    them; OMP_NUM_THREADS sets those); ``target``: a module-level function like :func:`execute`. A worker
    that dies marks its job failed with its exit code and is replaced."""
    import torch

    context = multiprocessing.get_context("spawn")
    threads = max(1, torch.get_num_threads() // workers)
    pending = deque(jobs)
    busy: dict[int, tuple] = {}  # worker id → (process, connection, job)
    next_id = 0
    # a terminated sweep stops its workers too (the finally below), instead of orphaning their jobs
    in_main_thread = threading.current_thread() is threading.main_thread()
    if in_main_thread:
        previous = signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        while pending or busy:
            while pending and len(busy) < workers:
                parent, child = context.Pipe()
                process = context.Process(target=_worker, args=(child, threads, target), daemon=True)
                process.start()
                child.close()
                job = pending.popleft()
                parent.send((job, settings, str(out)))
                busy[next_id] = (process, parent, job)
                next_id += 1
            waitables = [w for process, conn, _ in busy.values() for w in (conn, process.sentinel)]
            multiprocessing.connection.wait(waitables)
            for wid, (process, conn, job) in list(busy.items()):
                result = None
                if conn.poll():
                    try:
                        result = conn.recv()
                    except EOFError:
                        pass
                elif process.is_alive():
                    continue
                if result is None:  # the process died without answering
                    process.join()
                    result = failed(job, settings, f"worker process died (exit code {process.exitcode})")
                    del busy[wid]
                elif pending:
                    next_job = pending.popleft()
                    conn.send((next_job, settings, str(out)))
                    busy[wid] = (process, conn, next_job)
                else:
                    conn.send(None)
                    process.join()
                    del busy[wid]
                on_result(result)
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)
        for process, _, _ in busy.values():
            process.kill()


def run_on_ray(
    jobs: Iterable[Job], settings: EvalSettings, out: Path, address: str, on_result: Callable[[dict], None]
) -> None:
    """Run ``jobs`` as Ray tasks (one CPU each) on the cluster at ``address`` ("local": a Ray
    instance started here). Logs and runs are written on each task's node under OUT; the results
    come back to this process."""
    try:
        import ray
    except ImportError:
        raise ClaspError("--ray needs Ray: pip install 'clasp-perception[ray]'") from None
    ray.init(address=None if address == "local" else address, ignore_reinit_error=True, log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=0)(execute)
    futures = {task.remote(job, settings, str(out)): job for job in jobs}
    while futures:
        (done,), _ = ray.wait(list(futures), num_returns=1)
        job = futures.pop(done)
        try:
            result = ray.get(done)
        except Exception as exc:  # the task's process died or Ray lost it
            result = failed(job, settings, f"Ray task failed: {type(exc).__name__}: {exc}")
        on_result(result)


def _record(job: Job, settings: EvalSettings, error: str | None, status: str = "failed") -> JobRecord:
    """A job's record with ``status`` and ``error``, its time not yet known."""
    return JobRecord(**asdict(job), **settings.job_settings(job), status=status, error=error, seconds=None)


def failed(job: Job, settings: EvalSettings, error: str) -> dict:
    """The result of a job that failed with ``error``: its record and no rows."""
    return {"record": _record(job, settings, error), "rows": []}


# --- the sweep --------------------------------------------------------------------------------------


class Sweep:
    """The sweep's output folder: which jobs are finished, each job's results, the tables."""

    def __init__(
        self, settings: EvalSettings, out: str | Path, command: str = "", workers: int = 1, ray: str | None = None
    ):
        if workers < 1:
            raise ClaspError(f"--workers must be at least 1, got {workers}")
        self.settings, self.out, self.command = settings, Path(out), command
        self.workers, self.ray = workers, ray
        self._records: dict[str, JobRecord | None] = {}  # job name → its record, read once
        self._rows: dict[str, str] = {}  # job name → its rows of results.csv (CSV text), read once
        self.jobs = settings.jobs()
        (self.out / "jobs").mkdir(parents=True, exist_ok=True)
        mark_output(self.out)  # a sweep's folder is written in place, and marked from the start

    def record(self, job: Job) -> JobRecord | None:
        """The job's record (None: never run), read from OUT/jobs once."""
        if job.name not in self._records:
            path = self.out / "jobs" / f"{job.name}.json"
            try:
                self._records[job.name] = JobRecord.from_dict(json.loads(path.read_text())) if path.is_file() else None
            except (json.JSONDecodeError, ClaspError) as exc:
                raise ClaspError(f"unreadable job record ({exc}); delete it to rerun the job", path) from None
        return self._records[job.name]

    def rows(self, job: Job) -> str:
        """A finished job's rows of results.csv (CSV text), read from OUT/jobs once."""
        if job.name not in self._rows:
            self._rows[job.name] = (self.out / "jobs" / f"{job.name}.csv").read_text()
        return self._rows[job.name]

    def finished(self, job: Job) -> bool:
        """Done with the sweep's settings; ClaspError if done with other settings."""
        record = self.record(job)
        if record is None or record.status != "done":
            return False
        expected = self.settings.job_settings(job)
        differing = [f"{k} {getattr(record, k)!r} (now {v!r})" for k, v in expected.items() if getattr(record, k) != v]
        if differing:
            raise ClaspError(
                f"job {job.name} finished with other settings: {', '.join(differing)}; use another --out",
                self.out / "jobs" / f"{job.name}.json",
            )
        return True

    def todo(self) -> list[Job]:
        return [job for job in self.jobs if not self.finished(job)]

    def save(self, result: dict) -> None:
        """Store one job's result (rows first, then its record) and rewrite the tables."""
        record: JobRecord = result["record"]
        name = Job(record.scene, record.seed, record.method).name
        if record.status == "done":
            text = io.StringIO()
            csv.writer(text, lineterminator="\n").writerows(row.csv_cells() for row in result["rows"])
            with atomic_file(self.out / "jobs" / f"{name}.csv") as f:
                f.write(text.getvalue())
            self._rows[name] = text.getvalue()
        write_json(self.out / "jobs" / f"{name}.json", record.to_dict())
        self._records[name] = record
        self.write_tables()

    def write_tables(self, finished: bool = False) -> None:
        """results.csv and jobs.json from the job files; eval.json with the settings."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(RESULT_COLUMNS)
        records = []
        for job in self.jobs:
            record = self.record(job)
            if record is None:
                continue
            records.append(record.to_dict())
            if record.status == "done":
                buffer.write(self.rows(job))
        with atomic_file(self.out / "results.csv") as f:
            f.write(buffer.getvalue())
        write_json(self.out / "jobs.json", records)
        meta = self.out / "eval.json"
        info = json.loads(meta.read_text()) if meta.is_file() else {}
        info.setdefault("started", utc_now())  # of the first run into OUT
        info.update(self.description())
        info["finished"] = utc_now() if finished else None
        write_json(meta, info)

    def description(self) -> dict:
        from importlib.metadata import version

        s = self.settings
        return {
            "command": self.command,
            "scenes": s.scenes,
            "methods": s.methods,
            "seeds": s.seeds,
            "particles": s.particles,
            "prior": s.prior,
            "bf16": s.bf16,
            "prior_term": s.prior_term,
            "contact_term": s.contact_term,
            "device": s.device,
            "checkpoints": {scene: f"{s.prior}:{name}" for scene, name in s.checkpoints.items()},
            "meshes": s.meshes,
            "workers": f"Ray tasks on {self.ray}" if self.ray else self.workers,
            "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}",
            "version": version("clasp-perception"),
        }


def run_sweep(sweep: Sweep, on_result: Callable[[dict], None] | None = None) -> list[JobRecord]:
    """Run the sweep's unfinished jobs in its worker processes or on Ray; returns the records of
    the jobs run now."""
    todo = sweep.todo()
    records = []

    def store(result: dict) -> None:
        sweep.save(result)
        records.append(result["record"])
        if on_result is not None:
            on_result(result)

    sweep.write_tables()
    if todo and sweep.ray:
        run_on_ray(todo, sweep.settings, sweep.out, sweep.ray, store)
    elif todo:
        run_in_processes(todo, sweep.settings, sweep.out, sweep.workers, store)
    sweep.write_tables(finished=True)
    return records


def utc_now() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")
