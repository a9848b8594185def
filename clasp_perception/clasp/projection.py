"""Constrained latent shape projection (paper §4.2), batched.

Each row of a projection is one latent ψ (one particle's shape of one object) with its own
constraints on the prior's grid: a known-free mask and the collision hypothesis sets (CHS) it must
explain. Gradient steps on ψ (decoder fixed) minimise

    L = L_free + L_occ + L_prior,
    L_free = Σ_known-free max(W − δ, 0),          W = f_dec(ψ) ∈ [0, 1]^(R³)
    L_occ  = Σ_assigned CHS −log(max_CHS W)       ("log", the default), or
             Σ_assigned CHS (1 − max_CHS W)       ("paper"); the gradient reaches the arg-max
                                                  voxel only
    L_prior = α · (−log N(ψ | μ, σ))              ("paper", α = 0.01), or
              −clamp(log N(ψ | μ, σ), −1e4, q)/10  ("hinge", the original code; q = the 25th
              percentile of the log-densities of prior samples), or nothing ("none").

The paper's 1 − max W has the gradient ∂W/∂ψ, which vanishes where the decoder is sure a CHS
voxel is empty (W ≈ 0: a face far from the contact), so the prior term holds the row: on
deep_box (seed 0) every projection of the first contact stalls or hits the step limit, with 100
or 400 steps. −log max W has the gradient (∂W/∂ψ) / W, which grows as W shrinks, and explains
that contact with all 16 particles (scripts in the session note of issue 13).

A row stops, each on its own, when it is satisfied (max W over known-free ≤ δ and every assigned
CHS has a voxel with W ≥ 0.5), when its loss stops changing, on NaN, or at the step limit. All
rows move together through the decoder as one batch; a row that has stopped leaves the batch, so
it costs nothing further. Adam (lr 0.01) is applied per row by hand so that rows can leave.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import IntEnum

import torch

from clasp_perception.errors import ClaspError
from clasp_perception.priors.interface import LatentDistribution, ShapePrior

PRIOR_TERMS = ("paper", "hinge", "none")
CONTACT_TERMS = ("log", "paper")


@dataclass(frozen=True)
class ProjectionConfig:
    """delta: the known-free threshold δ; occupied: the CHS threshold; lr, max_steps: Adam's
    learning rate and the step limit; prior_term: "paper" (α·−log p), "hinge" (the original's
    clipped −log p / 10 with its floor at the hinge_quantile of hinge_samples prior samples) or
    "none"; contact_term: L_occ, "log" (−log max W) or "paper" (1 − max W); stall_tolerance:
    relative loss change below which a row has stopped changing;
    bf16: decode under bfloat16 autocast."""

    delta: float = 0.4
    occupied: float = 0.5
    contact_term: str = "log"
    lr: float = 0.01
    max_steps: int = 100
    prior_term: str = "paper"
    alpha: float = 0.01
    hinge_quantile: float = 0.25
    hinge_samples: int = 1000
    hinge_weight: float = 0.1
    stall_tolerance: float = 1e-7
    bf16: bool = False

    def __post_init__(self) -> None:
        if self.prior_term not in PRIOR_TERMS:
            raise ClaspError(f"prior term {self.prior_term!r} is not one of {', '.join(PRIOR_TERMS)}")
        if self.contact_term not in CONTACT_TERMS:
            raise ClaspError(f"contact term {self.contact_term!r} is not one of {', '.join(CONTACT_TERMS)}")
        if not 0.0 < self.delta < 1.0 or not 0.0 < self.occupied <= 1.0:
            raise ClaspError(f"thresholds must lie in (0, 1): delta {self.delta}, occupied {self.occupied}")
        if self.max_steps < 0 or self.lr <= 0:
            raise ClaspError(f"max_steps must be ≥ 0 and lr > 0, got {self.max_steps} and {self.lr}")

    def to_dict(self) -> dict:
        return asdict(self)


class Outcome(IntEnum):
    """How a row's projection ended."""

    SATISFIED = 0
    STEP_LIMIT = 1
    STALLED = 2
    NOT_FINITE = 3


