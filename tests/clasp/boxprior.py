"""A hand-made differentiable shape prior for tests: a latent is an axis-aligned box.

latent (B, 6) = (lo_x, lo_y, lo_z, hi_x, hi_y, hi_z) in voxel units of an R³ grid with unit
voxels; the occupancy of the voxel with centre c is Π_axes σ(s (c − lo)) σ(s (hi − c)). Where the
right answer of a projection is known in closed form (a face must retreat behind known-free
space, or advance to a contact) the tests compare against it.
"""

from __future__ import annotations

import math

import torch

from clasp_perception.priors.interface import LatentDistribution, ShapePrior


def logit(p: float) -> float:
    return math.log(p / (1 - p))


class BoxPrior(ShapePrior):
    name = "test_box"
    placed_views = False  # a box is completed wherever it sits

    def __init__(self, resolution: int = 16, sharpness: float = 4.0, depth_guess: float = 0.0):
        super().__init__()
        self.depth_guess = depth_guess
        self.resolution, self.voxel_size, self.latent_dim = resolution, 1.0, 6
        self.sharpness = sharpness
        self.decode_batches: list[tuple[int, bool]] = []  # (rows, with gradients) of each decode
        self.register_buffer("centres", torch.arange(resolution, dtype=torch.float32) + 0.5)

    def encode(self, known_occupied, known_free) -> LatentDistribution:
        """The tightest box around the known-occupied voxels, ``depth_guess`` voxels deeper along
        +x; σ = 1 voxel for the hidden far face (hi_x), 0.1 voxel for the faces in view."""
        mean = []
        deeper = torch.tensor([0.0, 0.0, 0.0, self.depth_guess, 0.0, 0.0])
        for occ in known_occupied.bool():
            idx = occ.nonzero().float()
            mean.append(torch.cat([idx.min(0).values, idx.max(0).values + 1.0]) + deeper)
        mean = torch.stack(mean)
        log_var = torch.full_like(mean, math.log(0.01))
        log_var[:, 3] = 0.0
        return LatentDistribution(mean, log_var)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        self.decode_batches.append((len(latent), torch.is_grad_enabled()))
        s, c = self.sharpness, self.centres
        factors = [
            torch.sigmoid(s * (c - latent[:, a, None])) * torch.sigmoid(s * (latent[:, a + 3, None] - c))
            for a in range(3)
        ]  # 3 × (B, R)
        return factors[0][:, :, None, None] * factors[1][:, None, :, None] * factors[2][:, None, None, :]

    @classmethod
    def load(cls, checkpoint, device="cpu"):
        return cls()


def flat_index(resolution: int, i: int, j: int, k: int) -> int:
    return (i * resolution + j) * resolution + k
