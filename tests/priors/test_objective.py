"""The best-of-many training objective (K posterior samples per view, the best one's BCE, hidden
and thin voxels weighted), starting from a checkpoint (--init), and the turned hidden-handle
figures."""

from __future__ import annotations

import json

import numpy as np
import pytest
import safetensors.torch
import torch
from clitools import run_cli
from test_train import tiny_config

from clasp_perception.errors import ClaspError
from clasp_perception.plugins.voxel_vae import gaussian_nll, kl_to_standard, thin_voxels
from clasp_perception.priors.data import make_batch
from clasp_perception.priors.train import build_prior, train


def tiny_prior_and_batch(items: int = 3):
    config = tiny_config("pssnet", 1)
    prior = build_prior(config)
    batch = make_batch(config.data, range(items), "train")
    return prior, batch


def plain_loss(prior, known_occupied, known_free, target, box_corners) -> dict[str, torch.Tensor]:
    """PSSNet's loss before the best-of-many objective: one posterior sample, plain BCE."""
    k = prior.config.box_dims
    dist = prior.encode(known_occupied, known_free)
    code, log_det = prior.flow.to_code(box_corners.reshape(-1, 8 * 3).to(dist.mean.dtype))
    flow_nll = gaussian_nll(code, torch.zeros_like(code), torch.zeros_like(code)) - log_det
    code = code.detach()
    mean, log_var = dist.mean[:, :-k], dist.log_var[:, :-k]
    shape = mean + torch.exp(0.5 * log_var) * torch.randn_like(mean)
    bce = prior.bce(torch.cat([shape, code], dim=-1), target.to(dist.mean.dtype))
    kl = kl_to_standard(mean, log_var)
    box_nll = gaussian_nll(code, dist.mean[:, -k:], dist.log_var[:, -k:])
    terms = {"bce": bce.mean(), "kl": kl.mean(), "box_nll": box_nll.mean(), "flow_nll": flow_nll.mean()}
    terms["loss"] = sum(terms.values())
    return terms


def scramble_decoder(prior) -> None:
    """Random decoder weights, so that decodes differ from sample to sample."""
    with torch.no_grad():
        for name, param in prior.decoder.named_parameters():
            if name.endswith("weight"):
                param.normal_(0.0, 0.5)


def views(batch):
    return batch["known_occupied"], batch["known_free"], batch["target"], batch["box_corners"]


def test_one_sample_unweighted_is_the_plain_loss():
    prior, batch = tiny_prior_and_batch()
    torch.manual_seed(7)
    expected = plain_loss(prior, *views(batch))
    torch.manual_seed(7)
    got = prior.loss(*views(batch), samples_per_view=1, hidden_weight=1.0)
    assert got.keys() == expected.keys()
    for name in got:
        assert torch.equal(got[name], expected[name]), name


def test_best_of_many_takes_the_least_bce_of_the_k_decodes():
    prior, batch = tiny_prior_and_batch()
    scramble_decoder(prior)
    occ, free, target, corners = views(batch)
    samples, weight = 4, 3.0
    torch.manual_seed(3)
    got = prior.loss(occ, free, target, corners, samples_per_view=samples, hidden_weight=weight)
    # the same draws, decoded one sample at a time, the hidden voxels weighted by hand
    torch.manual_seed(3)
    k = prior.config.box_dims
    dist = prior.encode(occ, free)
    code = prior.flow.to_code(corners.reshape(-1, 24))[0]
    mean, log_var = dist.mean[:, :-k], dist.log_var[:, :-k]
    noise = torch.randn((samples, *mean.shape))
    hidden = (target > 0.5) & (occ < 0.5) & (free < 0.5)
    assert hidden.any()
    per_voxel = torch.where(hidden, weight, 1.0)
    bces = []
    for s in range(samples):
        logits = prior.decode_logits(torch.cat([mean + torch.exp(0.5 * log_var) * noise[s], code], dim=-1))
        p = torch.sigmoid(logits).clamp(1e-12, 1 - 1e-12)
        bce = -(target * torch.log(p) + (1 - target) * torch.log(1 - p)) * per_voxel
        bces.append(bce.flatten(1).sum(-1))
    bces = torch.stack(bces)
    best = bces.amin(0)
    assert torch.allclose(got["bce"], best.mean(), rtol=1e-6)
    assert len(set(bces.argmin(0).tolist())) > 1 and (bces.mean(0) - best).min() > 0.01  # a real choice
    assert torch.allclose(got["kl"], kl_to_standard(mean, log_var).mean())


