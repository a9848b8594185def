"""Latent projection against closed-form answers of a differentiable box decoder, and the batched
projection against the one-row-at-a-time reference."""

from dataclasses import replace

import pytest
import torch
from boxprior import BoxPrior, flat_index, logit

from clasp_perception.clasp.projection import (
    Constraints,
    Outcome,
    ProjectionConfig,
    hinge_floor,
    project,
    project_sequential,
)
from clasp_perception.errors import ClaspError
from clasp_perception.priors.interface import LatentDistribution

R = 16
S = 4.0


def free_from_x(x0: int) -> torch.Tensor:
    """(N,) bool: voxels with i ≥ x0 known free."""
    free = torch.zeros(R, R, R, dtype=torch.bool)
    free[x0:] = True
    return free.reshape(-1)


def problem(rows_free, rows_chs, chs):
    """Constraints of rows: rows_free (B,) index into masks [nothing free, i ≥ 8 free]."""
    free = torch.stack([torch.zeros(R**3, dtype=torch.bool), free_from_x(8)])
    row_chs = torch.tensor(rows_chs, dtype=torch.bool).reshape(len(rows_free), len(chs))
    return Constraints(free, torch.tensor(rows_free), [torch.tensor(c) for c in chs], row_chs)


def box(hi_x: float) -> list[float]:
    return [2.0, 2.0, 2.0, hi_x, 10.0, 10.0]


def run(latents, constraints, batched=True, **config):
    """The projection of box latents with the paper's prior term unless ``config`` names another."""
    config = {"prior_term": "paper", **config}
    prior = BoxPrior(R, S)
    latents = torch.tensor(latents)
    fn = project if batched else project_sequential
    result = fn(prior, latents, latents.clone(), torch.zeros_like(latents), constraints, ProjectionConfig(**config))
    return result, prior


def test_a_face_retreats_just_behind_known_free_space():
    # p at the first free centre x = 8.5 must fall to δ = 0.4: σ(S (hi − 8.5)) ≤ 0.4
    result, _ = run([box(9.0)], problem([1], [], []))
    bound = 8.5 + logit(0.4) / S
    hi_x = float(result.latents[0, 3])
    assert result.outcome.tolist() == [Outcome.SATISFIED]
    assert bound - 0.03 <= hi_x <= bound + 1e-3
    assert float(result.occupancy[0].reshape(R, R, R)[8:].max()) <= 0.4
    # the far face stays; shrinking y and z lowers the summed L_free as well, by less than a voxel
    assert abs(float(result.latents[0, 0]) - 2.0) < 0.05
    assert torch.all((result.latents[0, [1, 2]] - 2.0).abs() < 1.0)
    assert torch.all((result.latents[0, [4, 5]] - 10.0).abs() < 1.0)


def test_a_face_advances_to_explain_a_contact():
    chs = [[flat_index(R, 11, 5, 5)]]  # centre x = 11.5: σ(S (hi − 11.5)) ≥ 0.5 needs hi ≥ 11.5
    result, _ = run([box(10.0)], problem([0], [[True]], chs), lr=0.05)
    hi_x = float(result.latents[0, 3])
    assert result.outcome.tolist() == [Outcome.SATISFIED]
    assert 11.5 - 1e-3 <= hi_x <= 11.5 + 0.1
    assert float(result.occupancy[0, chs[0][0]]) >= 0.5


def test_a_contact_inside_known_free_space_cannot_be_explained():
    chs = [[flat_index(R, 9, 5, 5)]]
    result, _ = run([box(10.0)], problem([1], [[True]], chs), max_steps=40)
    assert result.outcome.tolist()[0] in (Outcome.STEP_LIMIT, Outcome.STALLED)
    assert not bool(result.satisfied[0])


def test_a_satisfied_start_takes_no_step():
    result, prior = run([box(7.0)], problem([1], [], []))
    assert result.outcome.tolist() == [Outcome.SATISFIED] and result.steps.tolist() == [0]
    assert prior.decode_batches == [(1, False), (1, False)]  # the verdict, then the whole grid


def test_batched_rows_match_the_sequential_reference_and_leave_the_batch_when_done():
    chs = [[flat_index(R, 11, 5, 5)], [flat_index(R, 9, 5, 5)]]
    latents = [box(9.0), box(10.0), box(7.0), box(10.0), box(9.5)]
    rows_free = [1, 0, 1, 1, 1]
    rows_chs = [[False, False], [True, False], [False, False], [False, True], [False, False]]
    settings = dict(lr=0.05, max_steps=60)
    batched, prior = run(latents, problem(rows_free, rows_chs, chs), **settings)
    reference, _ = run(latents, problem(rows_free, rows_chs, chs), batched=False, **settings)
    assert batched.outcome.tolist() == reference.outcome.tolist()
    assert batched.steps.tolist() == reference.steps.tolist()
    torch.testing.assert_close(batched.latents, reference.latents, atol=1e-4, rtol=0)
    torch.testing.assert_close(batched.occupancy, reference.occupancy, atol=1e-4, rtol=0)
    # without gradients, each row is decoded once per step it takes plus once to find that it is
    # done, and once more on the whole grid at the end; with gradients once per step it takes
    plain = [rows for rows, grad in prior.decode_batches if not grad]
    graded = [rows for rows, grad in prior.decode_batches if grad]
    assert sum(plain) == int((batched.steps + 1).sum()) + 5 and sum(graded) == int(batched.steps.sum())
    assert plain[0] == 5 and plain[-2] == 1 and plain[-1] == 5


