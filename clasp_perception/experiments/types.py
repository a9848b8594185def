"""The sweep's records (its jobs, its results.csv rows) and the report's data: per-observation statistics of the
sweep's results, their summaries over seeds and the verdicts of the checks. Chamfer distances in cm."""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields

import numpy as np

from clasp_perception import checks
from clasp_perception.errors import ClaspError


@dataclass(frozen=True)
class ResultRow:
    """One row of a sweep's results.csv: a particle of one job at one observation. prior:
    "PLUGIN:CHECKPOINT"; event: "vision", "free" or "contact"; chamfer_m: m (inf for an empty
    shape); likelihood: the observation's kernel likelihood of the ground truth (1/m, inf when a
    particle is exact)."""

    scene: str
    seed: int
    method: str
    prior: str
    observation: int
    event: str
    particle: int
    accepted: bool
    chamfer_m: float
    likelihood: float

    def csv_cells(self) -> list:
        """The row as results.csv writes it (accepted 0/1; chamfer 6 decimals, likelihood 6 significant
        digits, "inf" for either)."""
        chamfer = "inf" if math.isinf(self.chamfer_m) else f"{self.chamfer_m:.6f}"
        likelihood = "inf" if math.isinf(self.likelihood) else f"{self.likelihood:.6g}"
        return [self.scene, self.seed, self.method, self.prior, self.observation, self.event, self.particle,
                int(self.accepted), chamfer, likelihood]  # fmt: skip


RESULT_COLUMNS = tuple(f.name for f in fields(ResultRow))
"""results.csv's header: ResultRow's fields."""

JOB_STATUSES = ("done", "failed")

LEGACY_JOB_SETTINGS = {
    "contact_term": "paper",
    "keep_weight": 0.0,
    "max_steps": 100,
    "torque_tolerance": None,
    "aim": 0.0,
}
"""Job settings that records written before they existed ran with."""


