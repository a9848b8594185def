"""Kinematics speed: RobotModel.forward_kinematics and jacobian of the shipped iiwa14 on CPU, the
numpy kernel (robot.kinematics, their CPU path) against pytorch-kinematics (the *_reference
methods), in the same run.

Rows: forward kinematics of every link, and the Jacobian of a point on the probe link (IK's call),
each at batches 1, 16 and 320 (one configuration; a voxelizer row; an IK batch of 40 targets × 8
seeds). Each cell is the median of --repeats timings of --calls calls, as µs per call, with the
ratio reference / kernel.

    python benchmarks/kinematics.py [--calls 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch
from timing import run_times

from clasp_perception.robot.model import RobotModel

BATCHES = (1, 16, 320)
LINK, POINT = "gripper_palm", np.array([0.0, 0.0, 0.1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    model = RobotModel.load("iiwa14")
    rng = np.random.default_rng(0)
    print(
        f"iiwa14, {torch.get_num_threads()} torch threads; µs per call, median of {args.repeats} × {args.calls} calls"
    )
    print(f"{'call':22s} {'batch':>5s} {'kernel':>9s} {'reference':>10s} {'ratio':>6s}")
    for name, fast, reference in (
        ("forward kinematics", model.forward_kinematics, model.forward_kinematics_reference),
        ("Jacobian (with pose)", model.jacobian, model.jacobian_reference),
    ):
        for batch in BATCHES:
            q = torch.from_numpy(rng.uniform(model.lower, model.upper, size=(batch, model.n_joints)))
            args_of = (q,) if name == "forward kinematics" else (q, LINK, POINT, True)
            times = {}
            for label, fn in (("kernel", fast), ("reference", reference)):
                runs = run_times(lambda: [fn(*args_of) for _ in range(args.calls)], args.repeats)
                times[label] = 1e6 * statistics.median(runs) / args.calls
            ratio = times["reference"] / times["kernel"]
            print(f"{name:22s} {batch:5d} {times['kernel']:9.1f} {times['reference']:10.1f} {ratio:6.1f}x")


if __name__ == "__main__":
    main()