def test_the_hinge_prior_term_pulls_only_below_its_floor():
    prior = BoxPrior(R, S)
    mean = torch.tensor([box(10.0)])
    dist = LatentDistribution(mean, torch.zeros_like(mean))
    floor = hinge_floor(prior, dist, 1000, 0.25, torch.Generator().manual_seed(0))
    # log N at the mean is the maximum: far above the 25th percentile of samples
    assert float(floor[0]) < float(prior.log_prob(mean, dist)[0])
    constraints = problem([1], [], [])
    config = ProjectionConfig(prior_term="hinge")
    start = mean + 0.1  # near the mean: the hinge is flat there, only the free term acts
    hinge = project(prior, start, mean, dist.log_var, constraints, config, floor)
    none = project(prior, start, mean, dist.log_var, constraints, ProjectionConfig(prior_term="none"))
    torch.testing.assert_close(hinge.latents, none.latents)
    with pytest.raises(ValueError, match="floor"):
        project(prior, start, mean, dist.log_var, constraints, config)


def test_bad_settings_are_refused():
    with pytest.raises(ClaspError, match="prior term 'bogus'"):
        ProjectionConfig(prior_term="bogus")
    with pytest.raises(ClaspError, match="delta"):
        ProjectionConfig(delta=1.5)


def test_the_log_contact_term_reaches_a_contact_the_paper_term_cannot():
    """A face 2.3 voxels short of the contact, the prior (σ = 1 voxel) centred where it starts:
    the paper's 1 − max W has the gradient S·W(1 − W) ≈ 4e-4, which the prior's pull α(ψ − μ)
    balances within half a voxel; −log max W has S(1 − W) ≈ 4 and reaches the contact."""
    chs = [[flat_index(R, 11, 5, 5)]]
    outcomes = {}
    for term in ("paper", "log"):
        result, _ = run([box(9.2)], problem([0], [[True]], chs), lr=0.05, max_steps=200, contact_term=term)
        outcomes[term] = result.outcome.tolist()[0]
        if term == "log":
            assert float(result.occupancy[0, chs[0][0]]) >= 0.5
    assert outcomes["paper"] in (Outcome.STEP_LIMIT, Outcome.STALLED)
    assert outcomes["log"] == Outcome.SATISFIED
    with pytest.raises(ClaspError, match="contact term"):
        ProjectionConfig(contact_term="bogus")


def test_aim_grows_the_box_towards_the_chs_voxel_the_torques_favour():
    """One CHS of two voxels: A 1.5 voxels beyond the +x face (W ≈ σ(−6) = 2.5e-3), B 2.5 voxels
    beyond the +z face (W ≈ σ(−10) = 4.5e-5). The plain max explains the contact with A, the voxel
    the box nearly fills; aimed with log-weights (−5, 0), log W + log a is −11.0 at A and −10.0 at
    B, so the box grows its +z face to B instead (centre 12.5: hi_z ≥ 12.5) and leaves +x. The
    batched projection agrees with the sequential reference."""
    a, b = flat_index(R, 11, 5, 5), flat_index(R, 5, 5, 12)
    constraints = problem([0], [[True]], [[a, b]])
    aimed = replace(constraints, aim=[torch.tensor([-5.0, 0.0])])
    settings = dict(lr=0.05, max_steps=200)
    plain, _ = run([box(10.0)], constraints, **settings)
    towards, _ = run([box(10.0)], aimed, **settings)
    reference, _ = run([box(10.0)], aimed, batched=False, **settings)
    assert plain.outcome.tolist() == towards.outcome.tolist() == [Outcome.SATISFIED]
    assert float(plain.occupancy[0, a]) >= 0.5 and float(plain.occupancy[0, b]) < 0.01
    assert 11.5 - 1e-3 <= float(plain.latents[0, 3]) <= 11.6 and abs(float(plain.latents[0, 5]) - 10.0) < 1e-3
    assert float(towards.occupancy[0, b]) >= 0.5 and float(towards.occupancy[0, a]) < 0.01
    assert 12.5 - 1e-3 <= float(towards.latents[0, 5]) <= 12.6 and abs(float(towards.latents[0, 3]) - 10.0) < 1e-3
    assert towards.steps.tolist() == reference.steps.tolist()
    torch.testing.assert_close(towards.latents, reference.latents, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="one log-weight per CHS voxel"):
        replace(constraints, aim=[torch.zeros(3)])
    with pytest.raises(ClaspError, match="aim"):
        ProjectionConfig(aim=-0.01)


