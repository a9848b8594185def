"""Held-out figures of a trained prior (the figures of its model card).

- best-of-N IoU: for held-out noisy views, the best IoU (threshold 0.5) among N sampled
  completions, averaged over views; and the IoU of the mean latent's completion;
- face-on ambiguity: for boxes seen face-on, the spread (10th–90th percentile, voxels) of the
  sampled depth along the viewing axis, and how far the sampled visible face moves;
- hidden-handle ambiguity (mugs, pitchers): for shapes whose handle points away from the camera,
  the fraction of samples with a handle behind the body, the spread of the sampled back end along
  the view, and how far the sampled visible front moves.

    python -m clasp_perception.priors.evaluate PLUGIN CHECKPOINT [--dataset aab|mugs|pitchers]
        [--views 32] [--samples 100]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from clasp_perception.priors.data import (
    DataConfig,
    MeshVoxelizer,
    box_block,
    front_end_offset,
    make_batch,
    observe,
    place,
)
from clasp_perception.priors.interface import load_prior
from clasp_perception.simulation import shapes as shape_library


def _iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    inter = (a & b).flatten(-3).sum(-1).float()
    union = (a | b).flatten(-3).sum(-1).float()
    return inter / union.clamp(min=1)


@torch.no_grad()
def held_out_iou(prior, data: DataConfig, views: int = 32, samples: int = 100, seed: int = 0) -> dict:
    """Mean best-of-``samples`` IoU and mean-latent IoU over ``views`` validation views."""
    batch = make_batch(data, range(views), "val")
    generator = torch.Generator().manual_seed(seed)
    best, mean_iou = [], []
    for i in range(views):
        dist = prior.encode(batch["known_occupied"][i : i + 1], batch["known_free"][i : i + 1])
        target = batch["target"][i] > 0.5
        shapes = prior.decode(dist.sample(samples, generator)[:, 0]) > 0.5
        best.append(_iou(shapes, target).max().item())
        mean_iou.append(_iou(prior.decode(dist.mean) > 0.5, target[None]).item())
    return {
        "best_of_n_iou": float(np.mean(best)),
        "mean_latent_iou": float(np.mean(mean_iou)),
        "views": views,
        "samples": samples,
    }


@torch.no_grad()
def face_on_spread(prior, resolution: int, boxes: int = 8, samples: int = 100, seed: int = 0) -> dict:
    """Depth spread and face motion of sampled completions of boxes seen face-on (noise-free view),
    each placed where the training data and the front end place objects (data.front_end_offset)."""
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    spreads, face_moves = [], []
    r = resolution
    for _ in range(boxes):
        depth, width, height = (int(v) for v in rng.integers(max(1, r // 16), r // 3, size=3))
        block = box_block((depth, width, height))
        x0, y0, _ = (int(v) for v in front_end_offset(block, r, prior.voxel_size))
        target = place(block, r, (x0, y0, 0))
        occ, free = observe(target, rng, noise_sigma=0.0, slit=False)
        dist = prior.encode(torch.as_tensor(occ)[None].float(), torch.as_tensor(free)[None].float())
        shapes = (prior.decode(dist.sample(samples, generator)[:, 0]) > 0.5).numpy()
        column = shapes[:, :, y0 + width // 2, height // 2]  # (samples, x) through the face centre
        filled = column.any(axis=1)
        if not filled.any():
            continue
        front = np.argmax(column[filled], axis=1)
        back = r - np.argmax(column[filled][:, ::-1], axis=1)
        spreads.append(_spread(back - front))
        face_moves.append(float(np.percentile(np.abs(front - x0), 90)))
    return {
        "depth_spread_voxels": float(np.mean(spreads)) if spreads else 0.0,
        "face_motion_voxels": float(np.mean(face_moves)) if face_moves else float("nan"),
        "boxes": boxes,
    }


def _spread(values: np.ndarray) -> float:
    return float(np.percentile(values, 90) - np.percentile(values, 10))


@torch.no_grad()
def hidden_handle_spread(prior, shapes: str = "mugs", count: int = 8, samples: int = 100, seed: int = 0) -> dict:
    """Sampled completions of ``count`` mugs or pitchers (``shapes``; drawn afresh from the shape
    library, not the training pool) turned so that the handle (shape frame +y) points along +x,
    away from the orthographic view, and seen noise-free. Along the rows through the body's axis at
    the handle's height (a 3 × 3 bundle): the fraction of samples with occupancy more than one
    voxel behind the body's back wall (the true shape has its handle there), the 10th–90th
    percentile spread of the sampled back end, and the 90th percentile of how far the sampled front
    moves (voxels)."""
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    r, voxel = prior.resolution, prior.voxel_size
    turn = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # R_z(−90°): +y → +x
    with_handle, back_spreads, front_moves = [], [], []
    factory = {"mugs": shape_library.mug, "pitchers": shape_library.pitcher}[shapes]
    for i in range(count):
        shape = factory(np.random.default_rng([seed, 1000 + i]))
        block = MeshVoxelizer(shape.mesh).block(voxel, turn)
        offset = np.minimum(front_end_offset(block, r, voxel), r - np.array(block.shape))  # inside, as in training
        target = place(block, r, offset)
        occ, free = observe(target, rng, noise_sigma=0.0, slit=False)
        dist = prior.encode(torch.as_tensor(occ)[None].float(), torch.as_tensor(free)[None].float())
        sampled = (prior.decode(dist.sample(samples, generator)[:, 0]) > 0.5).numpy()
        y, z = offset[1] + block.shape[1] // 2, int(shape.params["handle_z"] / voxel)
        p = shape.params  # the body tapers from radius at the bottom to top_radius at the rim
        body = p["radius"] + p["radius"] + (p["top_radius"] - p["radius"]) * p["handle_z"] / p["height"]
        wall = offset[0] + int(np.ceil(body / voxel)) - 1  # the body's last voxel at the handle's height
        rows = sampled[:, :, y - 1 : y + 2, z - 1 : z + 2].any(axis=(2, 3))  # (samples, x)
        truth = target[:, y - 1 : y + 2, z - 1 : z + 2].any(axis=(1, 2))
        if not truth[wall + 2 :].any():
            continue  # this mug's handle does not reach two voxels behind the wall at this resolution
        filled = rows.any(axis=1)
        with_handle.append(float(rows[:, wall + 2 :].any(axis=1).mean()))
        if filled.any():
            back = r - 1 - np.argmax(rows[filled][:, ::-1], axis=1)
            front = np.argmax(rows[filled], axis=1)
            back_spreads.append(_spread(back))
            front_moves.append(float(np.percentile(np.abs(front - np.argmax(truth)), 90)))
    return {
        "samples_with_handle": float(np.mean(with_handle)) if with_handle else float("nan"),
        "back_spread_voxels": float(np.mean(back_spreads)) if back_spreads else 0.0,
        "front_motion_voxels": float(np.mean(front_moves)) if front_moves else float("nan"),
        "shapes": len(with_handle),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plugin")
    parser.add_argument("checkpoint")
    parser.add_argument("--dataset", default="aab")
    parser.add_argument("--views", type=int, default=32)
    parser.add_argument("--samples", type=int, default=100)
    args = parser.parse_args()
    prior = load_prior(args.plugin, args.checkpoint).eval()
    data = DataConfig(dataset=args.dataset, resolution=prior.resolution, voxel_size=prior.voxel_size)
    figures = {"held_out": held_out_iou(prior, data, args.views, args.samples)}
    if args.dataset == "aab":
        figures["face_on"] = face_on_spread(prior, prior.resolution, samples=args.samples)
    if args.dataset in ("mugs", "pitchers"):
        figures["hidden_handle"] = hidden_handle_spread(prior, args.dataset, samples=args.samples)
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
