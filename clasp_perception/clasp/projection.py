"""Constrained latent shape projection (paper §4.2), batched.

Each row of a projection is one latent ψ (one particle's shape of one object) with its own
constraints on the prior's grid: a known-free mask and the collision hypothesis sets (CHS) it must
explain. Gradient steps on ψ (decoder fixed) minimise

    L = L_free + L_occ + L_prior,
    L_free = Σ_known-free max(W − δ, 0),          W = f_dec(ψ) ∈ [0, 1]^(R³)
    L_occ  = Σ_assigned CHS −log(max_CHS W)       ("log", the default), or
             Σ_assigned CHS (1 − max_CHS W)       ("paper"); the gradient reaches the arg-max
                                                  voxel only; with aim (beyond the paper) W · a
                                                  in place of W, a ∈ (0, 1] per CHS voxel
    L_prior = α · (−log N(ψ | μ, σ))              ("paper", α = 0.01), or
              −clamp(log N(ψ | μ, σ), −1e4, q)/10  ("hinge", the original code; q = the 25th
              percentile of the log-densities of prior samples), or nothing ("none").

The paper's 1 − max W has the gradient ∂W/∂ψ, which vanishes where the decoder is sure a CHS
voxel is empty (W ≈ 0: a face far from the contact), so the prior term holds the row: on
deep_box (seed 0) every projection of the first contact stalls or hits the step limit, with 100
or 400 steps. −log max W has the gradient (∂W/∂ψ) / W, which grows as W shrinks, and explains
that contact with all 16 particles (scripts in the session note of issue 13).

Aim (ProjectionConfig.aim > 0, beyond the paper): a CHS voxel's weight a = exp(−½ ((r −
r_min)/aim)²) says how well one force there explains the joint torques (r, the relative torque
residual of robot.chs; clasp.scene.Scene.aim_weights). The CHS is what torques and noise cannot
rule out, often a hand's breadth of the gripper; the max over it lets a row explain the contact
with whichever voxel it nearly fills already, however far from where the torques place the
contact, and growing there moves the whole shape. L_occ on W · a aims the row at the likely voxels
instead (the log term as −max(log max(W, AIM_FLOOR) + log a), so that a voxel the torques favour
keeps pulling however empty the decoder is sure it is). The verdict is unchanged: any CHS voxel
with W ≥ 0.5 explains the contact.

A row stops, each on its own, when it is satisfied (max W over known-free ≤ δ and every assigned
CHS has a voxel with W ≥ 0.5), when its loss stops changing, on NaN, or at the step limit. All
rows move together through the decoder as one batch; a row that has stopped leaves the batch, so
it costs nothing further. Adam (lr 0.01) is applied per row by hand so that rows can leave.

The loss reads W only at the known-free and CHS voxels, and has a gradient only at the CHS voxels
and the known-free voxels above δ. So each step decodes those voxels alone
(ShapePrior.decoder_at; the shipped priors evaluate just the voxels' octree ancestors): once
without gradients at every constraint voxel, for the loss and the verdict, then with gradients
at the voxels that have one. :func:`project_sequential` is the reference that decodes the whole
grid, one row at a time with torch's Adam; the two agree to float rounding (tests).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from enum import IntEnum

import torch

from clasp_perception.errors import ClaspError
from clasp_perception.priors.interface import LatentDistribution, ShapePrior

PRIOR_TERMS = ("paper", "hinge", "none")
DEFAULT_PRIOR_TERM = "hinge"
"""CLASP's L_prior unless chosen: the original code's hinge. In docs/results it ends within 0.01 cm
of the paper's term or below it on every simulated scene but occluded_pair (0.86 against 0.82 cm),
and its median update takes half the time or less."""
CONTACT_TERMS = ("log", "paper")


@dataclass(frozen=True)
class ProjectionConfig:
    """delta: the known-free threshold δ; occupied: the CHS threshold; lr, max_steps: Adam's
    learning rate and the step limit; prior_term: "paper" (α·−log p), "hinge" (the original's
    clipped −log p / 10 with its floor at the hinge_quantile of hinge_samples prior samples) or
    "none"; contact_term: L_occ, "log" (−log max W) or "paper" (1 − max W); stall_tolerance:
    relative loss change below which a row has stopped changing; keep_weight: the weight of L_keep (0: the paper's
    loss, which has none), over keep_voxels voxels drawn from those the rows hold at the start;
    aim: the torque-residual scale of L_occ's aim (module docstring; 0: off, the paper's max over
    the CHS); bf16: decode under bfloat16 autocast."""

    delta: float = 0.4
    occupied: float = 0.5
    contact_term: str = "log"
    lr: float = 0.01
    max_steps: int = 100
    prior_term: str = DEFAULT_PRIOR_TERM
    alpha: float = 0.01
    hinge_quantile: float = 0.25
    hinge_samples: int = 1000
    hinge_weight: float = 0.1
    stall_tolerance: float = 1e-7
    keep_weight: float = 0.0
    keep_voxels: int = 2048
    aim: float = 0.0
    bf16: bool = False

    def __post_init__(self) -> None:
        if self.prior_term not in PRIOR_TERMS:
            raise ClaspError(f"prior term {self.prior_term!r} is not one of {', '.join(PRIOR_TERMS)}")
        if self.contact_term not in CONTACT_TERMS:
            raise ClaspError(f"contact term {self.contact_term!r} is not one of {', '.join(CONTACT_TERMS)}")
        if not 0.0 < self.delta < 1.0 or not 0.0 < self.occupied <= 1.0:
            raise ClaspError(f"thresholds must lie in (0, 1): delta {self.delta}, occupied {self.occupied}")
        if not (
            isinstance(self.keep_weight, (int, float)) and math.isfinite(self.keep_weight) and self.keep_weight >= 0
        ):
            raise ClaspError(f"keep_weight must be a number ≥ 0, got {self.keep_weight!r}")
        if not (isinstance(self.aim, (int, float)) and math.isfinite(self.aim) and self.aim >= 0):
            raise ClaspError(f"aim must be a number ≥ 0 (0: off), got {self.aim!r}")
        if isinstance(self.keep_voxels, bool) or not isinstance(self.keep_voxels, int) or self.keep_voxels < 1:
            raise ClaspError(f"keep_voxels must be a whole number ≥ 1, got {self.keep_voxels!r}")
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
    each row must explain. keep: (M,) long voxels of the keep term, or None; row_keep: (B, M)
    float, each row's log start occupancy there (NaN where the row does not hold the voxel).
    aim: None, or C float tensors, one per CHS and as long: the log-weight log a of each CHS voxel
    in L_occ (module docstring)."""

    free: torch.Tensor
    row_free: torch.Tensor
    chs: list[torch.Tensor]
    row_chs: torch.Tensor
    keep: torch.Tensor | None = None
    row_keep: torch.Tensor | None = None
    aim: list[torch.Tensor] | None = None

    def __post_init__(self) -> None:
        if self.row_chs.shape != (len(self.row_free), len(self.chs)):
            raise ValueError(f"row_chs {tuple(self.row_chs.shape)} must be (B={len(self.row_free)}, C={len(self.chs)})")
        if self.aim is not None and [len(a) for a in self.aim] != [len(c) for c in self.chs]:
            raise ValueError("aim needs one log-weight per CHS voxel")

    def rows(self, index: torch.Tensor) -> Constraints:
        """The constraints of the rows ``index`` (K,) long."""
        row_keep = self.row_keep[index] if self.row_keep is not None else None
        return replace(self, row_free=self.row_free[index], row_chs=self.row_chs[index], row_keep=row_keep)

    def voxels(self) -> torch.Tensor:
        """(Q,) long, sorted: every voxel some row's loss reads (its known-free mask's voxels, every
        CHS voxel and the keep voxels); at least one voxel, so that the reductions over them are
        defined."""
        used = self.free[self.row_free.unique()].any(0).nonzero()[:, 0]
        voxels = torch.cat([used, *self.chs, *([self.keep] if self.keep is not None else [])]).unique()
        return voxels if len(voxels) else torch.zeros(1, dtype=torch.long, device=self.free.device)

    def restricted(self, voxels: torch.Tensor) -> Constraints:
        """The same constraints on the voxel subset voxels (Q,) (distinct, any order, holding every
        CHS voxel): masks (F, Q), CHS as positions in ``voxels``."""
        position = torch.full((self.free.shape[1],), -1, dtype=torch.long, device=voxels.device)
        position[voxels] = torch.arange(len(voxels), device=voxels.device)
        chs = [position[idx] for idx in self.chs]
        keep = position[self.keep] if self.keep is not None else None
        if any(bool((c < 0).any()) for c in chs) or (keep is not None and bool((keep < 0).any())):
            raise ValueError("the voxel subset misses CHS or keep voxels")
        return replace(self, free=self.free[:, voxels], chs=chs, keep=keep)

    def keeping(self, start: torch.Tensor, count: int) -> Constraints:
        """These constraints with the keep term's voxels: ``count`` voxels drawn (the same draw
        every time) from those some row holds at the start (start (B, N) occupancy > 0.5) outside
        its known-free mask, and each row's log start occupancy there."""
        held = (start > 0.5) & ~self.free[self.row_free]
        union = held.any(0).nonzero()[:, 0]
        rank = torch.randperm(start.shape[1], generator=torch.Generator().manual_seed(0)).to(union.device)
        keep = union[rank[union].argsort()[:count]].sort().values  # a voxel's pick never hangs on the others
        log_start = torch.where(held[:, keep], start[:, keep].clamp(min=1e-6).log(), math.nan)
        return replace(self, keep=keep, row_keep=log_start)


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


