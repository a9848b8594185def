"""Training shape priors on data made on the fly, on CPU or GPU, alone or under torchrun (DDP).

A trainable prior (priors.interface.TrainablePrior) provides ``configure_optimizers(lr)``,
``training_step(batch, optimizers)`` (forward, backward and optimizer steps; returns scalar
losses), ``validation_metrics(batch, n_samples)`` and ``save(path, extra)``. Under ``torchrun
--nproc_per_node=N`` every process builds the same initial weights from the seed, takes its own
disjoint slice of each step's samples, and the optimizers average gradients across processes
before stepping (gloo on CPU, nccl on GPU); rank 0 alone validates and writes.

Output folder: ``last.safetensors`` + ``last.json`` (weights, config, step), ``last.optim.safetensors``
(optimizer state, for ``resume``), ``best.safetensors`` + ``best.json`` (best validation IoU),
``metrics.csv`` (step, losses, validation figures) and ``train.json`` (the settings).
"""

from __future__ import annotations

import csv
import inspect
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import safetensors.torch
import torch
import torch.distributed as dist

from clasp_perception import registry
from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import atomic_file, mark_output, write_json
from clasp_perception.priors.data import DataConfig, make_batch
from clasp_perception.priors.interface import TrainablePrior


@dataclass
class TrainConfig:
    """plugin: shape-prior entry-point name. model: the plugin's config dict (None: its default).
    steps, batch_size (per process), lr, seed. val_every / checkpoint_every: steps. val_size:
    held-out samples; val_samples: N of the best-of-N IoU. bf16: train under bfloat16 autocast
    (about 2x faster on CPUs with AMX). init: a checkpoint (path or shipped name) of the same
    plugin and model config to start from instead of the seed's weights. samples_per_view,
    hidden_weight, thin_weight: the best-of-many objective of priors that have one (PSSNet): K
    posterior samples decoded per view, the best one's reconstruction trained, the weight of
    target-occupied voxels the view leaves unknown, and that of target voxels on thin parts (a
    handle; plugins.voxel_vae.thin_voxels); 1, 1.0 and 1.0: the plain loss. posterior_kl_weight:
    with a posterior encoder (a conditional VAE), the scale of the KL's gradient into it, its value
    and its pull on the view's Gaussian kept (KL balance; 1.0: the plain loss). variety_samples: M
    samples of the view's Gaussian decoded per view, the least of their BCEs added (0: none), so
    that test-time samples cover what views hide. data_workers: processes
    that make the training batches ahead of the steps (0: the training process makes each one
    itself); the batches, and so the weights, are the same for any number. shape_blocks: a
    priors.blocks file of the training shapes, read instead of voxelizing (for hosts without open3d;
    the same samples)."""

    plugin: str = "pssnet"
    data: DataConfig = field(default_factory=DataConfig)
    model: dict | None = None
    steps: int = 1000
    batch_size: int = 16
    lr: float = 1e-3
    seed: int = 0
    val_every: int = 250
    val_size: int = 32
    val_samples: int = 10
    checkpoint_every: int = 250
    device: str = "cpu"
    bf16: bool = False
    init: str | None = None
    samples_per_view: int = 1
    hidden_weight: float = 1.0
    thin_weight: float = 1.0
    posterior_kl_weight: float = 1.0
    variety_samples: int = 0
    data_workers: int = 0
    shape_blocks: str | None = None

    def __post_init__(self) -> None:
        if self.shape_blocks is not None:
            self.shape_blocks = str(self.shape_blocks)
        if isinstance(self.data_workers, bool) or not isinstance(self.data_workers, int) or self.data_workers < 0:
            raise ClaspError(f"data_workers must be a whole number >= 0, got {self.data_workers!r}")
        if isinstance(self.samples_per_view, bool) or not isinstance(self.samples_per_view, int):
            raise ClaspError(f"samples_per_view must be an integer, got {self.samples_per_view!r}")
        if self.samples_per_view < 1:
            raise ClaspError(f"samples_per_view must be at least 1, got {self.samples_per_view}")
        if isinstance(self.variety_samples, bool) or not isinstance(self.variety_samples, int):
            raise ClaspError(f"variety_samples must be an integer, got {self.variety_samples!r}")
        if self.variety_samples < 0:
            raise ClaspError(f"variety_samples must be 0 or more, got {self.variety_samples}")
        for name in ("hidden_weight", "thin_weight", "posterior_kl_weight"):
            weight = getattr(self, name)
            number = isinstance(weight, (int, float)) and not isinstance(weight, bool)
            if not number or not math.isfinite(weight) or weight <= 0:
                raise ClaspError(f"{name} must be a positive number, got {weight!r}")
            setattr(self, name, float(weight))
        if self.init is not None:
            self.init = str(self.init)

    def objective(self) -> dict:
        """The keyword arguments of ``training_step`` for the best-of-many objective ({} for the
        plain loss, which every trainable prior has)."""
        plain = {
            "samples_per_view": 1,
            "hidden_weight": 1.0,
            "thin_weight": 1.0,
            "posterior_kl_weight": 1.0,
            "variety_samples": 0,
        }
        return {k: getattr(self, k) for k in plain if getattr(self, k) != plain[k]}

    def to_dict(self) -> dict:
        settings = asdict(self)
        settings["data"] = {k: str(v) if isinstance(v, Path) else v for k, v in settings["data"].items()}
        return settings


