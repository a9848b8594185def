"""The report stage of ``clasp eval``: figures, report.md, report.html and checks.json from the sweep's
results.csv, jobs.json and eval.json (paper 5.4, A.3 boxplots, A.4 likelihoods).

Chamfer distances are read in metres and reported in cm. Statistics over seeds: each seed's mean over its
accepted particles, then the mean and population standard deviation of those per-seed means.
"""

from __future__ import annotations

import csv
import html
import json
import math
import re
import statistics
import zlib
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from clasp_perception.clasp.methods import METHODS
from clasp_perception.errors import ClaspError
from clasp_perception.experiments.sweep import RESULT_COLUMNS as COLUMNS
from clasp_perception.experiments.sweep import split_method
from clasp_perception.io.atomic import atomic_file, write_json

HEADER = ",".join(COLUMNS)
EVENTS = ("vision", "free", "contact")
CLASP = "clasp"
REJECTION = "rejection"
DPI = 110
TIE_RULE = (
    "CLASP is tied with the best method when its mean over seeds ≤ the best mean + the larger of the two methods' "
    "standard deviations over seeds. Only methods with a valid particle in every seed at the last observation are "
    "ranked."
)
FALL_RULE = (
    "CLASP falls after each contact when, for every seed and every observation whose measurement was a contact, "
    "the seed's mean Chamfer distance there is strictly lower than at the observation before (box scenes: names "
    "ending in _box)."
)


# -- inputs ------------------------------------------------------------------------------------------------------
@dataclass
class _Observation:
    """One (scene, method, seed, observation): its event, the likelihood of the ground truth (1/m), the number of
    particles and the Chamfer distances of the accepted ones (cm)."""

    event: str
    likelihood: float
    particles: int = 0
    chamfers_cm: list[float] = field(default_factory=list)

    @property
    def mean_cm(self) -> float | None:
        return float(np.mean(self.chamfers_cm)) if self.chamfers_cm else None


Track = dict[int, _Observation]  # observation index -> its statistics, for one (scene, method, seed)


@dataclass
class _Data:
    tracks: dict[tuple[str, str, int], Track]  # (scene, method, seed) -> track
    priors: dict[str, Counter]  # scene -> prior names on its rows
    settings: dict
    jobs: list[dict]

    def scenes(self) -> list[str]:
        return _ordered((s for s, _, _ in self.tracks), self.settings.get("scenes") or [])

    def methods(self, scene: str | None = None) -> list[str]:
        found = [m for s, m, _ in self.tracks if scene in (None, s)]
        return _ordered(found, self.settings.get("methods") or list(METHODS))

    def seeds(self, scene: str, method: str) -> dict[int, Track]:
        """seed -> track of ``method`` on ``scene``, seeds ascending."""
        return {
            seed: t
            for (s, m, seed), t in sorted(self.tracks.items(), key=lambda kv: kv[0][2])
            if (s, m) == (scene, method)
        }


def _ordered(found, preferred) -> list[str]:
    """The distinct values of ``found`` in the order of ``preferred``, any others after in order found."""
    rank = {v: i for i, v in enumerate(preferred)}
    return sorted(dict.fromkeys(found), key=lambda v: rank.get(v, len(rank)))


def _parse(row: dict, column: str, kind, path: Path, line: int):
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
            missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ClaspError(f"missing column(s) {', '.join(missing)}; expected {HEADER}", path)
            for row in reader:
                line = reader.line_num
                seed, obs = _parse(row, "seed", int, path, line), _parse(row, "observation", int, path, line)
                _parse(row, "particle", int, path, line)
                accepted = _parse(row, "accepted", int, path, line)
                chamfer_m = _parse(row, "chamfer_m", float, path, line)
                likelihood = _parse(row, "likelihood", float, path, line)
                if accepted not in (0, 1) or obs < 0 or row["event"] not in EVENTS:
                    raise ClaspError(
                        "accepted must be 0/1, observation ≥ 0, event one of " + "/".join(EVENTS), path, line
                    )
                track = tracks.setdefault((row["scene"], row["method"], seed), {})
                o = track.setdefault(obs, _Observation(row["event"], likelihood))
                o.particles += 1
                if accepted:
                    o.chamfers_cm.append(100.0 * chamfer_m)
                priors.setdefault(row["scene"], Counter())[row["prior"]] += 1
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ClaspError(f"cannot read results ({exc})", path) from None
    return tracks, priors


