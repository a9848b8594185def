"""The report stage of ``clasp eval``: figures, report.md, report.html and checks.json from the sweep's
results.csv, jobs.json and eval.json (paper 5.4). The numbers come from :mod:`.statistics`, the figures from
:mod:`.figures`; report.html is report.md rendered by markdown-it-py."""

from __future__ import annotations

import html
import math
import re
import statistics
from collections import Counter
from datetime import datetime
from pathlib import Path

from markdown_it import MarkdownIt

from clasp_perception.experiments import statistics as stats
from clasp_perception.experiments.figures import figure_paths, method_label, write_figures
from clasp_perception.experiments.statistics import CLASP, FALL_RULE, TIE_RULE, SweepData, cm_text
from clasp_perception.experiments.types import SceneSummary, Spread
from clasp_perception.io.atomic import atomic_file, write_json

REJECTION = "rejection"
TITLE = "CLASP evaluation report"
STYLE = (
    "body{font-family:sans-serif;max-width:80em;margin:2em auto;padding:0 1em}"
    "table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #bbb;padding:0.2em 0.6em;text-align:left}"
    "th{background:#eee}pre{background:#f4f4f4;padding:0.6em;overflow-x:auto}img{max-width:100%}"
)


# -- Markdown blocks ---------------------------------------------------------------------------------------------
def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def heading(text: str, level: int = 2) -> str:
    """A markdown heading of ``level``."""
    return "#" * level + " " + text


def code_block(text: str) -> str:
    """A fenced markdown code block holding ``text``, its fence longer than any backtick run in it."""
    fence = "`" * max(3, 1 + max((len(r) for r in re.findall("`+", text)), default=0))
    return f"{fence}\n{text}\n{fence}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table of the header and rows, cells escaped."""
    lines = [header, ["---"] * len(header), *rows]
    return "\n".join("| " + " | ".join(_cell(c) for c in row) + " |" for row in lines)


def _figure(path: str, caption: str) -> str:
    return f"![{_cell(caption)}]({path})"


def _bullets(items: list[str]) -> str:
    return "\n".join("- " + item for item in items)


def _html(markdown: str) -> str:
    """report.html: ``markdown`` rendered (CommonMark with tables; raw HTML in it is escaped, not passed on)."""
    body = MarkdownIt("commonmark", {"html": False}).enable("table").render(markdown)
    return (
        f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n<title>{html.escape(TITLE)}</title>\n'
        f"<style>{STYLE}</style>\n</head>\n<body>\n{body}</body>\n</html>\n"
    )


# -- report content ----------------------------------------------------------------------------------------------
def setting_text(value) -> str:
    """A setting as text: n/a when missing, lists comma-separated, mappings as key: value pairs."""
    if value is None or value == "" or value == [] or value == {}:
        return "n/a"
    if isinstance(value, dict):
        return "; ".join(f"{k}: {v}" for k, v in value.items())
    if isinstance(value, list):
        return ", ".join(map(str, value))
    return str(value)


def chs_text(torque_tolerance) -> str:
    """How contacts' CHS were built, from a run's torque_tolerance (None: the paper's)."""
    if torque_tolerance is None:
        return "the paper's (eq. 2)"
    return f"localized by the joint torques, tolerance {torque_tolerance:g} (robot.chs)"


def wall_time(settings: dict) -> str:
    """Settings' "started" → "finished" (ISO stamps) as text, with the minutes between them."""
    started, finished = settings.get("started"), settings.get("finished")
    text = f"{setting_text(started)} → {setting_text(finished)}"
    try:
        seconds = (datetime.fromisoformat(finished) - datetime.fromisoformat(started)).total_seconds()
    except (TypeError, ValueError):
        return text
    return f"{text} ({seconds / 60:.1f} min)"


def _settings_blocks(settings: dict, jobs: list[dict]) -> list[str]:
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
    rows = [[key.replace("_", " "), setting_text(settings.get(key))] for key in keys]
    by_tolerance: dict = {}
    for job in jobs:
        by_tolerance.setdefault(job.get("torque_tolerance"), set()).add(str(job.get("method")))
    if len(by_tolerance) > 1:  # methods differ in it: name which has which
        chs = "; ".join(f"{chs_text(t)}: {', '.join(sorted(m))}" for t, m in by_tolerance.items())
    else:
        chs = chs_text(next(iter(by_tolerance))) if by_tolerance else "n/a"
    rows.append(["contacts' CHS", chs])
    rows.append(["wall time", wall_time(settings)])
    return [
        heading("Settings"),
        markdown_table(["setting", "value"], rows),
        (
            "Chamfer distances are metric, in cm: the mean distance from each voxel centre of the estimate to the "
            "nearest voxel centre of the ground truth plus the mean the other way. The original code reported "
            "pooled units (max-pooled by 3): about a third of these metric values."
        ),
    ]