@dataclass
class Constraints:
    """The constraints of B rows on a prior grid of N = R³ voxels (flattened i, j, k row-major).

    free: (F, N) bool distinct known-free masks; row_free: (B,) long, the mask of each row.
    chs: C long tensors of flattened voxel indices, one per CHS; row_chs: (B, C) bool, which CHS
    each row must explain."""

    free: torch.Tensor
    row_free: torch.Tensor
    chs: list[torch.Tensor]
    row_chs: torch.Tensor

    def __post_init__(self) -> None:
        if self.row_chs.shape != (len(self.row_free), len(self.chs)):
            raise ValueError(f"row_chs {tuple(self.row_chs.shape)} must be (B={len(self.row_free)}, C={len(self.chs)})")

    def rows(self, index: torch.Tensor) -> Constraints:
        """The constraints of the rows ``index`` (K,) long."""
        return Constraints(self.free, self.row_free[index], self.chs, self.row_chs[index])


@dataclass
class ProjectionResult:
    """latents (B, D): the final ψ; occupancy (B, N) float32: f_dec of it; outcome (B,) long
    (Outcome values); steps (B,) long: gradient steps taken; loss (B,): the final loss."""

    latents: torch.Tensor
    occupancy: torch.Tensor
    outcome: torch.Tensor
    steps: torch.Tensor
    loss: torch.Tensor

    @property
    def satisfied(self) -> torch.Tensor:
        """(B,) bool."""
        return self.outcome == Outcome.SATISFIED


def hinge_floor(
    prior: ShapePrior, distribution: LatentDistribution, samples: int, quantile: float, generator: torch.Generator
) -> torch.Tensor:
    """(B,) the ``quantile`` of the log-densities of ``samples`` latents drawn from each of the B
    distributions: the floor of the hinge prior term."""
    drawn = distribution.sample(samples, generator)  # (S, B, D)
    return torch.quantile(prior.log_prob(drawn, distribution).float(), quantile, dim=0)


def constraint_terms(
    occupancy: torch.Tensor, constraints: Constraints, delta: float, occupied: float, contact_term: str = "log"
):
    """For B rows of occupancy (B, N): L_free + L_occ (B,) (L_occ as ``contact_term``), and (B,)
    bool whether the free-space and contact constraints hold."""
    free = constraints.free[constraints.row_free].to(occupancy.dtype)
    free_loss = (torch.relu(occupancy - delta) * free).sum(-1)
    free_ok = (occupancy * free).amax(-1) <= delta
    if not constraints.chs:
        return free_loss, free_ok
    chs_max = torch.stack(
        [occupancy[:, idx].amax(-1) if len(idx) else occupancy.new_zeros(len(occupancy)) for idx in constraints.chs],
        dim=-1,
    )  # (B, C)
    assigned = constraints.row_chs.to(occupancy.dtype)
    miss = -torch.log(chs_max + 1e-6) if contact_term == "log" else 1.0 - chs_max
    occ_loss = (miss * assigned).sum(-1)
    chs_ok = ((chs_max >= occupied) | ~constraints.row_chs).all(-1)
    return free_loss + occ_loss, free_ok & chs_ok


class _Objective:
    """The loss of rows of one projection problem."""

    def __init__(self, prior, mean, log_var, constraints, config, floor):
        self.prior, self.mean, self.log_var = prior, mean, log_var
        self.constraints, self.config, self.floor = constraints, config, floor
        if config.prior_term == "hinge" and floor is None:
            raise ValueError("the hinge prior term needs each row's floor (hinge_floor)")

    def __call__(self, latents: torch.Tensor, rows: torch.Tensor):
        """Occupancy (K, N), loss (K,) and satisfied (K,) of latents (K, D) for ``rows`` (K,)."""
        config = self.config
        with torch.autocast(latents.device.type, dtype=torch.bfloat16, enabled=config.bf16):
            occupancy = self.prior.decode(latents)
        occupancy = occupancy.float().reshape(len(rows), -1)
        loss, satisfied = constraint_terms(
            occupancy, self.constraints.rows(rows), config.delta, config.occupied, config.contact_term
        )
        if config.prior_term != "none":
            log_p = self.prior.log_prob(latents, LatentDistribution(self.mean[rows], self.log_var[rows])).float()
            if config.prior_term == "paper":
                loss = loss - config.alpha * log_p
            else:
                loss = loss - config.hinge_weight * torch.minimum(log_p.clamp(min=-1e4), self.floor[rows])
        return occupancy, loss, satisfied


