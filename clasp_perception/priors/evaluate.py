"""Held-out figures of a trained prior (the figures of its model card). Every view is encoded
at the training placement and its completions mapped back (priors.placement), as in use.

- best-of-N IoU: for held-out noisy views, the best IoU (threshold 0.5) among N sampled
  completions, averaged over views; and the IoU of the mean latent's completion (with --slit
  also on the same views with a slit of unseen columns, priors.data.observe);
- face-on ambiguity: for boxes seen face-on, the spread (10th–90th percentile, voxels) of the
  sampled depth along the viewing axis, and how far the sampled visible face moves;
- hidden-handle ambiguity (mugs, pitchers): for shapes whose handle points away from the camera,
  the fraction of samples with a handle behind the body, the spread of the sampled back end along
  the view, and how far the sampled visible front moves; and for shapes turned with the handle
  anywhere in the hidden half, seen through noisy views as in training, the fraction of samples
  with a handle behind the body's silhouette and the spread of the sampled handle's angle.

    python -m clasp_perception.priors.evaluate PLUGIN CHECKPOINT [--dataset aab|mugs|pitchers]
        [--views 32] [--samples 100] [--slit]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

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
from clasp_perception.priors.placement import placed_view
from clasp_perception.simulation import shapes as shape_library


def _complete(prior, known_occupied, known_free, samples: int, generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Completions of one orthographic view (R, R, R) (bool or 0/1), encoded at the training
    placement (priors.placement) as clasp complete and the CLASP stage encode, mapped back onto
    the view's voxels: ``samples`` sampled ones (samples, R, R, R) and the mean latent's
    (1, R, R, R), occupancy probabilities."""
    placement, occ, free = placed_view(prior, known_occupied > 0.5, known_free > 0.5)
    dist = prior.encode(occ[None].float(), free[None].float())
    sampled = placement.back(prior.decode(dist.sample(samples, generator)[:, 0]))
    return sampled, placement.back(prior.decode(dist.mean))


def _iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    inter = (a & b).flatten(-3).sum(-1).float()
    union = (a | b).flatten(-3).sum(-1).float()
    return inter / union.clamp(min=1)


@torch.no_grad()
def held_out_iou(prior, data: DataConfig, views: int = 32, samples: int = 100, seed: int = 0, first: int = 0) -> dict:
    """Mean best-of-``samples`` IoU and mean-latent IoU over ``views`` validation views (from
    index ``first``)."""
    batch = make_batch(data, range(first, first + views), "val")
    generator = torch.Generator().manual_seed(seed)
    best, mean_iou = [], []
    for i in range(views):
        shapes, mean = _complete(prior, batch["known_occupied"][i], batch["known_free"][i], samples, generator)
        target = batch["target"][i] > 0.5
        best.append(_iou(shapes > 0.5, target).max().item())
        mean_iou.append(_iou(mean > 0.5, target[None]).item())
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
        shapes = (_complete(prior, torch.as_tensor(occ), torch.as_tensor(free), samples, generator)[0] > 0.5).numpy()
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


HANDLE_MARGIN = 0.014
"""m: how far outside a cup's body occupancy must lie to count as a handle, at least one voxel:
one voxel of the 14 mm grids, two of a 7 mm one, where a body completed one voxel too wide would
otherwise count as a handle behind it."""


def _margin(voxel_size: float) -> int:
    """Voxels of HANDLE_MARGIN on a grid of ``voxel_size``, at least 1."""
    return max(1, round(HANDLE_MARGIN / voxel_size))


def _spread(values: np.ndarray) -> float:
    return float(np.percentile(values, 90) - np.percentile(values, 10))