def spread_text(s: Spread) -> str:
    """A Spread as "mean ± sd" in cm, with how many seeds had no valid particle."""
    if s.mean is None:
        return f"none ({s.empty}/{s.seeds} seeds)"
    text = f"{cm_text(s.mean)} ± {cm_text(s.std)}" if math.isfinite(s.mean) else "inf"
    return text + (f"; none ({s.empty}/{s.seeds} seeds)" if s.empty else "")


def _table_blocks(summaries: dict[str, SceneSummary]) -> list[str]:
    chamfer = [
        [scene, method_label(m), spread_text(ms.first), spread_text(ms.last)]
        for scene, s in summaries.items()
        for m, ms in s.methods.items()
    ]
    accepted = [
        [
            scene,
            method_label(m),
            ", ".join(f"{accepted}/{particles}" for accepted, particles in ms.accepted_last.values()),
            ", ".join(map(str, ms.accepted_last)),
        ]
        for scene, s in summaries.items()
        for m, ms in s.methods.items()
    ]
    privileged = any(method_label(m) != m for s in summaries.values() for m in s.methods)
    return [
        heading("Mean Chamfer distance (cm), first → last observation"),
        (
            "First: observation 0 (vision only); last: each seed's last observation. Each cell: the mean over seeds "
            "of the seed's mean Chamfer distance of its accepted particles ± the (population) standard deviation "
            "over seeds. Seeds with no valid (accepted) particle are left out of the mean and counted as "
            '"none (k/n seeds)".'
        ),
        markdown_table(["scene", "method", "first (cm)", "last (cm)"], chamfer),
        *(["† uses the true contact voxels (privileged, paper A.3)."] if privileged else []),
        heading("Accepted particles at the last observation"),
        markdown_table(["scene", "method", "accepted / particles", "seeds"], accepted),
    ]


def _timing_blocks(data: SweepData) -> list[str]:
    found = [m for _, m, _ in data.tracks] + [j["method"] for j in data.jobs if j.get("method") is not None]
    methods = stats.ordered(found, data.methods())
    rows = []
    for m in methods:
        jobs = [j for j in data.jobs if j.get("method") == m]
        updates = [s for j in jobs for s in j["update_seconds"]]
        totals = [j["seconds"] for j in jobs if j.get("status") == "done" and j["seconds"] is not None]
        rows.append(
            [
                method_label(m),
                f"{statistics.median(updates):.2f}" if updates else "n/a",
                f"{max(updates):.2f}" if updates else "n/a",
                f"{statistics.median(totals):.1f}" if totals else "n/a",
                str(len(updates)),
            ]
        )
    return [
        heading("Wall time"),
        markdown_table(["method", "median update (s)", "max update (s)", "median job, done (s)", "updates"], rows),
    ]


def _failed_blocks(jobs: list[dict]) -> list[str]:
    failed = [j for j in jobs if j.get("status") == "failed"]
    if not failed:
        return []
    rows = [
        [
            setting_text(j.get("scene")),
            setting_text(j.get("seed")),
            setting_text(j.get("method")),
            setting_text(j.get("error")),
        ]
        for j in failed
    ]
    return [heading("Failed jobs"), markdown_table(["scene", "seed", "method", "error"], rows)]


def _with_spread(s: Spread) -> str:
    return f"{cm_text(s.mean)} ± {cm_text(s.std)} cm"