def test_aim_reaches_a_favoured_voxel_the_decoder_is_sure_is_empty():
    """The favoured voxel lies 8.5 voxels beyond the +z face: W = σ(−34) ≈ 2e-15. Read as
    log(W + 10⁻⁶), as the plain term reads W, the loss would change by less than its stall
    tolerance while W grows, and the row would stop as stalled; the aimed term reads
    log max(W, 10⁻³⁰) and the face advances to the voxel (centre 15.5: hi_z ≥ 15.5)."""
    near, far = flat_index(R, 11, 5, 5), flat_index(R, 5, 5, 15)
    aimed = replace(problem([0], [[True]], [[near, far]]), aim=[torch.tensor([-30.0, 0.0])])
    result, _ = run([[2.0, 2.0, 2.0, 10.0, 10.0, 7.0]], aimed, lr=0.1, max_steps=300)
    assert result.outcome.tolist() == [Outcome.SATISFIED]
    assert float(result.occupancy[0, far]) >= 0.5 and float(result.latents[0, 5]) >= 15.5 - 1e-3


def test_the_keep_term_holds_the_faces_the_free_space_does_not_ask_to_move():
    # clearing x ≥ 8 moves hi_x behind the bound either way; without L_keep, shrinking y and z
    # lowers the summed L_free too, with it the box keeps its y and z extent
    bound = 8.5 + logit(0.4) / S
    plain, _ = run([box(9.0)], problem([1], [], []))
    kept, _ = run([box(9.0)], problem([1], [], []), keep_weight=50.0, keep_voxels=4096)
    reference, _ = run([box(9.0)], problem([1], [], []), batched=False, keep_weight=50.0, keep_voxels=4096)
    assert kept.outcome.tolist() == [Outcome.SATISFIED]
    assert bound - 0.03 <= float(kept.latents[0, 3]) <= bound + 1e-3

    def moved(result) -> float:  # how far the y and z faces moved, voxels
        return float((result.latents[0, [1, 2, 4, 5]] - torch.tensor([2.0, 2.0, 10.0, 10.0])).abs().sum())

    assert moved(kept) < 0.5 * moved(plain)
    torch.testing.assert_close(kept.latents, reference.latents, rtol=0, atol=1e-5)
    with pytest.raises(ClaspError, match="keep_weight"):
        ProjectionConfig(keep_weight=-1.0)


@pytest.mark.parametrize(("prior_term", "keep_weight"), [("paper", 0.0), ("paper", 5.0), ("hinge", 0.0)])
def test_the_sparse_projection_with_a_trained_prior_matches_the_dense_reference(prior_term, keep_weight):
    """project decodes the constraint voxels only (the octree path of the shipped PSSNet) and
    takes gradients at the violated ones; project_sequential decodes the whole grid through the
    ConvTranspose3d decoder with torch's Adam. Same verdicts, steps and latents, with either prior
    term (the hinge's floor drawn once for both)."""
    from clasp_perception.priors.interface import load_prior

    prior = load_prior("pssnet", "pssnet_aab").eval().requires_grad_(False)
    r = prior.resolution
    occupied, free_view = torch.zeros(1, r, r, r), torch.zeros(1, r, r, r)
    occupied[0, 20, 24:40, 0:20] = 1  # a face seen along +x, the space in front of it free
    free_view[0, :20, 24:40, 0:20] = 1
    distribution = prior.encode(occupied, free_view)
    latents = distribution.sample(4, torch.Generator().manual_seed(0))[:, 0].repeat(2, 1)
    far = int((prior.decode(distribution.mean)[0] > 0.5).nonzero()[:, 0].max())
    swept = torch.zeros(r, r, r, dtype=torch.bool)
    swept[far - 3 :] = True  # carves the far side of the mean shape
    contact = torch.zeros(r, r, r, dtype=torch.bool)
    contact[20:23, 30:34, 22:25] = True
    constraints = Constraints(
        swept.reshape(1, -1),
        torch.zeros(8, dtype=torch.long),
        [contact.reshape(-1).nonzero()[:, 0]],
        (torch.arange(8) >= 4)[:, None],  # the last four rows must explain the contact
    )
    mean, log_var = distribution.mean.expand(8, -1), distribution.log_var.expand(8, -1)
    config = ProjectionConfig(max_steps=25, keep_weight=keep_weight, prior_term=prior_term)
    floor = None
    if prior_term == "hinge":
        floor = hinge_floor(prior, LatentDistribution(mean, log_var), 1000, 0.25, torch.Generator().manual_seed(1))
    sparse = project(prior, latents, mean, log_var, constraints, config, floor)
    dense = project_sequential(prior, latents, mean, log_var, constraints, config, floor)
    assert sparse.outcome.tolist() == dense.outcome.tolist()
    assert sparse.steps.tolist() == dense.steps.tolist()
    assert int(sparse.satisfied.sum()) >= 4 and int(sparse.steps.sum()) >= 40  # both kinds of row, and real work
    torch.testing.assert_close(sparse.latents, dense.latents, rtol=0, atol=1e-5)
    torch.testing.assert_close(sparse.occupancy, dense.occupancy, rtol=0, atol=1e-5)
    torch.testing.assert_close(sparse.loss, dense.loss, rtol=1e-5, atol=1e-5)
