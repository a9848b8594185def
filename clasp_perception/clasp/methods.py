"""The belief over scenes and the methods that update it: CLASP (paper §4), its ablations and the
paper's baselines (§5.3, A.3), each selectable by name (``METHODS``).

A belief holds P particles; a particle is one latent per object (J objects) and, per contact
event, the objects it assigns the contact to. Shapes are (P, J, N) occupancy probabilities on
each object's prior grid (N = R³, flattened i, j, k row-major).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import torch

from clasp_perception.clasp.projection import (
    Constraints,
    Outcome,
    ProjectionConfig,
    hinge_floor,
    project,
)
from clasp_perception.clasp.scene import TORQUE_WEIGHT_SCALE, Scene
from clasp_perception.errors import ClaspError
from clasp_perception.priors.interface import LatentDistribution, ShapePrior


@dataclass
class Belief:
    """latents (P, J, D); occupancy (P, J, N) float32: the decoded latents; accepted (P,) bool;
    assigned (P, C, J) bool: which objects explain contact c in each particle; edited (P,) bool:
    particles whose shapes are directly edited (direct edit, soft rejection)."""

    latents: torch.Tensor
    occupancy: torch.Tensor
    accepted: torch.Tensor
    assigned: torch.Tensor
    edited: torch.Tensor

    @property
    def particles(self) -> int:
        return len(self.latents)


@dataclass
class UpdateReport:
    """What one update did: projections attempted and how they ended (clasp_jitter's projections
    of its moved copies included), the contact's candidate and excluded objects, whether no
    object could explain it, the particles resampled and redrawn (clasp_resample), the
    particle/object pairs of the copies that the jitter moved (clasp_jitter), and its wall time (s)."""

    measurement: int
    contact: bool
    projections: int = 0
    satisfied: int = 0
    outcomes: dict[str, int] = field(default_factory=dict)
    particle_steps: int = 0
    candidates: list[int] = field(default_factory=list)
    excluded: list[int] = field(default_factory=list)
    unexplained: bool = False
    accepted: int = 0
    resampled: int = 0
    redrawn: int = 0
    jittered: int = 0
    seconds: float = 0.0

    def count(self, outcome: torch.Tensor, steps: torch.Tensor) -> None:
        self.projections += len(outcome)
        self.satisfied += int((outcome == Outcome.SATISFIED).sum())
        self.particle_steps += int(steps.sum())
        for o in Outcome:
            n = int((outcome == o).sum())
            if n:
                self.outcomes[o.name.lower()] = self.outcomes.get(o.name.lower(), 0) + n


class Method:
    """Base: particles sampled from each object's prior given its view, decoded once; subclasses
    say how a robot measurement changes them. privileged: uses the ground-truth contact voxels."""

    name = ""
    privileged = False
    summary = ""

    def __init__(self, prior: ShapePrior, projection: ProjectionConfig | None = None, chunk: int = 16):
        self.prior = prior
        self.config = projection or ProjectionConfig()
        self.chunk = chunk
        self.device = next(iter(prior.parameters()), torch.empty(0)).device

    # -- shared steps -------------------------------------------------------------------------
    def encode(self, occupied: torch.Tensor, free: torch.Tensor) -> LatentDistribution:
        """Distributions (J, D) of views (J, R, R, R)."""
        with torch.no_grad(), self._autocast():
            d = self.prior.encode(occupied.float().to(self.device), free.float().to(self.device))
        return LatentDistribution(d.mean.float(), d.log_var.float())

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """(..., N) float32 occupancy of latents (..., D), in chunks, without gradients."""
        flat = latents.reshape(-1, latents.shape[-1])
        out = []
        with torch.no_grad(), self._autocast():
            for start in range(0, len(flat), self.chunk):
                out.append(self.prior.decode(flat[start : start + self.chunk]).float().reshape(-1, self.n))
        return torch.cat(out).reshape(*latents.shape[:-1], self.n)

    def _autocast(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.config.bf16)

    @property
    def n(self) -> int:
        return self.prior.resolution**3

    def initialise(self, scene: Scene, particles: int, generator: torch.Generator) -> Belief:
        """P particles: each object's latent sampled from the prior given its view (paper 4.1)."""
        occupied = torch.stack([o.view_occupied for o in scene.objects])
        free = torch.stack([o.view_free for o in scene.objects])
        self.distribution = self.encode(occupied, free)
        latents = self.distribution.sample(particles, generator)  # (P, J, D)
        J = len(scene.objects)
        return Belief(
            latents=latents,
            occupancy=self.decode(latents),
            accepted=torch.ones(particles, dtype=torch.bool),
            assigned=torch.zeros((particles, 0, J), dtype=torch.bool),
            edited=torch.zeros(particles, dtype=torch.bool),
        )

    def update(self, belief: Belief, scene: Scene, generator: torch.Generator) -> UpdateReport:
        """Condition the belief on the scene's newest measurement (already added to ``scene``)."""
        started = time.perf_counter()
        contact = scene.last_contact is not None
        report = UpdateReport(measurement=scene.last_measurement, contact=contact)
        if contact:
            P, _, J = belief.assigned.shape
            belief.assigned = torch.cat([belief.assigned, torch.zeros((P, 1, J), dtype=torch.bool)], dim=1)
        self._update(belief, scene, generator, report)
        report.accepted = int(belief.accepted.sum())
        report.seconds = time.perf_counter() - started
        return report

    def _update(self, belief: Belief, scene: Scene, generator: torch.Generator, report: UpdateReport) -> None:
        raise NotImplementedError

    def shapes(self, belief: Belief, scene: Scene) -> torch.Tensor:
        """(P, J, N) occupancy of each particle's objects as the method reports them."""
        if not belief.edited.any():
            return belief.occupancy
        out = belief.occupancy.clone()
        out[belief.edited] = direct_edit(out[belief.edited], scene)
        return out