def test_thin_voxels_agree_with_counting_neighbours_one_by_one():
    rng = np.random.default_rng(0)
    target = torch.from_numpy(rng.random((2, 6, 7, 5)) < 0.3).float()
    got = thin_voxels(target, max_neighbours=4)
    occupied = target.numpy() > 0.5
    for b, i, j, k in np.argwhere(np.ones_like(occupied)):
        block = occupied[b, max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2, max(k - 1, 0) : k + 2]
        neighbours = int(block.sum()) - int(occupied[b, i, j, k])
        assert bool(got[b, i, j, k]) == (occupied[b, i, j, k] and neighbours <= 4), (b, i, j, k)
    # a rod one voxel thick is thin, the middle of a wall one voxel thick is not
    shapes = torch.zeros(2, 9, 9, 9)
    shapes[0, 4, 4, 1:8] = 1
    shapes[1, 4, 1:8, 1:8] = 1
    thin = thin_voxels(shapes)
    assert thin[0, 4, 4, 1:8].all() and not thin[1, 4, 2:7, 2:7].any()


def test_thin_and_hidden_weights_multiply():
    prior, batch = tiny_prior_and_batch()
    occ, free, target, corners = views(batch)
    target, r = target.clone(), target.shape[-1]
    for b in range(len(target)):  # two rods one voxel thick: one behind the seen surface, one in front
        seen = occ[b].any(dim=0)  # (R, R) columns (j, k) with a seen voxel
        j, k = (int(v) for v in torch.nonzero(seen)[0])
        target[b, r - 1, j, k : k + 3] = 1
        target[b, 0, r - 1, :] = 1
    hidden = (target > 0.5) & (occ < 0.5) & (free < 0.5)
    thin = thin_voxels(target)
    assert (thin & hidden).any() and (thin & ~hidden).any() and (hidden & ~thin).any()
    torch.manual_seed(3)
    got = prior.loss(occ, free, target, corners, hidden_weight=3.0, thin_weight=5.0)
    torch.manual_seed(3)
    k = prior.config.box_dims
    dist = prior.encode(occ, free)
    code = prior.flow.to_code(corners.reshape(-1, 24))[0]
    mean, log_var = dist.mean[:, :-k], dist.log_var[:, :-k]
    latent = torch.cat([mean + torch.exp(0.5 * log_var) * torch.randn((1, *mean.shape))[0], code], dim=-1)
    per_voxel = torch.where(hidden, 3.0, 1.0) * torch.where(thin, 5.0, 1.0)
    p = torch.sigmoid(prior.decode_logits(latent)).clamp(1e-12, 1 - 1e-12)
    bce = (-(target * torch.log(p) + (1 - target) * torch.log(1 - p)) * per_voxel).flatten(1).sum(-1)
    assert torch.allclose(got["bce"], bce.mean(), rtol=1e-5)


def test_best_of_many_steps_and_is_recorded(tmp_path):
    config = tiny_config("pssnet", 2, samples_per_view=3, hidden_weight=2.0)
    figures = train(config, tmp_path / "run")
    assert 0 <= figures["iou"] <= 1
    saved = json.loads((tmp_path / "run" / "train.json").read_text())
    assert saved["samples_per_view"] == 3 and saved["hidden_weight"] == 2.0 and saved["init"] is None


def test_objective_settings_are_validated():
    with pytest.raises(ClaspError, match="samples_per_view must be at least 1"):
        tiny_config("pssnet", 1, samples_per_view=0)
    with pytest.raises(ClaspError, match="hidden_weight must be a positive number"):
        tiny_config("pssnet", 1, hidden_weight=0.0)
    with pytest.raises(ClaspError, match="thin_weight must be a positive number"):
        tiny_config("pssnet", 1, thin_weight=float("nan"))
    assert tiny_config("pssnet", 1, thin_weight=4).objective() == {"thin_weight": 4.0}
    with pytest.raises(ClaspError, match="no best-of-many objective"):
        build_prior(tiny_config("vae_gan", 1, samples_per_view=2))


def test_resume_refuses_another_samples_per_view(tmp_path):
    train(tiny_config("pssnet", 2, samples_per_view=2), tmp_path / "run")
    with pytest.raises(ClaspError, match="different settings: samples_per_view"):
        train(tiny_config("pssnet", 4, samples_per_view=3), tmp_path / "run", resume=True)
    train(tiny_config("pssnet", 4, samples_per_view=2), tmp_path / "run", resume=True)


