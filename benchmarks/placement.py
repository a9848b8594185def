"""Completion IoU of boxes moved on the grid floor, with and without priors.placement.

Boxes of random sizes are seen as training sees them (orthographic, noise-free), once where
training places objects and once moved by a random (dx, dy) that keeps them inside the grid, dx
away from the camera (priors.placement leaves objects nearer the camera where they are). Each
view is completed by the shipped box prior (mean latent, and best of 100 samples) straight from the
moved view (the baseline) and after moving it to the training placement and the samples back.
Prints the mean IoU of each and their ratio.

    python benchmarks/placement.py --boxes 16
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from clasp_perception.plugins.voxel_vae import iou

from clasp_perception.priors.data import box_block, front_end_offset, observe, place
from clasp_perception.priors.interface import load_prior
from clasp_perception.priors.placement import Placement, training_placement
from clasp_perception.priors.resample import orthographic_view


def completion_ious(prior, target, occ, placement, generator, samples) -> tuple[float, float]:
    """(mean-latent IoU, best-of-samples IoU) against target of the view occ under placement."""
    view_occ, view_free = orthographic_view(placement.apply(occ))
    with torch.no_grad():
        dist = prior.encode(view_occ[None].float(), view_free[None].float())
        mean = float(iou(placement.back(prior.decode(dist.mean)), target[None].float()))
        shapes = placement.back(prior.decode(dist.sample(samples, generator)[:, 0]))
        best = float(iou(shapes, target[None].float().expand_as(shapes)).max())
    return mean, best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="pssnet_aab")
    parser.add_argument("--boxes", type=int, default=16)
    parser.add_argument("--samples", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    prior = load_prior("pssnet", args.checkpoint).eval()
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


if __name__ == "__main__":
    main()