def direct_edit(occupancy: torch.Tensor, scene: Scene) -> torch.Tensor:
    """(K, J, N) occupancy with the robot-swept free voxels removed (0) and the true contact
    voxels added (1), per object (paper A.3, DIRECT EDIT)."""
    out = occupancy.clone()
    for j, o in enumerate(scene.objects):
        out[:, j, o.swept_free.reshape(-1)] = 0.0
        for touched in o.true_contacts:
            out[:, j, touched.reshape(-1)] = 1.0
    return out


def _require_groundtruth(method: Method, scene: Scene) -> None:
    if any(len(o.true_contacts) != len(o.chs) for o in scene.objects):
        raise ClaspError(
            f"method '{method.name}' uses the true contact voxels (privileged, as in the paper) and this log has "
            "no ground truth (groundtruth/objects.json) to take them from"
        )


def violations(occupancy: torch.Tensor, scene: Scene) -> tuple[torch.Tensor, torch.Tensor]:
    """For occupancy (P, J, N): (P,) bool valid as rejection sampling judges it (Σ swept-free · p
    < 1 on every object and every contact has an object with a CHS voxel p ≥ 0.5), and (P,) long
    the count of violated constraints (unexplained contacts + occupied swept-free voxels)."""
    free_mass = torch.zeros(occupancy.shape[:2])
    occupied_free = torch.zeros(len(occupancy), dtype=torch.long)
    for j, o in enumerate(scene.objects):
        free = o.swept_free.reshape(-1)
        free_mass[:, j] = occupancy[:, j, free].sum(-1)
        occupied_free += (occupancy[:, j, free] > 0.5).sum(-1)
    explained = torch.ones((len(occupancy), len(scene.contacts)), dtype=torch.bool)
    for c in range(len(scene.contacts)):
        best = torch.zeros(len(occupancy))
        for j, o in enumerate(scene.objects):
            idx = o.hypotheses(c).reshape(-1)
            if idx.any():
                best = torch.maximum(best, occupancy[:, j, idx].amax(-1))
        explained[:, c] = best >= 0.5
    valid = (free_mass < 1.0).all(-1) & explained.all(-1)
    return valid, occupied_free + (~explained).sum(-1)


