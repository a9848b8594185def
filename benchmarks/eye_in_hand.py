"""CLASP on an eye-in-hand log against the same scene seen from the fixed head camera.

Simulates one scene per seed twice, with the head camera (one frame before the arm moves) and
with the wrist camera (three frames as the arm leaves home, placed by the log reader from
calibration.json and the joint states); the probing motions are the same in both logs. Runs
``clasp run``'s Python API (clasp.run.run_log) on each and prints the mean Chamfer distance of the
accepted particles per observation, the final one of each and their ratio (wrist / head) per
seed, then over the seeds: the median of the per-seed ratios and the ratio of the means. A seed
whose log a run refuses, or whose run ends with no accepted particle, is named and left out. The
issue's must-show asks for a final ratio within 5 % of 1.

    python benchmarks/eye_in_hand.py --scene shallow_box --seeds 0-4 --particles 16 [--method clasp] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from timing import check_device, device_argument

from clasp_perception.clasp.run import RunSettings, run_log
from clasp_perception.errors import ClaspError
from clasp_perception.experiments.sweep import parse_seeds
from clasp_perception.simulation.simulator import CAMERAS, SimulationConfig, simulate


def chamfer_per_observation(log: Path, out: Path, settings: RunSettings) -> list[float | None]:
    """Mean Chamfer distance (m) of the accepted particles at each observation (None: none accepted)."""
    summary = run_log(log, settings, out).summary
    return [o.get("mean_chamfer_m") for o in summary["observations"]]


def final_chamfers(scene: str, seed: int, settings: RunSettings, tmp: Path) -> dict[str, float | None]:
    """Per camera the final mean Chamfer distance (m) of one seed's two logs (None: no particle)."""
    finals = {}
    for camera in CAMERAS:
        started = time.perf_counter()
        log = tmp / f"{camera}_{seed}_log"
        simulate(scene, log, SimulationConfig(seed=seed, camera=camera))
        chamfers = chamfer_per_observation(log, tmp / f"{camera}_{seed}_run", settings)
        cm = ", ".join("none" if c is None else f"{100 * c:.2f}" for c in chamfers)
        seconds = time.perf_counter() - started
        print(f"seed {seed} {camera:5s} camera: mean Chamfer per observation (cm) {cm} ({seconds:.0f} s)")
        finals[camera] = chamfers[-1]
    return finals


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="shallow_box")
    parser.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,2,5")
    parser.add_argument("--particles", type=int, default=16)
    parser.add_argument("--method", default="clasp")
    parser.add_argument("--checkpoint", default="pssnet_aab")
    device_argument(parser)
    args = parser.parse_args()
    check_device(parser, args.device)
    seeds = parse_seeds(args.seeds)
    finals = {}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            settings = RunSettings(
                checkpoint=args.checkpoint, method=args.method, particles=args.particles, seed=seed, device=args.device
            )
            try:
                final = final_chamfers(args.scene, seed, settings, Path(tmp))
            except ClaspError as exc:
                print(f"seed {seed}: left out, a log was refused: {exc}")
                continue
            head, wrist = final["head"], final["wrist"]
            if head is None or wrist is None:
                print(f"seed {seed}: left out, a run has no accepted particle at its last observation")
                continue
            finals[seed] = (head, wrist)
            print(
                f"seed {seed}: final Chamfer head {100 * head:.3f} cm, wrist {100 * wrist:.3f} cm, "
                f"ratio {wrist / head:.3f}"
            )
    if not finals:
        print("no seed gave both runs a final particle: no ratio")
        return
    ratios = [w / h for h, w in finals.values()]
    median = statistics.median(ratios)
    of_means = statistics.mean(w for _, w in finals.values()) / statistics.mean(h for h, _ in finals.values())
    print(
        f"{args.scene}, {args.method}, {args.particles} particles, seeds {sorted(finals)} of {seeds}: "
        f"median ratio wrist/head {median:.3f} ({'within' if abs(median - 1) <= 0.05 else 'outside'} 5 %), "
        f"ratio of the mean final Chamfer distances {of_means:.3f}"
    )


if __name__ == "__main__":
    main()
