"""CLASP, its ablations and the baselines on hand-made scenes with a differentiable box prior,
where what each method must do is known: faces retreat from swept space, contacts are assigned to
the objects that can explain them, rejection sampling runs dry, edits land where they should."""

import copy
import math

import numpy as np
import pytest
import torch
from boxprior import BoxPrior

from clasp_perception.clasp.estimator import ShapeEstimator
from clasp_perception.clasp.methods import METHODS, UpdateReport, make_method, systematic_resample
from clasp_perception.clasp.projection import ProjectionConfig
from clasp_perception.clasp.scene import Scene
from clasp_perception.errors import ClaspError
from clasp_perception.types import ObjectObservation, VoxelGrid

R = 16
FAST = ProjectionConfig(lr=0.05)


def observation(object_id: int, x_offset: float) -> ObjectObservation:
    """A face seen at i = 2 (j 3..9, k 0..5) on a unit-voxel R³ grid placed at x_offset."""
    occ = torch.zeros((R,) * 3, dtype=torch.bool)
    occ[2, 3:10, 0:6] = True
    free = torch.zeros_like(occ)
    free[:2] = True
    T = np.eye(4)
    T[0, 3] = x_offset
    points = np.array([[x_offset + 2.5, 5.0, 2.0]], dtype=np.float32)
    return ObjectObservation(object_id, VoxelGrid(occ, 1.0, T), VoxelGrid(free, 1.0, T), points)


def scene(objects: int = 1, depth_guess: float = 4.0, groundtruth: bool = False):
    prior = BoxPrior(R, 2.0, depth_guess)  # soft faces: gradients reach a few voxels out
    s = Scene([observation(i + 1, 100.0 * i) for i in range(objects)], prior)
    if groundtruth:
        for o in s.objects:
            o.groundtruth = torch.zeros((R,) * 3, dtype=torch.bool)
            o.groundtruth[2:7, 3:10, 0:6] = True
    return s, prior


def swept_from(x0: int) -> torch.Tensor:
    free = torch.zeros((R,) * 3, dtype=torch.bool)
    free[x0:] = True
    return free


def voxel(i: int, j: int, k: int) -> torch.Tensor:
    g = torch.zeros((R,) * 3, dtype=torch.bool)
    g[i, j, k] = True
    return g


def start(name: str, s: Scene, prior, particles: int = 8, seed: int = 0, config=FAST):
    method = make_method(name, prior, config)
    generator = torch.Generator().manual_seed(seed)
    return method, method.initialise(s, particles, generator), generator


def box_hi_x(belief) -> torch.Tensor:
    return belief.latents[..., 3]


def test_clasp_pulls_every_particle_out_of_swept_space():
    s, prior = scene(depth_guess=5.0)  # boxes reach i ≈ 8; the robot swept i ≥ 7
    method, belief, gen = start("clasp", s, prior, config=ProjectionConfig(lr=0.05, max_steps=200))
    violating = belief.occupancy[:, 0].reshape(-1, R, R, R)[:, 7:].amax((1, 2, 3)) > 0.4
    assert violating.sum() >= 4
    s.add_evidence([swept_from(7)], None, 0)
    report = method.update(belief, s, gen)
    assert belief.accepted.all() and report.satisfied == report.projections == 8
    assert int(report.particle_steps) > 100  # the far boxes needed many steps
    assert (belief.occupancy[:, 0].reshape(-1, R, R, R)[:, 7:].amax((1, 2, 3)) <= 0.4).all()


def test_clasp_grows_particles_to_explain_a_contact():
    s, prior = scene(depth_guess=4.0)  # boxes end near i = 7
    method, belief, gen = start("clasp", s, prior)
    s.add_evidence([swept_from(12)], [voxel(9, 6, 2)], 0)
    report = method.update(belief, s, gen)
    assert report.contact and not report.unexplained
    assert belief.accepted.all() and belief.assigned[:, 0, 0].all()
    assert (belief.occupancy[:, 0, 9 * R * R + 6 * R + 2] >= 0.5).all()


