"""PSSNet (Plausible Shape Sampling Network), the shape prior of CLASP (paper §4.1, A.1).

A voxel VAE whose last ``box_dims`` latent dims code the object's bounding box (8 corners × 3,
grid units, see :mod:`clasp_perception.plugins.voxel_vae`) through a RealNVP flow: for the
training boxes the flow code of the true box is ~N(0, I), and the encoder predicts a Gaussian over
that code. During training the decoder sees the true box's code in those dims (teacher forcing).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from clasp_perception.errors import ClaspError
from clasp_perception.plugins.voxel_vae import (
    RealNVP,
    VoxelDecoder,
    VoxelEncoder,
    VoxelVAE,
    VoxelVAEConfig,
    gaussian_nll,
    kl_between,
    kl_to_standard,
    thin_voxels,
)


@dataclass
class PSSNetConfig(VoxelVAEConfig):
    """PSSNet shape; the defaults are the original (64³ at 7 mm, 64–512 channels, 200-D latent
    with a 24-D box, 8 couplings of [512, 512]).

    ``posterior_encoder``: train as a conditional VAE. A second encoder sees the view and the
    complete shape during training (3 channels: known occupied, known free, target); its Gaussian
    q(ψ | view, shape) feeds the decoder and the view encoder's Gaussian p(ψ | view) is trained
    towards it by KL(q ‖ p), so p spreads over every complete shape that fits the view (a hidden
    handle anywhere behind the body) instead of being pulled to N(0, I) around one blurred mean.
    In use only the view encoder runs."""

    box_dims: int = 24
    flow_couplings: int = 8
    flow_hidden: tuple[int, ...] = (512, 512)
    posterior_encoder: bool = False

    added_keys = ("posterior_encoder",)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.flow_hidden = tuple(int(h) for h in self.flow_hidden)
        if self.box_dims != 24:
            raise ClaspError(f"config box_dims {self.box_dims} must be 24 (8 corners × 3)")
        if not isinstance(self.posterior_encoder, bool):
            raise ClaspError(f"config posterior_encoder {self.posterior_encoder!r} must be true or false")
        if self.latent_dim <= self.box_dims:
            raise ClaspError(f"config latent_dim {self.latent_dim} must exceed box_dims {self.box_dims}")

    @classmethod
    def original(cls) -> PSSNetConfig:
        """The original network (about 25 M parameters)."""
        return cls()

    @classmethod
    def cpu(cls) -> PSSNetConfig:
        """The original 64³ / 7 mm grid with thin channels (8–64) and a [128, 128] flow, trainable
        on a CPU; kept on the default grid since resampling to 32³ costs IoU (DESIGN.md)."""
        return cls(channels=(8, 16, 32, 64), flow_hidden=(128, 128))


class PSSNet(VoxelVAE):
    """PSSNet: encoder → Gaussian over (shape dims, box flow code); decoder → occupancy."""

    name = "pssnet"
    config_class = PSSNetConfig
    class_checkpoints = {"mugs": "pssnet_mugs_7mm_cvae"}  # 7 mm, the best held-out IoU of the mug checkpoints

    def __init__(self, config: PSSNetConfig | None = None):
        config = config or PSSNetConfig()
        super().__init__(config)
        self.encoder = VoxelEncoder(config)
        self.decoder = VoxelDecoder(config)
        if config.posterior_encoder:
            self.posterior = VoxelEncoder(config, in_channels=3)
        # grid units → about [-2, 2] before the couplings
        self.flow = RealNVP(
            config.box_dims,
            config.flow_couplings,
            config.flow_hidden,
            offset=config.resolution / 2,
            scale=4.0 / config.resolution,
        )

    def decode_box(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, 8, 3) box corners (grid units) coded by the last box_dims of latents (B, D)."""
        return self.flow.to_box(latent[:, -self.config.box_dims :]).view(-1, 8, 3)

    def loss(
        self,
        known_occupied: torch.Tensor,
        known_free: torch.Tensor,
        target: torch.Tensor,
        box_corners: torch.Tensor,
        samples_per_view: int = 1,
        hidden_weight: float = 1.0,
        thin_weight: float = 1.0,
        posterior_kl_weight: float = 1.0,
        variety_samples: int = 0,
    ) -> dict[str, torch.Tensor]:
        """Batch-mean loss terms: "bce" (summed over voxels, decoder fed the true box's flow code),
        "kl" (non-box dims vs N(0, I), or with a posterior encoder its Gaussian vs the view's),
        "box_nll" (true box's code under the encoder's box Gaussian), "flow_nll" (the flow's own
        −log p of the true box, grid units), and their sum "loss". Views and target (B, R, R, R),
        box_corners (B, 8, 3) grid units.

        Best of many: with ``samples_per_view`` K > 1, K posterior samples are decoded per view and
        "bce" takes the least of their K BCEs per item, so samples may differ where the view is
        ambiguous. ``hidden_weight`` scales the BCE of target-occupied voxels the view leaves
        unknown (neither known-occupied nor known-free), ``thin_weight`` that of target voxels on
        thin parts (voxel_vae.thin_voxels: a handle, not a wall); the two multiply where both
        hold. K = 1, weights 1: the plain VAE loss.

        KL balance (posterior encoder only): ``posterior_kl_weight`` w scales the KL's gradient
        into the posterior encoder, not its value or its gradient into the view's Gaussian. With
        w < 1 the posterior may say more about the shape (a handle's angle) while the view's
        Gaussian is still pulled fully onto it, so samples of the view spread where shapes differ.

        Variety: with ``variety_samples`` M > 0, M samples of the view's Gaussian (what the prior
        draws at test time) are decoded too, and the least of their BCEs (weighted alike) is added
        as "variety". One of them must then match the shape, so across views that hide different
        shapes the samples learn to cover them (a handle at any hidden angle)."""
        k = self.config.box_dims
        dist = self.encode(known_occupied, known_free)
        code, log_det = self.flow.to_code(box_corners.reshape(-1, 8 * 3).to(dist.mean.dtype))
        flow_nll = gaussian_nll(code, torch.zeros_like(code), torch.zeros_like(code)) - log_det
        code = code.detach()  # the encoder and decoder learn the flow's code, not the other way round
        mean, log_var = dist.mean[:, :-k], dist.log_var[:, :-k]
        prior_mean, prior_log_var = mean, log_var  # the view's Gaussian
        if self.config.posterior_encoder:  # sample the posterior; the view's Gaussian is its prior
            seen = torch.stack([known_occupied, known_free, target], dim=1).to(self.decoder.dense.weight.dtype)
            mean, log_var = self.posterior(seen).chunk(2, dim=-1)
            mean, log_var = mean[:, :-k], log_var[:, :-k]
        noise = torch.randn((samples_per_view, *mean.shape), dtype=mean.dtype, device=mean.device)
        shape = (mean + torch.exp(0.5 * log_var) * noise).flatten(0, 1)  # (K · B, D − box_dims), K-major
        latent = torch.cat([shape, code.repeat(samples_per_view, 1)], dim=-1)
        target = target.to(dist.mean.dtype)
        weight = None
        if (hidden_weight, thin_weight) != (1.0, 1.0):
            hidden = target * (1 - known_occupied.to(target.dtype)) * (1 - known_free.to(target.dtype))
            weight = 1 + (hidden_weight - 1) * hidden
            if thin_weight != 1.0:
                weight = weight * (1 + (thin_weight - 1) * thin_voxels(target).to(target.dtype))
        bce = self._least_bce(latent, target, weight, samples_per_view)
        if self.config.posterior_encoder:
            kl = kl_between(mean, log_var, prior_mean, prior_log_var)
            if posterior_kl_weight != 1.0:  # same value; the posterior's gradient scaled by w
                towards = kl_between(mean, log_var, prior_mean.detach(), prior_log_var.detach())
                kl = kl + (posterior_kl_weight - 1.0) * (towards - towards.detach())
        elif posterior_kl_weight != 1.0:
            raise ClaspError("posterior_kl_weight needs a posterior encoder (model config posterior_encoder)")
        else:
            kl = kl_to_standard(mean, log_var)
        box_nll = gaussian_nll(code, dist.mean[:, -k:], dist.log_var[:, -k:])
        terms = {"bce": bce.mean(), "kl": kl.mean(), "box_nll": box_nll.mean(), "flow_nll": flow_nll.mean()}
        if variety_samples:
            noise = torch.randn((variety_samples, *prior_mean.shape), dtype=mean.dtype, device=mean.device)
            drawn = (prior_mean + torch.exp(0.5 * prior_log_var) * noise).flatten(0, 1)
            latent = torch.cat([drawn, code.repeat(variety_samples, 1)], dim=-1)
            terms["variety"] = self._least_bce(latent, target, weight, variety_samples).mean()
        terms["loss"] = sum(terms.values())
        return terms

    def _least_bce(self, latent: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None, k: int):
        """(B,) the least over K of the (weighted) BCEs of latents (K · B, D), K-major, against
        target (B, R, R, R); weight (B, R, R, R) or None."""
        weight = weight.repeat(k, 1, 1, 1) if weight is not None else None
        return self.bce(latent, target.repeat(k, 1, 1, 1), weight).view(k, -1).amin(0)

    def start_from(self, start: PSSNet) -> None:
        """Take ``start``'s weights (``clasp train --init``). A posterior encoder that ``start``
        lacks begins as a copy of its view encoder with zero weights on the complete-shape
        channel, so that q = p at the start and training adds what the shape tells beyond the
        view. ``start`` may have another voxel size (the layers are the same), so that a finer
        grid of the same resolution starts from a coarser one's weights. ClaspError if the
        configs differ otherwise."""
        mine, theirs = self.config.to_dict(), start.config.to_dict()
        free = ("posterior_encoder", "voxel_size")
        if differing := [k for k in mine if k not in free and mine[k] != theirs[k]]:
            raise ClaspError(f"another model config ({', '.join(differing)})")
        if start.config.posterior_encoder and not self.config.posterior_encoder:
            raise ClaspError("it has a posterior encoder and this config has none")
        state = start.state_dict()
        if self.config.posterior_encoder and not start.config.posterior_encoder:
            copied = {f"posterior.{k}": v.clone() for k, v in start.encoder.state_dict().items()}
            first = "posterior.convs.1.weight"  # (C, 2, 2, 2, 2) after the padding: add the shape channel
            copied[first] = torch.cat([copied[first], torch.zeros_like(copied[first][:, :1])], dim=1)
            state |= copied
        self.load_state_dict(state)

    def configure_optimizers(self, lr: float = 1e-3) -> list[torch.optim.Optimizer]:
        """One Adam over encoder, decoder and flow (the original: lr 1e-3)."""
        return [torch.optim.Adam(self.parameters(), lr=lr)]

    def training_step(
        self,
        batch: dict[str, torch.Tensor],
        optimizers: list[torch.optim.Optimizer],
        samples_per_view: int = 1,
        hidden_weight: float = 1.0,
        thin_weight: float = 1.0,
        posterior_kl_weight: float = 1.0,
        variety_samples: int = 0,
    ) -> dict[str, float]:
        """One Adam step on ``loss`` (best of ``samples_per_view``, hidden and thin voxels
        weighted, the posterior's KL gradient scaled by ``posterior_kl_weight``, the variety term of
        ``variety_samples``)."""
        self.train()
        (optimizer,) = optimizers
        optimizer.zero_grad(set_to_none=True)
        terms = self.loss(
            batch["known_occupied"],
            batch["known_free"],
            batch["target"],
            batch["box_corners"],
            samples_per_view=samples_per_view,
            hidden_weight=hidden_weight,
            thin_weight=thin_weight,
            posterior_kl_weight=posterior_kl_weight,
            variety_samples=variety_samples,
        )
        terms["loss"].backward()
        optimizer.step()
        return {name: float(v.detach()) for name, v in terms.items()}
