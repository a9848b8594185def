"""Calibrated checkpoints (priors.calibrate): "latent_scale" widens the σ of the view's Gaussian
that encode gives, survives a save and load, is refused when malformed, is not carried by
training from a checkpoint, and the command measures and chooses it as documented."""

from __future__ import annotations

import json
import sys

import pytest
import torch
from test_train import tiny_config

from clasp_perception.errors import ClaspError
from clasp_perception.priors import calibrate
from clasp_perception.priors.data import make_batch
from clasp_perception.priors.train import build_prior


@pytest.fixture(scope="module")
def tiny():
    config = tiny_config("pssnet", 1)
    torch.manual_seed(0)
    return config, build_prior(config).eval()


def views(config, n=2):
    batch = make_batch(config.data, range(n), "val")
    return batch["known_occupied"], batch["known_free"]


def test_latent_scale_scales_sigma_and_survives_save_and_load(tiny, tmp_path):
    config, prior = tiny
    plain = prior.encode(*views(config))
    scale = torch.linspace(0.5, 3.0, prior.latent_dim)
    prior.latent_scale.copy_(scale)
    try:
        path = prior.save(tmp_path / "calibrated")
    finally:
        prior.latent_scale.fill_(1.0)
    loaded = type(prior).load(path)
    assert loaded.calibrated and torch.equal(loaded.latent_scale, scale)
    dist = loaded.encode(*views(config))
    assert torch.allclose(dist.mean, plain.mean)
    assert torch.allclose(torch.exp(0.5 * dist.log_var), scale * torch.exp(0.5 * plain.log_var), rtol=1e-5)
    # training from it (--init) takes the weights, not the calibration
    fresh = build_prior(config)
    fresh.start_from(loaded)
    assert not fresh.calibrated
    assert json.loads(fresh.save(tmp_path / "trained").with_suffix(".json").read_text()).get("latent_scale") is None


@pytest.mark.parametrize(
    "value, message",
    [
        ([1.0, 2.0], "must be a list of"),
        ("wide", "must be a list of"),
        (None, "must be a list of"),
        (0.0, "finite positive"),
    ],
)
def test_malformed_latent_scale_is_refused_naming_the_file(tiny, tmp_path, value, message):
    config, prior = tiny
    path = prior.save(tmp_path / "bad")
    meta = json.loads(path.with_suffix(".json").read_text())
    meta["latent_scale"] = [value] * prior.latent_dim if value == 0.0 else value
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(ClaspError, match=message) as caught:
        type(prior).load(path)
    assert "bad.json" in str(caught.value)


def test_fitted_spread_is_measured_in_units_of_the_priors_sigma(tiny):
    """The fits depend on the view's mean and the decoder only, so doubling σ halves the spread."""
    config, prior = tiny
    for param in prior.parameters():
        param.requires_grad_(False)
    spread = calibrate.fitted_spread(prior, config.data, views=2, steps=5, lr=0.05)
    assert spread.shape == (prior.latent_dim,) and (spread > 0).all()
    prior.latent_scale.fill_(2.0)
    try:
        halved = calibrate.fitted_spread(prior, config.data, views=2, steps=5, lr=0.05)
    finally:
        prior.latent_scale.fill_(1.0)
    assert torch.allclose(halved, spread / 2, rtol=1e-4)


def run_main(monkeypatch, *args):
    monkeypatch.setattr(sys, "argv", ["calibrate", *map(str, args)])
    calibrate.main()


def test_the_command_writes_the_largest_factor_that_keeps_the_floor(tiny, tmp_path, monkeypatch, capsys):
    config, prior = tiny
    source = prior.save(tmp_path / "source")
    small = ("--fit-views", 2, "--fit-steps", 3, "--select-views", 2, "--select-first", 4, "--samples", 3)
    # floor 0: the first factor (1.0) keeps it
    run_main(monkeypatch, "pssnet", source, "--dataset", "aab", "--out", tmp_path / "cal", *small, "--iou-floor", 0)
    meta = json.loads((tmp_path / "cal.json").read_text())
    calibration = meta["calibration"]
    assert calibration["factor"] == 1.0 and len(calibration["tried"]) == 1
    assert len(meta["latent_scale"]) == prior.latent_dim
    loaded = type(prior).load(tmp_path / "cal.safetensors")
    assert loaded.calibrated
    with pytest.raises(SystemExit, match="never replaces an input"):
        run_main(monkeypatch, "pssnet", source, "--dataset", "aab", "--out", tmp_path / "source", *small)
    with pytest.raises(SystemExit, match="calibrated already"):
        run_main(monkeypatch, "pssnet", tmp_path / "cal.safetensors", "--dataset", "aab", "--out", tmp_path / "x")
    # an unreachable floor: every factor is tried, the error says so and nothing is written
    with pytest.raises(SystemExit, match="keeps best-of-3 IoU"):
        run_main(monkeypatch, "pssnet", source, "--dataset", "aab", "--out", tmp_path / "no", *small, "--iou-floor", 2)
    assert not (tmp_path / "no.json").exists() and not (tmp_path / "no.safetensors").exists()
    tried = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith('{"factor"')]
    assert [t["factor"] for t in tried[-10:]] == list(calibrate.FACTORS)


def test_the_factor_chosen_is_the_largest_that_keeps_the_floor(tiny, monkeypatch):
    """With a best-of-N IoU that falls as the factor grows (1 − c, read off the scale the prior
    holds when it is measured), floor 0.35 lets 0.6 through and not 0.7; the prior keeps 0.6 · s."""
    config, prior = tiny
    spread = torch.linspace(1.0, 3.0, prior.latent_dim)

    def fake_iou(prior_, data, views, samples, first=0):
        factor = float((prior_.latent_scale / spread).mean())
        return {"best_of_n_iou": 1.0 - factor, "mean_latent_iou": 0.5, "views": views, "samples": samples}

    monkeypatch.setattr(calibrate, "held_out_iou", fake_iou)
    try:
        factor, tried = calibrate.choose_factor(prior, spread, config.data, 2, 0, 3, floor=0.35)
        assert factor == 0.6 and [t["factor"] for t in tried] == [1.0, 0.9, 0.8, 0.7, 0.6]
        assert torch.allclose(prior.latent_scale, 0.6 * spread)
    finally:
        prior.latent_scale.fill_(1.0)