def test_a_contact_only_one_object_can_explain_goes_to_that_object():
    s, prior = scene(objects=2)
    method, belief, gen = start("clasp", s, prior)
    # on object 2's grid the CHS lies in swept space: no projection can satisfy it
    s.add_evidence([swept_from(12), swept_from(8)], [voxel(9, 6, 2), voxel(9, 6, 2) & ~swept_from(8)], 0)
    report = method.update(belief, s, gen)
    assert report.candidates == [1] and not report.unexplained
    assert belief.assigned[:, 0, 0].all() and not belief.assigned[:, 0, 1].any()
    s2, _ = scene(objects=2)
    method, belief, gen = start("clasp", s2, prior)
    far = voxel(14, 14, 14)  # object 2 cannot reach it within the step limit
    s2.add_evidence([swept_from(15), swept_from(15)], [voxel(9, 6, 2), far], 0)
    report = method.update(belief, s2, gen)
    assert report.candidates == [1, 2] and report.excluded == [2]
    assert belief.assigned[:, 0, 0].all() and not belief.assigned[:, 0, 1].any()


def test_clasp_assigns_each_contact_to_one_object_per_particle_and_the_ablation_to_all():
    s, prior = scene(objects=2)
    evidence = ([swept_from(12), swept_from(12)], [voxel(9, 6, 2), voxel(9, 6, 2)], 0)
    s.add_evidence(*evidence)
    method = make_method("clasp", prior, FAST)
    s_fresh, _ = scene(objects=2)
    belief = method.initialise(s_fresh, 12, torch.Generator().manual_seed(0))
    s_fresh.add_evidence(*evidence)
    method.update(belief, s_fresh, torch.Generator().manual_seed(1))
    per_particle = belief.assigned[:, 0].sum(-1)
    assert (per_particle == 1).all() and belief.assigned[:, 0, 0].any() and belief.assigned[:, 0, 1].any()
    s_fresh, _ = scene(objects=2)
    method = make_method("no_disambiguation", prior, FAST)
    belief = method.initialise(s_fresh, 12, torch.Generator().manual_seed(0))
    s_fresh.add_evidence(*evidence)
    method.update(belief, s_fresh, torch.Generator().manual_seed(1))
    assert belief.assigned[:, 0].all()


def test_own_assignment_keeps_every_particle_that_explains_the_contact_on_some_object():
    """Against the same belief updated with the contact on one grid at a time (where plain CLASP
    keeps exactly the particles whose own projection explains it there): with both grids as
    candidates, clasp_own_assignment keeps their union and assigns each kept particle an object
    it explains; the paper's rule, drawing among the objects some particle explains, keeps fewer."""
    config = ProjectionConfig(lr=0.05, max_steps=5)  # few steps: only some particles reach each voxel
    s, prior = scene(objects=2)
    initial = make_method("clasp", prior, config).initialise(s, 24, torch.Generator().manual_seed(0))
    empty = torch.zeros((R,) * 3, dtype=torch.bool)

    def update(name, chs):
        s, _ = scene(objects=2)
        method = make_method(name, prior, config)
        method.initialise(s, 24, torch.Generator().manual_seed(0))  # the same encoding as ``initial``
        belief = copy.deepcopy(initial)
        s.add_evidence([swept_from(14), swept_from(14)], chs, 0)
        method.update(belief, s, torch.Generator().manual_seed(1))
        return belief

    both = [voxel(7, 6, 2), voxel(8, 6, 2)]
    on_1, on_2 = (update("clasp", chs).accepted for chs in ([both[0], empty], [empty, both[1]]))
    assert (on_1 ^ on_2).sum() >= 5 and not (on_1 | on_2).all()  # the objects split the particles
    own, paper = update("clasp_own_assignment", both), update("clasp", both)
    assert torch.equal(own.accepted, on_1 | on_2)
    assigned = own.assigned[:, 0]  # (P, J)
    assert (assigned.sum(-1) == 1).all()
    kept = own.accepted
    assert (assigned[kept, 0] <= on_1[kept]).all() and (assigned[kept, 1] <= on_2[kept]).all()
    assert paper.accepted.sum() < own.accepted.sum()


