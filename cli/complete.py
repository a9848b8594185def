"""``clasp complete``: sample complete shapes of a perceived object from a shape prior."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import QuietOption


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
    the prior's grid: OBJ's grid (a window of it where the prior's grid spans less) resampled to the
    prior's voxels if they differ, and moved by whole voxels to where the prior expects the object
    (the output's T_world_grid is that grid's frame)."""
    import numpy as np
    import torch

    from clasp_perception import checks
    from clasp_perception.io.atomic import check_output, write_npz
    from clasp_perception.io.objects import read_object
    from clasp_perception.priors.interface import checkpoint_file, load_prior
    from clasp_perception.priors.placement import placed_view
    from clasp_perception.priors.resample import orthographic_view, prior_window, view_to_prior

    checks.count(samples, "--samples")
    checks.seed(seed)
    check_output(out, folder=False, inputs=[obj, checkpoint_file(checkpoint)], suffix=".npz")
    observation = read_object(obj)
    model = load_prior(prior, checkpoint, device).eval()
    observation = prior_window(observation, model.resolution, model.voxel_size)
    # float32 occupancies, written out, plus the decoder's widest layer (about 8 grids a sample)
    checks.memory(36 * samples * model.resolution**3, f"--samples {samples} ({model.resolution}³)")
    occ, _ = view_to_prior(
        observation.known_occupied.values,
        observation.known_free.values,
        observation.voxel_size,
        model.resolution,
        model.voxel_size,
    )
    # the view as the prior was trained to read it, where it was trained to find it
    placement, occ, free = placed_view(model, *orthographic_view(occ))
    with torch.no_grad():
        distribution = model.encode(occ[None].float().to(device), free[None].float().to(device))
        latents = distribution.sample(samples, torch.Generator().manual_seed(seed))[:, 0]
        occupancy = model.decode(latents).float().cpu().numpy()
    write_npz(
        out,
        occupancy=occupancy.astype(np.float32),
        voxel_size=np.float64(model.voxel_size),
        T_world_grid=placement.frame(observation.T_world_grid, model.voxel_size),
        latents=latents.cpu().numpy().astype(np.float32),
    )
    if not quiet:
        typer.echo(f"{samples} completions of {obj.name} from {prior} -> {out}")