AIM_FLOOR = 1e-30
"""The aimed log term reads log max(W, AIM_FLOOR): a voxel the torques favour can lie where the
decoder is sure of empty space (W far below 10⁻⁶), and log(W + 10⁻⁶), the plain term's, would
have no gradient there, so the row would stall."""

KEEP_SLACK = 0.01
"""L_keep lets a kept voxel's occupancy fall by 1 % before it counts."""


def constraint_terms(
    occupancy: torch.Tensor,
    constraints: Constraints,
    delta: float,
    occupied: float,
    contact_term: str = "log",
    keep_weight: float = 0.0,
):
    """For B rows of occupancy (B, N): L_free + L_occ + L_keep (B,) (L_occ as ``contact_term``),
    and (B,) bool whether the free-space and contact constraints hold.

    L_keep = keep_weight · mean over the keep voxels the row holds of max(log W₀ − log W − ε, 0)
    (ε = KEEP_SLACK): the particle's own start occupancy W₀ kept where it already had the object.
    It is 0, with no gradient, at and near the start (so float rounding between decoders cannot
    switch it on), and it is not a constraint: the verdict ignores it."""
    # (B, F) the term under every mask, then each row's: max(W − δ, 0) sums to 0 exactly when no
    # known-free voxel is above δ
    free_loss = (torch.relu(occupancy - delta) @ constraints.free.to(occupancy.dtype).T).gather(
        1, constraints.row_free[:, None]
    )[:, 0]
    free_ok = free_loss == 0
    loss = free_loss
    if keep_weight and constraints.keep is not None:
        held = ~torch.isnan(constraints.row_keep)
        log_w = occupancy[:, constraints.keep].clamp(min=1e-6).log()
        drop = torch.relu(constraints.row_keep.nan_to_num(0.0) - log_w - KEEP_SLACK) * held
        loss = loss + keep_weight * drop.sum(-1) / held.sum(-1).clamp(min=1)
    if not constraints.chs:
        return loss, free_ok
    chs_max = torch.stack(
        [occupancy[:, idx].amax(-1) if len(idx) else occupancy.new_zeros(len(occupancy)) for idx in constraints.chs],
        dim=-1,
    )  # (B, C)
    assigned = constraints.row_chs.to(occupancy.dtype)
    if constraints.aim is None:
        miss = -torch.log(chs_max + 1e-6) if contact_term == "log" else 1.0 - chs_max
    else:  # the same on W · a, the log term as −max(log W + log a), W floored at AIM_FLOOR only
        empty = -math.log(AIM_FLOOR) if contact_term == "log" else 1.0
        miss = torch.stack(
            [
                (
                    -(torch.log(occupancy[:, idx].clamp(min=AIM_FLOOR)) + a).amax(-1)
                    if contact_term == "log"
                    else 1.0 - (occupancy[:, idx] * a.exp()).amax(-1)
                )
                if len(idx)
                else occupancy.new_full((len(occupancy),), empty)
                for idx, a in zip(constraints.chs, constraints.aim)
            ],
            dim=-1,
        )
    occ_loss = (miss * assigned).sum(-1)
    chs_ok = ((chs_max >= occupied) | ~constraints.row_chs).all(-1)
    return loss + occ_loss, free_ok & chs_ok


