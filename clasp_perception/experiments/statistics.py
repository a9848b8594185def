"""The report's numbers: the sweep's results.csv, jobs.json and eval.json read, summarized per scene and method
over seeds, and the checks (paper 5.4).

Chamfer distances are read in metres and reported in cm. Statistics over seeds: each seed's mean over its
accepted particles, then the mean and population standard deviation of those per-seed means.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

from clasp_perception.clasp.methods import METHODS
from clasp_perception.errors import ClaspError
from clasp_perception.experiments.types import (
    RESULT_COLUMNS,
    MethodSummary,
    Observation,
    SceneSummary,
    Spread,
    Track,
    Verdicts,
)
from clasp_perception.simulation.scenes import SCENES

HEADER = ",".join(RESULT_COLUMNS)
EVENTS = ("vision", "free", "contact")
CLASP = "clasp"
TIE_RULE = (
    "CLASP is tied with the best method when its mean over seeds ≤ the best mean + the larger of the two methods' "
    "standard deviations over seeds. Only methods with a valid particle in every seed at the last observation are "
    "ranked."
)
# the scenes whose SceneSpec has contact_checks are the box scenes, as the text says
FALL_RULE = (
    "CLASP falls after each contact when, for every seed and every observation whose measurement was a contact, "
    "the seed's mean Chamfer distance there is strictly lower than at the observation before (box scenes: names "
    "ending in _box)."
)


# -- inputs ------------------------------------------------------------------------------------------------------
@dataclass
class SweepData:
    """A sweep's outputs as read: the tracks, the prior names on each scene's rows, eval.json and jobs.json."""

    tracks: dict[tuple[str, str, int], Track]  # (scene, method, seed) -> track
    priors: dict[str, Counter]  # scene -> prior names on its rows
    settings: dict
    jobs: list[dict]

    def scenes(self) -> list[str]:
        return ordered((s for s, _, _ in self.tracks), self.settings.get("scenes") or [])

    def methods(self, scene: str | None = None) -> list[str]:
        found = [m for s, m, _ in self.tracks if scene in (None, s)]
        return ordered(found, self.settings.get("methods") or list(METHODS))

    def seeds(self, scene: str, method: str) -> dict[int, Track]:
        """seed -> track of ``method`` on ``scene``, seeds ascending."""
        return {
            seed: t
            for (s, m, seed), t in sorted(self.tracks.items(), key=lambda kv: kv[0][2])
            if (s, m) == (scene, method)
        }


def ordered(found, preferred) -> list[str]:
    """The distinct values of ``found`` in the order of ``preferred``, any others after in order found."""
    rank = {v: i for i, v in enumerate(preferred)}
    return sorted(dict.fromkeys(found), key=lambda v: rank.get(v, len(rank)))


def parse_cell(row: dict, column: str, kind, path: Path, line: int):
    """row[column] converted by ``kind``; ClaspError naming the file, line and column if it fails."""
    try:
        return kind(row[column])
    except (TypeError, ValueError):
        raise ClaspError(f"column {column}: bad value {row[column]!r}", path, line) from None


def _read_results(path: Path) -> tuple[dict[tuple[str, str, int], Track], dict[str, Counter]]:
    if not path.is_file():
        raise ClaspError("missing results file", path)
    tracks: dict[tuple[str, str, int], Track] = {}
    priors: dict[str, Counter] = {}
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in RESULT_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ClaspError(f"missing column(s) {', '.join(missing)}; expected {HEADER}", path)
            for row in reader:
                line = reader.line_num
                seed, obs = parse_cell(row, "seed", int, path, line), parse_cell(row, "observation", int, path, line)
                parse_cell(row, "particle", int, path, line)
                accepted = parse_cell(row, "accepted", int, path, line)
                chamfer_m = parse_cell(row, "chamfer_m", float, path, line)
                likelihood = parse_cell(row, "likelihood", float, path, line)
                if accepted not in (0, 1) or obs < 0 or row["event"] not in EVENTS:
                    raise ClaspError(
                        "accepted must be 0/1, observation ≥ 0, event one of " + "/".join(EVENTS), path, line
                    )
                track = tracks.setdefault((row["scene"], row["method"], seed), {})
                o = track.setdefault(obs, Observation(row["event"], likelihood))
                o.particles += 1
                if accepted:
                    o.chamfers_cm.append(100.0 * chamfer_m)
                priors.setdefault(row["scene"], Counter())[row["prior"]] += 1
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ClaspError(f"cannot read results ({exc})", path) from None
    return tracks, priors


def read_json(path: Path, default, kind: type):
    """The JSON of ``path`` if it is a ``kind``, ``default`` if the file is missing; ClaspError
    naming the file otherwise."""
    if not path.is_file():
        return default
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ClaspError(f"not valid JSON ({exc})", path) from None
    if not isinstance(value, kind):
        raise ClaspError(f"expected a JSON {'object' if kind is dict else 'list'}", path)
    return value


def _read_jobs(path: Path) -> list[dict]:
    jobs = read_json(path, [], list)
    try:
        for job in jobs:
            job["update_seconds"] = [float(s) for s in job.get("update_seconds") or []]
            job["seconds"] = None if job.get("seconds") is None else float(job["seconds"])
    except (AttributeError, TypeError, ValueError):
        raise ClaspError("each job must be an object whose seconds and update_seconds are numbers", path) from None
    return jobs


def load(out_dir: Path) -> SweepData:
    """The sweep's outputs in ``out_dir`` (ClaspError naming the file when one is bad)."""
    out_dir = Path(out_dir)
    tracks, priors = _read_results(out_dir / "results.csv")
    return SweepData(tracks, priors, read_json(out_dir / "eval.json", {}, dict), _read_jobs(out_dir / "jobs.json"))


