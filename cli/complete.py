"""``clasp complete``: sample complete shapes of a perceived object from a shape prior."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from clasp_perception.cli.common import QuietOption

from clasp_perception.errors import ClaspError


def command(
    obj: Path = typer.Argument(..., help="An object file from `clasp perceive` (objects/obj_<id>.npz)."),
    prior: str = typer.Option(..., "--prior", help="Shape-prior plugin name."),
    checkpoint: Optional[str] = typer.Option(None, "--checkpoint", help="Shipped name or .safetensors path."),
    samples: int = typer.Option(10, "--samples", help="Completions to sample."),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("cpu", "--device"),
    out: Path = typer.Option(..., "--out", help="Output .npz: occupancy (N×R×R×R), voxel_size, T_world_grid."),
    quiet: bool = QuietOption,
) -> None:
    """Encode OBJ's view with the prior, sample latents, decode them into occupancy probabilities on
    the prior's grid (same frame T_world_grid as OBJ; OBJ is resampled if its grid differs)."""
    import numpy as np
    import torch

    from clasp_perception.io.atomic import write_npz
    from clasp_perception.io.objects import read_object
    from clasp_perception.priors.interface import load_prior
    from clasp_perception.priors.resample import orthographic_view, view_to_prior

    if samples < 1:
        raise ClaspError(f"--samples must be at least 1, got {samples}")
    observation = read_object(obj)
    model = load_prior(prior, checkpoint, device).eval()
    occ, _ = view_to_prior(
        observation.known_occupied.values,
        observation.known_free.values,
        observation.voxel_size,
        model.resolution,
        model.voxel_size,
    )
    occ, free = orthographic_view(occ)  # the view as the prior was trained to read it
    with torch.no_grad():
        distribution = model.encode(occ[None].float().to(device), free[None].float().to(device))
        latents = distribution.sample(samples, torch.Generator().manual_seed(seed))[:, 0]
        occupancy = model.decode(latents).float().cpu().numpy()
    write_npz(
        out,
        occupancy=occupancy.astype(np.float32),
        voxel_size=np.float64(model.voxel_size),
        T_world_grid=observation.T_world_grid,
        latents=latents.cpu().numpy().astype(np.float32),
    )
    if not quiet:
        typer.echo(f"{samples} completions of {obj.name} from {prior} -> {out}")