def _scene_sentences(s: SceneSummary) -> list[str]:
    """The computed findings on one scene at its last observation (see TIE_RULE, FALL_RULE)."""
    c, out = s.verdicts, []
    if c.winner is None:
        out.append("At the last observation no method has a valid particle in every seed, so none is ranked.")
    else:
        best = _with_spread(s.methods[c.winner].last)
        out.append(f"At the last observation {method_label(c.winner)} has the lowest mean Chamfer distance, {best}.")
    unranked = [
        f"{method_label(m)} ({ms.last.empty}/{ms.last.seeds} seeds)" for m, ms in s.methods.items() if ms.last.empty
    ]
    if unranked:
        out.append("Not ranked, having no valid particle in some seeds: " + ", ".join(unranked) + ".")
    clasp = s.methods.get(CLASP)
    if clasp is None:
        out.append("CLASP was not run on this scene.")
    elif c.winner == CLASP:
        out.append("CLASP is best.")
    elif clasp.last.empty:
        out.append(
            f"CLASP has no valid particle in {clasp.last.empty}/{clasp.last.seeds} seeds: neither best nor tied."
        )
    else:
        margin = max(clasp.last.std, c.winner_std_cm)
        relation = "≤" if c.best_or_tied else ">"
        verdict = "tied with the best" if c.best_or_tied else "not tied with the best"
        out.append(
            f"CLASP ({_with_spread(clasp.last)}) is {verdict}: {cm_text(clasp.last.mean)} {relation} "
            f"{cm_text(c.winner_mean_cm)} + {cm_text(margin)} cm."
        )
    if clasp is not None and s.contact_checks:
        if not c.contacts:
            out.append("None of CLASP's measurements was a contact.")
        else:
            text = f"CLASP's mean Chamfer distance falls after {c.falls} of {c.contacts} contacts"
            out.append(text + (f"; exceptions: {'; '.join(c.exceptions)}." if c.exceptions else "."))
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


def _scene_blocks(summaries: dict[str, SceneSummary]) -> list[str]:
    blocks = [heading("Scenes")]
    for scene, s in summaries.items():
        chamfer, likelihood = figure_paths(scene)
        blocks += [
            heading(scene, 3),
            " ".join(_scene_sentences(s)),
            _figure(chamfer, f"{scene}: Chamfer distance (cm) of accepted particles"),
            _figure(likelihood, f"{scene}: likelihood of the ground truth (0 = no valid particle)"),
        ]
    return blocks


def _verdict(value: bool | None, detail: str = "") -> str:
    return "n/a" if value is None else ("PASS" if value else "FAIL") + detail


def _checks_blocks(summaries: dict[str, SceneSummary]) -> list[str]:
    rows = []
    for scene, s in summaries.items():
        c = s.verdicts
        falls = _verdict(c.falls_after_contacts, f" ({c.falls}/{c.contacts})")
        rows.append([scene, _verdict(c.best_or_tied), falls])
    return [
        heading("Checks"),
        TIE_RULE + " " + FALL_RULE,
        markdown_table(["scene", "CLASP best or tied at the last observation", "CLASP falls after each contact"], rows),
    ]


def _notes_blocks(jobs: list[dict]) -> list[str]:
    notes = Counter(str(note) for j in jobs for note in j.get("notes") or [])
    if not notes:
        return []
    return [heading("Job notes"), _bullets([f"{note} ({n} job{'s' if n > 1 else ''})" for note, n in notes.items()])]


def write_report(out_dir: Path) -> Path:
    """Write figures/<scene>_{chamfer,likelihood}.png, report.md, report.html and checks.json into ``out_dir``
    from its results.csv, jobs.json and eval.json; returns the report.md path. ClaspError on bad inputs."""
    out_dir = Path(out_dir)
    data = stats.load(out_dir)
    summaries = stats.summaries(data)
    write_figures(data, summaries, out_dir)
    blocks = [
        heading(TITLE, 1),
        code_block(setting_text(data.settings.get("command"))),
        *_settings_blocks(data.settings, data.jobs),
        *_failed_blocks(data.jobs),
        *(_table_blocks(summaries) if summaries else ["results.csv has no rows."]),
        *_timing_blocks(data),
        *_scene_blocks(summaries),
        *_checks_blocks(summaries),
        *_notes_blocks(data.jobs),
    ]
    markdown = "\n\n".join(blocks) + "\n"
    report = out_dir / "report.md"
    with atomic_file(report, "wb") as f:
        f.write(markdown.encode("utf-8"))
    with atomic_file(out_dir / "report.html", "wb") as f:
        f.write(_html(markdown).encode("utf-8"))
    write_json(out_dir / "checks.json", stats.checks_json(summaries))
    return report