class Clasp(Method):
    """CLASP: project each particle's latents onto the constraints (paper 4.2) and assign each new
    contact to one object per particle, uniformly among those that can explain it (4.3)."""

    name = "clasp"
    summary = "CLASP: latent projection onto free-space and contact constraints, contact assignment"
    accept_failed = False
    assignment = "uniform"
    """How a particle's new contact is assigned among the feasible objects (those some particle's
    projection explains): "uniform" (the paper), "every" (all of them) or "own" (among those its
    own projection explains)."""

    def initialise(self, scene, particles, generator):
        belief = super().initialise(scene, particles, generator)
        self.floor = None
        if self.config.prior_term == "hinge":
            self.floor = hinge_floor(
                self.prior, self.distribution, self.config.hinge_samples, self.config.hinge_quantile, generator
            )  # (J,)
        return belief

    def _project(self, belief, scene, pairs, chs_mask, report):
        """Project particle/object pairs (K, 2) with CHS sets chs_mask (K, C) on the pair's object."""
        J, C = len(scene.objects), len(scene.contacts)
        free = torch.stack([o.swept_free.reshape(-1) for o in scene.objects]).to(self.device)
        chs = [
            scene.objects[j].hypotheses(c).reshape(-1).nonzero()[:, 0].to(self.device)
            for c in range(C)
            for j in range(J)
        ]
        p, j = pairs[:, 0], pairs[:, 1]
        row_chs = torch.zeros((len(pairs), C * J), dtype=torch.bool)
        for c in range(C):
            row_chs[torch.arange(len(pairs)), c * J + j] = chs_mask[:, c]
        aim = None
        if self.config.aim:
            aim = [w.to(self.device) for c in range(C) for w in scene.aim_weights(c, self.config.aim)]
        constraints = Constraints(free, j.to(self.device), chs, row_chs.to(self.device), aim=aim)
        mean, log_var = self.distribution.mean[j], self.distribution.log_var[j]
        floor = self.floor[j] if self.floor is not None else None
        result = project(
            self.prior, belief.latents[p, j].to(self.device), mean, log_var, constraints, self.config, floor
        )
        report.count(result.outcome.cpu(), result.steps.cpu())
        return result

    def _update(self, belief, scene, generator, report):
        J, P = len(scene.objects), belief.particles
        alive = torch.arange(P) if self.accept_failed else belief.accepted.nonzero()[:, 0]
        ok = torch.ones(P, dtype=torch.bool)
        done = torch.zeros((P, J), dtype=torch.bool)  # pairs already projected this update
        if report.contact and len(alive):
            c = len(scene.contacts) - 1
            record = scene.contacts[c]
            report.candidates = [scene.objects[j].object_id for j in record.candidates]
            if record.candidates:
                pairs = torch.cartesian_prod(alive, torch.tensor(record.candidates))
                with_c = belief.assigned[pairs[:, 0], :, pairs[:, 1]].clone()
                with_c[:, c] = True
                result = self._project(belief, scene, pairs, with_c, report)
                satisfied = result.satisfied.cpu().reshape(len(alive), len(record.candidates))
                feasible = [j for k, j in enumerate(record.candidates) if satisfied[:, k].any()]
                report.excluded = [scene.objects[j].object_id for j in record.candidates if j not in feasible]
            else:
                feasible = []
            if not feasible:
                report.unexplained = True
            else:
                choose = torch.zeros((len(alive), len(record.candidates)), dtype=torch.bool)
                columns = [record.candidates.index(j) for j in feasible]
                if self.assignment == "own":  # among the feasible objects this particle's projection explains
                    allowed = torch.zeros_like(choose)
                    allowed[:, columns] = True
                    own = allowed & satisfied
                    allowed = torch.where(own.any(dim=1, keepdim=True), own, allowed)
                    pick = torch.multinomial(allowed.float(), 1, generator=generator)[:, 0]
                    choose[torch.arange(len(alive)), pick] = True
                elif self.assignment == "uniform":
                    pick = torch.randint(len(feasible), (len(alive),), generator=generator)
                    choose[torch.arange(len(alive)), torch.tensor(columns)[pick]] = True
                else:  # every
                    choose[:, columns] = True
                chosen = choose.reshape(-1)
                cp = pairs[chosen]
                belief.assigned[cp[:, 0], c, cp[:, 1]] = True
                self._adopt(belief, cp, result, chosen, ok)
                done[cp[:, 0], cp[:, 1]] = True
        rest = [(p, j) for p in alive.tolist() for j in range(J) if not done[p, j]]
        if rest:
            pairs = torch.tensor(rest)
            chs_mask = belief.assigned[pairs[:, 0], :, pairs[:, 1]]
            result = self._project(belief, scene, pairs, chs_mask, report)
            self._adopt(belief, pairs, result, torch.ones(len(pairs), dtype=torch.bool), ok)
        if not self.accept_failed:
            belief.accepted[alive] &= ok[alive]

    def redraw(self, belief, scene, generator, report):
        """Beyond the paper: P particles drawn afresh from the prior given the views, each contact
        that some particle of ``belief`` had explained assigned to one of its candidate objects
        uniformly, and all projected onto every constraint so far; those that satisfy them are
        accepted (clasp_resample when its belief runs dry; ShapeEstimator.redraw)."""
        P, C, J = belief.assigned.shape
        explained = belief.assigned.any(dim=(0, 2))  # (C,) contacts some particle had explained
        belief.latents = self.distribution.sample(P, generator)
        belief.occupancy = self.decode(belief.latents)
        belief.assigned = torch.zeros((P, C, J), dtype=torch.bool)
        for c, record in enumerate(scene.contacts):
            if explained[c] and record.candidates:
                pick = torch.tensor(record.candidates)[torch.randint(len(record.candidates), (P,), generator=generator)]
                belief.assigned[torch.arange(P), c, pick] = True
        pairs = torch.cartesian_prod(torch.arange(P), torch.arange(J))
        result = self._project(belief, scene, pairs, belief.assigned[pairs[:, 0], :, pairs[:, 1]], report)
        ok = torch.ones(P, dtype=torch.bool)
        self._adopt(belief, pairs, result, torch.ones(len(pairs), dtype=torch.bool), ok)
        belief.accepted = ok
        belief.edited = torch.zeros(P, dtype=torch.bool)
        report.redrawn = P

    @staticmethod
    def _adopt(belief, pairs, result, rows, ok):
        """Take the projected latents/occupancy of result rows ``rows`` (K,) bool for pairs (K', 2)."""
        p, j = pairs[:, 0], pairs[:, 1]
        belief.latents[p, j] = result.latents[rows].cpu()
        belief.occupancy[p, j] = result.occupancy[rows].cpu()
        failed = ~result.satisfied[rows].cpu()
        ok[p[failed]] = False


