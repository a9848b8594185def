"""Shipped checkpoints: load offline through the plugin registry and beat an untrained prior on
held-out views (a regression guard; the model cards give the measured figures)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from clasp_perception import registry
from clasp_perception.priors.data import DataConfig, make_batch
from clasp_perception.priors.evaluate import held_out_iou
from clasp_perception.priors.interface import load_prior

SHIPPED = [(e.name, c) for e in registry.discover("shape_priors") if e.ok for c in e.obj.checkpoints()]


def test_something_is_shipped():
    assert ("pssnet", "pssnet_aab") in SHIPPED


@pytest.mark.parametrize("plugin, checkpoint", SHIPPED)
def test_shipped_checkpoint_loads_and_has_a_model_card(plugin, checkpoint):
    from clasp_perception.plugins.voxel_vae import WEIGHTS_DIR

    prior = load_prior(plugin, checkpoint)
    meta = json.loads((WEIGHTS_DIR / f"{checkpoint}.json").read_text())
    assert meta["plugin"] == plugin and meta["config"]["resolution"] == prior.resolution
    card = (WEIGHTS_DIR / f"{checkpoint}.md").read_text()
    assert "clasp train" in card and "best-of-100" in card
    assert (WEIGHTS_DIR / f"{checkpoint}.safetensors").stat().st_size < 20 * 2**20


def test_something_is_shipped_for_mugs():
    assert ("pssnet", "pssnet_mugs") in SHIPPED


@pytest.mark.parametrize(
    "checkpoint, dataset",
    [
        ("pssnet_aab", "aab"),
        ("pssnet_aab_slit", "aab"),
        ("pssnet_mugs", "mugs"),
        ("pssnet_mugs_bom", "mugs"),
        ("pssnet_mugs_7mm", "mugs"),
        ("pssnet_mugs_7mm_cvae", "mugs"),
        ("pssnet_mugs_7mm_cvae_cal", "mugs"),
        ("pssnet_pitchers", "pitchers"),
    ],
)
def test_shipped_prior_beats_an_untrained_one_on_its_data(checkpoint, dataset):
    from clasp_perception.plugins.pssnet import PSSNet

    trained = load_prior("pssnet", checkpoint).eval()
    torch.manual_seed(0)
    untrained = PSSNet(trained.config).eval()
    data = DataConfig(dataset=dataset, resolution=trained.resolution, voxel_size=trained.voxel_size)
    ours = held_out_iou(trained, data, views=8, samples=10)
    baseline = held_out_iou(untrained, data, views=8, samples=10)
    assert ours["mean_latent_iou"] > 0.4 > baseline["mean_latent_iou"] + 0.2


def test_the_calibrated_mug_checkpoint_is_the_cvae_with_a_wider_gaussian():
    """pssnet_mugs_7mm_cvae_cal: the same weights as pssnet_mugs_7mm_cvae, its view Gaussian's σ
    times the recorded latent_scale (factor × fitted spread, priors.calibrate)."""
    from clasp_perception.plugins.voxel_vae import WEIGHTS_DIR

    base, calibrated = load_prior("pssnet", "pssnet_mugs_7mm_cvae"), load_prior("pssnet", "pssnet_mugs_7mm_cvae_cal")
    assert not base.calibrated and calibrated.calibrated
    for name, tensor in base.state_dict().items():
        assert torch.equal(tensor, calibrated.state_dict()[name]), name
    calibration = json.loads((WEIGHTS_DIR / "pssnet_mugs_7mm_cvae_cal.json").read_text())["calibration"]
    assert calibration["from"] == "pssnet_mugs_7mm_cvae" and calibration["factor"] == 0.8
    median = float(np.percentile(calibrated.latent_scale.numpy(), 50))
    assert median == pytest.approx(0.8 * calibration["spread"]["median"], rel=1e-5)
    data = DataConfig(dataset="mugs", resolution=base.resolution, voxel_size=base.voxel_size)
    batch = make_batch(data, range(2), "val")
    views = batch["known_occupied"], batch["known_free"]
    wide, plain = calibrated.encode(*views), base.encode(*views)
    assert torch.allclose(wide.mean, plain.mean)
    ratio = torch.exp(0.5 * (wide.log_var - plain.log_var))
    assert torch.allclose(ratio, calibrated.latent_scale.expand_as(ratio), rtol=1e-4)