# -- numbers -----------------------------------------------------------------------------------------------------
def _method_summary(seeds: dict[int, Track]) -> MethodSummary:
    firsts = [t[min(t)] for t in seeds.values()]
    lasts = [t[max(t)] for t in seeds.values()]
    return MethodSummary(
        first=Spread.of([o.mean_cm for o in firsts]),
        last=Spread.of([o.mean_cm for o in lasts]),
        accepted_last={seed: (len(o.chamfers_cm), o.particles) for seed, o in zip(seeds, lasts)},
        first_empty={seed: next((i for i in sorted(t) if not t[i].chamfers_cm), None) for seed, t in seeds.items()},
    )


def cm_text(x: float) -> str:
    return f"{x:.2f}"


def _falls(seeds: dict[int, Track]) -> tuple[int, int, list[str]]:
    """(contacts, falls, exceptions) of one method's tracks: contacts whose per-seed mean fell strictly."""
    contacts, falls, exceptions = 0, 0, []
    for seed, track in seeds.items():
        for i, o in sorted(track.items()):
            if o.event != "contact" or i - 1 not in track:
                continue
            contacts += 1
            before, after = track[i - 1].mean_cm, o.mean_cm
            if before is not None and after is not None and after < before:
                falls += 1
            elif after is None:
                exceptions.append(f"seed {seed}, observation {i}: no valid particle")
            elif before is None:
                exceptions.append(f"seed {seed}, observation {i}: no valid particle at observation {i - 1}")
            else:
                exceptions.append(f"seed {seed}, observation {i}: {cm_text(before)} → {cm_text(after)} cm")
    return contacts, falls, exceptions


def _verdicts(methods: dict[str, MethodSummary], clasp_seeds: dict[int, Track], contact_checks: bool) -> Verdicts:
    """The scene's checks (TIE_RULE; FALL_RULE where ``contact_checks``) from its methods and CLASP's tracks."""
    ranked = {m: s.last for m, s in methods.items() if s.last.empty == 0}
    winner = min(ranked, key=lambda m: ranked[m].mean, default=None)
    best = ranked[winner] if winner else None
    clasp = ranked.get(CLASP)
    best_or_tied = falls_after_contacts = None
    contacts, falls, exceptions = 0, 0, []
    if CLASP in methods:
        best_or_tied = bool(clasp and math.isfinite(clasp.mean) and clasp.mean <= best.mean + max(clasp.std, best.std))
        if contact_checks:
            contacts, falls, exceptions = _falls(clasp_seeds)
            falls_after_contacts = falls == contacts if contacts else None
    return Verdicts(
        winner=winner,
        winner_mean_cm=best.mean if best else None,
        winner_std_cm=best.std if best else None,
        clasp_mean_cm=clasp.mean if clasp else None,
        clasp_std_cm=clasp.std if clasp else None,
        best_or_tied=best_or_tied,
        falls_after_contacts=falls_after_contacts,
        contacts=contacts,
        falls=falls,
        exceptions=exceptions,
    )


def _scene_summary(data: SweepData, scene: str) -> SceneSummary:
    events = Counter((i, o.event) for (s, _, _), t in data.tracks.items() if s == scene for i, o in t.items())
    common: dict[int, str] = {}
    for (i, event), _ in events.most_common():
        common.setdefault(i, event)
    methods = {m: _method_summary(data.seeds(scene, m)) for m in data.methods(scene)}
    contact_checks = scene in SCENES and SCENES[scene].contact_checks
    return SceneSummary(
        prior=data.priors[scene].most_common(1)[0][0],
        seeds=sorted({seed for s, _, seed in data.tracks if s == scene}),
        events=dict(sorted(common.items())),
        methods=methods,
        contact_checks=contact_checks,
        verdicts=_verdicts(methods, data.seeds(scene, CLASP), contact_checks),
    )


def summaries(data: SweepData) -> dict[str, SceneSummary]:
    """scene -> its summary, scenes in eval.json's order."""
    return {scene: _scene_summary(data, scene) for scene in data.scenes()}


def summarize(out_dir: Path) -> dict[str, SceneSummary]:
    """scene -> its summary, from ``out_dir``/results.csv (ClaspError naming the file when it is bad)."""
    return summaries(load(out_dir))


def checks_json(by_scene: dict[str, SceneSummary]) -> dict[str, dict]:
    """scene -> its verdicts as checks.json holds them (``dataclasses.asdict`` of :class:`Verdicts`)."""
    return {scene: asdict(s.verdicts) for scene, s in by_scene.items()}


def checks(out_dir: Path) -> dict[str, dict]:
    """scene -> verdicts at the last observation from ``out_dir``'s results, JSON-able as in checks.json."""
    return checks_json(summarize(out_dir))