def _read_json(path: Path, default, kind: type):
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
    jobs = _read_json(path, [], list)
    try:
        for job in jobs:
            job["update_seconds"] = [float(s) for s in job.get("update_seconds") or []]
            job["seconds"] = None if job.get("seconds") is None else float(job["seconds"])
    except (AttributeError, TypeError, ValueError):
        raise ClaspError("each job must be an object whose seconds and update_seconds are numbers", path) from None
    return jobs


def _load(out_dir: Path) -> _Data:
    out_dir = Path(out_dir)
    tracks, priors = _read_results(out_dir / "results.csv")
    return _Data(tracks, priors, _read_json(out_dir / "eval.json", {}, dict), _read_jobs(out_dir / "jobs.json"))


# -- numbers -----------------------------------------------------------------------------------------------------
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
class SceneSummary:
    """One scene: its prior, seeds, most common event per observation, methods, and the verdicts (see checks)."""

    prior: str
    seeds: list[int]
    events: dict[int, str]
    methods: dict[str, MethodSummary]
    check: dict


def _method_summary(seeds: dict[int, Track]) -> MethodSummary:
    firsts = [t[min(t)] for t in seeds.values()]
    lasts = [t[max(t)] for t in seeds.values()]
    return MethodSummary(
        first=Spread.of([o.mean_cm for o in firsts]),
        last=Spread.of([o.mean_cm for o in lasts]),
        accepted_last={seed: (len(o.chamfers_cm), o.particles) for seed, o in zip(seeds, lasts)},
        first_empty={seed: next((i for i in sorted(t) if not t[i].chamfers_cm), None) for seed, t in seeds.items()},
    )


def _cm(x: float) -> str:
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
                exceptions.append(f"seed {seed}, observation {i}: {_cm(before)} → {_cm(after)} cm")
    return contacts, falls, exceptions


def _check(scene: str, methods: dict[str, MethodSummary], clasp_seeds: dict[int, Track]) -> dict:
    ranked = {m: s.last for m, s in methods.items() if s.last.empty == 0}
    winner = min(ranked, key=lambda m: ranked[m].mean, default=None)
    best = ranked[winner] if winner else None
    clasp = ranked.get(CLASP)
    out = {
        "winner": winner,
        "winner_mean_cm": best.mean if best else None,
        "winner_std_cm": best.std if best else None,
        "clasp_mean_cm": clasp.mean if clasp else None,
        "clasp_std_cm": clasp.std if clasp else None,
        "best_or_tied": None,
        "falls_after_contacts": None,
        "contacts": 0,
        "falls": 0,
        "exceptions": [],
    }
    if CLASP not in methods:
        return out
    out["best_or_tied"] = bool(
        clasp and math.isfinite(clasp.mean) and clasp.mean <= best.mean + max(clasp.std, best.std)
    )
    if scene.endswith("_box"):
        contacts, falls, exceptions = _falls(clasp_seeds)
        out.update(contacts=contacts, falls=falls, exceptions=exceptions)
        out["falls_after_contacts"] = falls == contacts if contacts else None
    return out


def _scene_summary(data: _Data, scene: str) -> SceneSummary:
    events = Counter((i, o.event) for (s, _, _), t in data.tracks.items() if s == scene for i, o in t.items())
    common: dict[int, str] = {}
    for (i, event), _ in events.most_common():
        common.setdefault(i, event)
    methods = {m: _method_summary(data.seeds(scene, m)) for m in data.methods(scene)}
    return SceneSummary(
        prior=data.priors[scene].most_common(1)[0][0],
        seeds=sorted({seed for s, _, seed in data.tracks if s == scene}),
        events=dict(sorted(common.items())),
        methods=methods,
        check=_check(scene, methods, data.seeds(scene, CLASP)),
    )


def _summaries(data: _Data) -> dict[str, SceneSummary]:
    return {scene: _scene_summary(data, scene) for scene in data.scenes()}


