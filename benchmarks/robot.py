"""Robot voxelization speed: configurations of the shipped iiwa14 voxelized per second at 1 cm.

Rows (medians over repeats, same random configurations within the joint limits), each for the
column kernel (RobotVoxelizer.occupancy's default) and the sample kernel (``reference=True``,
robot/voxelize.py's module docstring), in the same run:

- ``swept union``: occupancy(q, union=True) into a 1 cm workspace grid covering the arm's reach
  (the swept-free-space path);
- ``per configuration``: one R(q) grid per configuration on a 64³ grid at 1 cm around the hand
  (the collision-hypothesis-set path).

It also prints how many voxels of the two kernels' unions differ (robot/voxelize.py: only
voxels whose centre lies within √3/2 voxel of the eroded surface may).

    python benchmarks/robot.py [--configs 2000] [--repeats 5] [--device cpu|cuda]

Goal (issue 15): >= 10,000 configurations/s for the swept union on CPU.
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch
from timing import check_device, device_argument, run_times

from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings

VOXEL = 0.01


def rates(fn, configs: int, repeats: int, device: str) -> dict[str, float]:
    """Median configurations per second of ``fn(reference)`` for both kernels, timed alternately
    (one warm-up each), and the median of the per-repeat ratios column / sample."""
    times = {False: [], True: []}
    for _ in range(repeats):
        for reference in times:
            times[reference] += run_times(lambda reference=reference: fn(reference), 1, device)
    ratios = [s / c for c, s in zip(times[False], times[True])]
    return {
        "columns": configs / statistics.median(times[False]),
        "samples": configs / statistics.median(times[True]),
        "ratio": statistics.median(ratios),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    device_argument(parser)
    args = parser.parse_args()
    check_device(parser, args.device)

    model = RobotModel.load("iiwa14")
    voxelizer = RobotVoxelizer(model, RobotVoxelSettings(voxel_size=VOXEL), device=args.device)
    q = np.random.default_rng(0).uniform(model.lower, model.upper, size=(args.configs, model.n_joints))
    workspace = (300, 300, 180)  # 3 x 3 x 1.8 m around the base
    T_workspace = np.eye(4)
    T_workspace[:3, 3] = [-1.5, -1.5, -0.3]
    hand = (64, 64, 64)
    T_hand = np.eye(4)
    T_hand[:3, 3] = model.forward_kinematics(np.zeros((1, model.n_joints)))["gripper_tip"][0, :3, 3].numpy() - 0.32
    q_torch = torch.as_tensor(q, dtype=torch.float32)
    n_hand = min(200, args.configs)

    union = rates(
        lambda reference: voxelizer.occupancy(q_torch, workspace, T_workspace, union=True, reference=reference),
        args.configs,
        args.repeats,
        args.device,
    )
    per_config = rates(
        lambda reference: voxelizer.occupancy(q_torch[:n_hand], hand, T_hand, reference=reference),
        n_hand,
        args.repeats,
        args.device,
    )
    columns, samples = (
        voxelizer.occupancy(q_torch, workspace, T_workspace, union=True, reference=reference)
        for reference in (False, True)
    )
    differing = int((columns ^ samples).sum())

    print(
        f"iiwa14 at {VOXEL * 100:.0f} cm: {sum(voxelizer.sample_counts().values())} link samples, "
        f"{sum(len(g.links) for g in voxelizer.primitives)} primitives, {len(voxelizer.static_links)} static links; "
        f"torch threads {torch.get_num_threads()}, device {args.device}, median of {args.repeats}"
    )
    for name, row in [
        (f"swept union ({args.configs} configs, {'x'.join(map(str, workspace))} grid)", union),
        (f"per configuration ({n_hand} configs, 64^3 grid)", per_config),
    ]:
        print(
            f"  {name:48s} columns {row['columns']:8.0f} configs/s, samples {row['samples']:7.0f} configs/s, "
            f"ratio {row['ratio']:.1f}x"
        )
    print(
        f"  unions differ in {differing} of {int(samples.sum())} voxels ({100 * differing / samples.sum():.1f}%; "
        "centres within sqrt(3)/2 voxel of the eroded surface)"
    )
    print(f"  goal >= 10,000 configs/s (swept union, columns): {'met' if union['columns'] >= 10_000 else 'not met'}")


if __name__ == "__main__":
    main()