def test_resume_reads_a_run_from_before_the_thin_weight_as_unweighted(tmp_path):
    train(tiny_config("pssnet", 2), tmp_path / "run")
    settings = json.loads((tmp_path / "run" / "train.json").read_text())
    del settings["thin_weight"]
    (tmp_path / "run" / "train.json").write_text(json.dumps(settings))
    with pytest.raises(ClaspError, match="different settings: thin_weight"):
        train(tiny_config("pssnet", 3, thin_weight=2.0), tmp_path / "run", resume=True)
    train(tiny_config("pssnet", 3), tmp_path / "run", resume=True)


def test_init_starts_from_the_checkpoints_weights(tmp_path):
    train(tiny_config("pssnet", 2, seed=5), tmp_path / "first")
    start = safetensors.torch.load_file(str(tmp_path / "first" / "last.safetensors"))
    # no steps after the start: step 0's checkpoint is not written, so train 1 step at lr 0
    train(tiny_config("pssnet", 1, lr=0.0, init=str(tmp_path / "first" / "last.safetensors")), tmp_path / "second")
    second = safetensors.torch.load_file(str(tmp_path / "second" / "last.safetensors"))
    fresh = build_prior(tiny_config("pssnet", 1)).state_dict()
    assert any(not torch.equal(start[k], fresh[k]) for k in start)
    for key in start:
        assert torch.equal(start[key], second[key]), key


def test_init_refuses_another_config(tmp_path, capfd):
    code, _, err = run_cli(
        [
            "train",
            "pssnet",
            "--dataset",
            "mugs",
            "--config",
            "cpu",
            "--init",
            "pssnet_mugs",
            "--steps",
            1,
            "--out",
            tmp_path / "run",
            "-q",
        ],
        capfd,
    )
    assert code != 0
    assert "another model config (resolution, channels)" in err  # a voxel size alone may differ (start_from)
    assert not (tmp_path / "run" / "last.json").exists()


def test_handle_angles_of_blobs_about_the_axis():
    from clasp_perception.priors.evaluate import handle_angles, handle_regions

    params = {"radius": 0.042, "top_radius": 0.042, "height": 0.1, "handle_z": 0.05}
    params.update(handle_radius=0.028, handle_thickness=0.01)
    axis = np.array([14.0, 16.0])
    behind, hidden, angle = handle_regions(params, axis, 32, 0.014)  # body radius 3 voxels
    sampled = np.zeros((4, 32, 32, 32), dtype=bool)
    for s, degrees in enumerate([0.0, 35.0, 80.0, 180.0]):
        a = np.radians(degrees)
        i, j = (axis + 5.0 * np.array([np.cos(a), np.sin(a)]) - 0.5).round().astype(int)
        sampled[s, i, j, 3:5] = True  # at the handle's height
        sampled[s, i, j, 20] = True  # above the handle's reach: not counted
    got = handle_angles(sampled, behind, angle, towards=10.0)
    assert got[:3] == pytest.approx([-10.0, 25.0, 70.0], abs=8) and np.isnan(got[3])  # the front is not behind
    assert (sampled & hidden).any(axis=(1, 2, 3)).tolist() == [True, True, False, False]  # 80°: beside the body


def test_a_body_one_voxel_too_wide_is_no_handle_on_a_fine_grid():
    """At 7 mm, occupancy must lie HANDLE_MARGIN (2 voxels) outside the body to count: a ring one
    voxel wider than the body, straight behind it, is not a handle; a blob 3 voxels out is."""
    from clasp_perception.priors.evaluate import handle_regions

    params = {"radius": 0.042, "top_radius": 0.042, "height": 0.1, "handle_z": 0.05}
    params.update(handle_radius=0.028, handle_thickness=0.01)
    axis = np.array([14.0, 16.0])
    behind, hidden, _ = handle_regions(params, axis, 32, 0.007)  # body radius 6 voxels
    radius = 0.042 / 0.007
    i, j, k = np.meshgrid(np.arange(32) + 0.5, np.arange(32) + 0.5, np.arange(32), indexing="ij")
    distance = np.hypot(i - axis[0], j - axis[1])
    wide_body = (distance <= radius + 1.5) & (k >= 4) & (k <= 10)
    assert not (wide_body & behind).any()
    blob = np.zeros_like(wide_body)
    blob[int(axis[0] + radius + 3), int(axis[1]), 7] = True
    assert (blob & hidden).any()
    # at 14 mm the margin stays one voxel: a ring 1.5 voxels wider than the body counts there
    behind, _, _ = handle_regions(params, axis, 32, 0.014)  # body radius 3 voxels
    assert ((distance <= 0.042 / 0.014 + 1.5) & (k >= 2) & (k <= 5) & behind).any()