def summarize(out_dir: Path) -> dict[str, SceneSummary]:
    """scene -> its summary, from ``out_dir``/results.csv (ClaspError naming the file when it is bad)."""
    return _summaries(_load(out_dir))


def checks(out_dir: Path) -> dict[str, dict]:
    """scene -> verdicts at the last observation, JSON-able: best_or_tied (bool; None when CLASP was not run),
    falls_after_contacts (bool; None when not a box scene or no contact), winner (method or None), winner_mean_cm,
    winner_std_cm, clasp_mean_cm, clasp_std_cm (cm), contacts, falls (counts) and exceptions (text)."""
    return {scene: s.check for scene, s in summarize(out_dir).items()}


# -- figures -----------------------------------------------------------------------------------------------------
def _label(method: str) -> str:
    """The method's name, with † if it is privileged (a "method:variant" label as its method)."""
    return method + "†" if getattr(METHODS.get(split_method(method)[0]), "privileged", False) else method


def _colour(method: str):
    """The same colour for a method in every figure: its place in the registry, a lighter shade of
    its method's colour for a "method:variant" label, and a hash of the name for others."""
    names = list(METHODS)
    method_name, variant = split_method(method)
    if method_name not in names:
        return colormaps["Dark2"].colors[zlib.crc32(method.encode()) % 8]
    i = names.index(method_name)
    return colormaps["tab10"].colors[i % 10] if variant is None else colormaps["tab20"].colors[(2 * i + 1) % 20]