class _Objective:
    """The loss of rows of one projection problem, with the decoder evaluated either on the whole
    grid (``decoding`` None: the reference) or at a voxel subset (a VoxelDecoding, with
    ``constraints`` restricted to its voxels)."""

    def __init__(self, prior, mean, log_var, config, floor):
        self.prior, self.mean, self.log_var = prior, mean, log_var
        self.config, self.floor = config, floor
        if config.prior_term == "hinge" and floor is None:
            raise ValueError("the hinge prior term needs each row's floor (hinge_floor)")

    def __call__(self, decoding, constraints: Constraints, latents: torch.Tensor, rows: torch.Tensor):
        """Occupancy (K, Q) at the decoded voxels, loss (K,) and satisfied (K,) of latents (K, D)
        for ``rows`` (K,)."""
        config = self.config
        with torch.autocast(latents.device.type, dtype=torch.bfloat16, enabled=config.bf16):
            occupancy = (decoding or self.prior.decode)(latents)
        occupancy = occupancy.float().reshape(len(rows), -1)
        loss, satisfied = constraint_terms(
            occupancy, constraints.rows(rows), config.delta, config.occupied, config.contact_term, config.keep_weight
        )
        if config.prior_term != "none":
            log_p = self.prior.log_prob(latents, LatentDistribution(self.mean[rows], self.log_var[rows])).float()
            if config.prior_term == "paper":
                loss = loss - config.alpha * log_p
            else:
                loss = loss - config.hinge_weight * torch.minimum(log_p.clamp(min=-1e4), self.floor[rows])
        return occupancy, loss, satisfied


