"""The shape-prior plugin interface.

A shape prior turns a partial view of one object — known-occupied and known-free voxels on its
grid — into a distribution over complete shapes in a latent space, and decodes latents into
occupancy probabilities. Grids are (B, R, R, R), indexed (i, j, k) along the grid's x, y, z, with
the view along +x and the object resting on the xy-plane (see DESIGN.md "Grids and priors must
agree"); the prior states R and its voxel size, and callers resample other grids.

A prior is registered as an entry point of the group ``clasp_perception.shape_priors`` whose
object is a ShapePrior subclass; ``load_prior(name, checkpoint)`` finds it there and loads weights.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import torch

from clasp_perception import registry
from clasp_perception.errors import ClaspError


@dataclass
class LatentDistribution:
    """Diagonal Gaussian over latents: mean and log_var (B, D)."""

    mean: torch.Tensor
    log_var: torch.Tensor

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, B, D) latents: mean + exp(log_var / 2) * eps."""
        eps = torch.randn((n, *self.mean.shape), generator=generator, dtype=self.mean.dtype, device="cpu")
        return self.mean + torch.exp(0.5 * self.log_var) * eps.to(self.mean.device)

    def log_prob(self, latent: torch.Tensor) -> torch.Tensor:
        """(..., B) log-density of latents (..., B, D) under the Gaussian (differentiable)."""
        var = torch.exp(self.log_var)
        return -0.5 * (((latent - self.mean) ** 2) / var + self.log_var + torch.log(torch.tensor(2 * torch.pi))).sum(-1)


class VoxelDecoding:
    """A prior's decoder at some voxels (ShapePrior.decoder_at). ``voxels`` (Q,) long: the voxels
    it evaluates, distinct, flattened (i, j, k) row-major, in the plugin's order: every voxel asked
    for, and possibly others that come at no extra cost. Called on latents (B, D), it gives (B, Q)
    occupancy probabilities at them, differentiable."""

    voxels: torch.Tensor

    @abc.abstractmethod
    def __call__(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, Q) occupancy probabilities at ``voxels`` of latents (B, D)."""


class WholeGridDecoding(VoxelDecoding):
    """The default: decode the whole grid, then pick the voxels asked for (in their order)."""

    def __init__(self, prior: ShapePrior, voxels: torch.Tensor):
        self.prior, self.voxels = prior, voxels.reshape(-1).long()

    def __call__(self, latent: torch.Tensor) -> torch.Tensor:
        return self.prior.decode(latent).flatten(1)[:, self.voxels]


class ShapePrior(abc.ABC, torch.nn.Module):
    """Base class of shape-prior plugins.

    Class attributes a plugin sets: ``name``; ``placed_views``: True (the default) for a prior
    trained with objects where priors.data places them, whose views are moved there before
    encoding (priors.placement), False for one that completes views anywhere on its grid;
    ``unknown_columns``: True for a prior trained on views with unseen columns (priors.data's
    slits), which reads the columns another object hides as unknown (clasp.scene), False (the
    default) for one trained on unoccluded views, to which every column without a seen voxel is
    free (a plugin may set it per checkpoint). Instance attributes: ``resolution`` (R),
    ``voxel_size`` (m), ``latent_dim`` (D).
    """

    name: str = ""
    placed_views: bool = True
    unknown_columns: bool = False
    resolution: int
    voxel_size: float
    latent_dim: int

    @abc.abstractmethod
    def encode(self, known_occupied: torch.Tensor, known_free: torch.Tensor) -> LatentDistribution:
        """Latent distribution (B, D) of views: known_occupied, known_free (B, R, R, R) bool/float."""

    @abc.abstractmethod
    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, R, R, R) occupancy probabilities in [0, 1] of latents (B, D); differentiable."""

    def decoder_at(self, voxels: torch.Tensor) -> VoxelDecoding:
        """The decoder restricted to voxels (Q,) long, distinct, flattened (i, j, k) row-major on
        the R³ grid (:class:`VoxelDecoding`). CLASP's projection builds one per projection and calls it
        at every step, since its loss reads the constraint voxels only. This default decodes the
        whole grid and picks the voxels; a plugin whose decoder can evaluate a voxel subset
        overrides it."""
        return WholeGridDecoding(self, voxels)

    def log_prob(self, latent: torch.Tensor, distribution: LatentDistribution) -> torch.Tensor:
        """(..., B) log-density of latents (..., B, D) under ``distribution`` (CLASP's L_prior)."""
        return distribution.log_prob(latent)

    @classmethod
    @abc.abstractmethod
    def load(cls, checkpoint: str | Path, device: str | torch.device = "cpu") -> ShapePrior:
        """A prior with trained weights: ``checkpoint`` is a shipped checkpoint name or a path to
        a ``.safetensors`` file with its JSON config beside it. Never unpickles anything."""

    @classmethod
    def checkpoints(cls) -> list[str]:
        """Names of the checkpoints this plugin ships."""
        return []

    class_checkpoints: ClassVar[dict[str, str]] = {}
    """Object class (a priors.data dataset: "aab", "mugs", ...) → the shipped checkpoint a sweep
    uses for it by default, where that is not PRIOR_CLASS (experiments.sweep.parse_checkpoints)."""


