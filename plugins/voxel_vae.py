"""Building blocks shared by the voxel VAE priors (PSSNet, VAE-GAN): encoder, decoder, RealNVP
flow, checkpoints and the training interface a generic training loop drives.

Grids are (B, R, R, R), indexed (i, j, k) along the grid's x, y, z (DESIGN.md "Grids and priors
must agree"). The encoder input stacks known-occupied and known-free as 2 channels.

Box-corner convention (``box_corners``, (B, 8, 3)): the corners of an object's oriented bounding
box in the grid frame, in grid units (voxel lengths; multiply by ``voxel_size`` for metres), the
origin at the outer corner of voxel (0, 0, 0). A box covering voxels lo..hi along an axis spans
[lo, hi + 1] there. For an axis-aligned box, corner c = 4·bx + 2·by + bz takes the max along axis
a where its bit ba is 1, else the min (``itertools.product((min, max), repeat=3)`` order); an
oriented box keeps the same order of its own edges.

Training interface (priors.interface.TrainablePrior, implemented by ``VoxelVAE``):
``configure_optimizers(lr)`` gives the optimizers and ``training_step(batch, optimizers)`` runs
forward, backward and steps on a batch with keys "known_occupied", "known_free", "target"
(B, R, R, R) float and "box_corners" (B, 8, 3); a prior with the best-of-many objective (PSSNet)
also takes ``samples_per_view`` (K posterior samples decoded per view, the reconstruction term of
the best), ``hidden_weight`` (the weight of target-occupied voxels the view leaves unknown) and
``thin_weight`` (the weight of target voxels on thin parts, :func:`thin_voxels`) and, with a
posterior encoder, ``posterior_kl_weight`` (the KL's gradient into it), and
``variety_samples`` (the least BCE of that many samples of the view's Gaussian, added), whose
defaults 1, 1.0, 1.0, 1.0 and 0 give the plain loss; ``validation_metrics(batch, n_samples)`` gives IoU
of the mean-latent decode and best-of-n IoU; ``save(path, extra)`` writes a checkpoint.

Checkpoints: NAME.safetensors (the state dict) + NAME.json ({"plugin", "config", ...extra}) beside
it; ``load`` never unpickles. An extra ``"unknown_columns": true`` (training with slits writes it)
sets the prior's ShapePrior.unknown_columns. A ``"latent_scale"`` (D numbers; priors.calibrate
writes it) scales the σ of the Gaussian ``encode`` gives, so that sampling and CLASP's prior
term both see the calibrated spread.
"""

from __future__ import annotations

import contextlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import safetensors
import safetensors.torch
import torch
from torch import nn

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import atomic_file
from clasp_perception.priors.interface import LatentDistribution, TrainablePrior, VoxelDecoding

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


@dataclass
class VoxelVAEConfig:
    """Encoder/decoder shape shared by the voxel VAEs (defaults: the original PSSNet).

    ``channels``: encoder Conv3D widths, one block (and one 2× pooling) each, so the bottleneck is
    (R / 2**len(channels))³ × channels[-1]; the decoder mirrors them, its last block giving
    channels[0] / 2. ``dense`` is the encoder's final dense layer, split into mean and log-variance,
    so it is 2 · latent_dim.
    """

    resolution: int = 64
    voxel_size: float = 0.007
    channels: tuple[int, ...] = (64, 128, 256, 512)
    latent_dim: int = 200
    dense: int = 400

    # keys added after checkpoints were shipped: a config file without one takes the default
    added_keys: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        self.channels = tuple(int(c) for c in self.channels)
        depth = 2 ** len(self.channels)
        if self.resolution <= 0 or self.resolution % depth:
            raise ClaspError(f"config resolution {self.resolution} is not a positive multiple of {depth}")
        if self.voxel_size <= 0:
            raise ClaspError(f"config voxel_size {self.voxel_size} is not positive")
        if min(self.channels) < 2:
            raise ClaspError(f"config channels {self.channels} must all be at least 2")
        if self.dense != 2 * self.latent_dim:
            raise ClaspError(f"config dense {self.dense} must be 2 · latent_dim ({2 * self.latent_dim})")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        """The config of ``data``; ClaspError on missing, unknown or invalid values."""
        if not isinstance(data, dict):
            raise ClaspError(f"config is not an object: {data!r}")
        names = {f.name for f in fields(cls)}
        if unknown := sorted(set(data) - names):
            raise ClaspError(f"unknown config keys {unknown} for {cls.__name__}")
        if missing := sorted(names - set(data) - set(cls.added_keys)):
            raise ClaspError(f"missing config keys {missing} for {cls.__name__}")
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
        except (TypeError, ValueError) as exc:
            raise ClaspError(f"invalid config for {cls.__name__}: {exc}") from None


