"""Shape blocks (priors.blocks): the samples read from a blocks file equal those voxelized, training
from one gives the same weights, a wrong file is refused by name, and training runs with open3d
missing, as on a GPU host."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from clitools import run_cli
from test_train import TRAIN_SCRIPT, tiny_config, weights

from clasp_perception.errors import ClaspError
from clasp_perception.priors.blocks import ShapeBlocks, write_blocks
from clasp_perception.priors.data import DataConfig, make_batch
from clasp_perception.priors.train import train

# 2 mugs per split, 4 yaws, on a 16³ grid of 28 mm voxels: 16 blocks
MUGS = DataConfig(dataset="mugs", resolution=16, voxel_size=0.028, shapes=2, yaw_step=90.0, seed=3)


@pytest.fixture(scope="module")
def blocks_file(tmp_path_factory):
    return write_blocks(MUGS, tmp_path_factory.mktemp("blocks") / "mugs.npz")


def test_samples_from_the_file_equal_the_voxelized_ones(blocks_file):
    blocks = ShapeBlocks(blocks_file)
    assert len(blocks._index) == 2 * 2 * 4
    for split in ("train", "val"):
        voxelized = make_batch(MUGS, range(12), split)
        read = make_batch(MUGS, range(12), split, blocks=blocks_file)
        for key in voxelized:
            assert torch.equal(voxelized[key], read[key]), (split, key)
        assert voxelized["target"].sum() > 0


def test_a_file_of_other_settings_or_no_file_is_refused(blocks_file, tmp_path):
    with pytest.raises(ClaspError, match=r"mugs.npz: shape blocks made with other settings: seed 3 \(training: 4\)"):
        make_batch(replace(MUGS, seed=4), range(2), "train", blocks=blocks_file)
    with pytest.raises(ClaspError, match="other settings: rotations"):
        ShapeBlocks(blocks_file).check(replace(MUGS, yaw_step=45.0))
    (tmp_path / "bad.npz").write_text("not numpy")
    with pytest.raises(ClaspError, match="bad.npz: not a shape-blocks file"):
        ShapeBlocks(tmp_path / "bad.npz")
    with pytest.raises(ClaspError, match="not 'aab'"):
        write_blocks(DataConfig(dataset="aab", resolution=16), tmp_path / "boxes.npz")
    assert not (tmp_path / "boxes.npz").exists()


def _mug_config(steps: int, **kwargs):
    return replace(tiny_config("pssnet", steps, **kwargs), data=MUGS)


def test_training_from_the_file_gives_the_same_weights(blocks_file, tmp_path):
    train(_mug_config(2), tmp_path / "voxelized")
    train(_mug_config(2, shape_blocks=blocks_file), tmp_path / "blocks")
    a, b = weights(tmp_path / "voxelized" / "last.safetensors"), weights(tmp_path / "blocks" / "last.safetensors")
    for key in a:
        assert torch.equal(a[key], b[key]), key
    with pytest.raises(ClaspError, match="other settings"):
        train(replace(_mug_config(2, shape_blocks=blocks_file), data=replace(MUGS, seed=9)), tmp_path / "other")
    assert not (tmp_path / "other").exists()


def test_training_from_the_file_runs_without_open3d(blocks_file, tmp_path):
    settings = _mug_config(2, shape_blocks=str(blocks_file)).to_dict()
    (tmp_path / "settings.json").write_text(json.dumps(settings))
    script = "import sys\nsys.modules['open3d'] = None  # import open3d now raises ImportError\n" + TRAIN_SCRIPT
    proc = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "settings.json"), str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((tmp_path / "run" / "last.json").read_text())["step"] == 2


def test_clasp_train_refuses_blocks_of_other_settings_by_name(blocks_file, tmp_path, capfd):
    config = Path(__file__).resolve().parents[2] / "plugins" / "configs" / "pssnet_cpu32.json"
    args = ["train", "pssnet", "--dataset", "mugs", "--config", config, "--shape-blocks", blocks_file]
    code, _, err = run_cli([*args, "--steps", "1", "--out", tmp_path / "run"], capfd)
    assert code == 2 and "mugs.npz: shape blocks made with other settings" in err, err
    assert not (tmp_path / "run").exists()