class TrainablePrior(ShapePrior):
    """A shape prior that ``clasp train`` (clasp_perception.priors.train) can train; a third-party
    plugin implements this to be trainable without importing a built-in one.

    Class attribute ``config_class``: its config dataclass, with ``from_dict(dict)`` (ClaspError on
    bad values), ``to_dict()`` and classmethods for named presets (``clasp train --config NAME``
    calls ``config_class.NAME()``). ``__init__(config=None)`` builds freshly initialised weights
    (from torch's global seed); instances keep ``config``. Batches are dicts of tensors with keys
    "known_occupied", "known_free", "target" (B, R, R, R) float and "box_corners" (B, 8, 3)."""

    config_class: ClassVar[type]
    config: Any

    @abc.abstractmethod
    def configure_optimizers(self, lr: float = 1e-3) -> list[torch.optim.Optimizer]:
        """The optimizers ``training_step`` steps, in its order."""

    @abc.abstractmethod
    def training_step(
        self, batch: dict[str, torch.Tensor], optimizers: list[torch.optim.Optimizer]
    ) -> dict[str, float]:
        """One forward, backward and step of every optimizer on ``batch``; the loss terms. A
        prior with the best-of-many objective also takes ``samples_per_view``, ``hidden_weight``,
        ``thin_weight``, ``posterior_kl_weight`` and ``variety_samples`` keywords
        (priors.train.TrainConfig.objective)."""

    @abc.abstractmethod
    def validation_metrics(
        self, batch: dict[str, torch.Tensor], n_samples: int = 10, generator: torch.Generator | None = None
    ) -> dict[str, float]:
        """Validation figures on ``batch``, at least "iou" (mean-latent decode) and "best_iou"
        (best of ``n_samples`` sampled latents), both mean IoU at 0.5 against batch["target"]."""

    def start_from(self, start: TrainablePrior) -> None:
        """Take the weights of ``start``, a trained prior of this class (``clasp train --init``);
        ClaspError if its config differs."""
        mine, theirs = self.config.to_dict(), start.config.to_dict()
        if differing := [k for k in mine if mine[k] != theirs.get(k)]:
            raise ClaspError(f"another model config ({', '.join(differing)})")
        self.load_state_dict(start.state_dict())

    @abc.abstractmethod
    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """Write a checkpoint that ``load`` reads, with ``extra`` JSON-ready metadata; the path
        written."""


def load_prior(name: str, checkpoint: str | Path | None = None, device: str | torch.device = "cpu") -> ShapePrior:
    """The prior registered as ``name``, with ``checkpoint`` (default: its first shipped one)."""
    cls = registry.load("shape_priors", name)
    if not (isinstance(cls, type) and issubclass(cls, ShapePrior)):
        raise ClaspError(f"shape prior plugin '{name}' is not a ShapePrior subclass ({cls!r})")
    if checkpoint is None:
        shipped = cls.checkpoints()
        if not shipped:
            raise ClaspError(f"shape prior '{name}' ships no checkpoint: give one")
        checkpoint = shipped[0]
    return cls.load(checkpoint, device)


def checkpoint_file(checkpoint: str | Path | None) -> Path | None:
    """The file a ``--checkpoint`` value names, or None for a shipped name (or none given): a
    path ending in .safetensors or with a folder in it, as the plugins resolve it. Commands treat
    it as an input that no output may touch."""
    if checkpoint is None:
        return None
    path = Path(checkpoint)
    return path if path.suffix == ".safetensors" or len(path.parts) > 1 else None