class VoxelEncoder(nn.Module):
    """(B, 2, R, R, R) views → (B, dense) features: Conv3D(k2, same) + ReLU + MaxPool 2 blocks,
    flatten, dense."""

    def __init__(self, config: VoxelVAEConfig, in_channels: int = 2):
        super().__init__()
        layers: list[nn.Module] = []
        for c in config.channels:
            # TF "same" for kernel 2: one zero after each axis
            layers += [nn.ConstantPad3d((0, 1) * 3, 0.0), nn.Conv3d(in_channels, c, 2), nn.ReLU(), nn.MaxPool3d(2)]
            in_channels = c
        self.convs = nn.Sequential(*layers)
        side = config.resolution // 2 ** len(config.channels)
        self.dense = nn.Linear(side**3 * in_channels, config.dense)

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        return self.dense(self.convs(views).flatten(1))


class VoxelDecoder(nn.Module):
    """(B, D) latents → (B, R, R, R) logits: dense to the bottleneck + ReLU, ConvTranspose3D
    (k2, s2) + ReLU blocks, then a 1-channel Conv3D (k1)."""

    def __init__(self, config: VoxelVAEConfig):
        super().__init__()
        self.side = config.resolution // 2 ** len(config.channels)
        self.width = config.channels[-1]
        self.dense = nn.Linear(config.latent_dim, self.side**3 * self.width)
        outs = (*config.channels[-2::-1], config.channels[0] // 2)
        layers: list[nn.Module] = []
        in_channels = self.width
        for c in outs:
            layers += [nn.ConvTranspose3d(in_channels, c, 2, stride=2), nn.ReLU()]
            in_channels = c
        logits = nn.Conv3d(in_channels, 1, 1)
        nn.init.constant_(logits.bias, -3.0)  # start at p ≈ 0.05: objects fill a small part of the grid
        self.deconvs = nn.Sequential(*layers, logits)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.dense(latent)).view(-1, self.width, self.side, self.side, self.side)
        return self.deconvs(h)[:, 0]