class _AveragedGradients:
    """An optimizer whose step first averages its parameters' gradients over the process group."""

    def __init__(self, optimizer: torch.optim.Optimizer, world_size: int):
        self.optimizer, self.world_size = optimizer, world_size

    def step(self, *args, **kwargs):
        for group in self.optimizer.param_groups:
            for p in group["params"]:
                if p.grad is not None:
                    dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
                    p.grad /= self.world_size
        return self.optimizer.step(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.optimizer, name)


class StepBatches(torch.utils.data.Dataset):
    """Item i: the training batch of step ``start`` + i for process ``rank`` of ``world_size``,
    samples (step · world_size + rank) · batch_size onwards of the train split (priors.data
    makes each sample from its own seed, so a batch is the same wherever it is made)."""

    def __init__(self, config: TrainConfig, start: int, world_size: int, rank: int):
        self.data, self.batch_size, self.blocks = config.data, config.batch_size, config.shape_blocks
        self.start, self.steps, self.world_size, self.rank = start, config.steps, world_size, rank

    def __len__(self) -> int:
        return max(0, self.steps - self.start)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        first = ((self.start + i) * self.world_size + self.rank) * self.batch_size
        return make_batch(self.data, range(first, first + self.batch_size), "train", self.blocks)


def training_batches(config: TrainConfig, start: int, world_size: int = 1, rank: int = 0, pin: bool = False):
    """An iterator over the batches of steps ``start``..config.steps − 1 (:class:`StepBatches`),
    made by ``config.data_workers`` processes ahead of use, or in this process when 0. Workers
    are spawned rather than forked, so each starts clean instead of inheriting this process's
    open3d scenes and thread pools."""
    batches = StepBatches(config, start, world_size, rank)
    if config.data_workers == 0:
        return (batches[i] for i in range(len(batches)))
    loader = torch.utils.data.DataLoader(
        batches,
        batch_size=None,
        num_workers=config.data_workers,
        prefetch_factor=4,
        pin_memory=pin,
        multiprocessing_context="spawn",
    )
    return iter(loader)


def build_prior(config: TrainConfig):
    """A freshly initialised prior of ``config.plugin`` (same weights for the same seed); ClaspError
    if it cannot be trained with ``config.objective()``."""
    cls = registry.load("shape_priors", config.plugin)
    if not (isinstance(cls, type) and issubclass(cls, TrainablePrior)):
        raise ClaspError(f"shape prior '{config.plugin}' cannot be trained (not a TrainablePrior)")
    if missing := sorted(set(config.objective()) - set(inspect.signature(cls.training_step).parameters)):
        raise ClaspError(f"shape prior '{config.plugin}' has no best-of-many objective ({', '.join(missing)})")
    torch.manual_seed(config.seed)
    model_config = cls.config_class.from_dict(config.model) if config.model is not None else None
    return cls(model_config) if model_config is not None else cls()


