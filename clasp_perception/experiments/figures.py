"""The report's figures (paper A.3 boxplots, A.4 likelihoods): per scene, the accepted particles' Chamfer distances
and the likelihood of the ground truth, per observation and method."""

from __future__ import annotations

import math
import re
import zlib
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from clasp_perception.clasp.methods import METHODS
from clasp_perception.experiments.statistics import SweepData
from clasp_perception.experiments.sweep import split_method
from clasp_perception.experiments.types import SceneSummary
from clasp_perception.io.atomic import atomic_file

DPI = 110


def method_label(method: str) -> str:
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


def _title(scene: str, s: SceneSummary, data: SweepData, what: str) -> str:
    particles = max((o.particles for (sc, _, _), t in data.tracks.items() if sc == scene for o in t.values()))
    seeds = ", ".join(map(str, s.seeds))
    return f"{scene}: {what} (prior {s.prior}, {particles} particles, seeds {seeds})"


def _observation_axis(ax, s: SceneSummary, positions: list[float]) -> None:
    ax.set_xticks(positions, [f"{i}\n{event}" for i, event in s.events.items()])
    ax.set_xlabel("observation")


def _save(fig: Figure, path: Path) -> None:
    with atomic_file(path, "wb") as f:
        fig.savefig(f, format="png", dpi=DPI, bbox_inches="tight")


def _chamfer_figure(data: SweepData, scene: str, s: SceneSummary, path: Path) -> None:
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
    handles = [Patch(facecolor=_colour(m), edgecolor="black", label=method_label(m)) for m in methods]
    handles += [
        Line2D([], [], ls="", marker="D", markerfacecolor="white", markeredgecolor="black", label="mean"),
        Line2D([], [], ls="", marker="x", color="red", markeredgewidth=2, label="no valid particle"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8)
    _save(fig, path)


def _likelihood_figure(data: SweepData, scene: str, s: SceneSummary, path: Path) -> None:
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
        ax.plot(observations, mean, marker="o", markersize=4, color=colour, label=method_label(method))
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


def figure_paths(scene: str) -> tuple[str, str]:
    """The Chamfer and likelihood figures of ``scene``, relative to the report."""
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", scene)
    return f"figures/{stem}_chamfer.png", f"figures/{stem}_likelihood.png"


def write_figures(data: SweepData, summaries: dict[str, SceneSummary], out_dir: Path) -> None:
    """Each scene's two figures at :func:`figure_paths` under ``out_dir``."""
    for scene, s in summaries.items():
        chamfer, likelihood = figure_paths(scene)
        _chamfer_figure(data, scene, s, out_dir / chamfer)
        _likelihood_figure(data, scene, s, out_dir / likelihood)