class VoxelQuery(VoxelDecoding):
    """A :class:`VoxelDecoder` evaluated at a voxel subset only, exactly.

    Each ConvTranspose3d(k2, s2) makes every output voxel from one input voxel alone: output
    voxel 2p + o (o ∈ {0, 1}³) is W[:, :, o]ᵀ h(p) + b. So the decoder is an octree, and a
    voxel's logit depends on its chain of ancestors only, one per level. Level 0 is the dense
    bottleneck (side³ cells, all kept); each finer level computes the 8 children of every node
    kept at the level above with one matmul (B·M, C_in) @ (C_in, 8·C_out), and keeps either all
    of them (when at least ``keep_all`` of them are ancestors of asked-for voxels: no gather) or
    only those ancestors. At the finest level the 1×1 logit layer runs on all 8 children of each
    kept parent as one matmul with a block-diagonal (8·C, 8) weight, and the logits of the
    asked-for voxels are picked, unless they are at least ``keep_all`` of the children. So
    ``voxels`` are the asked-for voxels, or all children of their parents, in the octree's order
    (asked for the whole grid: Morton order). Features are (B, M, C), channels last. The decoder's weights are read
    when the query is built."""

    def __init__(self, decoder: VoxelDecoder, voxels: torch.Tensor, keep_all: float = 0.9):
        self.decoder = decoder
        convs = list(decoder.deconvs)
        levels = len(convs) // 2
        resolution = decoder.side * 2**levels
        voxels = voxels.reshape(-1).long()
        # the whole grid in order (as for a full decode): every level keeps all children, no search
        whole = len(voxels) == resolution**3 and bool((voxels[1:] > voxels[:-1]).all()) and int(voxels[0]) == 0
        wanted = voxels if whole else voxels.unique()
        if len(wanted) and (int(wanted[0]) < 0 or int(wanted[-1]) >= resolution**3):
            raise ValueError(f"voxel indices must lie in [0, {resolution**3}) for a {resolution}³ grid")
        device = wanted.device
        # the asked-for voxels' ancestors at every level, as flat indices on that level's grid
        ancestors = [wanted]
        for level in range(levels, 0, -1) if not whole else ():
            side = decoder.side * 2**level
            i, j, k = ancestors[0] // side**2, ancestors[0] // side % side, ancestors[0] % side
            half = side // 2
            ancestors.insert(0, ((i // 2 * half + j // 2) * half + k // 2).unique())
        bits = torch.tensor([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], device=device)
        nodes = torch.arange(decoder.side**3, device=device)  # level 0: every cell, flat order
        self.select: list[torch.Tensor | None] = []  # per level: the children kept, None for all
        for level in range(1, levels + 1):
            side, parent_side = decoder.side * 2**level, decoder.side * 2 ** (level - 1)
            p = torch.stack([nodes // parent_side**2, nodes // parent_side % parent_side, nodes % parent_side], -1)
            child = (2 * p[:, None] + bits).reshape(-1, 3)  # (M·8, 3), node-major, offset 4·o_i + 2·o_j + o_k
            children = (child[:, 0] * side + child[:, 1]) * side + child[:, 2]
            needed = None if whole else torch.isin(children, ancestors[level])
            keep = None if whole or needed.float().mean() >= keep_all else needed.nonzero()[:, 0]
            self.select.append(keep)
            nodes = children if keep is None else children[keep]
        self.voxels = nodes
        # (C_in, 8·C_out) offset-major weights and (8·C_out,) biases of the deconvolutions
        self.weights = [c.weight.permute(0, 2, 3, 4, 1).reshape(c.weight.shape[0], -1) for c in convs[0:-1:2]]
        self.biases = [c.bias.repeat(8) for c in convs[0:-1:2]]
        last = convs[-1].weight.reshape(-1)  # (C,) the 1×1 logit layer
        self.logit_weight = torch.block_diag(*[last[:, None]] * 8)  # (8·C, 8)
        self.logit_bias = convs[-1].bias

    def logits(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, Q) logits at ``voxels`` of latents (B, D)."""
        decoder, B = self.decoder, len(latent)
        h = torch.relu(decoder.dense(latent)).view(B, decoder.width, -1).transpose(1, 2)  # (B, side³, C)
        h = h.reshape(-1, decoder.width)
        for level, (select, weight, bias) in enumerate(zip(self.select, self.weights, self.biases, strict=True)):
            children = torch.relu_(torch.addmm(bias, h, weight))  # (B·M, 8·C_out); addmm's backward needs no output
            if level == len(self.select) - 1:
                logits = torch.addmm(self.logit_bias, children, self.logit_weight).view(B, -1)  # (B, M·8)
                return logits if select is None else logits.index_select(1, select)
            h = children.view(B, -1, weight.shape[1] // 8)
            h = (h if select is None else h.index_select(1, select)).reshape(-1, h.shape[-1])
        raise AssertionError("a decoder has at least one deconvolution")

    def __call__(self, latent: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(latent))


class AffineCoupling(nn.Module):
    """RealNVP affine coupling: the dims where ``mask`` is 1 pass through and condition a scale
    and shift of the others. Starts as the identity (zero last layer)."""

    def __init__(self, mask: torch.Tensor, hidden: tuple[int, ...]):
        super().__init__()
        self.register_buffer("mask", mask)
        dim = mask.numel()
        layers: list[nn.Module] = []
        width = dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 2 * dim))
        nn.init.zeros_(layers[-1].weight)
        nn.init.zeros_(layers[-1].bias)
        self.net = nn.Sequential(*layers)

    def _scale_shift(self, kept: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s, t = self.net(kept).chunk(2, dim=-1)
        free = 1 - self.mask
        return torch.tanh(s) * free, t * free

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(y, log|det ∂y/∂x|) of x (B, dim)."""
        s, t = self._scale_shift(x * self.mask)
        return x * torch.exp(s) + t, s.sum(-1)

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        s, t = self._scale_shift(y * self.mask)
        return (y - t) * torch.exp(-s)


class RealNVP(nn.Module):
    """Bijection between boxes x (B, dim) in grid units and flow codes u (B, dim) ~ N(0, I) for the
    training boxes: a fixed normalisation u0 = (x − offset) · scale, then affine couplings with
    alternating masks."""

    def __init__(self, dim: int, couplings: int, hidden: tuple[int, ...], offset: float = 0.0, scale: float = 1.0):
        super().__init__()
        self.offset, self.scale = offset, scale
        parity = torch.arange(dim) % 2
        self.couplings = nn.ModuleList(
            AffineCoupling(((parity + k) % 2).float(), tuple(hidden)) for k in range(couplings)
        )

    def to_code(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(u, log|det ∂u/∂x|) of boxes x (B, dim)."""
        u = (x - self.offset) * self.scale
        log_det = torch.full(x.shape[:1], x.shape[-1] * math.log(self.scale), dtype=x.dtype, device=x.device)
        for coupling in self.couplings:
            u, ld = coupling(u)
            log_det = log_det + ld
        return u, log_det

    def to_box(self, u: torch.Tensor) -> torch.Tensor:
        """Boxes x (B, dim) of flow codes u (B, dim); the inverse of ``to_code``."""
        for coupling in reversed(self.couplings):
            u = coupling.inverse(u)
        return u / self.scale + self.offset


def box_corners_from_target(target: torch.Tensor) -> torch.Tensor:
    """(B, 8, 3) axis-aligned box corners (grid units, module convention) of the occupied voxels
    of target (B, R, R, R) (> 0.5); ValueError naming the empty items."""
    occupied = target > 0.5
    empty = [b for b in range(len(target)) if not occupied[b].any()]
    if empty:
        raise ValueError(f"targets {empty} have no occupied voxel: no box")
    lo, hi = [], []
    for axis in range(3):
        other = tuple(a + 1 for a in range(3) if a != axis)
        along = occupied.any(dim=other)  # (B, R)
        idx = torch.arange(target.shape[axis + 1], device=target.device, dtype=target.dtype)
        lo.append(torch.where(along, idx, math.inf).amin(-1))
        hi.append(torch.where(along, idx, -math.inf).amax(-1) + 1)
    lo_t, hi_t = torch.stack(lo, -1), torch.stack(hi, -1)  # (B, 3)
    bits = torch.tensor([[(c >> (2 - a)) & 1 for a in range(3)] for c in range(8)], dtype=torch.bool)
    return torch.where(bits.to(target.device), hi_t[:, None, :], lo_t[:, None, :])


def iou(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B,) IoU of occupancy probabilities and targets (B, R, R, R), both thresholded at 0.5."""
    p, t = pred > 0.5, target > 0.5
    inter = (p & t).flatten(1).sum(-1).float()
    union = (p | t).flatten(1).sum(-1).float()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))


THIN_NEIGHBOURS = 6
"""An occupied voxel with at most this many of its 26 neighbours occupied lies on a thin part: a
rod or a handle one voxel thick has 2–6, a wall one voxel thick about 8, a solid 26."""


def thin_voxels(target: torch.Tensor, max_neighbours: int = THIN_NEIGHBOURS) -> torch.Tensor:
    """(B, R, R, R) bool: the occupied voxels (target > 0.5) of target (B, R, R, R) with at most
    ``max_neighbours`` occupied voxels among their 26 neighbours (outside the grid is empty)."""
    occupied = (target > 0.5).to(torch.float32)[:, None]
    ones = torch.ones(1, 1, 3, 3, 3, dtype=occupied.dtype, device=occupied.device)
    neighbours = nn.functional.conv3d(occupied, ones, padding=1)[:, 0] - occupied[:, 0]
    return (occupied[:, 0] > 0) & (neighbours <= max_neighbours)


def gaussian_nll(x: torch.Tensor, mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """(B,) −log N(x; mean, exp(log_var)) summed over the last dim."""
    return 0.5 * (((x - mean) ** 2) * torch.exp(-log_var) + log_var + math.log(2 * math.pi)).sum(-1)


def kl_to_standard(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """(B,) KL(N(mean, exp(log_var)) ‖ N(0, I)) summed over the last dim."""
    return 0.5 * (mean**2 + torch.exp(log_var) - 1 - log_var).sum(-1)


def kl_between(
    mean: torch.Tensor, log_var: torch.Tensor, to_mean: torch.Tensor, to_log_var: torch.Tensor
) -> torch.Tensor:
    """(B,) KL(N(mean, exp(log_var)) ‖ N(to_mean, exp(to_log_var))) summed over the last dim."""
    ratio = torch.exp(log_var - to_log_var)
    return 0.5 * (ratio + (mean - to_mean) ** 2 * torch.exp(-to_log_var) - 1 - (log_var - to_log_var)).sum(-1)


class VoxelVAE(TrainablePrior):
    """A voxel VAE prior (priors.interface.TrainablePrior) with a dataclass config and checkpoints.

    Subclasses set ``name`` and ``config_class``, build ``encoder`` (features split into mean and
    log-variance) and ``decoder`` in ``__init__(config)``, and implement ``configure_optimizers``
    and ``training_step``.
    """

    config_class: ClassVar[type[VoxelVAEConfig]] = VoxelVAEConfig
    encoder: VoxelEncoder
    decoder: VoxelDecoder

    def __init__(self, config: VoxelVAEConfig):
        super().__init__()
        self.config = config
        self.resolution = config.resolution
        self.voxel_size = config.voxel_size
        self.latent_dim = config.latent_dim
        # (D,) factor on the view's Gaussian's σ, from a checkpoint's "latent_scale" (priors.calibrate);
        # ones: as trained. Not a weight: training and --init leave it at ones.
        self.register_buffer("latent_scale", torch.ones(config.latent_dim), persistent=False)

    def _views(self, known_occupied: torch.Tensor, known_free: torch.Tensor) -> torch.Tensor:
        """(B, 2, R, R, R) float input of two (B, R, R, R) grids; ClaspError on another size."""
        r = self.resolution
        for grid in (known_occupied, known_free):
            if grid.dim() != 4 or tuple(grid.shape[1:]) != (r, r, r):
                raise ClaspError(f"{self.name} expects (B, {r}, {r}, {r}) grids, got {tuple(grid.shape)}: resample")
        dtype = self.decoder.dense.weight.dtype
        return torch.stack([known_occupied.to(dtype), known_free.to(dtype)], dim=1)

    def encode(self, known_occupied: torch.Tensor, known_free: torch.Tensor) -> LatentDistribution:
        """The view's Gaussian, its σ scaled by ``latent_scale`` (a calibrated checkpoint's)."""
        mean, log_var = self.encoder(self._views(known_occupied, known_free)).chunk(2, dim=-1)
        if self.calibrated:
            log_var = log_var + 2.0 * torch.log(self.latent_scale).to(log_var.dtype)
        return LatentDistribution(mean=mean, log_var=log_var)

    @property
    def calibrated(self) -> bool:
        """Whether a checkpoint's ``latent_scale`` widens or narrows the view's Gaussian."""
        return bool((self.latent_scale != 1.0).any())

    def decode_logits(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, R, R, R) occupancy logits of latents (B, D)."""
        return self.decoder(latent)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.decoder(latent))

    def decoder_at(self, voxels: torch.Tensor) -> VoxelQuery:
        """Decodes only the voxels' octree ancestors (:class:`VoxelQuery`)."""
        return VoxelQuery(self.decoder, voxels)

    def bce(self, latent: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) binary cross-entropy of the decode of latents (B, D) against target (B, R, R, R),
        summed over voxels, each voxel's term scaled by ``weight`` (B, R, R, R) if given."""
        logits = self.decode_logits(latent)
        terms = nn.functional.binary_cross_entropy_with_logits(logits, target, weight=weight, reduction="none")
        return terms.flatten(1).sum(-1)

    @torch.no_grad()
    def validation_metrics(
        self, batch: dict[str, torch.Tensor], n_samples: int = 10, generator: torch.Generator | None = None
    ) -> dict[str, float]:
        """Mean IoU at 0.5 against batch["target"] of the mean-latent decode ("iou") and of the best
        of ``n_samples`` sampled latents per item ("best_iou")."""
        was_training = self.training
        self.eval()
        target = batch["target"]
        dist = self.encode(batch["known_occupied"], batch["known_free"])
        iou_mean = iou(self.decode(dist.mean), target)
        best = torch.stack([iou(self.decode(z), target) for z in dist.sample(n_samples, generator)]).amax(0)
        self.train(was_training)
        return {"iou": float(iou_mean.mean()), "best_iou": float(best.mean())}

    # --- checkpoints --------------------------------------------------------------------------

    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """``save_checkpoint(self, path, extra)``."""
        return save_checkpoint(self, path, extra)

    @classmethod
    def checkpoints(cls) -> list[str]:
        """Shipped checkpoint names: ``plugins/weights/NAME.safetensors`` whose JSON names this plugin."""
        names = []
        for path in sorted(WEIGHTS_DIR.glob("*.safetensors")):
            with contextlib.suppress(OSError, ValueError):
                if json.loads(path.with_suffix(".json").read_text()).get("plugin") == cls.name:
                    names.append(path.stem)
        return names

    @classmethod
    def load(cls, checkpoint: str | Path, device: str | torch.device = "cpu") -> VoxelVAE:
        """The prior of a ``.safetensors`` path (JSON config beside it) or a shipped name; ClaspError
        naming the file when it is missing, of another plugin, not safetensors, its config does
        not match its tensors or a tensor holds NaN or infinite values."""
        path = _resolve_checkpoint(cls, checkpoint)
        json_path = path.with_suffix(".json")
        if not json_path.is_file():
            raise ClaspError("checkpoint config missing (expected beside the .safetensors)", json_path)
        try:
            meta = json.loads(json_path.read_text())
        except (OSError, ValueError) as exc:  # ValueError: bad UTF-8 or JSON, an over-long integer
            raise ClaspError(f"not a readable JSON config ({exc})", json_path) from None
        if not isinstance(meta, dict) or meta.get("plugin") != cls.name:
            found = meta.get("plugin") if isinstance(meta, dict) else None
            raise ClaspError(f"checkpoint is for plugin {found!r}, not {cls.name!r}", json_path)
        try:
            config = cls.config_class.from_dict(meta.get("config"))
        except ClaspError as exc:
            raise ClaspError(str(exc), json_path) from None
        try:
            tensors = safetensors.torch.load_file(path, device="cpu")
        except (safetensors.SafetensorError, OSError, ValueError) as exc:
            raise ClaspError(f"not a safetensors file ({exc})", path) from None
        prior = cls(config)
        expected = prior.state_dict()
        problems = [f"missing '{k}'" for k in expected if k not in tensors]
        problems += [f"unexpected '{k}'" for k in tensors if k not in expected]
        problems += [
            f"'{k}' is {tuple(tensors[k].shape)}, config gives {tuple(v.shape)}"
            for k, v in expected.items()
            if k in tensors and tensors[k].shape != v.shape
        ]
        if problems:
            shown = "; ".join(problems[:3]) + (f"; … {len(problems) - 3} more" if len(problems) > 3 else "")
            raise ClaspError(f"tensors do not match the config in {json_path.name}: {shown}", path)
        non_finite = [k for k, v in tensors.items() if v.is_floating_point() and not torch.isfinite(v).all()]
        if non_finite:
            raise ClaspError(f"tensor '{non_finite[0]}' holds NaN or infinite values ({len(non_finite)} such)", path)
        unknown_columns = meta.get("unknown_columns", False)
        if not isinstance(unknown_columns, bool):
            raise ClaspError(f"'unknown_columns' must be true or false, got {unknown_columns!r}", json_path)
        prior.load_state_dict(tensors)
        prior.unknown_columns = unknown_columns
        if "latent_scale" in meta:
            prior.latent_scale.copy_(_latent_scale(meta["latent_scale"], config.latent_dim, json_path))
        return prior.to(device).eval()


def _latent_scale(value: Any, dim: int, json_path: Path) -> torch.Tensor:
    """(dim,) a checkpoint's "latent_scale": ``dim`` finite positive numbers; ClaspError naming the file."""
    numbers = isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    if not numbers or len(value) != dim:
        raise ClaspError(f"'latent_scale' must be a list of {dim} numbers (the latent size)", json_path)
    scale = torch.tensor(value, dtype=torch.float32)
    if not (torch.isfinite(scale).all() and (scale > 0).all()):
        raise ClaspError("'latent_scale' must hold finite positive numbers", json_path)
    return scale


def _resolve_checkpoint(cls: type[VoxelVAE], checkpoint: str | Path) -> Path:
    path = Path(checkpoint)
    if path.suffix == ".safetensors" or len(path.parts) > 1:
        if not path.is_file():
            raise ClaspError("checkpoint file not found", path)
        return path
    shipped = WEIGHTS_DIR / f"{path.name}.safetensors"
    if shipped.is_file():
        return shipped
    names = ", ".join(cls.checkpoints()) or "none"
    raise ClaspError(f"no checkpoint '{checkpoint}' for {cls.name}: not a .safetensors path nor shipped ({names})")


def save_checkpoint(prior: VoxelVAE, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``prior`` as NAME.safetensors + NAME.json ({"plugin", "config", **extra}, and the
    prior's "latent_scale" if it is calibrated) for
    ``path`` NAME[.safetensors]; both land (by rename) only once both are written. The .safetensors path."""
    path = Path(path)
    if path.suffix != ".safetensors":
        path = path.with_name(path.name + ".safetensors")
    extra = dict(extra or {})
    if clash := {"plugin", "config", "latent_scale"} & set(extra):
        raise ValueError(f"extra may not set {sorted(clash)}")
    meta = {"plugin": prior.name, "config": prior.config.to_dict(), **extra}
    if prior.calibrated:
        meta["latent_scale"] = [float(v) for v in prior.latent_scale]
    state = {k: v.detach().cpu().contiguous() for k, v in prior.state_dict().items()}
    blob = safetensors.torch.save(state)
    text = json.dumps(meta, indent=2) + "\n"
    with atomic_file(path, "wb") as tensors_file, atomic_file(path.with_suffix(".json")) as json_file:
        tensors_file.write(blob)
        json_file.write(text)
    return path
