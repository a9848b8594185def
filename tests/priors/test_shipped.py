"""Shipped checkpoints: load offline through the plugin registry and beat an untrained prior on
held-out views (a regression guard; the model cards give the measured figures)."""

from __future__ import annotations

import json

import pytest
import torch

from clasp_perception import registry
from clasp_perception.priors.data import DataConfig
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