@dataclass(frozen=True)
class JobRecord:
    """One job of a sweep, as jobs/<job>.json (and jobs.json) hold it: the job (scene, seed, method label), the
    settings it ran with (EvalSettings.job_settings), status: "done" or "failed"; error: text (None when done);
    seconds: the job's wall time (s; None when its worker died). A done job's update_seconds (s, one per update)
    and notes (text); a failed job's traceback (an error not a ClaspError). The file leaves out those three where
    None."""

    scene: str
    seed: int
    method: str
    prior: str
    checkpoint: str
    particles: int
    bf16: bool
    prior_term: str
    contact_term: str
    keep_weight: float
    max_steps: int
    torque_tolerance: float | None
    aim: float
    device: str
    status: str
    error: str | None
    seconds: float | None
    update_seconds: list[float] | None = None
    notes: list[str] | None = None
    traceback: str | None = None

    def __post_init__(self):
        def expect(name: str, ok: bool, kind: str) -> None:
            if not ok:
                raise ClaspError(f"job {name} must be {kind}, got {getattr(self, name)!r}")

        expect("status", self.status in JOB_STATUSES, " or ".join(map(repr, JOB_STATUSES)))
        for name in ("scene", "method", "prior", "checkpoint", "prior_term", "contact_term", "device"):
            expect(name, isinstance(getattr(self, name), str), "text")
        checks.seed(self.seed, "job seed")
        checks.count(self.particles, "job particles")
        checks.non_negative(self.keep_weight, "job keep_weight")
        checks.count(self.max_steps, "job max_steps")
        checks.non_negative(self.aim, "job aim")
        if self.torque_tolerance is not None:
            checks.non_negative(self.torque_tolerance, "job torque_tolerance")
        expect("bf16", isinstance(self.bf16, bool), "true or false")
        kind = "text" if self.status == "failed" else "null"
        expect("error", isinstance(self.error, str) == (self.status == "failed"), f"{kind} for a {self.status} job")
        if self.seconds is not None:
            checks.non_negative(self.seconds, "job seconds")
        expect("update_seconds", self.update_seconds is None or isinstance(self.update_seconds, list), "a list")
        for seconds in self.update_seconds or []:
            checks.non_negative(seconds, "job update_seconds")
        texts = self.notes is None or isinstance(self.notes, list) and all(isinstance(n, str) for n in self.notes)
        expect("notes", texts, "a list of text")
        expect("traceback", self.traceback is None or isinstance(self.traceback, str), "text")

    @classmethod
    def from_dict(cls, data) -> JobRecord:
        """The record of a job file's JSON; LEGACY_JOB_SETTINGS fill the settings older records lack."""
        if not isinstance(data, dict):
            raise ClaspError(f"a job record must be a JSON object, got {data!r}")
        data = {**LEGACY_JOB_SETTINGS, **data}
        missing = [f.name for f in fields(cls) if f.default is MISSING and f.name not in data]
        if missing:
            raise ClaspError(f"job record lacks {', '.join(missing)}")
        unknown = sorted(data.keys() - {f.name for f in fields(cls)})
        if unknown:
            raise ClaspError(f"job record has unknown keys {', '.join(unknown)}")
        return cls(**data)

    def to_dict(self) -> dict:
        """The record as its job file's JSON: every field, less the optional ones that are None."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.default is MISSING or getattr(self, f.name) is not None
        }


@dataclass
class Observation:
    """One (scene, method, seed, observation): its event, the likelihood of the ground truth (1/m), the number of
    particles and the Chamfer distances of the accepted ones (cm)."""

    event: str
    likelihood: float
    particles: int = 0
    chamfers_cm: list[float] = field(default_factory=list)

    @property
    def mean_cm(self) -> float | None:
        return float(np.mean(self.chamfers_cm)) if self.chamfers_cm else None


Track = dict[int, Observation]  # observation index -> its statistics, for one (scene, method, seed)


@dataclass(frozen=True)
class Spread:
    """Per-seed mean Chamfer distances (cm) over seeds: mean and population std over the seeds with a valid
    (accepted) particle, None when no seed has one; ``empty`` of the ``seeds`` seeds had none."""

    mean: float | None
    std: float | None
    empty: int
    seeds: int

    @classmethod
    def of(cls, values: list[float | None]) -> Spread:
        valid = [v for v in values if v is not None]
        if not valid:
            return cls(None, None, len(values), len(values))
        mean = float(np.mean(valid))
        std = float(np.std(valid)) if math.isfinite(mean) else math.nan
        return cls(mean, std, len(values) - len(valid), len(values))


@dataclass(frozen=True)
class MethodSummary:
    """One method on one scene. first: observation 0; last: each seed's last observation (cm).
    accepted_last: seed -> (accepted, particles) at its last observation; first_empty: seed -> first observation
    with no accepted particle (None: never)."""

    first: Spread
    last: Spread
    accepted_last: dict[int, tuple[int, int]]
    first_empty: dict[int, int | None]


@dataclass(frozen=True)
class Verdicts:
    """One scene's checks at the last observation (statistics.TIE_RULE, FALL_RULE); checks.json holds them as
    ``dataclasses.asdict``. winner: the ranked method with the lowest mean (None: none ranked), its and CLASP's
    mean and std over seeds (cm; CLASP's None when it is not ranked); best_or_tied: None when CLASP was not run;
    falls_after_contacts: None when the scene has no contact checks or CLASP made no contact; contacts, falls and
    the exceptions (text) of that check."""

    winner: str | None
    winner_mean_cm: float | None
    winner_std_cm: float | None
    clasp_mean_cm: float | None
    clasp_std_cm: float | None
    best_or_tied: bool | None
    falls_after_contacts: bool | None
    contacts: int
    falls: int
    exceptions: list[str]


@dataclass(frozen=True)
class SceneSummary:
    """One scene: its prior, seeds, most common event per observation, methods, whether its contact checks apply
    (its SceneSpec) and the verdicts."""

    prior: str
    seeds: list[int]
    events: dict[int, str]
    methods: dict[str, MethodSummary]
    contact_checks: bool
    verdicts: Verdicts