def _start_from(prior, init: str) -> None:
    """Load the weights of checkpoint ``init`` (path or shipped name) into ``prior``
    (TrainablePrior.start_from); ClaspError naming it if they do not fit."""
    try:
        prior.start_from(type(prior).load(init))
    except ClaspError as exc:
        raise ClaspError(f"init checkpoint {init!r} does not fit: {exc}") from None


def _optimizer_tensors(optimizers) -> tuple[dict[str, torch.Tensor], list]:
    """Optimizer states flattened for safetensors: tensors by key, the rest as JSON-able data."""
    tensors, other = {}, []
    for i, optimizer in enumerate(optimizers):
        state = optimizer.state_dict()
        plain = {}
        for param_id, values in state["state"].items():
            for key, value in values.items():
                if torch.is_tensor(value):
                    tensors[f"{i}.{param_id}.{key}"] = value.detach().cpu().contiguous()
                else:
                    plain.setdefault(str(param_id), {})[key] = value
        other.append({"param_groups": state["param_groups"], "plain": plain})
    return tensors, other


def _load_optimizers(optimizers, tensors: dict[str, torch.Tensor], other: list) -> None:
    for i, optimizer in enumerate(optimizers):
        state: dict = {}
        for key, value in tensors.items():
            index, param_id, name = key.split(".", 2)
            if int(index) == i:
                state.setdefault(int(param_id), {})[name] = value
        for param_id, values in other[i]["plain"].items():
            state.setdefault(int(param_id), {}).update(values)
        optimizer.load_state_dict({"state": state, "param_groups": other[i]["param_groups"]})


def train(config: TrainConfig, out: str | Path, resume: bool = False, progress=None) -> dict:
    """Train and write checkpoints under ``out``; returns the last validation figures.

    progress: optional callable(step, logs) called on rank 0 after each step (e.g. a progress bar).
    """
    out = Path(out)
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if config.device.startswith("cuda") else "gloo")
    device = torch.device(config.device)
    if device.type == "cuda" and world_size > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)

    if config.shape_blocks is not None:  # a wrong file fails before anything is written
        from clasp_perception.priors.blocks import open_blocks

        open_blocks(config.shape_blocks).check(config.data)
    prior = build_prior(config)
    if config.init is not None and not resume:
        _start_from(prior, config.init)
    prior = prior.to(device)
    optimizers = prior.configure_optimizers(config.lr)
    start = 0
    if resume:
        start = _resume(prior, optimizers, out, config)
    stepping = [_AveragedGradients(o, world_size) for o in optimizers] if world_size > 1 else optimizers
    objective = config.objective()
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        mark_output(out)
        write_json(out / "train.json", {**config.to_dict(), "world_size": world_size})
    val_batch = _to(make_batch(config.data, range(config.val_size), "val", config.shape_blocks), device)
    figures: dict = {}
    best = _best_iou(out) if resume else -1.0
    started = time.perf_counter()
    batches = training_batches(config, start, world_size, rank, pin=device.type == "cuda")
    for step, batch in enumerate(batches, start):  # to the end, where a loader shuts its workers down
        batch = _to(batch, device)
        prior.train()
        # the step's own seed (latent sampling in the step uses the global generator): a resumed
        # run continues exactly as an uninterrupted one
        torch.manual_seed(hash((config.seed, step, rank)) & 0x7FFFFFFF)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.bf16):
            logs = prior.training_step(batch, stepping, **objective)
        done = step + 1
        if rank == 0 and (done % config.val_every == 0 or done == config.steps):
            prior.eval()
            generator = torch.Generator().manual_seed(config.seed)
            with torch.no_grad():
                figures = prior.validation_metrics(val_batch, config.val_samples, generator=generator)
            _append_metrics(
                out / "metrics.csv",
                {
                    "step": done,
                    "seconds": round(time.perf_counter() - started, 2),
                    **logs,
                    **{f"val_{k}": v for k, v in figures.items()},
                },
            )
            if figures.get("iou", -1.0) > best:
                best = figures["iou"]
                prior.save(out / "best", {"step": done, "validation": figures, **_view_flags(config)})
        if rank == 0 and (done % config.checkpoint_every == 0 or done == config.steps):
            _checkpoint(prior, optimizers, out, done, {"validation": figures, **_view_flags(config)})
        if rank == 0 and progress is not None:
            progress(done, logs)
    if world_size > 1:
        dist.barrier()
    return figures