def test_a_contact_no_object_can_explain_is_reported_and_the_free_space_update_goes_on():
    s, prior = scene(objects=2, depth_guess=5.0)
    method, belief, gen = start("clasp", s, prior)
    empty = torch.zeros((R,) * 3, dtype=torch.bool)
    s.add_evidence([swept_from(8), swept_from(8)], [empty, empty], 0)
    report = method.update(belief, s, gen)
    assert report.unexplained and report.candidates == []
    assert report.projections == 16 and belief.accepted.all()
    assert (belief.occupancy.reshape(8, 2, R, R, R)[:, :, 8:].amax((2, 3, 4)) <= 0.4).all()


def test_rejection_sampling_keeps_only_consistent_samples_and_runs_dry():
    s, prior = scene(depth_guess=4.0)
    method, belief, gen = start("rejection", s, prior)
    hi = box_hi_x(belief)[:, 0]
    s.add_evidence([swept_from(7)], None, 0)
    method.update(belief, s, gen)
    # Σ p over i ≥ 7 stays below 1 only for boxes ending well before i = 7
    occupancy = belief.occupancy[:, 0].reshape(-1, R, R, R)
    expected = occupancy[:, 7:].sum((1, 2, 3)) < 1
    assert torch.equal(belief.accepted, expected) and belief.accepted.any() and not belief.accepted.all()
    assert (hi[belief.accepted] < hi[~belief.accepted].min()).all()
    s.add_evidence([swept_from(7)], [voxel(12, 6, 2) & ~swept_from(13)], 1)  # far beyond every sample
    method.update(belief, s, gen)
    assert not belief.accepted.any()


def test_soft_rejection_edits_the_least_violating_samples_when_all_are_rejected():
    s, prior = scene(depth_guess=4.0, groundtruth=True)
    method, belief, gen = start("soft_rejection", s, prior)
    s.add_evidence([swept_from(4)], None, 0)  # every box reaches i ≥ 4
    method.update(belief, s, gen)
    assert belief.accepted.any() and belief.edited.equal(belief.accepted)
    shapes = method.shapes(belief, s)[belief.accepted, 0].reshape(-1, R, R, R)
    assert (shapes[:, 4:] == 0).all()


def test_direct_edit_removes_swept_voxels_and_adds_the_true_contact():
    s, prior = scene(depth_guess=4.0, groundtruth=True)
    method, belief, gen = start("direct_edit", s, prior)
    s.add_evidence([swept_from(6)], [voxel(5, 5, 2) | voxel(12, 5, 2)], 0)
    method.update(belief, s, gen)
    shapes = method.shapes(belief, s)[:, 0].reshape(-1, R, R, R)
    assert belief.accepted.all()
    assert (shapes[:, 6:] == 0).all() and (shapes[:, 5, 5, 2] == 1).all()  # (5,5,2) is a true voxel


def test_ood_feeds_the_true_contact_to_the_encoder():
    s, prior = scene(depth_guess=0.0, groundtruth=True)
    s.objects[0].groundtruth[2:11, 3:10, 0:6] = True  # the object is deeper than it looks
    method, belief, gen = start("ood", s, prior, particles=64)
    assert box_hi_x(belief)[:, 0].mean() < 4.5
    s.add_evidence([swept_from(14)], [voxel(10, 5, 2)], 0)
    method.update(belief, s, gen)
    assert abs(float(box_hi_x(belief)[:, 0].mean()) - 11.0) < 0.5  # box now ends past voxel 10


