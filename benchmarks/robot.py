"""Robot voxelization speed: configurations of the shipped iiwa14 voxelized per second at 1 cm.

Rows (medians over repeats, same random configurations within the joint limits):

- ``batched, swept union``: RobotVoxelizer.occupancy(q, union=True) into a 1 cm workspace grid
  covering the arm's reach (the swept-free-space path);
- ``batched, per configuration``: one R(q) grid per configuration on a 64³ grid at 1 cm around
  the hand (the collision-hypothesis-set path);
- ``naive loop``: the same samples, one configuration at a time: FK of one configuration, then per
  link a numpy transform, floor and write.

    python benchmarks/robot.py [--configs 2000] [--repeats 3] [--device cpu]

Goal (issue 3): >= 10,000 configurations/s on CPU.
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch
from timing import run_times

from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings
from clasp_perception.types import invert_transform

VOXEL = 0.01


def timed(fn, repeats: int) -> float:
    """Median seconds of ``fn``."""
    return statistics.median(run_times(fn, repeats))


def naive(voxelizer: RobotVoxelizer, q: np.ndarray, shape, T_world_grid) -> np.ndarray:
    """Reference: one configuration at a time, numpy per link."""
    out = np.zeros(shape, dtype=bool)
    T_grid_world = invert_transform(T_world_grid)
    samples = {link: p.cpu().numpy().astype(np.float64) for link, p in voxelizer.samples.items()}
    for qi in q:
        fk = voxelizer.model.forward_kinematics(qi[None].astype(np.float64))
        for link, pts in samples.items():
            T = T_grid_world @ fk[link][0].numpy()
            idx = np.floor((pts @ T[:3, :3].T + T[:3, 3]) / VOXEL).astype(np.int64)
            idx = idx[np.all((idx >= 0) & (idx < shape), axis=1)]
            out[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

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

    n_few = max(20, args.configs // 20)
    union = timed(lambda: voxelizer.occupancy(q_torch, workspace, T_workspace, union=True), args.repeats)
    per_config = timed(lambda: voxelizer.occupancy(q_torch[:200], hand, T_hand), args.repeats)
    loop = timed(lambda: naive(voxelizer, q[:n_few], workspace, T_workspace), 1)
    reference = naive(voxelizer, q[:n_few], workspace, T_workspace)
    batched = voxelizer.occupancy(q_torch[:n_few], workspace, T_workspace, union=True).cpu().numpy()
    differing = int(np.sum(reference != batched))  # float32 vs float64 rounding at voxel faces

    samples = sum(voxelizer.sample_counts().values())
    print(
        f"iiwa14 at {VOXEL * 100:.0f} cm: {samples} link samples, {len(voxelizer.static_links)} static links; "
        f"torch threads {torch.get_num_threads()}, device {args.device}"
    )
    rows = [
        (f"batched, swept union ({workspace[0]}x{workspace[1]}x{workspace[2]} grid)", args.configs / union),
        ("batched, per configuration (64^3 grid)", 200 / per_config),
        (f"naive per-configuration loop ({n_few} configs)", n_few / loop),
    ]
    for name, rate in rows:
        print(f"  {name:52s} {rate:10.0f} configs/s")
    print(
        f"  batched union / naive loop: {rows[0][1] / rows[2][1]:.1f}x; grids differ in {differing} of "
        f"{int(reference.sum())} voxels (float32 vs float64 rounding)"
    )
    print(f"  goal >= 10,000 configs/s: {'met' if rows[0][1] >= 10_000 else 'not met'}")


if __name__ == "__main__":
    main()