def end_worker() -> None:
    """End a torchrun worker once :func:`train` has returned (``clasp train`` does): the process
    group destroyed, output flushed, and the process left by ``os._exit(0)``, before the
    interpreter's teardown. Left to that teardown, a gloo rank aborted after every output was
    written (SIGABRT, "terminate called without an active exception") in about 1 of 10 runs,
    with or without destroy_process_group. Does nothing outside a process group."""
    if not dist.is_initialized():
        return
    dist.destroy_process_group()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


def _view_flags(config: TrainConfig) -> dict:
    """What a checkpoint's JSON says about the views it was trained on: "unknown_columns" for
    views with slits (the prior reads unseen columns as unknown, ShapePrior.unknown_columns)."""
    return {"unknown_columns": True} if config.data.slit else {}


def _checkpoint(prior, optimizers, out: Path, step: int, extra: dict) -> None:
    tensors, other = _optimizer_tensors(optimizers)
    with atomic_file(out / "last.optim.safetensors", "wb") as f:
        f.write(safetensors.torch.save(tensors, metadata={"other": json.dumps(other), "step": str(step)}))
    prior.save(out / "last", {"step": step, **extra})


def _resume(prior, optimizers, out: Path, config: TrainConfig) -> int:
    """Load last.* from ``out``; returns the step to continue from. Refuses other settings."""
    meta_path = out / "last.json"
    if not meta_path.is_file():
        raise ClaspError("nothing to resume: no last.json", out)
    meta = json.loads(meta_path.read_text())
    saved = json.loads((out / "train.json").read_text()) if (out / "train.json").is_file() else {}
    mine = json.loads(json.dumps(config.to_dict()))  # as written to train.json (tuples become lists)
    if saved:
        saved.setdefault("thin_weight", 1.0)  # a train.json written before the options
        saved.setdefault("posterior_kl_weight", 1.0)
        saved.setdefault("variety_samples", 0)
    compared = (
        "plugin",
        "data",
        "model",
        "batch_size",
        "lr",
        "seed",
        "samples_per_view",
        "hidden_weight",
        "thin_weight",
        "posterior_kl_weight",
        "variety_samples",
    )
    differing = [k for k in compared if k in saved and saved[k] != mine[k]]
    if differing:
        raise ClaspError(f"cannot resume with different settings: {', '.join(differing)}", out / "train.json")
    loaded = type(prior).load(out / "last.safetensors", prior_device(prior))
    prior.load_state_dict(loaded.state_dict())
    with safetensors.safe_open(str(out / "last.optim.safetensors"), "pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
        other = json.loads(f.metadata()["other"])
    _load_optimizers(optimizers, tensors, other)
    return int(meta["step"])


def prior_device(prior) -> torch.device:
    return next(prior.parameters()).device


def _best_iou(out: Path) -> float:
    path = out / "best.json"
    return json.loads(path.read_text()).get("validation", {}).get("iou", -1.0) if path.is_file() else -1.0


def _append_metrics(path: Path, row: dict) -> None:
    """Append ``row`` to metrics.csv (header from the first row)."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)
