"""``clasp train``: train a shape-prior plugin on data generated from the shape library."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import ForceOption, QuietOption
from clasp_perception.errors import ClaspError


def command(
    plugin: str = typer.Argument(..., help="Shape-prior plugin (see `clasp plugins list`)."),
    dataset: str = typer.Option("aab", "--dataset", help="aab, mugs, pitchers or meshes."),
    out: Path = typer.Option(..., "--out", help="Folder for checkpoints, metrics.csv and train.json."),
    config: str = typer.Option("cpu", "--config", help="Model configuration: cpu, original, or a JSON file."),
    mesh_folder: Optional[Path] = typer.Option(None, "--mesh-folder", help="Dataset 'meshes': your obj/ply/stl files."),
    slit: bool = typer.Option(False, "--slit", help="Slit occlusion in the simulated views."),
    steps: int = typer.Option(1000, "--steps"),
    batch_size: int = typer.Option(16, "--batch-size", help="Per process."),
    lr: float = typer.Option(1e-3, "--lr"),
    seed: int = typer.Option(0, "--seed"),
    val_every: int = typer.Option(250, "--val-every"),
    checkpoint_every: int = typer.Option(250, "--checkpoint-every"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    bf16: bool = typer.Option(False, "--bf16", help="bfloat16 autocast (about 2x faster on CPUs with AMX)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/last.*."),
    init: Optional[str] = typer.Option(
        None, "--init", help="Start from this checkpoint (a .safetensors path or shipped name; same plugin and config)."
    ),
    samples_per_view: int = typer.Option(
        1, "--samples-per-view", help="Best of many: posterior samples decoded per view, the best one trained."
    ),
    hidden_weight: float = typer.Option(
        1.0, "--hidden-weight", help="BCE weight of target voxels the view leaves unknown (1: unweighted)."
    ),
    thin_weight: float = typer.Option(
        1.0, "--thin-weight", help="BCE weight of target voxels on thin parts, e.g. a handle (1: unweighted)."
    ),
    posterior_kl_weight: float = typer.Option(
        1.0,
        "--posterior-kl-weight",
        help="Conditional VAE: scale of the KL's gradient into the posterior encoder (KL balance; 1: plain).",
    ),
    variety_samples: int = typer.Option(
        0,
        "--variety-samples",
        help="Samples of the view's Gaussian decoded per view, their least BCE added (0: none): to cover the hidden.",
    ),
    shape_blocks: Optional[Path] = typer.Option(
        None,
        "--shape-blocks",
        help="Training shapes voxelized beforehand (python -m clasp_perception.priors.blocks): no open3d needed.",
    ),
    data_workers: int = typer.Option(
        0, "--data-workers", help="Processes making training batches ahead of the steps (0: none); same weights."
    ),
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """Train PLUGIN on views simulated as in the paper's A.1; runs under `torchrun --nproc_per_node=N`
    too (DDP: gloo on CPU, nccl on GPU)."""
    from clasp_perception import checks, registry
    from clasp_perception.io.atomic import check_output
    from clasp_perception.priors.data import DataConfig
    from clasp_perception.priors.interface import checkpoint_file
    from clasp_perception.priors.train import TrainConfig, end_worker, train

    cls = registry.load("shape_priors", plugin)
    if config in ("cpu", "original"):
        model = getattr(cls.config_class, config)()
    else:
        try:
            model = cls.config_class.from_dict(json.loads(Path(config).read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise ClaspError(f"cannot read the model configuration ({exc})", config) from None
    if steps < 1 or batch_size < 1:
        raise ClaspError(f"--steps and --batch-size must be positive, got {steps} and {batch_size}")
    checks.seed(seed)
    # OUT is filled in place (to resume): a previous training folder (train.json) or a clasp
    # output is written into; any other folder of files only with --force
    check_output(
        out,
        folder=True,
        inputs=[
            mesh_folder,
            Path(config) if config not in ("cpu", "original") else None,
            checkpoint_file(init),
            shape_blocks,
        ],
        force=force or (out / "train.json").is_file(),
    )
    data = DataConfig(
        dataset=dataset,
        resolution=model.resolution,
        voxel_size=model.voxel_size,
        mesh_folder=mesh_folder,
        slit=slit,
        seed=seed,
    )
    settings = TrainConfig(
        plugin=plugin,
        data=data,
        model=model.to_dict(),
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        val_every=val_every,
        checkpoint_every=checkpoint_every,
        device=device,
        bf16=bf16,
        init=init,
        samples_per_view=samples_per_view,
        hidden_weight=hidden_weight,
        thin_weight=thin_weight,
        posterior_kl_weight=posterior_kl_weight,
        variety_samples=variety_samples,
        data_workers=data_workers,
        shape_blocks=shape_blocks,
    )
    if quiet:
        figures = train(settings, out, resume)
    else:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(
            TextColumn("training"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[loss]}"),
            transient=True,
        ) as bar:
            task = bar.add_task("train", total=steps, loss="")
            figures = train(
                settings,
                out,
                resume,
                progress=lambda step, logs: bar.update(
                    task, completed=step, loss=" ".join(f"{k} {v:.4g}" for k, v in logs.items())
                ),
            )
        typer.echo(f"validation after {steps} steps: {figures} -> {out}")
    end_worker()  # under torchrun: leave before the interpreter's teardown (priors.train.end_worker)