def project(
    prior: ShapePrior,
    latents: torch.Tensor,
    mean: torch.Tensor,
    log_var: torch.Tensor,
    constraints: Constraints,
    config: ProjectionConfig,
    floor: torch.Tensor | None = None,
) -> ProjectionResult:
    """Project B latents (B, D) onto their constraints, all rows in one batch. mean, log_var
    (B, D): each row's prior distribution (from the encoder); floor (B,): the hinge floor (needed
    for prior_term "hinge"). Tensors on the prior's device."""
    objective = _Objective(prior, mean, log_var, constraints, config, floor)
    B = len(latents)
    psi = latents.detach().float().clone()
    first, second = torch.zeros_like(psi), torch.zeros_like(psi)
    outcome = torch.full((B,), -1, dtype=torch.long, device=psi.device)
    steps = torch.zeros(B, dtype=torch.long, device=psi.device)
    final_loss = torch.full((B,), math.nan, device=psi.device)
    occupancy_out: torch.Tensor | None = None
    active = torch.arange(B, device=psi.device)
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    for step in range(config.max_steps + 1):
        x = psi[active].requires_grad_(True)
        occupancy, loss, satisfied = objective(x, active)
        if occupancy_out is None:
            occupancy_out = occupancy.new_zeros((B, occupancy.shape[1]))
        loss_now = loss.detach()
        finite = torch.isfinite(loss_now)
        previous = final_loss[active]
        stalled = (
            (step > 0)
            & finite
            & ((loss_now - previous).abs() <= config.stall_tolerance * loss_now.abs().clamp(min=1.0))
        )
        ended = torch.full_like(active, -1)
        if step == config.max_steps:
            ended[:] = Outcome.STEP_LIMIT
        ended[stalled] = Outcome.STALLED
        ended[~finite] = Outcome.NOT_FINITE
        ended[satisfied & finite] = Outcome.SATISFIED
        done = ended >= 0
        final_loss[active] = loss_now
        if done.any():
            rows = active[done]
            outcome[rows] = ended[done]
            occupancy_out[rows] = occupancy[done].detach()
        keep = ~done
        if not keep.any():
            break
        (grad,) = torch.autograd.grad(loss[keep].sum(), x)
        rows, grad = active[keep], grad[keep]
        t = step + 1  # every active row has taken the same number of steps
        first[rows] = beta1 * first[rows] + (1 - beta1) * grad
        second[rows] = beta2 * second[rows] + (1 - beta2) * grad * grad
        denom = second[rows].sqrt() / math.sqrt(1 - beta2**t) + eps
        psi[rows] = psi[rows] - (config.lr / (1 - beta1**t)) * first[rows] / denom
        steps[rows] += 1
        active = rows
    return ProjectionResult(psi, occupancy_out, outcome, steps, final_loss)


def project_sequential(
    prior: ShapePrior,
    latents: torch.Tensor,
    mean: torch.Tensor,
    log_var: torch.Tensor,
    constraints: Constraints,
    config: ProjectionConfig,
    floor: torch.Tensor | None = None,
) -> ProjectionResult:
    """The unbatched reference (as the original ran): one row at a time with torch.optim.Adam,
    same objective and stopping rules as :func:`project`. For tests and benchmarks."""
    objective = _Objective(prior, mean, log_var, constraints, config, floor)
    results = []
    for b in range(len(latents)):
        row = torch.tensor([b], device=latents.device)
        psi = latents[b : b + 1].detach().float().clone().requires_grad_(True)
        optimizer = torch.optim.Adam([psi], lr=config.lr)
        previous = math.nan
        for step in range(config.max_steps + 1):
            occupancy, loss, satisfied = objective(psi, row)
            value = float(loss.detach())
            if not math.isfinite(value):
                outcome = Outcome.NOT_FINITE
            elif bool(satisfied):
                outcome = Outcome.SATISFIED
            elif step > 0 and abs(value - previous) <= config.stall_tolerance * max(abs(value), 1.0):
                outcome = Outcome.STALLED
            elif step == config.max_steps:
                outcome = Outcome.STEP_LIMIT
            else:
                optimizer.zero_grad()
                loss.sum().backward()
                optimizer.step()
                previous = value
                continue
            break
        results.append((psi.detach(), occupancy.detach(), outcome, step, value))
    return ProjectionResult(
        torch.cat([r[0] for r in results]),
        torch.cat([r[1] for r in results]),
        torch.tensor([int(r[2]) for r in results]),
        torch.tensor([r[3] for r in results]),
        torch.tensor([r[4] for r in results]),
    )
