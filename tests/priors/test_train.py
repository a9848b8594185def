"""Training loop: few steps on CPU, resume equals an uninterrupted run, torchrun with 2 processes
(gloo), and `clasp complete` on a perceived object."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch
from clitools import run_cli

from clasp_perception.errors import ClaspError
from clasp_perception.priors.data import DataConfig
from clasp_perception.priors.interface import load_prior
from clasp_perception.priors.resample import view_to_prior
from clasp_perception.priors.train import TrainConfig, train

BIN = Path(sys.executable).parent
TINY = {"resolution": 16, "voxel_size": 0.028}


def tiny_config(plugin: str, steps: int, **kwargs) -> TrainConfig:
    from clasp_perception import registry

    cls = registry.load("shape_priors", plugin)
    model = cls.config_class.cpu().to_dict()
    model.update(TINY)
    channels = [c for c in model.get("channels", [])][:4]
    if channels:
        model["channels"] = [max(4, c // 4) for c in channels]
    data = DataConfig(dataset="aab", resolution=16, voxel_size=0.028, seed=0)
    return TrainConfig(
        plugin=plugin,
        data=data,
        model=model,
        steps=steps,
        batch_size=4,
        val_every=2,
        val_size=4,
        val_samples=3,
        checkpoint_every=2,
        **kwargs,
    )


def weights(path: Path) -> dict[str, torch.Tensor]:
    return safetensors.torch.load_file(str(path))


@pytest.mark.parametrize("plugin", ["pssnet", "vae_gan"])
def test_few_steps_write_checkpoints_and_metrics(tmp_path, plugin):
    figures = train(tiny_config(plugin, 4), tmp_path / "run")
    assert set(figures) == {"iou", "best_iou"} and 0 <= figures["iou"] <= figures["best_iou"] <= 1
    for name in [
        "last.safetensors",
        "last.json",
        "last.optim.safetensors",
        "best.safetensors",
        "metrics.csv",
        "train.json",
    ]:
        assert (tmp_path / "run" / name).is_file(), name
    assert json.loads((tmp_path / "run" / "last.json").read_text())["step"] == 4
    assert len((tmp_path / "run" / "metrics.csv").read_text().splitlines()) == 3  # header + steps 2 and 4


def test_resume_matches_an_uninterrupted_run(tmp_path):
    train(tiny_config("pssnet", 4), tmp_path / "whole")
    train(tiny_config("pssnet", 2), tmp_path / "parts")
    train(tiny_config("pssnet", 4), tmp_path / "parts", resume=True)
    whole, parts = weights(tmp_path / "whole" / "last.safetensors"), weights(tmp_path / "parts" / "last.safetensors")
    assert whole.keys() == parts.keys()
    for key in whole:
        assert torch.allclose(whole[key], parts[key], atol=1e-6), key


TRAIN_SCRIPT = (
    "import json, sys\n"
    "from clasp_perception.priors.data import DataConfig\n"
    "from clasp_perception.priors.train import TrainConfig, end_worker, train\n"
    "settings = json.load(open(sys.argv[1]))\n"
    "settings['data'] = DataConfig(**settings['data'])\n"
    "train(TrainConfig(**settings), sys.argv[2], resume=sys.argv[3:] == ['resume'])\n"
    "end_worker()\n"
)
"""train(TrainConfig from the JSON file argv[1], out argv[2], resume when argv[3] is "resume"), then
end_worker() as `clasp train` does."""


def _train_in_subprocess(config: TrainConfig, out: Path, resume: bool = False) -> None:
    """train() in a fresh interpreter with one torch thread, as the torchrun test's ranks run, so that
    the weights of runs with and without data workers compare bit for bit, and no loader's spawned
    workers run in pytest's process."""
    (out.parent / f"{out.name}.json").write_text(json.dumps(config.to_dict()))
    args = [sys.executable, "-c", TRAIN_SCRIPT, out.parent / f"{out.name}.json", out, "resume" if resume else "new"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_data_workers_give_the_same_weights_and_resume_too(tmp_path):
    _train_in_subprocess(tiny_config("pssnet", 4), tmp_path / "inline")  # the same torch threads as the others
    _train_in_subprocess(tiny_config("pssnet", 2, data_workers=2), tmp_path / "workers")
    _train_in_subprocess(tiny_config("pssnet", 4, data_workers=1), tmp_path / "workers", resume=True)
    inline = weights(tmp_path / "inline" / "last.safetensors")
    workers = weights(tmp_path / "workers" / "last.safetensors")
    assert inline.keys() == workers.keys()
    for key in inline:
        assert torch.equal(inline[key], workers[key]), key
    with pytest.raises(ClaspError, match="data_workers must be a whole number"):
        tiny_config("pssnet", 1, data_workers=-1)


def test_resume_refuses_other_settings(tmp_path):
    from clasp_perception.errors import ClaspError

    train(tiny_config("pssnet", 2), tmp_path / "run")
    with pytest.raises(ClaspError, match="different settings: lr"):
        train(tiny_config("pssnet", 4, lr=5e-4), tmp_path / "run", resume=True)


def test_torchrun_with_two_gloo_processes(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps(tiny_config("pssnet", 2).to_dict()))
    script = tmp_path / "run.py"
    script.write_text(TRAIN_SCRIPT)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [BIN / "torchrun", "--nproc_per_node=2", "--standalone", script, tmp_path / "config.json", tmp_path / "ddp"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((tmp_path / "ddp" / "train.json").read_text())["world_size"] == 2
    assert json.loads((tmp_path / "ddp" / "last.json").read_text())["step"] == 2


def test_pooling_a_finer_view_onto_the_prior_grid():
    occ = torch.zeros((8, 8, 8), dtype=torch.bool)
    occ[2, 3, 4] = True
    free = torch.ones((8, 8, 8), dtype=torch.bool)
    free[2, 3, 4] = False
    free[7, 7, 7] = False
    pooled_occ, pooled_free = view_to_prior(occ, free, 0.01, 4, 0.02)
    assert pooled_occ.sum() == 1 and pooled_occ[1, 1, 2]
    assert not pooled_free[1, 1, 2] and not pooled_free[3, 3, 3] and pooled_free.sum() == 64 - 2


FACE_T = np.array([[1.0, 0, 0, 0.5], [0, 1.0, 0, -0.2], [0, 0, 1.0, 0.25], [0, 0, 0, 1.0]])


def complete_face(tmp_path, capfd, checkpoint, samples: int) -> dict:
    """`clasp complete` of a face at i = 28 (j 12..19, k 0..7) on a 32³ object grid of 14 mm at
    FACE_T, free in front of it; the output's arrays."""
    from clasp_perception.io.objects import write_object
    from clasp_perception.types import ObjectObservation, VoxelGrid

    occ = torch.zeros((32, 32, 32), dtype=torch.bool)
    occ[28, 12:20, 0:8] = True
    free = torch.zeros_like(occ)
    free[:28] = True
    grids = VoxelGrid(occ, 0.014, FACE_T), VoxelGrid(free, 0.014, FACE_T)
    write_object(tmp_path / "obj_1.npz", ObjectObservation(1, *grids, np.zeros((0, 3), np.float32)))
    args = ["complete", tmp_path / "obj_1.npz", "--prior", "pssnet", "--checkpoint", checkpoint]
    code, _, err = run_cli([*args, "--samples", samples, "--out", tmp_path / "c.npz", "-q"], capfd)
    assert code == 0, err
    with np.load(tmp_path / "c.npz") as data:
        return dict(data)


def test_complete_writes_samples_on_the_prior_grid(tmp_path, capfd):
    train(tiny_config("pssnet", 2), tmp_path / "run")
    data = complete_face(tmp_path, capfd, tmp_path / "run" / "last.safetensors", 5)
    assert data["occupancy"].shape == (5, 16, 16, 16) and data["occupancy"].dtype == np.float32
    assert 0 <= data["occupancy"].min() and data["occupancy"].max() <= 1
    assert float(data["voxel_size"]) == pytest.approx(0.028)
    # pooled to 16³ the visible face is at x = 14; training puts it 5 voxels (0.15 m) + 1 in
    # front of the back, at x = 10, and centres it in y (it is already): the grid moves 4
    # voxels towards the camera
    placed = FACE_T.copy()
    placed[:3, 3] = [0.5 + 4 * 0.028, -0.2, 0.25]
    assert np.allclose(data["T_world_grid"], placed)


def test_complete_reads_a_window_of_a_grid_wider_than_the_prior(tmp_path, capfd):
    """A 16³ prior of 14 mm (22.4 cm) on the 32³ object grid of 14 mm (44.8 cm): the samples lie on
    a window of the object grid, FRONT_MARGIN voxels in front of the face and centred on it, then
    placed as training places views."""
    config = tiny_config("pssnet", 2)
    config.data = replace(config.data, voxel_size=0.014)
    config.model["voxel_size"] = 0.014
    train(config, tmp_path / "run")
    data = complete_face(tmp_path, capfd, tmp_path / "run" / "last.safetensors", 2)
    assert data["occupancy"].shape == (2, 16, 16, 16)
    # the window starts at voxel (28 - 2, (12 + 20 - 16) // 2, 0) = (26, 8, 0), which puts the
    # face at x = 2 of 16; training puts it 16 - 11 (0.15 m) - 1 = 4 voxels in: 2 more
    placed = FACE_T.copy()
    placed[:3, 3] = [0.5 + (26 - 2) * 0.014, -0.2 + 8 * 0.014, 0.25]
    assert np.allclose(data["T_world_grid"], placed)


def test_evaluation_figures_of_a_checkpoint(tmp_path):
    from clasp_perception.priors.evaluate import _iou, face_on_spread, held_out_iou
    from clasp_perception.priors.interface import load_prior

    a = torch.zeros((4, 4, 4), dtype=torch.bool)
    b = torch.zeros_like(a)
    a[:2], b[1:3] = True, True
    assert _iou(a, b).item() == pytest.approx(1 / 3)
    config = tiny_config("pssnet", 2)
    train(config, tmp_path / "run")
    prior = load_prior("pssnet", tmp_path / "run" / "last.safetensors").eval()
    held = held_out_iou(prior, config.data, views=3, samples=4)
    assert 0 <= held["mean_latent_iou"] <= 1 and 0 <= held["best_of_n_iou"] <= 1
    spread = face_on_spread(prior, prior.resolution, boxes=2, samples=4)
    assert spread["depth_spread_voxels"] >= 0


def test_hidden_handle_figures_of_a_prior_that_samples_all_or_nothing():
    """A stand-in prior whose samples are the whole grid (latent dim 0 > 0) or empty: half the
    samples have a handle, the back end never moves (the grid's last voxel), and the front moves
    from the grid's first voxel to the mug's true front."""
    from clasp_perception.priors.evaluate import hidden_handle_spread
    from clasp_perception.priors.interface import LatentDistribution

    class AllOrNothing:
        resolution, voxel_size = 32, 0.014

        def encode(self, known_occupied, known_free):
            self.front = int(np.argmax(known_occupied[0].numpy().any(axis=(1, 2))))
            return LatentDistribution(torch.zeros(1, 4), torch.zeros(1, 4))

        def decode(self, latent):
            return (latent[:, :1, None, None] > 0).float().expand(-1, 32, 32, 32)

    prior = AllOrNothing()
    figures = hidden_handle_spread(prior, "mugs", count=3, samples=400)
    assert figures["shapes"] >= 1
    assert figures["samples_with_handle"] == pytest.approx(0.5, abs=0.08)
    assert figures["back_spread_voxels"] == 0.0
    assert figures["front_motion_voxels"] == pytest.approx(prior.front, abs=1)


def test_a_checkpoint_trained_with_slits_reads_unknown_columns(tmp_path):
    """Training with slits writes "unknown_columns" into the checkpoint; loading sets the prior's
    flag (clasp.scene then hides occluded columns); a checkpoint without it, or a bad value, does not."""
    config = tiny_config("pssnet", 1)
    train(replace(config, data=replace(config.data, slit=True)), tmp_path / "slit")
    meta = json.loads((tmp_path / "slit" / "last.json").read_text())
    assert meta["unknown_columns"] is True
    assert load_prior("pssnet", tmp_path / "slit" / "last.safetensors").unknown_columns is True
    train(config, tmp_path / "plain")
    assert load_prior("pssnet", tmp_path / "plain" / "last.safetensors").unknown_columns is False
    (tmp_path / "slit" / "last.json").write_text(json.dumps({**meta, "unknown_columns": "yes"}))
    with pytest.raises(ClaspError, match=r"last\.json.*'unknown_columns' must be true or false"):
        load_prior("pssnet", tmp_path / "slit" / "last.safetensors")