VOXELS_PER_CHUNK = 500_000
"""Rows go through the decoder in chunks of about this many row-voxels, so that a chunk's
activations stay in cache (on 2 cores: 2× faster than the whole batch at once)."""


def _chunks(rows: torch.Tensor, voxels: int) -> tuple[torch.Tensor, ...]:
    return rows.split(max(1, VOXELS_PER_CHUNK // max(voxels, 1)))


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
    for prior_term "hinge"). Tensors on the prior's device.

    Each step decodes only where the loss reads: without gradients at every constraint voxel
    (the loss, the verdict and the stopping rule, exactly as on the whole grid), then with
    gradients at the voxels that have one: the known-free voxels some row occupies above δ
    (max(W − δ, 0) is flat below δ) and the CHS voxels. Outside them the loss is 0 and so is
    its gradient, so each step's gradient is that of the whole-grid loss."""
    objective = _Objective(prior, mean, log_var, config, floor)
    if config.keep_weight:
        constraints = constraints.keeping(
            _decode_grids(prior, latents.detach().float(), config.bf16), config.keep_voxels
        )
    decoding = prior.decoder_at(constraints.voxels())
    local = constraints.restricted(decoding.voxels)
    free_any = local.free[local.row_free.unique()].any(0)  # (Q,)
    always = [*local.chs, *([local.keep] if config.keep_weight else [])]  # voxels with a gradient at every step
    always_local = torch.cat(always) if always else free_any.new_zeros(0, dtype=torch.long)
    B = len(latents)
    psi = latents.detach().float().clone()
    first, second = torch.zeros_like(psi), torch.zeros_like(psi)
    outcome = torch.full((B,), -1, dtype=torch.long, device=psi.device)
    steps = torch.zeros(B, dtype=torch.long, device=psi.device)
    final_loss = torch.full((B,), math.nan, device=psi.device)
    active = torch.arange(B, device=psi.device)
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    for step in range(config.max_steps + 1):
        losses, verdicts, peak = [], [], None  # peak (Q,): the highest W over the rows
        with torch.no_grad():
            for rows in _chunks(active, len(decoding.voxels)):
                occupancy, loss, satisfied = objective(decoding, local, psi[rows], rows)
                losses.append(loss)
                verdicts.append(satisfied)
                highest = occupancy.amax(0)
                peak = highest if peak is None else torch.maximum(peak, highest)
        loss_now, satisfied = torch.cat(losses), torch.cat(verdicts)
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
            outcome[active[done]] = ended[done]
        keep = ~done
        if not keep.any():
            break
        rows = active[keep]
        # a superset of the voxels with a gradient: known-free for some row, above δ in some row
        violated = (peak > config.delta) & free_any
        graded = torch.cat([violated.nonzero()[:, 0], always_local]).unique()
        grad = _gradient(objective, prior, constraints, decoding.voxels[graded], psi[rows], rows)
        t = step + 1  # every active row has taken the same number of steps
        first[rows] = beta1 * first[rows] + (1 - beta1) * grad
        second[rows] = beta2 * second[rows] + (1 - beta2) * grad * grad
        denom = second[rows].sqrt() / math.sqrt(1 - beta2**t) + eps
        psi[rows] = psi[rows] - (config.lr / (1 - beta1**t)) * first[rows] / denom
        steps[rows] += 1
        active = rows
    return ProjectionResult(psi, _decode_grids(prior, psi, config.bf16), outcome, steps, final_loss)


def _gradient(objective, prior, constraints, voxels, latents, rows) -> torch.Tensor:
    """(K, D) gradient of the loss of latents (K, D) for ``rows`` (K,), decoding only ``voxels``
    (every voxel whose loss term has a gradient) and the siblings the decoding brings with them."""
    decoding = prior.decoder_at(voxels if len(voxels) else constraints.voxels()[:1])
    local = constraints.restricted(decoding.voxels)
    grads = []
    for index in _chunks(torch.arange(len(rows), device=rows.device), len(decoding.voxels)):
        x = latents[index].requires_grad_(True)
        _, loss, _ = objective(decoding, local, x, rows[index])
        grads.append(torch.autograd.grad(loss.sum(), x)[0])
    return torch.cat(grads)


@torch.no_grad()
def _decode_grids(prior: ShapePrior, latents: torch.Tensor, bf16: bool) -> torch.Tensor:
    """(B, N) float32 occupancy of latents (B, D) on the whole grid (through decoder_at, which
    may be faster than decode)."""
    N = prior.resolution**3
    decoding = prior.decoder_at(torch.arange(N, device=latents.device))
    out = latents.new_zeros((len(latents), N))
    for rows in _chunks(torch.arange(len(latents), device=latents.device), N):
        with torch.autocast(latents.device.type, dtype=torch.bfloat16, enabled=bf16):
            out[rows[:, None], decoding.voxels] = decoding(latents[rows]).float()
    return out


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
    objective = _Objective(prior, mean, log_var, config, floor)
    if config.keep_weight:
        constraints = constraints.keeping(
            _decode_grids(prior, latents.detach().float(), config.bf16), config.keep_voxels
        )
    results = []
    for b in range(len(latents)):
        row = torch.tensor([b], device=latents.device)
        psi = latents[b : b + 1].detach().float().clone().requires_grad_(True)
        optimizer = torch.optim.Adam([psi], lr=config.lr)
        previous = math.nan
        for step in range(config.max_steps + 1):
            occupancy, loss, satisfied = objective(None, constraints, psi, row)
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
