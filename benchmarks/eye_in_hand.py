"""CLASP on an eye-in-hand log against the same scene seen from the fixed head camera.

Simulates one scene and seed twice, with the head camera (one frame before the arm moves) and
with the wrist camera (three frames as the arm leaves home, placed by the log reader from
calibration.json and the joint states); the probing motions are the same in both logs. Runs
``clasp run``'s Python API (clasp.run.run_log) on each and prints the mean Chamfer distance of the
accepted particles per observation, the final one of each and their ratio (wrist / head). The
issue's must-show asks for a final ratio within 5 % of 1.

    python benchmarks/eye_in_hand.py --scene shallow_box --seed 0 --particles 16 [--method clasp] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from timing import check_device, device_argument

from clasp_perception.clasp.run import RunSettings, run_log
from clasp_perception.simulation.simulator import CAMERAS, SimulationConfig, simulate


def chamfer_per_observation(log: Path, out: Path, settings: RunSettings) -> list[float | None]:
    """Mean Chamfer distance (m) of the accepted particles at each observation (None: none accepted)."""
    summary = run_log(log, settings, out).summary
    return [o.get("mean_chamfer_m") for o in summary["observations"]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="shallow_box")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--particles", type=int, default=16)
    parser.add_argument("--method", default="clasp")
    parser.add_argument("--checkpoint", default="pssnet_aab")
    device_argument(parser)
    args = parser.parse_args()
    check_device(parser, args.device)
    settings = RunSettings(
        checkpoint=args.checkpoint, method=args.method, particles=args.particles, seed=args.seed, device=args.device
    )
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for camera in CAMERAS:
            started = time.perf_counter()
            log = Path(tmp) / f"{camera}_log"
            simulate(args.scene, log, SimulationConfig(seed=args.seed, camera=camera))
            results[camera] = chamfer_per_observation(log, Path(tmp) / f"{camera}_run", settings)
            cm = ", ".join("none" if c is None else f"{100 * c:.2f}" for c in results[camera])
            print(f"{camera:5s} camera: mean Chamfer per observation (cm) {cm} ({time.perf_counter() - started:.0f} s)")
    head, wrist = results["head"][-1], results["wrist"][-1]
    if head is None or wrist is None:
        print("final: a run has no accepted particle at its last observation; no ratio")
        return
    print(
        f"{args.scene} seed {args.seed}, {args.method}, {args.particles} particles: final Chamfer head "
        f"{100 * head:.3f} cm, wrist {100 * wrist:.3f} cm, ratio wrist/head {wrist / head:.3f} "
        f"({'within' if abs(wrist / head - 1) <= 0.05 else 'outside'} 5 %)"
    )


if __name__ == "__main__":
    main()