def test_same_seed_same_belief_and_every_method_is_listed():
    results = []
    for _ in range(2):
        s, prior = scene(depth_guess=6.0)
        method, belief, gen = start("clasp", s, prior, seed=3)
        s.add_evidence([swept_from(8)], None, 0)
        method.update(belief, s, gen)
        results.append(belief.latents)
    assert torch.equal(*results)
    assert set(METHODS) == {
        "clasp",
        "clasp_resample",
        "clasp_jitter",
        "clasp_weighted",
        "clasp_own_assignment",
        "ignore_prior",
        "accept_failed",
        "no_disambiguation",
        "rejection",
        "soft_rejection",
        "direct_edit",
        "ood",
    }
    with pytest.raises(ClaspError, match="valid: clasp, "):
        make_method("bogus", BoxPrior())


def test_privileged_methods_need_ground_truth():
    s, prior = scene()
    obs = [observation(1, 0.0)]
    with pytest.raises(ClaspError, match="direct_edit.*ground truth"):
        ShapeEstimator(obs, prior, "direct_edit", particles=2)


def test_clasp_resample_replaces_rejected_particles_by_accepted_ones():
    """Some particles cannot reach the contact within 20 steps: CLASP rejects them, and
    clasp_resample replaces each by a copy of one CLASP accepted, so it keeps all P."""
    config = ProjectionConfig(lr=0.05, max_steps=20)
    evidence = ([swept_from(12)], [voxel(9, 6, 2)], 0)
    outcomes = {}
    for name in ("clasp", "clasp_resample"):
        s, prior = scene(depth_guess=5.0)
        method, belief, gen = start(name, s, prior, particles=16, config=config)
        s.add_evidence(*evidence)
        outcomes[name] = (method.update(belief, s, gen), belief)
    (report, clasp), (resampled_report, resampled) = outcomes["clasp"], outcomes["clasp_resample"]
    kept = int(clasp.accepted.sum())
    assert 0 < kept < 16 and report.resampled == 0
    assert resampled.accepted.all() and resampled_report.resampled == 16 - kept
    accepted_latents = clasp.latents[clasp.accepted]
    for latent in resampled.latents:
        assert (latent[None] == accepted_latents).all(-1).all(-1).any()


def test_clasp_jitter_moves_the_copies_apart_and_keeps_them_valid():
    """As above, but clasp_jitter moves the copies off their sources in latent space and
    re-projects them: every particle still explains the contact and keeps out of swept space (the
    projection's thresholds, on shapes decoded afresh), and the moved copies are new latents."""
    config = ProjectionConfig(lr=0.05, max_steps=20)
    s, prior = scene(depth_guess=5.0)
    method, belief, gen = start("clasp_jitter", s, prior, particles=16, config=config)
    s.add_evidence([swept_from(12)], [voxel(9, 6, 2)], 0)
    report = method.update(belief, s, gen)
    assert belief.accepted.all() and 0 < report.jittered <= report.resampled < 16
    decoded = prior.decode(belief.latents[:, 0]).reshape(16, R, R, R)
    assert torch.allclose(belief.occupancy[:, 0], decoded.reshape(16, -1), atol=1e-5)
    assert (decoded[:, 12:].amax((1, 2, 3)) <= config.delta).all() and (decoded[:, 9, 6, 2] >= config.occupied).all()
    distinct = torch.unique(belief.latents[:, 0], dim=0)
    assert len(distinct) >= 16 - report.resampled + report.jittered


def test_clasp_resample_redraws_when_no_particle_is_left():
    s, prior = scene(depth_guess=5.0)  # boxes reach i ≈ 8; the robot swept i ≥ 7
    method, belief, gen = start("clasp_resample", s, prior, config=ProjectionConfig(lr=0.05, max_steps=200))
    s.add_evidence([swept_from(7)], None, 0)
    belief.accepted[:] = False  # as if every particle had failed
    report = UpdateReport(measurement=0, contact=False)
    method.redraw(belief, s, gen, report)
    assert report.redrawn == 8 and belief.accepted.all()
    assert (belief.occupancy[:, 0].reshape(-1, R, R, R)[:, 7:].amax((1, 2, 3)) <= 0.4).all()