@torch.no_grad()
def hidden_handle_spread(prior, shapes: str = "mugs", count: int = 8, samples: int = 100, seed: int = 0) -> dict:
    """Sampled completions of ``count`` mugs or pitchers (``shapes``; drawn afresh from the shape
    library, not the training pool) turned so that the handle (shape frame +y) points along +x,
    away from the orthographic view, and seen noise-free. Along the rows through the body's axis at
    the handle's height (a 3 × 3 bundle): the fraction of samples with occupancy more than
    HANDLE_MARGIN behind the body's back wall (the true shape has its handle there), the 10th–90th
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
        sampled = (_complete(prior, torch.as_tensor(occ), torch.as_tensor(free), samples, generator)[0] > 0.5).numpy()
        y, z = offset[1] + block.shape[1] // 2, int(shape.params["handle_z"] / voxel)
        p = shape.params  # the body tapers from radius at the bottom to top_radius at the rim
        body = p["radius"] + p["radius"] + (p["top_radius"] - p["radius"]) * p["handle_z"] / p["height"]
        wall = offset[0] + int(np.ceil(body / voxel)) - 1  # the body's last voxel at the handle's height
        rows = sampled[:, :, y - 1 : y + 2, z - 1 : z + 2].any(axis=(2, 3))  # (samples, x)
        truth = target[:, y - 1 : y + 2, z - 1 : z + 2].any(axis=(1, 2))
        beyond = wall + 1 + _margin(voxel)
        if not truth[beyond:].any():
            continue  # this mug's handle does not reach past the margin behind the wall at this resolution
        filled = rows.any(axis=1)
        with_handle.append(float(rows[:, beyond:].any(axis=1).mean()))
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


def handle_regions(params: dict, axis, resolution: int, voxel_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For a cup of the shape library (``params``, m) whose body axis crosses the grid floor at
    ``axis`` (2,) (grid x, y in voxel units, voxel centres at index + 0.5): ``behind`` (R, R, R)
    bool, the voxels beyond the axis along the view (+x) at the handle's height range whose centre
    is more than HANDLE_MARGIN (at least a voxel) outside the body's radius at its height; ``hidden``, those of them
    behind the body's silhouette (within half a voxel of its radius in y); and ``angle`` (R, R)
    degrees, each column's direction about the axis (0 along +x, +90 along +y)."""
    r, v = resolution, voxel_size
    centres = np.arange(r) + 0.5
    dx, dy = centres[:, None] - axis[0], centres[None, :] - axis[1]  # (R, R)
    z = centres * v  # m
    radius = (params["radius"] + (params["top_radius"] - params["radius"]) * z / params["height"]) / v  # (R,)
    reach = params["handle_radius"] + params["handle_thickness"] / 2
    level = np.abs(z - params["handle_z"]) <= reach + v / 2
    behind = (np.hypot(dx, dy)[:, :, None] > radius + _margin(v)) & (dx[:, :, None] > 0) & level
    hidden = behind & (np.abs(dy)[:, :, None] <= radius + 0.5)
    return behind, hidden, np.degrees(np.arctan2(dy, dx))


def handle_angles(sampled: np.ndarray, behind: np.ndarray, angle: np.ndarray, towards: float) -> np.ndarray:
    """(S,) degrees about the body axis, relative to ``towards`` and wrapped to [−180, 180), of
    the centroid of each sample's voxels in ``behind`` (sampled (S, R, R, R) bool; masks of
    :func:`handle_regions`); NaN for a sample with none."""
    columns = (sampled & behind).sum(axis=3).astype(float)  # (S, R, R) voxels per column
    rad = np.radians(angle - towards)
    x, y = (columns * np.cos(rad)).sum((1, 2)), (columns * np.sin(rad)).sum((1, 2))
    found = columns.sum((1, 2)) > 0
    return np.where(found, np.degrees(np.arctan2(y, x)), np.nan)


