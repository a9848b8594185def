"""CLASP against its vision-only start, rejection sampling and the no-disambiguation ablation on
simulated scenes: the accuracy figures of the CLASP stage.

    python benchmarks/clasp_scenes.py [--scenes shallow_box,deep_box,mug,multi_object] [--seeds 0-2]
        [--particles 16] [--checkpoint pssnet_aab] [--mug-checkpoint C] [--bf16] [--prior-term paper|hinge]
        [--methods clasp,rejection,no_disambiguation] [--out DIR]

Simulates each (scene, seed) log (clasp simulate), runs `clasp run` for CLASP and rejection on
every log and for no_disambiguation on multi_object, and prints the mean Chamfer distance over
accepted particles per observation, then the checks of the CLASP stage: (1) after the last
contact CLASP's mean is below its vision-only mean on every log, (2) below 60% of it on the box
scenes, (3) rejection sampling has no valid particle after two contacts on at least one log,
(4) on multi_object CLASP beats no_disambiguation at the last observation. Runs already in --out
are reused, so an interrupted sweep resumes.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
import sys
from pathlib import Path

from clasp_perception.clasp.run import RunSettings, run_log
from clasp_perception.simulation.simulator import SimulationConfig, simulate

BOX_SCENES = ("shallow_box", "deep_box")


def seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def mean_chamfer(run: Path) -> dict[int, float | None]:
    """Observation → mean Chamfer (m) over accepted particles (None: no valid particle)."""
    by_obs: dict[int, list[float]] = {}
    with open(run / "metrics.csv") as f:
        for row in csv.DictReader(f):
            values = by_obs.setdefault(int(row["observation"]), [])
            if row["accepted"] == "1":
                values.append(float(row["chamfer_m"]))
    return {k: (statistics.fmean(v) if v else None) for k, v in sorted(by_obs.items())}


def contacts_before(run: Path) -> list[int]:
    """Per observation the number of contacts seen so far."""
    summary = json.loads((run / "run.json").read_text())
    counts, n = [], 0
    for obs in summary["observations"]:
        n += bool(obs.get("update", {}).get("contact"))
        counts.append(n)
    return counts


def fmt(value: float | None) -> str:
    return "  none" if value is None else f"{100 * value:6.2f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="shallow_box,deep_box,mug,multi_object")
    parser.add_argument("--seeds", default="0-2")
    parser.add_argument("--particles", type=int, default=16)
    parser.add_argument("--checkpoint", default="pssnet_aab")
    parser.add_argument("--mug-checkpoint", default=None, help="Prior checkpoint for the mug scene.")
    parser.add_argument("--bf16", action="store_true")
    parser.add_argument("--prior-term", default="paper", help="CLASP's L_prior: paper or hinge.")
    parser.add_argument("--methods", default=None, help="Comma-separated methods (default: all the checks need).")
    parser.add_argument("--out", type=Path, default=Path("out/clasp_scenes"))
    args = parser.parse_args()

    results: dict[tuple[str, int, str], tuple[dict, list[int]]] = {}
    for scene in args.scenes.split(","):
        for seed in seeds(args.seeds):
            log = args.out / "logs" / f"{scene}_{seed}"
            if not (log / "meta.json").exists():
                simulate(scene, log, SimulationConfig(seed=seed))
            methods = ["clasp", "rejection"] + (["no_disambiguation"] if scene == "multi_object" else [])
            if args.methods:
                methods = [m for m in args.methods.split(",") if m in methods]
            checkpoint = args.mug_checkpoint if scene == "mug" and args.mug_checkpoint else args.checkpoint
            for method in methods:
                run = args.out / "runs" / f"{scene}_{seed}_{method}"
                if not (run / "run.json").exists():
                    settings = RunSettings(
                        "pssnet", checkpoint, method, args.particles, seed, bf16=args.bf16, prior_term=args.prior_term
                    )
                    summary = run_log(log, settings, run)
                    print(f"{run.name}: {summary['timings_s']['total']:.0f} s", file=sys.stderr)
                results[(scene, seed, method)] = (mean_chamfer(run), contacts_before(run))

    print(f"mean Chamfer over accepted particles, cm, observation 0 (vision) → last; {args.particles} particles")
    for (scene, seed, method), (means, _) in results.items():
        print(f"  {scene:13s} seed {seed}  {method:18s}" + " ".join(fmt(means[k]) for k in sorted(means)))

    checks = []
    ratios = {}
    for (scene, seed, method), (means, _) in results.items():
        if method == "clasp":
            first, last = means[0], means[max(means)]
            ratios[(scene, seed)] = math.inf if last is None else last / first
    checks.append(("CLASP below vision-only after the last contact on every log", all(r < 1 for r in ratios.values())))
    box = [r for (scene, _), r in ratios.items() if scene in BOX_SCENES]
    checks.append(("CLASP below 60% of vision-only on the box scenes", bool(box) and all(r < 0.6 for r in box)))
    dry = [
        means[k] is None
        for (scene, seed, method), (means, contacts) in results.items()
        if method == "rejection"
        for k in means
        if contacts[k] >= 2
    ]
    if dry:
        checks.append(("rejection has no valid particle after two contacts on some log", any(dry)))
    multi = [
        (results[(s, seed, "clasp")][0], results[(s, seed, "no_disambiguation")][0])
        for (s, seed, m) in results
        if m == "no_disambiguation"
    ]
    beats = [(c[max(c)] is not None) and (n[max(n)] is None or c[max(c)] < n[max(n)]) for c, n in multi]
    if beats:
        checks.append(("multi_object: CLASP beats no_disambiguation at the last observation", all(beats)))
    print("ratios last/vision (CLASP): " + ", ".join(f"{s}_{seed} {r:.2f}" for (s, seed), r in ratios.items()))
    for name, ok in checks:
        print(f"  {'met' if ok else 'NOT met'}: {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
