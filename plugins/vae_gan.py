"""VAE-GAN baseline (paper §5.3): the PSSNet encoder/decoder without the box dims, plus a
conditional WGAN-GP critic on (known occupied, known free, occupancy).

The critic sees binary occupancy on both sides: real targets are 0/1, and a fake is its decode
thresholded at 0.5 (what the prior's users get), with the sigmoid's gradient passed straight
through to the generator. Fed soft probabilities against binary reals, a critic separates them by
their values alone (any voxel strictly between 0 and 1 is fake), and its signal says nothing about
shape."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from clasp_perception.plugins.voxel_vae import (
    VoxelDecoder,
    VoxelEncoder,
    VoxelVAE,
    VoxelVAEConfig,
    kl_to_standard,
)


@dataclass
class VAEGANConfig(VoxelVAEConfig):
    """VAE-GAN shape; the defaults are the original (PSSNet's encoder/decoder, critic 16–128
    channels, generator loss vae + 10000 · (1 − D(fake))). ``gp_weight`` is the critic's gradient
    penalty weight (not in the figures we have; 10 as in WGAN-GP)."""

    critic_channels: tuple[int, ...] = (16, 32, 64, 128)
    gan_weight: float = 10000.0
    gp_weight: float = 10.0

    def __post_init__(self) -> None:
        super().__post_init__()
        self.critic_channels = tuple(int(c) for c in self.critic_channels)

    @classmethod
    def original(cls) -> VAEGANConfig:
        return cls()

    @classmethod
    def cpu(cls) -> VAEGANConfig:
        """64³ / 7 mm with thin channels (as PSSNetConfig.cpu) and gan_weight 100: with few shapes
        the 10000 weight lets the critic's swings swamp the reconstruction term."""
        return cls(channels=(8, 16, 32, 64), critic_channels=(8, 16, 32, 64), gan_weight=100.0)


def binary_straight_through(probabilities: torch.Tensor) -> torch.Tensor:
    """Occupancy probabilities thresholded at 0.5 (exactly 0 or 1) whose gradient is the identity's,
    so a loss on the binary grid still reaches the probabilities (straight-through estimator)."""
    hard = (probabilities > 0.5).to(probabilities.dtype)
    return hard + probabilities - probabilities.detach()


class Critic(nn.Module):
    """(B, 3, R, R, R) (known occupied, known free, occupancy) → (B,) score: stride-2 Conv3D
    (k4, p1) + leaky ReLU blocks, then dense."""

    def __init__(self, config: VAEGANConfig):
        super().__init__()
        layers: list[nn.Module] = []
        in_channels = 3
        for c in config.critic_channels:
            layers += [nn.Conv3d(in_channels, c, 4, stride=2, padding=1), nn.LeakyReLU(0.2)]
            in_channels = c
        self.convs = nn.Sequential(*layers)
        side = config.resolution // 2 ** len(config.critic_channels)
        self.dense = nn.Linear(side**3 * in_channels, 1)

    def forward(self, views: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
        return self.dense(self.convs(torch.cat([views, occupancy[:, None]], dim=1)).flatten(1))[:, 0]


class VAEGAN(VoxelVAE):
    """VAE-GAN: a plain voxel VAE (KL over all latent dims) trained against a conditional critic."""

    name = "vae_gan"
    config_class = VAEGANConfig

    def __init__(self, config: VAEGANConfig | None = None):
        config = config or VAEGANConfig()
        super().__init__(config)
        self.encoder = VoxelEncoder(config)
        self.decoder = VoxelDecoder(config)
        self.critic = Critic(config)

    def loss(
        self, known_occupied: torch.Tensor, known_free: torch.Tensor, target: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Batch-mean VAE terms: "bce" (summed over voxels), "kl" (all dims vs N(0, I)) and their
        sum "vae". Views and target (B, R, R, R)."""
        return self._vae_terms(known_occupied, known_free, target)[0]

    def _vae_terms(
        self, known_occupied: torch.Tensor, known_free: torch.Tensor, target: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """``loss`` terms and the fake (B, R, R, R): ``binary_straight_through`` of the decode of
        reparameterised latent samples."""
        dist = self.encode(known_occupied, known_free)
        latent = dist.mean + torch.exp(0.5 * dist.log_var) * torch.randn_like(dist.mean)
        logits = self.decode_logits(latent)
        bce = nn.functional.binary_cross_entropy_with_logits(logits, target.to(logits.dtype), reduction="none")
        bce = bce.flatten(1).sum(-1).mean()
        kl = kl_to_standard(dist.mean, dist.log_var).mean()
        return {"bce": bce, "kl": kl, "vae": bce + kl}, binary_straight_through(torch.sigmoid(logits))

    def _gradient_penalty(self, views: torch.Tensor, real: torch.Tensor, fake: torch.Tensor) -> torch.Tensor:
        """WGAN-GP: mean (‖∇D‖ − 1)² at random points between real and fake (B, R, R, R)."""
        eps = torch.rand(len(real), 1, 1, 1, dtype=real.dtype, device=real.device)
        mixed = (eps * real + (1 - eps) * fake).requires_grad_(True)
        (grad,) = torch.autograd.grad(self.critic(views, mixed).sum(), mixed, create_graph=True)
        return ((grad.flatten(1).norm(dim=-1) - 1) ** 2).mean()

    def configure_optimizers(self, lr: float = 1e-3) -> list[torch.optim.Optimizer]:
        """[generator Adam (encoder + decoder), critic Adam], both at ``lr``."""
        generator = [*self.encoder.parameters(), *self.decoder.parameters()]
        return [torch.optim.Adam(generator, lr=lr), torch.optim.Adam(self.critic.parameters(), lr=lr)]

    def training_step(
        self, batch: dict[str, torch.Tensor], optimizers: list[torch.optim.Optimizer]
    ) -> dict[str, float]:
        """A critic step (1 + D(fake) − D(real) + gp_weight · GP) then a generator step
        (vae + gan_weight · (1 − D(fake))); batch["box_corners"] is not used."""
        self.train()
        generator_opt, critic_opt = optimizers
        known_occupied, known_free = batch["known_occupied"], batch["known_free"]
        views = self._views(known_occupied, known_free)
        real = batch["target"].to(views.dtype)
        terms, fake = self._vae_terms(known_occupied, known_free, real)

        critic_opt.zero_grad(set_to_none=True)
        d_real = self.critic(views, real).mean()
        d_fake = self.critic(views, fake.detach()).mean()
        gp = self._gradient_penalty(views, real, fake.detach())
        critic_loss = 1 + d_fake - d_real + self.config.gp_weight * gp
        critic_loss.backward()
        critic_opt.step()

        generator_opt.zero_grad(set_to_none=True)
        adversarial = 1 - self.critic(views, fake).mean()
        generator_loss = terms["vae"] + self.config.gan_weight * adversarial
        generator_loss.backward()
        generator_opt.step()

        out = {name: float(v.detach()) for name, v in terms.items()}
        out.update(
            critic=float(critic_loss.detach()),
            gradient_penalty=float(gp.detach()),
            adversarial=float(adversarial.detach()),
            loss=float(generator_loss.detach()),
        )
        return out