@torch.no_grad()
def hidden_handle_turned(
    prior, shapes: str = "mugs", count: int = 8, samples: int = 100, max_yaw: float = 60.0, seed: int = 0
) -> dict:
    """Sampled completions of ``count`` fresh mugs or pitchers (``shapes``) turned so that the
    handle points within ±``max_yaw`` degrees (uniform) of straight away from the view (+x), seen
    through noisy views as in training (σ of DataConfig's default at the prior's grid). Per shape,
    with the regions of :func:`handle_regions`: the fraction of samples with occupancy in the
    hidden region ("samples_with_hidden_handle", averaged over the shapes whose true handle reaches
    it) and, over those samples, the 10th–90th percentile spread of the sampled handle's angle
    (:func:`handle_angles`; averaged over the shapes with two such samples or more). Over the same
    shapes, against the true handle's angle by the same measure: the fraction whose true angle lies
    within the samples' 10th–90th percentiles ("true_angle_covered": whether the disagreement
    spans the truth, which a spread alone does not say), and the mean of each shape's median
    absolute difference between a sample's angle and the truth ("handle_angle_error_deg")."""
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    r, voxel = prior.resolution, prior.voxel_size
    sigma = DataConfig(dataset=shapes, resolution=r, voxel_size=voxel).sigma
    factory = {"mugs": shape_library.mug, "pitchers": shape_library.pitcher}[shapes]
    with_handle, spreads, covered, errors = [], [], [], []
    for i in range(count):
        shape = factory(np.random.default_rng([seed, 1000 + i]))
        towards = float(rng.uniform(-max_yaw, max_yaw))
        a = np.radians(towards - 90.0)  # R_z(a) turns the handle (+y) to ``towards``
        turn = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        voxelizer = MeshVoxelizer(shape.mesh)
        block = voxelizer.block(voxel, turn)
        offset = np.minimum(front_end_offset(block, r, voxel), r - np.array(block.shape))  # inside, as in training
        target = place(block, r, offset)
        lo = (voxelizer.vertices @ turn.T).min(axis=0)  # the block's corner, shape frame (axis at 0)
        behind, hidden, angle = handle_regions(shape.params, offset[:2] - lo[:2] / voxel, r, voxel)
        if not (target & hidden).any():
            continue  # this shape's handle does not reach behind the body's silhouette at this resolution
        occ, free = observe(target, rng, noise_sigma=sigma, slit=False)
        sampled = (_complete(prior, torch.as_tensor(occ), torch.as_tensor(free), samples, generator)[0] > 0.5).numpy()
        handle = (sampled & hidden).any(axis=(1, 2, 3))
        with_handle.append(float(handle.mean()))
        if handle.sum() >= 2:
            angles = handle_angles(sampled[handle], behind, angle, towards)
            true = handle_angles(target[None], behind, angle, towards)[0]
            spreads.append(_spread(angles))
            covered.append(float(np.percentile(angles, 10) <= true <= np.percentile(angles, 90)))
            errors.append(float(np.median(np.abs((angles - true + 180.0) % 360.0 - 180.0))))
    return {
        "samples_with_hidden_handle": float(np.mean(with_handle)) if with_handle else float("nan"),
        "handle_angle_spread_deg": float(np.mean(spreads)) if spreads else 0.0,
        "true_angle_covered": float(np.mean(covered)) if covered else float("nan"),
        "handle_angle_error_deg": float(np.mean(errors)) if errors else float("nan"),
        "noise_sigma_voxels": sigma,
        "max_yaw_deg": max_yaw,
        "shapes": len(with_handle),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plugin")
    parser.add_argument("checkpoint")
    parser.add_argument("--dataset", default="aab")
    parser.add_argument("--views", type=int, default=32)
    parser.add_argument("--samples", type=int, default=100)
    parser.add_argument("--slit", action="store_true", help="also on held-out views with a slit of unseen columns")
    args = parser.parse_args()
    prior = load_prior(args.plugin, args.checkpoint).eval()
    data = DataConfig(dataset=args.dataset, resolution=prior.resolution, voxel_size=prior.voxel_size)
    figures = {"held_out": held_out_iou(prior, data, args.views, args.samples)}
    if args.slit:
        figures["held_out_slit"] = held_out_iou(prior, replace(data, slit=True), args.views, args.samples)
    if args.dataset == "aab":
        figures["face_on"] = face_on_spread(prior, prior.resolution, samples=args.samples)
    if args.dataset in ("mugs", "pitchers"):
        figures["hidden_handle"] = hidden_handle_spread(prior, args.dataset, samples=args.samples)
        figures["hidden_handle_turned"] = hidden_handle_turned(prior, args.dataset, samples=args.samples)
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