class ClaspResample(Clasp):
    """Beyond the paper: CLASP whose belief does not run dry. After each update every rejected
    particle is replaced by a copy of an accepted one drawn uniformly (a particle filter's
    resampling with 0/1 weights). When an update leaves no particle accepted, the belief is
    drawn afresh (:meth:`Clasp.redraw`). ``jitter`` > 0 (clasp_jitter) then moves the copies."""

    name = "clasp_resample"
    summary = "beyond the paper: CLASP resampling rejected particles, redrawing when none is left"
    jitter = 0.0

    def _update(self, belief, scene, generator, report):
        super()._update(belief, scene, generator, report)
        if not belief.accepted.any():
            self.redraw(belief, scene, generator, report)
        if belief.accepted.any():
            self._resample(belief, scene, generator, report)

    def _resample(self, belief, scene, generator, report):
        """Each rejected particle replaced by a copy of an accepted one (some are accepted), drawn
        uniformly; the copies jittered when ``jitter`` > 0."""
        rejected, kept = (~belief.accepted).nonzero()[:, 0], belief.accepted.nonzero()[:, 0]
        if len(rejected):
            source = kept[torch.randint(len(kept), (len(rejected),), generator=generator)]
            for values in (belief.latents, belief.occupancy, belief.assigned, belief.edited):
                values[rejected] = values[source]
            belief.accepted[rejected] = True
            report.resampled = len(rejected)
            if self.jitter:
                self._jitter(belief, scene, rejected, generator, report)

    def _jitter(self, belief, scene, copies, generator, report):
        """Each copy (K,) of every object moved by Gaussian noise of ``jitter`` × the encoder's σ
        and projected onto every constraint so far; a pair whose moved latent fails keeps the
        copy's latent, which satisfied them."""
        J = len(scene.objects)
        pairs = torch.cartesian_prod(copies, torch.arange(J))
        sigma = torch.exp(0.5 * self.distribution.log_var).cpu()[pairs[:, 1]]  # (K·J, D)
        noise = torch.randn(sigma.shape, generator=generator) * sigma * self.jitter
        kept = belief.latents[pairs[:, 0], pairs[:, 1]].clone()
        belief.latents[pairs[:, 0], pairs[:, 1]] = kept + noise
        result = self._project(belief, scene, pairs, belief.assigned[pairs[:, 0], :, pairs[:, 1]], report)
        moved = result.satisfied.cpu()
        belief.latents[pairs[:, 0], pairs[:, 1]] = torch.where(moved[:, None], result.latents.cpu(), kept)
        belief.occupancy[pairs[moved, 0], pairs[moved, 1]] = result.occupancy[moved.to(result.occupancy.device)].cpu()
        report.jittered = int(moved.sum())


