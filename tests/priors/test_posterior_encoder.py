"""PSSNet as a conditional VAE (config posterior_encoder): the KL between two Gaussians, the loss
against a hand-written one, starting from a checkpoint without the second encoder (q = p at the
start) or at another voxel size, and configs written before the key existed."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch
from test_train import tiny_config

from clasp_perception.errors import ClaspError
from clasp_perception.plugins.pssnet import PSSNet, PSSNetConfig
from clasp_perception.plugins.voxel_vae import gaussian_nll, kl_between
from clasp_perception.priors.data import make_batch
from clasp_perception.priors.train import _start_from, build_prior, train


def cvae_config(steps: int = 1, **kwargs):
    config = tiny_config("pssnet", steps, **kwargs)
    config.model["posterior_encoder"] = True
    return config


def test_kl_between_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mean, to_mean = torch.randn(5, 7, generator=g), torch.randn(5, 7, generator=g)
    log_var, to_log_var = torch.randn(5, 7, generator=g), torch.randn(5, 7, generator=g)
    q = torch.distributions.Normal(mean, torch.exp(0.5 * log_var))
    p = torch.distributions.Normal(to_mean, torch.exp(0.5 * to_log_var))
    expected = torch.distributions.kl_divergence(q, p).sum(-1)
    torch.testing.assert_close(kl_between(mean, log_var, to_mean, to_log_var), expected)
    assert torch.allclose(kl_between(mean, log_var, mean, log_var), torch.zeros(5), atol=1e-6)


def test_loss_samples_the_complete_shape_encoder_and_pulls_the_view_gaussian_to_it():
    prior = build_prior(cvae_config())
    batch = make_batch(cvae_config().data, range(3), "train")
    occ, free, target, corners = (batch[k] for k in ("known_occupied", "known_free", "target", "box_corners"))
    k = prior.config.box_dims
    torch.manual_seed(3)
    got = prior.loss(occ, free, target, corners)
    # by hand: q from the view and the complete shape (3 channels), p from the view alone
    torch.manual_seed(3)
    view = prior.encode(occ, free)
    code, log_det = prior.flow.to_code(corners.reshape(-1, 24))
    q_mean, q_log_var = prior.posterior(torch.stack([occ, free, target], 1)).chunk(2, -1)
    q_mean, q_log_var = q_mean[:, :-k], q_log_var[:, :-k]
    shape = q_mean + torch.exp(0.5 * q_log_var) * torch.randn_like(q_mean)
    bce = prior.bce(torch.cat([shape, code], -1), target)
    kl = kl_between(q_mean, q_log_var, view.mean[:, :-k], view.log_var[:, :-k])
    box_nll = gaussian_nll(code, view.mean[:, -k:], view.log_var[:, -k:])
    torch.testing.assert_close(got["bce"], bce.mean())
    torch.testing.assert_close(got["kl"], kl.mean())
    torch.testing.assert_close(got["box_nll"], box_nll.mean())
    # the gradient of the KL reaches the view encoder
    prior.zero_grad()
    got["kl"].backward()
    assert prior.encoder.dense.weight.grad.abs().sum() > 0
    assert prior.posterior.dense.weight.grad.abs().sum() > 0


def test_init_without_a_posterior_encoder_copies_the_view_encoder(tmp_path):
    plain = tiny_config("pssnet", 2)
    train(plain, tmp_path / "plain")
    config = cvae_config(init=str(tmp_path / "plain" / "last.safetensors"))
    prior = build_prior(config)
    _start_from(prior, config.init)
    start = PSSNet.load(tmp_path / "plain" / "last.safetensors")
    for name, value in start.encoder.state_dict().items():
        assert torch.equal(prior.encoder.state_dict()[name], value), name
        copied = prior.posterior.state_dict()[name]
        if name == "convs.1.weight":  # the first conv: the view's two channels, then a zero shape channel
            assert torch.equal(copied[:, :2], value) and not copied[:, 2].any()
        else:
            assert torch.equal(copied, value), name
    # so q(ψ | view, shape) is p(ψ | view) at the start, whatever the shape
    batch = make_batch(config.data, range(2), "train")
    occ, free, target = batch["known_occupied"], batch["known_free"], batch["target"]
    with torch.no_grad():
        q = prior.posterior(torch.stack([occ, free, target], 1))
        q_empty = prior.posterior(torch.stack([occ, free, torch.zeros_like(target)], 1))
        p = prior.encoder(torch.stack([occ, free], 1))
    torch.testing.assert_close(q, p)
    torch.testing.assert_close(q_empty, p)
    for name, value in start.decoder.state_dict().items():
        assert torch.equal(prior.decoder.state_dict()[name], value), name
    # trained on, written and read back with its second encoder
    train(cvae_config(steps=2, init=config.init), tmp_path / "cvae")
    loaded = PSSNet.load(tmp_path / "cvae" / "last.safetensors")
    assert loaded.config.posterior_encoder and hasattr(loaded, "posterior")


def test_init_from_another_voxel_size_takes_every_weight_and_other_layers_are_refused(tmp_path):
    coarse = tiny_config("pssnet", 2)
    train(coarse, tmp_path / "coarse")
    start = str(tmp_path / "coarse" / "last.safetensors")
    fine = tiny_config("pssnet", 1, init=start)
    fine.data = replace(fine.data, voxel_size=fine.data.voxel_size / 2)
    fine.model["voxel_size"] = fine.data.voxel_size
    prior = build_prior(fine)
    _start_from(prior, start)
    assert prior.voxel_size == pytest.approx(0.014)
    for name, value in PSSNet.load(start).state_dict().items():
        assert torch.equal(prior.state_dict()[name], value), name
    wider = tiny_config("pssnet", 1)
    wider.model["flow_couplings"] += 1
    with pytest.raises(ClaspError, match=r"another model config \(flow_couplings\)"):
        _start_from(build_prior(wider), start)


def test_a_posterior_encoder_cannot_start_a_plain_prior(tmp_path):
    train(cvae_config(steps=2), tmp_path / "cvae")
    prior = build_prior(tiny_config("pssnet", 1))
    with pytest.raises(ClaspError, match="has a posterior encoder"):
        _start_from(prior, str(tmp_path / "cvae" / "last.safetensors"))


def test_config_files_without_the_added_key_take_the_default(tmp_path):
    data = PSSNetConfig.cpu().to_dict()
    del data["posterior_encoder"]
    assert PSSNetConfig.from_dict(data).posterior_encoder is False
    assert PSSNet.load("pssnet_mugs").config.posterior_encoder is False  # shipped before the key
    with pytest.raises(ClaspError, match="missing config keys"):
        PSSNetConfig.from_dict({k: v for k, v in data.items() if k != "latent_dim"})
    with pytest.raises(ClaspError, match="posterior_encoder"):
        PSSNetConfig.from_dict({**data, "posterior_encoder": "yes"})
    assert json.loads(json.dumps(PSSNetConfig(posterior_encoder=True).to_dict()))["posterior_encoder"] is True
