"""Completion IoU of boxes moved on the grid floor, with and without priors.placement.

Boxes of random sizes are seen as training sees them (orthographic, noise-free), once where
training places objects and once moved by a random (dx, dy) that keeps them inside the grid, dx
away from the camera (tests/priors/test_placement.py covers moves towards it). Each
view is completed by the shipped box prior (mean latent, and best of 100 samples) straight from the
moved view (the baseline) and after moving it to the training placement and the samples back.
Prints the mean IoU of each and their ratio.

Then the same on views the perception front end made: each named scene (default shallow_box and
deep_box) is simulated per seed (noisy RGBD from a camera a little above the objects), perceived,
and its one object completed from the view as the front end placed it and after priors.placement,
against the true voxels; it also counts the true voxels the placed grid leaves out.

    python benchmarks/placement.py --boxes 16 --scenes shallow_box,deep_box --seeds 0,1,2 [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch
from timing import check_device, device_argument

from clasp_perception.clasp.groundtruth import GroundTruth, match_objects
from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import perceive_log
from clasp_perception.plugins.voxel_vae import iou
from clasp_perception.priors.data import box_block, front_end_offset, observe, place
from clasp_perception.priors.interface import load_prior
from clasp_perception.priors.placement import Placement, prior_placement, training_placement
from clasp_perception.priors.resample import orthographic_view, view_to_prior
from clasp_perception.simulation.simulator import SimulationConfig, simulate


def completion_ious(prior, target, occ, placement, generator, samples) -> tuple[float, float]:
    """(mean-latent IoU, best-of-samples IoU) against target of the view occ under placement, on
    the prior's device."""
    device = next(prior.parameters()).device
    target, occ = target.to(device), occ.to(device)
    view_occ, view_free = orthographic_view(placement.apply(occ))
    with torch.no_grad():
        dist = prior.encode(view_occ[None].float(), view_free[None].float())
        mean = float(iou(placement.back(prior.decode(dist.mean)), target[None].float()))
        shapes = placement.back(prior.decode(dist.sample(samples, generator)[:, 0]))
        best = float(iou(shapes, target[None].float().expand_as(shapes)).max())
    return mean, best


def front_end_views(prior, scene: str, seeds, samples: int) -> None:
    """Print, per seed of ``scene``, the completion IoUs of its front-end view as the front end
    placed it and after priors.placement, and the true voxels each grid leaves out."""
    R, voxel = prior.resolution, prior.voxel_size
    rows = []
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            simulate(scene, Path(tmp) / "log", SimulationConfig(seed=seed))
            reader = open_log(Path(tmp) / "log")
            (obs, *_), _ = perceive_log(reader, None)
            groundtruth = GroundTruth.from_log(reader)
        gt_id = match_objects([obs], groundtruth)[obs.object_id]
        around = Placement((R, R, 0)).frame(obs.T_world_grid, voxel)  # 3R × 3R × R about the grid
        total = int(groundtruth.voxels(gt_id, (3 * R, 3 * R, R), voxel, around).sum())
        occ, _ = view_to_prior(obs.known_occupied.values, obs.known_free.values, obs.voxel_size, R, voxel)
        row = []
        for placement in (Placement((0, 0, 0)), prior_placement(prior, orthographic_view(occ)[0])):
            target = groundtruth.voxels(gt_id, (R, R, R), voxel, placement.frame(obs.T_world_grid, voxel))
            generator = torch.Generator().manual_seed(seed)
            ious = completion_ious(prior, target, placement.apply(occ), Placement((0, 0, 0)), generator, samples)
            row.append((*ious, total - int(target.sum())))
        rows.append(row)
        (m0, b0, c0), (m1, b1, c1) = row
        print(
            f"  {scene} seed {seed}: as the front end placed it mean-latent IoU {m0:.3f}, best-of-{samples} {b0:.3f},"
            f" {c0} true voxels outside | placed (dx {placement.shift[0]:+d}) {m1:.3f}, {b1:.3f}, {c1} outside"
        )
    (m0, b0, _), (m1, b1, _) = np.mean(np.array(rows, dtype=float), axis=0)
    ratio = m1 / max(m0, 1e-9)
    print(f"  {scene}: front end {m0:.3f} / {b0:.3f}, placed {m1:.3f} / {b1:.3f} (mean-latent {ratio:.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="pssnet_aab")
    parser.add_argument("--boxes", type=int, default=16)
    parser.add_argument("--samples", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenes", default="shallow_box,deep_box", help="front-end views of these ('' for none)")
    parser.add_argument("--seeds", default="0,1,2", help="of the scenes")
    device_argument(parser)
    args = parser.parse_args()
    check_device(parser, args.device)
    prior = load_prior("pssnet", args.checkpoint, args.device).eval()
    R, voxel = prior.resolution, prior.voxel_size
    rng = np.random.default_rng(args.seed)
    figures = {"home": [], "moved, as seen": [], "moved, placed": []}
    while len(figures["home"]) < args.boxes:
        size = tuple(int(v) for v in rng.integers(3, R // 2, size=3))
        home = front_end_offset(box_block(size), R, voxel)
        room = R - np.array(size)
        if home[0] > room[0]:
            continue  # does not fit where training puts it
        shift = [int(rng.integers(0, room[0] - home[0] + 1)), int(rng.integers(-home[1], room[1] - home[1] + 1))]
        views = []
        for offset in (home, home + np.array([*shift, 0])):
            target = place(box_block(size), R, offset)
            views.append((torch.as_tensor(target), torch.as_tensor(observe(target)[0])))
        runs = [
            ("home", views[0], True),
            ("moved, as seen", views[1], False),
            ("moved, placed", views[1], True),
        ]
        for name, (target, occ), placed in runs:
            placement = training_placement(occ, voxel) if placed else Placement((0, 0, 0))
            generator = torch.Generator().manual_seed(args.seed)
            figures[name].append(completion_ious(prior, target, occ, placement, generator, args.samples))
    print(f"{args.checkpoint}: {args.boxes} boxes, best of {args.samples} samples")
    for name, values in figures.items():
        mean, best = np.mean(values, axis=0)
        print(f"  {name:16s} mean-latent IoU {mean:.3f}   best-of-{args.samples} IoU {best:.3f}")
    ratio = np.mean(figures["moved, placed"], axis=0) / np.maximum(np.mean(figures["moved, as seen"], axis=0), 1e-9)
    print(f"  placed / as seen: mean-latent {ratio[0]:.2f}x, best-of-{args.samples} {ratio[1]:.2f}x")
    seeds = [int(v) for v in args.seeds.split(",") if v]
    for scene in filter(None, args.scenes.split(",")):
        front_end_views(prior, scene, seeds, args.samples)


if __name__ == "__main__":
    main()