def _file_stem(scene: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", scene)


def _title(scene: str, s: SceneSummary, data: _Data, what: str) -> str:
    particles = max((o.particles for (sc, _, _), t in data.tracks.items() if sc == scene for o in t.values()))
    seeds = ", ".join(map(str, s.seeds))
    return f"{scene}: {what} (prior {s.prior}, {particles} particles, seeds {seeds})"


def _observation_axis(ax, s: SceneSummary, positions: list[float]) -> None:
    ax.set_xticks(positions, [f"{i}\n{event}" for i, event in s.events.items()])
    ax.set_xlabel("observation")


def _save(fig: Figure, path: Path) -> None:
    with atomic_file(path, "wb") as f:
        fig.savefig(f, format="png", dpi=DPI, bbox_inches="tight")


def _chamfer_figure(data: _Data, scene: str, s: SceneSummary, path: Path) -> None:
    """Boxplots of the accepted particles' Chamfer distances (cm) pooled over seeds, per observation and method."""
    methods, observations = list(s.methods), list(s.events)
    group = len(methods) + 1  # slots per observation, one left as a gap
    fig = Figure(figsize=(min(24.0, max(6.0, 0.3 * len(observations) * group + 2)), 4.8))
    ax = fig.add_subplot()
    for slot, method in enumerate(methods):
        colour = _colour(method)
        seeds = data.seeds(scene, method)
        boxes, positions = [], []
        for g, i in enumerate(observations):
            x = g * group + slot
            here = [t[i] for t in seeds.values() if i in t]
            values = [c for o in here for c in o.chamfers_cm]
            finite = [c for c in values if math.isfinite(c)]
            if finite:
                boxes.append(finite)
                positions.append(x)
            empty = sum(not o.chamfers_cm for o in here)
            notes = []
            if empty:
                ax.plot(x, 0, "x", color="red", markersize=7, markeredgewidth=2, clip_on=False, zorder=5)
                notes.append("none" if empty == len(here) else f"none in {empty}/{len(here)} seeds")
            if len(finite) < len(values):
                notes.append(f"{len(values) - len(finite)} inf")
            if notes:
                style = {"rotation": 90, "ha": "center", "va": "bottom", "fontsize": 7, "color": "red"}
                ax.annotate(", ".join(notes), (x, 0), xytext=(0, 7), textcoords="offset points", **style)
        if boxes:
            parts = ax.boxplot(
                boxes,
                positions=positions,
                widths=0.8,
                patch_artist=True,
                showmeans=True,
                manage_ticks=False,
                meanprops={"marker": "D", "markerfacecolor": "white", "markeredgecolor": "black", "markersize": 5},
                medianprops={"color": "black"},
                flierprops={"marker": ".", "markersize": 3, "markeredgecolor": colour},
            )
            for box, median in zip(parts["boxes"], parts["medians"]):
                box.set_facecolor(colour)
                if box.get_path().get_extents().height == 0:  # all values equal: show the line in colour
                    median.set(color=colour, linewidth=3)
    _observation_axis(ax, s, [g * group + (len(methods) - 1) / 2 for g in range(len(observations))])
    ax.set_xlim(-1, len(observations) * group - 1)
    ax.set_ylim(bottom=0)
    ax.set_ylabel("Chamfer distance (cm)")
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(_title(scene, s, data, "Chamfer distance of accepted particles"), fontsize=10)
    handles = [Patch(facecolor=_colour(m), edgecolor="black", label=_label(m)) for m in methods]
    handles += [
        Line2D([], [], ls="", marker="D", markerfacecolor="white", markeredgecolor="black", label="mean"),
        Line2D([], [], ls="", marker="x", color="red", markeredgewidth=2, label="no valid particle"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8)
    _save(fig, path)


def _likelihood_figure(data: _Data, scene: str, s: SceneSummary, path: Path) -> None:
    """Likelihood of the ground truth (1/m, A.4) per observation and method: mean over seeds, min–max band."""
    observations = list(s.events)
    series = {}
    for method in s.methods:
        seeds = data.seeds(scene, method).values()
        values = [[t[i].likelihood for t in seeds if i in t] for i in observations]
        series[method] = np.array([[np.mean(v), min(v), max(v)] if v else [np.nan] * 3 for v in values])
    positive = [v for a in series.values() for v in a.ravel() if v > 0 and math.isfinite(v)]
    floor = min(positive) / 10 if positive else 1.0  # where a likelihood of 0 is drawn, at the bottom
    fig = Figure(figsize=(min(16.0, max(6.0, 0.6 * len(observations) + 3)), 4.2))
    ax = fig.add_subplot()
    for method, a in series.items():
        colour = _colour(method)
        mean, low, high = (np.where(a[:, k] == 0, floor, a[:, k]) for k in range(3))  # NaN: no such observation
        ax.fill_between(observations, low, high, color=colour, alpha=0.15, linewidth=0)
        ax.plot(observations, mean, marker="o", markersize=4, color=colour, label=_label(method))
        zero = a[:, 0] == 0
        ax.plot(np.array(observations)[zero], mean[zero], ls="", marker="v", markersize=8, color=colour, mec="black")
    ax.set_yscale("log")
    ax.set_ylim(bottom=floor / 1.5)
    _observation_axis(ax, s, observations)
    ax.set_ylabel("likelihood of the ground truth (1/m)")
    ax.grid(alpha=0.3)
    ax.set_title(_title(scene, s, data, "likelihood of the ground truth"), fontsize=10)
    handles, _ = ax.get_legend_handles_labels()
    handles += [Line2D([], [], ls="", marker="v", color="grey", markeredgecolor="black", label="0 = no valid particle")]
    handles += [Patch(color="grey", alpha=0.15, label="min–max over seeds")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8)
    _save(fig, path)


# -- report blocks, rendered to Markdown and HTML ----------------------------------------------------------------
@dataclass
class _Heading:
    text: str
    level: int = 2


@dataclass
class _Paragraph:
    text: str


@dataclass
class _Code:
    text: str


@dataclass
class _Table:
    header: list[str]
    rows: list[list[str]]


@dataclass
class _Figure:
    path: str  # relative to the report
    caption: str


@dataclass
class _Bullets:
    items: list[str]


def _markdown(blocks: list) -> str:
    def cell(text: str) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    out = []
    for b in blocks:
        if isinstance(b, _Heading):
            out.append("#" * b.level + " " + b.text)
        elif isinstance(b, _Paragraph):
            out.append(b.text)
        elif isinstance(b, _Code):
            fence = "`" * max(3, 1 + max((len(r) for r in re.findall("`+", b.text)), default=0))
            out.append(f"{fence}\n{b.text}\n{fence}")
        elif isinstance(b, _Table):
            lines = [b.header, ["---"] * len(b.header), *b.rows]
            out.append("\n".join("| " + " | ".join(cell(c) for c in row) + " |" for row in lines))
        elif isinstance(b, _Figure):
            out.append(f"![{cell(b.caption)}]({b.path})")
        elif isinstance(b, _Bullets):
            out.append("\n".join("- " + item for item in b.items))
    return "\n\n".join(out) + "\n"


def _html(blocks: list, title: str) -> str:
    e = html.escape

    def row(cells, tag: str) -> str:
        return "<tr>" + "".join(f"<{tag}>{e(str(c))}</{tag}>" for c in cells) + "</tr>"

    body = []
    for b in blocks:
        if isinstance(b, _Heading):
            body.append(f"<h{b.level}>{e(b.text)}</h{b.level}>")
        elif isinstance(b, _Paragraph):
            body.append(f"<p>{e(b.text)}</p>")
        elif isinstance(b, _Code):
            body.append(f"<pre><code>{e(b.text)}</code></pre>")
        elif isinstance(b, _Table):
            rows = "\n".join(row(r, "td") for r in b.rows)
            body.append(f"<table>\n<thead>{row(b.header, 'th')}</thead>\n<tbody>\n{rows}\n</tbody>\n</table>")
        elif isinstance(b, _Figure):
            body.append(
                f'<figure><img src="{e(b.path)}" alt="{e(b.caption)}"><figcaption>{e(b.caption)}</figcaption></figure>'
            )
        elif isinstance(b, _Bullets):
            body.append("<ul>\n" + "\n".join(f"<li>{e(item)}</li>" for item in b.items) + "\n</ul>")
    style = (
        "body{font-family:sans-serif;max-width:80em;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #bbb;padding:0.2em 0.6em;text-align:left}"
        "th{background:#eee}pre{background:#f4f4f4;padding:0.6em;overflow-x:auto}img{max-width:100%}"
    )
    return (
        f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n<title>{e(title)}</title>\n'
        f"<style>{style}</style>\n</head>\n<body>\n" + "\n".join(body) + "\n</body>\n</html>\n"
    )


# -- report content ----------------------------------------------------------------------------------------------
def _text(value) -> str:
    """A setting as text: n/a when missing, lists comma-separated, mappings as key: value pairs."""
    if value is None or value == "" or value == [] or value == {}:
        return "n/a"
    if isinstance(value, dict):
        return "; ".join(f"{k}: {v}" for k, v in value.items())
    if isinstance(value, list):
        return ", ".join(map(str, value))
    return str(value)


def _wall_time(settings: dict) -> str:
    started, finished = settings.get("started"), settings.get("finished")
    text = f"{_text(started)} → {_text(finished)}"
    try:
        seconds = (datetime.fromisoformat(finished) - datetime.fromisoformat(started)).total_seconds()
    except (TypeError, ValueError):
        return text
    return f"{text} ({seconds / 60:.1f} min)"


def _settings_blocks(settings: dict) -> list:
    keys = [
        "scenes",
        "methods",
        "seeds",
        "particles",
        "bf16",
        "prior_term",
        "contact_term",
        "checkpoints",
        "workers",
        "machine",
        "version",
    ]
    rows = [[key.replace("_", " "), _text(settings.get(key))] for key in keys]
    rows.append(["wall time", _wall_time(settings)])
    return [
        _Heading("Settings"),
        _Table(["setting", "value"], rows),
        _Paragraph(
            "Chamfer distances are metric, in cm: the mean distance from each voxel centre of the estimate to the "
            "nearest voxel centre of the ground truth plus the mean the other way. The original code reported "
            "pooled units (max-pooled by 3): about a third of these metric values."
        ),
    ]


def _spread_text(s: Spread) -> str:
    if s.mean is None:
        return f"none ({s.empty}/{s.seeds} seeds)"
    text = f"{_cm(s.mean)} ± {_cm(s.std)}" if math.isfinite(s.mean) else "inf"
    return text + (f"; none ({s.empty}/{s.seeds} seeds)" if s.empty else "")


def _table_blocks(summaries: dict[str, SceneSummary]) -> list:
    chamfer = [
        [scene, _label(m), _spread_text(ms.first), _spread_text(ms.last)]
        for scene, s in summaries.items()
        for m, ms in s.methods.items()
    ]
    accepted = [
        [
            scene,
            _label(m),
            ", ".join(f"{accepted}/{particles}" for accepted, particles in ms.accepted_last.values()),
            ", ".join(map(str, ms.accepted_last)),
        ]
        for scene, s in summaries.items()
        for m, ms in s.methods.items()
    ]
    privileged = any(_label(m) != m for s in summaries.values() for m in s.methods)
    return [
        _Heading("Mean Chamfer distance (cm), first → last observation"),
        _Paragraph(
            "First: observation 0 (vision only); last: each seed's last observation. Each cell: the mean over seeds "
            "of the seed's mean Chamfer distance of its accepted particles ± the (population) standard deviation "
            "over seeds. Seeds with no valid (accepted) particle are left out of the mean and counted as "
            '"none (k/n seeds)".'
        ),
        _Table(["scene", "method", "first (cm)", "last (cm)"], chamfer),
        *([_Paragraph("† uses the true contact voxels (privileged, paper A.3).")] if privileged else []),
        _Heading("Accepted particles at the last observation"),
        _Table(["scene", "method", "accepted / particles", "seeds"], accepted),
    ]


def _timing_blocks(data: _Data) -> list:
    found = [m for _, m, _ in data.tracks] + [j["method"] for j in data.jobs if j.get("method") is not None]
    methods = _ordered(found, data.methods())
    rows = []
    for m in methods:
        jobs = [j for j in data.jobs if j.get("method") == m]
        updates = [s for j in jobs for s in j["update_seconds"]]
        totals = [j["seconds"] for j in jobs if j.get("status") == "done" and j["seconds"] is not None]
        rows.append(
            [
                _label(m),
                f"{statistics.median(updates):.2f}" if updates else "n/a",
                f"{max(updates):.2f}" if updates else "n/a",
                f"{statistics.median(totals):.1f}" if totals else "n/a",
                str(len(updates)),
            ]
        )
    return [
        _Heading("Wall time"),
        _Table(["method", "median update (s)", "max update (s)", "median job, done (s)", "updates"], rows),
    ]


def _failed_blocks(jobs: list[dict]) -> list:
    failed = [j for j in jobs if j.get("status") == "failed"]
    if not failed:
        return []
    rows = [
        [_text(j.get("scene")), _text(j.get("seed")), _text(j.get("method")), _text(j.get("error"))] for j in failed
    ]
    return [_Heading("Failed jobs"), _Table(["scene", "seed", "method", "error"], rows)]


def _with_spread(s: Spread) -> str:
    return f"{_cm(s.mean)} ± {_cm(s.std)} cm"


def _scene_sentences(scene: str, s: SceneSummary) -> list[str]:
    """The computed findings on one scene at its last observation (see TIE_RULE, FALL_RULE)."""
    c, out = s.check, []
    if c["winner"] is None:
        out.append("At the last observation no method has a valid particle in every seed, so none is ranked.")
    else:
        best = s.methods[c["winner"]].last
        out.append(
            f"At the last observation {_label(c['winner'])} has the lowest mean Chamfer distance, {_with_spread(best)}."
        )
    unranked = [f"{_label(m)} ({ms.last.empty}/{ms.last.seeds} seeds)" for m, ms in s.methods.items() if ms.last.empty]
    if unranked:
        out.append("Not ranked, having no valid particle in some seeds: " + ", ".join(unranked) + ".")
    clasp = s.methods.get(CLASP)
    if clasp is None:
        out.append("CLASP was not run on this scene.")
    elif c["winner"] == CLASP:
        out.append("CLASP is best.")
    elif clasp.last.empty:
        out.append(
            f"CLASP has no valid particle in {clasp.last.empty}/{clasp.last.seeds} seeds: neither best nor tied."
        )
    else:
        margin = max(clasp.last.std, c["winner_std_cm"])
        relation = "≤" if c["best_or_tied"] else ">"
        verdict = "tied with the best" if c["best_or_tied"] else "not tied with the best"
        out.append(
            f"CLASP ({_with_spread(clasp.last)}) is {verdict}: {_cm(clasp.last.mean)} {relation} "
            f"{_cm(c['winner_mean_cm'])} + {_cm(margin)} cm."
        )
    if clasp is not None and scene.endswith("_box"):
        if not c["contacts"]:
            out.append("None of CLASP's measurements was a contact.")
        else:
            text = f"CLASP's mean Chamfer distance falls after {c['falls']} of {c['contacts']} contacts"
            out.append(text + (f"; exceptions: {'; '.join(c['exceptions'])}." if c["exceptions"] else "."))
    rejection = s.methods.get(REJECTION)
    if rejection is not None:
        empty = {seed: i for seed, i in rejection.first_empty.items() if i is not None}
        if empty:
            where = ", ".join(f"observation {i} in seed {seed}" for seed, i in empty.items())
            never = [str(seed) for seed, i in rejection.first_empty.items() if i is None]
            kept = f"; it keeps one throughout in seed {', '.join(never)}" if never else ""
            out.append(f"Rejection sampling first has no valid particle at {where}{kept}.")
        else:
            out.append("Rejection sampling keeps a valid particle at every observation of every seed.")
    return out


def _scene_blocks(summaries: dict[str, SceneSummary]) -> list:
    blocks: list = [_Heading("Scenes")]
    for scene, s in summaries.items():
        stem = _file_stem(scene)
        blocks += [
            _Heading(scene, 3),
            _Paragraph(" ".join(_scene_sentences(scene, s))),
            _Figure(f"figures/{stem}_chamfer.png", f"{scene}: Chamfer distance (cm) of accepted particles"),
            _Figure(
                f"figures/{stem}_likelihood.png", f"{scene}: likelihood of the ground truth (0 = no valid particle)"
            ),
        ]
    return blocks


def _verdict(value: bool | None, detail: str = "") -> str:
    return "n/a" if value is None else ("PASS" if value else "FAIL") + detail


def _checks_blocks(summaries: dict[str, SceneSummary]) -> list:
    rows = []
    for scene, s in summaries.items():
        c = s.check
        falls = _verdict(c["falls_after_contacts"], f" ({c['falls']}/{c['contacts']})")
        rows.append([scene, _verdict(c["best_or_tied"]), falls])
    return [
        _Heading("Checks"),
        _Paragraph(TIE_RULE + " " + FALL_RULE),
        _Table(["scene", "CLASP best or tied at the last observation", "CLASP falls after each contact"], rows),
    ]


def _notes_blocks(jobs: list[dict]) -> list:
    notes = Counter(str(note) for j in jobs for note in j.get("notes") or [])
    if not notes:
        return []
    return [_Heading("Job notes"), _Bullets([f"{note} ({n} job{'s' if n > 1 else ''})" for note, n in notes.items()])]


def write_report(out_dir: Path) -> Path:
    """Write figures/<scene>_{chamfer,likelihood}.png, report.md, report.html and checks.json into ``out_dir``
    from its results.csv, jobs.json and eval.json; returns the report.md path. ClaspError on bad inputs."""
    out_dir = Path(out_dir)
    data = _load(out_dir)
    summaries = _summaries(data)
    for scene, s in summaries.items():
        stem = _file_stem(scene)
        _chamfer_figure(data, scene, s, out_dir / "figures" / f"{stem}_chamfer.png")
        _likelihood_figure(data, scene, s, out_dir / "figures" / f"{stem}_likelihood.png")
    title = "CLASP evaluation report"
    blocks = [
        _Heading(title, 1),
        _Code(_text(data.settings.get("command"))),
        *_settings_blocks(data.settings),
        *_failed_blocks(data.jobs),
        *(_table_blocks(summaries) if summaries else [_Paragraph("results.csv has no rows.")]),
        *_timing_blocks(data),
        *_scene_blocks(summaries),
        *_checks_blocks(summaries),
        *_notes_blocks(data.jobs),
    ]
    report = out_dir / "report.md"
    with atomic_file(report, "wb") as f:
        f.write(_markdown(blocks).encode("utf-8"))
    with atomic_file(out_dir / "report.html", "wb") as f:
        f.write(_html(blocks, title).encode("utf-8"))
    write_json(out_dir / "checks.json", {scene: s.check for scene, s in summaries.items()})
    return report