def record_truth(monkeypatch) -> list:
    """Patches priors.evaluate to record, for hidden_handle_turned's stand-in priors, each shape's
    true grid, its body axis (grid x, y) and the view's placement: [(truth, axis, placement), ...]
    (placement None until the view is encoded)."""
    from clasp_perception.priors import evaluate

    seen = []
    place, regions, placed_view = evaluate.place, evaluate.handle_regions, evaluate.placed_view

    def recording_place(block, resolution, offset):
        seen.append([place(block, resolution, offset), None, None])
        return seen[-1][0]

    def recording_regions(params, axis, resolution, voxel):
        seen[-1][1] = axis
        return regions(params, axis, resolution, voxel)

    def recording_placed_view(prior, occupied, free):
        out = placed_view(prior, occupied, free)
        seen[-1][2] = out[0]
        return out

    monkeypatch.setattr(evaluate, "place", recording_place)
    monkeypatch.setattr(evaluate, "handle_regions", recording_regions)
    monkeypatch.setattr(evaluate, "placed_view", recording_placed_view)
    return seen


def test_turned_hidden_handle_figures_of_an_oracle(monkeypatch):
    """A stand-in prior whose samples are the true shape (latent dim 0 > 0) or empty: half the
    samples have the hidden handle, and the full ones all put it at the true angle."""
    from clasp_perception.priors import evaluate
    from clasp_perception.priors.interface import LatentDistribution

    seen = record_truth(monkeypatch)

    class Oracle:
        resolution, voxel_size = 32, 0.014

        def encode(self, known_occupied, known_free):
            return LatentDistribution(torch.zeros(1, 4), torch.zeros(1, 4))

        def decode(self, latent):
            truth, _, placement = seen[-1]
            truth = placement.apply(torch.as_tensor(truth)).float()  # on the placed grid, as a prior decodes
            return (latent[:, :1, None, None] > 0).float() * truth

    figures = evaluate.hidden_handle_turned(Oracle(), "mugs", count=4, samples=200)
    assert figures["shapes"] >= 2 and figures["noise_sigma_voxels"] == 1.0
    assert figures["samples_with_hidden_handle"] == pytest.approx(0.5, abs=0.08)
    assert figures["handle_angle_spread_deg"] == 0.0
    # every full sample is the truth: its angle is the true one, so covered with no error
    assert figures["true_angle_covered"] == 1.0 and figures["handle_angle_error_deg"] == 0.0


def test_turned_hidden_handle_coverage_of_a_prior_that_turns_the_handle_away(monkeypatch):
    """A stand-in prior whose samples are the true shape turned about its axis by 20°–40°: they
    disagree (their angles spread) but never about the truth, so the true angle is covered for no
    shape and each shape's median error is about 30°."""
    from scipy.ndimage import rotate

    from clasp_perception.priors import evaluate
    from clasp_perception.priors.interface import LatentDistribution

    seen = record_truth(monkeypatch)

    class Turner:
        resolution, voxel_size = 32, 0.007

        def encode(self, known_occupied, known_free):
            return LatentDistribution(torch.zeros(1, 1), torch.zeros(1, 1))

        def decode(self, latent):
            truth, axis, placement = seen[-1]
            shift = np.round(15.5 - axis).astype(int)  # the body's axis to the grid's centre column
            centred = np.roll(truth, tuple(shift), axis=(0, 1)).astype(float)
            out = []
            for u in torch.sigmoid(latent[:, 0]).tolist():  # turned 20° + 20° u away from the truth
                turned = rotate(centred, 20.0 + 20.0 * u, axes=(0, 1), reshape=False, order=1) > 0.5
                out.append(np.roll(turned, tuple(-shift), axis=(0, 1)))
            return placement.apply(torch.as_tensor(np.stack(out))).float()

    figures = evaluate.hidden_handle_turned(Turner(), "mugs", count=3, samples=40, max_yaw=10.0)
    assert figures["shapes"] >= 1 and figures["true_angle_covered"] == 0.0
    assert 20.0 <= figures["handle_angle_error_deg"] <= 40.0
    assert figures["handle_angle_spread_deg"] > 5.0


