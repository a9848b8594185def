"""Synthetic explore runs for the experiment's tests, and a job runner that writes them instead of
running explore (importable by a spawned worker process: the tests folder is on sys.path)."""

from __future__ import annotations

import json
from pathlib import Path

from clasp_perception.experiments.types import JobRecord
from clasp_perception.io.atomic import write_json


def write_run(
    folder: Path,
    settings: dict,
    observations: list[list[float | None]],
    rounds: list[list[int]],
    contacts: list[bool] | None = None,
) -> None:
    """An explore output folder as the report reads it: per observation, each particle's Chamfer
    distance in cm (None: rejected, written as 9 cm); rounds: the measurements each completed
    (measurement m is observation m + 1); contacts: whether each round ended in contact (None:
    the rounds do not say)."""
    folder.mkdir(parents=True)
    lines = ["method,observation,particle,accepted,chamfer_m"]
    for k, particles in enumerate(observations):
        for p, cd in enumerate(particles):
            lines.append(f"clasp,{k},{p},{int(cd is not None)},{(9.0 if cd is None else cd) / 100:.6f}")
    (folder / "metrics.csv").write_text("\n".join(lines) + "\n")
    summary = {
        "observations": [{"observation": k, "measurement": k - 1 if k else None} for k in range(len(observations))],
        "explore": {
            "settings": settings,
            "rounds": [
                {"measurements": m, **({} if contacts is None else {"contact": c})}
                for m, c in zip(rounds, contacts or [None] * len(rounds))
            ],
        },
    }
    write_json(folder / "run.json", summary)


def spread_run(folder: Path, settings: dict, curve: list[float | None]) -> None:
    """A run with one measurement per probe whose CD at probe k is curve[k] (cm): two accepted
    particles at curve[k] ± 0.1 and one rejected (all three rejected where curve[k] is None)."""
    observations = [[None] * 3 if cd is None else [cd - 0.1, cd + 0.1, None] for cd in curve]
    write_run(folder, settings, observations, [[k] for k in range(len(curve) - 1)])


def fake_explore(job, settings, out):
    """A job runner: appends the job's name to OUT/calls.txt; fails for policy goal on seed 1, else
    writes a run whose CD falls by 0.1 cm per probe."""
    with open(Path(out) / "calls.txt", "a") as f:
        f.write(job.name + "\n")
    base = {"scene": job.scene, "seed": job.seed, "method": job.method, **settings.job_settings(job)}
    if (job.method, job.seed) == ("goal", 1):
        return {"record": JobRecord(**base, status="failed", error="ClaspError: no safe probe", seconds=0.0)}
    explore = json.loads(json.dumps(settings.explore_settings(job).to_dict()))
    spread_run(Path(out) / "runs" / job.name, explore, [1.0 - 0.1 * k for k in range(settings.probes + 1)])
    return {"record": JobRecord(**base, status="done", error=None, seconds=1.0), "final": (0.01, 2, 3)}