def test_systematic_resample_draws_each_particle_floor_or_ceil_of_its_share():
    log_weight = torch.tensor([0.0, -torch.inf, math.log(3.0), -torch.inf, math.log(0.5), math.log(2.5)])
    share = torch.tensor([1.0, 0.0, 3.0, 0.0, 0.5, 2.5]) / 7.0
    for seed in range(20):
        source = systematic_resample(log_weight, torch.Generator().manual_seed(seed))
        counts = torch.bincount(source, minlength=6).double()
        assert len(source) == 6 and (source[1:] >= source[:-1]).all()
        assert ((counts >= (6 * share).floor()) & (counts <= (6 * share).ceil())).all()
        assert counts[1] == counts[3] == 0


def contact_every_particle_explains(residuals: bool):
    """Boxes ending near i = 7 (σ 1 voxel); a CHS of two voxels, (3, 6, 2) inside every box and
    (9, 6, 2) beyond most, the torques favouring the far one (residuals 0.05 and 0)."""
    s, prior = scene(depth_guess=4.0)
    chs = voxel(3, 6, 2) | voxel(9, 6, 2)
    r = torch.full((R,) * 3, float("inf"))
    r[3, 6, 2], r[9, 6, 2] = 0.05, 0.0
    return s, prior, ([swept_from(14)], [chs], 0, None, None, [r] if residuals else None)


def test_clasp_weighted_resamples_towards_the_voxel_the_torques_favour():
    """Every particle explains the contact with the near voxel, so CLASP moves none. The torque
    weight of each is max(W(near) · e^−12.5, W(far)); clasp_weighted's particles are drawn by it,
    so their far faces move out to the weighted mean of the far faces before (up to the jitter)."""
    s, prior, evidence = contact_every_particle_explains(residuals=True)
    method, belief, gen = start("clasp", s, prior, particles=64)
    before = box_hi_x(belief)[:, 0].clone()
    s.add_evidence(*evidence)
    report = method.update(belief, s, gen)
    assert report.satisfied == 64 and report.particle_steps == 0 and torch.equal(box_hi_x(belief)[:, 0], before)

    s, prior, evidence = contact_every_particle_explains(residuals=True)
    method, belief, gen = start("clasp_weighted", s, prior, particles=64)
    hi = box_hi_x(belief)[:, 0].clone()
    near, far = torch.sigmoid(2.0 * (hi - 3.5)), torch.sigmoid(2.0 * (hi - 9.5))  # W there (y, z faces ≈ 1)
    weight = torch.maximum(near * math.exp(-12.5), far)
    expected = float((weight * hi).sum() / weight.sum())
    s.add_evidence(*evidence)
    report = method.update(belief, s, gen)
    after = box_hi_x(belief)[:, 0]
    assert belief.accepted.all() and report.resampled > 0
    assert float(after.mean()) > float(hi.mean()) + 0.5
    assert abs(float(after.mean()) - expected) < 0.3
    assert (belief.occupancy[:, 0].reshape(-1, R, R, R)[:, 3, 6, 2] >= 0.5).all()  # still explained


def test_clasp_weighted_without_torques_is_clasp_jitter():
    """A contact whose CHS was not localized by torques gives nothing to weigh by: the update is
    clasp_jitter's, rejected particles replaced and jittered alike."""
    config = ProjectionConfig(lr=0.05, max_steps=20)  # some particles cannot reach the contact
    beliefs = []
    for name in ("clasp_weighted", "clasp_jitter"):
        s, prior = scene(depth_guess=5.0)
        method, belief, gen = start(name, s, prior, particles=16, config=config)
        s.add_evidence([swept_from(12)], [voxel(9, 6, 2)], 0)
        report = method.update(belief, s, gen)
        assert belief.accepted.all() and 0 < report.resampled < 16
        beliefs.append(belief.latents)
    assert torch.equal(*beliefs)