class ClaspJitter(ClaspResample):
    """Beyond the paper: clasp_resample whose copies are moved apart in latent space (a
    regularized particle filter's jitter, :meth:`ClaspResample._jitter`). Identical copies
    predict the same outcome of every probe, so without it an information-gain policy sees no
    disagreement once the particles descend from a few survivors."""

    name = "clasp_jitter"
    summary = "beyond the paper: clasp_resample with the copies jittered in latent space and re-projected"
    jitter = 0.3


class ClaspWeighted(ClaspJitter):
    """Beyond the paper: clasp_jitter that also weighs its particles by the joint torques at each
    contact and resamples them by weight (a particle filter's measurement update).

    CLASP keeps every particle that explains a contact somewhere in its CHS, and the CHS spans a
    hand's breadth of the gripper, so a contact that every particle already explains leaves the
    belief as it was. The torques say more: a particle's weight is max over the CHS voxels of its
    assigned object of W · a, a = exp(−½ ((r − r_min) / torque_scale)²) from each voxel's relative
    torque residual r (clasp.scene.Scene.aim_weights). After CLASP's update the P particles are
    drawn from the accepted ones by weight (systematic resampling), and the copies beyond the
    first of each are jittered as clasp_jitter's. Free-space updates and contacts without torques
    (every weight equal) are clasp_jitter's own."""

    name = "clasp_weighted"
    summary = "beyond the paper: clasp_jitter resampling by the torque likelihood at each contact"
    torque_scale = TORQUE_WEIGHT_SCALE

    def _resample(self, belief, scene, generator, report):
        c = len(scene.contacts) - 1
        if not report.contact or not scene.torque_localized(c):
            return super()._resample(belief, scene, generator, report)  # no torques to weigh by
        log_weight = torque_log_likelihood(belief, scene, c, self.torque_scale)
        source = systematic_resample(log_weight.masked_fill(~belief.accepted, -torch.inf), generator)
        for values in (belief.latents, belief.occupancy, belief.assigned, belief.edited):
            values[:] = values[source]
        belief.accepted[:] = True
        copies = torch.cat([torch.tensor([False]), source[1:] == source[:-1]]).nonzero()[:, 0]
        report.resampled = len(copies)  # particles that became a copy of another
        if len(copies):
            self._jitter(belief, scene, copies, generator, report)


def torque_log_likelihood(belief: Belief, scene: Scene, c: int, scale: float) -> torch.Tensor:
    """(P,) each particle's log-likelihood of contact c's joint torques: the log of max W · a over
    the CHS voxels of the objects the particle assigns c to (W its occupancy, a the torque weight
    of Scene.aim_weights at ``scale``); 0 for a particle that assigns c to no object, and for
    every particle where the CHS was not localized by torques."""
    out = torch.full((belief.particles,), -torch.inf)
    if not scene.torque_localized(c):
        return torch.zeros_like(out)
    for j, (o, log_a) in enumerate(zip(scene.objects, scene.aim_weights(c, scale))):
        idx = o.hypotheses(c).reshape(-1).nonzero()[:, 0]
        if not len(idx):
            continue
        score = (belief.occupancy[:, j, idx].clamp(min=1e-30).log() + log_a).amax(-1)
        out = torch.where(belief.assigned[:, c, j], torch.maximum(out, score), out)
    return torch.where(belief.assigned[:, c].any(-1), out, torch.zeros_like(out))