def test_posterior_kl_weight_scales_only_the_posteriors_kl_gradient():
    """KL balance: the loss's value and the view encoder's gradient are those of the plain
    conditional VAE loss; the posterior encoder's gradient from the KL is scaled by w. Checked
    against the gradients of the two KL terms taken apart (BCE's gradient removed by subtracting
    the plain loss's)."""
    config = tiny_config("pssnet", 1)
    config.model["posterior_encoder"] = True
    prior = build_prior(config)
    batch = make_batch(config.data, range(3), "train")

    def grads(**weights):
        prior.zero_grad()
        torch.manual_seed(5)
        terms = prior.loss(*views(batch), **weights)
        terms["loss"].backward()
        posterior = torch.cat([p.grad.flatten() for p in prior.posterior.parameters()])
        view = torch.cat([p.grad.flatten() for p in prior.encoder.parameters() if p.grad is not None])
        return terms, posterior, view

    plain, posterior_1, view_1 = grads()
    balanced, posterior_w, view_w = grads(posterior_kl_weight=0.25)
    for name in plain:
        assert torch.allclose(plain[name], balanced[name]), name
    assert torch.allclose(view_1, view_w, atol=1e-6)
    # the posterior's gradient of the KL alone: the same draws, the KL term differentiated alone
    prior.zero_grad()
    torch.manual_seed(5)
    prior.loss(*views(batch))["kl"].backward()
    kl_only = torch.cat([p.grad.flatten() for p in prior.posterior.parameters()])
    assert kl_only.abs().max() > 1e-6
    assert torch.allclose(posterior_w, posterior_1 - 0.75 * kl_only, atol=1e-5, rtol=1e-4)


def test_posterior_kl_weight_needs_a_posterior_encoder():
    prior, batch = tiny_prior_and_batch()
    with pytest.raises(ClaspError, match="needs a posterior encoder"):
        prior.loss(*views(batch), posterior_kl_weight=0.5)
    with pytest.raises(ClaspError, match="posterior_kl_weight must be a positive number"):
        tiny_config("pssnet", 1, posterior_kl_weight=-1.0)
    assert tiny_config("pssnet", 1, posterior_kl_weight=0.5).objective() == {"posterior_kl_weight": 0.5}


def test_variety_adds_the_least_bce_of_samples_of_the_views_gaussian():
    """With a posterior encoder the reconstruction samples the posterior; the variety term must
    decode samples of the view's Gaussian instead, and take the least of their weighted BCEs."""
    config = tiny_config("pssnet", 1)
    config.model["posterior_encoder"] = True
    prior = build_prior(config)
    batch = make_batch(config.data, range(3), "train")
    scramble_decoder(prior)
    occ, free, target, corners = views(batch)
    samples, weight = 4, 2.0
    torch.manual_seed(3)
    plain = prior.loss(occ, free, target, corners, hidden_weight=weight)
    torch.manual_seed(3)
    got = prior.loss(occ, free, target, corners, hidden_weight=weight, variety_samples=samples)
    for name in plain:
        if name != "loss":
            assert torch.equal(got[name], plain[name]), name
    assert torch.allclose(got["loss"], plain["loss"] + got["variety"])
    # the same draws by hand: the posterior sample first, then the view's M samples
    torch.manual_seed(3)
    k = prior.config.box_dims
    dist = prior.encode(occ, free)
    code = prior.flow.to_code(corners.reshape(-1, 24))[0]
    torch.randn((1, len(occ), dist.mean.shape[1] - k))  # the posterior's sample
    noise = torch.randn((samples, len(occ), dist.mean.shape[1] - k))
    per_voxel = torch.where((target > 0.5) & (occ < 0.5) & (free < 0.5), weight, 1.0)
    bces = []
    for s in range(samples):
        shape = dist.mean[:, :-k] + torch.exp(0.5 * dist.log_var[:, :-k]) * noise[s]
        p = torch.sigmoid(prior.decode_logits(torch.cat([shape, code], dim=-1))).clamp(1e-12, 1 - 1e-12)
        bces.append((-(target * torch.log(p) + (1 - target) * torch.log(1 - p)) * per_voxel).flatten(1).sum(-1))
    bces = torch.stack(bces)
    assert torch.allclose(got["variety"], bces.amin(0).mean(), rtol=1e-5)
    assert len(set(bces.argmin(0).tolist())) > 1  # a real choice among the samples


def test_variety_samples_are_validated_and_recorded(tmp_path):
    with pytest.raises(ClaspError, match="variety_samples must be 0 or more"):
        tiny_config("pssnet", 1, variety_samples=-1)
    config = tiny_config("pssnet", 2, variety_samples=2)
    assert config.objective() == {"variety_samples": 2}
    train(config, tmp_path / "run")
    assert json.loads((tmp_path / "run" / "train.json").read_text())["variety_samples"] == 2
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert "variety" in rows[0].split(",")
