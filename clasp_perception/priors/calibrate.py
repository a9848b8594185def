"""Calibrate the spread of a trained prior's view Gaussian, so that its samples cover what views hide.

A VAE's encoder can be far too sure of itself: for a mug whose handle the view hides, latents
that decode the true complete shape lie about 100 σ from the view's mean (Mahalanobis norm over
200 dims, where a sample lies about 14 σ out), so samples never put the handle anywhere but
straight behind. This command measures that and writes a checkpoint whose ``latent_scale``
widens the σ per latent dimension (``VoxelVAE.encode`` applies it; sampling and CLASP's prior
term both see it):

1. **Per-dimension spread.** For ``--fit-views`` training views, a latent is fitted to the
   complete shape from the view's mean (Adam on the decode's BCE, ``--fit-steps`` at
   ``--fit-lr``). ``s_d`` = the root mean square over views of (fit − mean) / σ in dimension d.
2. **Overall factor.** The scale is c · s. c is the largest of 1.0, 0.9, …, 0.1 whose best-of-N
   IoU on ``--select-views`` validation views (from index ``--select-first``, past the 32 that
   ``priors.evaluate`` reports on) stays at or above ``--iou-floor``.

    python -m clasp_perception.priors.calibrate PLUGIN CHECKPOINT --dataset mugs --out PATH
        [--fit-views 24] [--fit-steps 200] [--fit-lr 0.05] [--select-views 64] [--select-first 32]
        [--samples 100] [--iou-floor 0.8]

It prints the figures and writes PATH.safetensors + PATH.json (the same weights; the JSON adds
"latent_scale" and "calibration": the checkpoint it came from, the spread's quantiles, every
factor tried with its figures, the settings).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import check_output
from clasp_perception.priors.data import DataConfig, make_batch
from clasp_perception.priors.evaluate import held_out_iou
from clasp_perception.priors.interface import checkpoint_file, load_prior
from clasp_perception.priors.placement import placed_view

FACTORS = tuple(round(1.0 - 0.1 * i, 1) for i in range(10))  # 1.0 … 0.1, largest first


def fitted_spread(prior, data: DataConfig, views: int, steps: int, lr: float) -> torch.Tensor:
    """(D,) root mean square over ``views`` training views (random shapes and turns) of
    (z* − μ) / σ, z* the latent fitted to the complete shape from the view's mean μ (Adam on the
    decode's summed BCE, ``steps`` at ``lr``), σ the view's Gaussian's (the prior as it is). Each
    view is encoded at the training placement, as CLASP and clasp complete encode."""
    batch = make_batch(data, range(views), "train")
    squares = []
    for i in range(views):
        occupied, free = batch["known_occupied"][i] > 0.5, batch["known_free"][i] > 0.5
        placement, occupied, free = placed_view(prior, occupied, free)
        target = placement.apply(batch["target"][i])[None]
        with torch.no_grad():
            dist = prior.encode(occupied[None].float(), free[None].float())
        latent = dist.mean.clone().requires_grad_(True)
        optimizer = torch.optim.Adam([latent], lr=lr)
        for _ in range(steps):
            optimizer.zero_grad()
            F.binary_cross_entropy_with_logits(prior.decode_logits(latent), target, reduction="sum").backward()
            optimizer.step()
        squares.append((((latent.detach() - dist.mean) / torch.exp(0.5 * dist.log_var)) ** 2)[0])
    return torch.stack(squares).mean(0).sqrt()


def choose_factor(prior, spread: torch.Tensor, data: DataConfig, views: int, first: int, samples: int, floor: float):
    """The largest c of FACTORS whose best-of-``samples`` IoU on validation views [first, first +
    views) with ``latent_scale`` c · ``spread`` is ≥ ``floor``, and every tried c's figures; the
    prior keeps that scale. ClaspError if none keeps the floor."""
    tried = []
    for factor in FACTORS:
        prior.latent_scale.copy_(factor * spread)
        figures = held_out_iou(prior, data, views, samples, first=first)
        tried.append({"factor": factor, **figures})
        print(json.dumps(tried[-1]), flush=True)
        if figures["best_of_n_iou"] >= floor:
            return factor, tried
    prior.latent_scale.fill_(1.0)
    raise ClaspError(f"no factor of {FACTORS[0]}–{FACTORS[-1]} keeps best-of-{samples} IoU ≥ {floor}")


def check_outputs(out: Path, checkpoint: str) -> None:
    """Refuse an ``out`` (PATH[.safetensors], and its .json) that would replace the input
    ``checkpoint`` (a path or a shipped name) or its JSON."""
    from clasp_perception.plugins.voxel_vae import WEIGHTS_DIR

    source = checkpoint_file(checkpoint) or WEIGHTS_DIR / f"{checkpoint}.safetensors"
    tensors = out if out.suffix == ".safetensors" else out.with_name(out.name + ".safetensors")
    for path in (tensors, tensors.with_suffix(".json")):
        check_output(path, folder=False, inputs=[source, source.with_suffix(".json")])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plugin")
    parser.add_argument("checkpoint")
    parser.add_argument("--dataset", default="aab")
    parser.add_argument("--out", type=Path, required=True, help="the calibrated checkpoint: PATH[.safetensors]")
    parser.add_argument("--fit-views", type=int, default=24)
    parser.add_argument("--fit-steps", type=int, default=200)
    parser.add_argument("--fit-lr", type=float, default=0.05)
    parser.add_argument("--select-views", type=int, default=64)
    parser.add_argument("--select-first", type=int, default=32)
    parser.add_argument("--samples", type=int, default=100)
    parser.add_argument("--iou-floor", type=float, default=0.8)
    args = parser.parse_args()
    try:
        for name in ("fit_views", "fit_steps", "select_views", "samples"):
            if getattr(args, name) < 1:
                raise ClaspError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
        prior = load_prior(args.plugin, args.checkpoint).eval()
        check_outputs(args.out, args.checkpoint)
        if not hasattr(prior, "latent_scale") or not hasattr(prior, "save"):
            raise ClaspError(f"shape prior '{args.plugin}' has no latent_scale to calibrate")
        if prior.calibrated:
            raise ClaspError(f"checkpoint '{args.checkpoint}' is calibrated already: calibrate the one it came from")
        for param in prior.parameters():
            param.requires_grad_(False)
        data = DataConfig(dataset=args.dataset, resolution=prior.resolution, voxel_size=prior.voxel_size)
        spread = fitted_spread(prior, data, args.fit_views, args.fit_steps, args.fit_lr)
        quantiles = dict(
            zip(("min", "p10", "median", "p90", "max"), np.percentile(spread.numpy(), [0, 10, 50, 90, 100]))
        )
        print(json.dumps({"spread": {k: round(float(v), 3) for k, v in quantiles.items()}}), flush=True)
        factor, tried = choose_factor(
            prior, spread, data, args.select_views, args.select_first, args.samples, args.iou_floor
        )
    except ClaspError as exc:
        raise SystemExit(f"error: {exc}") from None
    calibration = {
        "from": str(args.checkpoint),
        "dataset": args.dataset,
        "spread": {k: float(v) for k, v in quantiles.items()},
        "factor": factor,
        "tried": tried,
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
    }
    extra = {"unknown_columns": True} if getattr(prior, "unknown_columns", False) else {}
    path = prior.save(args.out, {**extra, "calibration": calibration})
    print(f"-> {path} (latent_scale = {factor} × the fitted spread)")


if __name__ == "__main__":
    main()