def systematic_resample(log_weight: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """(P,) sorted indices of P draws by the weights exp(log_weight) (P,) (−inf: never drawn; at
    least one finite): one uniform offset, then evenly spaced through the weights' cumulative sum,
    so a particle of weight w is drawn ⌊P·w⌋ or ⌈P·w⌉ times."""
    P = len(log_weight)
    weight = torch.softmax(log_weight.double(), 0)
    edges = torch.cumsum(weight, 0)
    edges[int(weight.nonzero().max()) :] = 1.0  # rounding cannot reach past the last drawable one
    positions = (torch.rand((), generator=generator, dtype=torch.float64) + torch.arange(P)) / P
    return torch.searchsorted(edges, positions, right=True).clamp(max=P - 1)


class ClaspIgnorePrior(Clasp):
    name = "ignore_prior"
    summary = "ablation: CLASP without L_prior"

    def __init__(self, prior, projection=None, chunk=16):
        super().__init__(prior, replace(projection or ProjectionConfig(), prior_term="none"), chunk)


class ClaspAcceptFailed(Clasp):
    name = "accept_failed"
    summary = "ablation: CLASP accepting projections that fail"
    accept_failed = True


class ClaspOwnAssignment(Clasp):
    """Beyond the paper: each particle's new contact is assigned uniformly among the feasible
    objects that its own projection explains (the paper draws among the objects some particle's
    projection explains, so a particle drawn an object it cannot explain is rejected); a particle
    that explains it on none is assigned as in the paper, and rejected."""

    name = "clasp_own_assignment"
    summary = "beyond the paper: CLASP assigning each contact among the objects the particle itself explains"
    assignment = "own"


class ClaspNoDisambiguation(Clasp):
    name = "no_disambiguation"
    summary = "ablation: each contact assigned to every object that can explain it"
    assignment = "every"


class Rejection(Method):
    """Rejection sampling: vision-only samples, rejected once they violate a constraint."""

    name = "rejection"
    summary = "baseline: rejection sampling of the vision-only samples"

    def _update(self, belief, scene, generator, report):
        valid, _ = violations(belief.occupancy, scene)
        belief.accepted = valid


class SoftRejection(Method):
    """Soft rejection sampling: as rejection; when every sample is rejected, the least violating
    ones are directly edited (paper A.3)."""

    name = "soft_rejection"
    summary = "baseline: rejection sampling, falling back to directly edited least-violating samples"
    privileged = True

    def _update(self, belief, scene, generator, report):
        _require_groundtruth(self, scene)
        valid, count = violations(belief.occupancy, scene)
        belief.edited[:] = False
        if valid.any():
            belief.accepted = valid
        else:
            belief.accepted = count == count.min()
            belief.edited = belief.accepted.clone()


class DirectEdit(Method):
    """Direct edit: vision-only samples with swept-free voxels removed and the true contact
    voxels added (privileged, paper A.3)."""

    name = "direct_edit"
    summary = "baseline: swept free space removed from and true contact voxels added to the samples"
    privileged = True

    def _update(self, belief, scene, generator, report):
        _require_groundtruth(self, scene)
        belief.edited[:] = True


class OutOfDistribution(Method):
    """OOD: the prior re-encodes vision plus robot evidence (swept free space as known free, the
    true contact voxels as known occupied) and the particles are resampled (paper A.3)."""

    name = "ood"
    summary = "baseline: robot evidence fed to the encoder as if seen (privileged contact voxels)"
    privileged = True

    def _update(self, belief, scene, generator, report):
        _require_groundtruth(self, scene)
        occupied, free = [], []
        for o in scene.objects:
            touched = torch.zeros_like(o.view_occupied)
            for t in o.true_contacts:
                touched |= t
            occupied.append(o.view_occupied | touched)
            free.append((o.view_free | o.swept_free) & ~occupied[-1])
        distribution = self.encode(torch.stack(occupied), torch.stack(free))
        belief.latents = distribution.sample(belief.particles, generator)
        belief.occupancy = self.decode(belief.latents)


METHODS: dict[str, type[Method]] = {
    m.name: m
    for m in (
        Clasp,
        DirectEdit,
        Rejection,
        SoftRejection,
        OutOfDistribution,
        ClaspIgnorePrior,
        ClaspAcceptFailed,
        ClaspNoDisambiguation,
        ClaspResample,
        ClaspJitter,
        ClaspWeighted,
        ClaspOwnAssignment,
    )
}


def make_method(name: str, prior: ShapePrior, projection: ProjectionConfig | None = None) -> Method:
    """The method called ``name`` (ClaspError listing the valid names otherwise)."""
    if name not in METHODS:
        raise ClaspError(f"unknown method {name!r}; valid: {', '.join(METHODS)}")
    return METHODS[name](prior, projection)
