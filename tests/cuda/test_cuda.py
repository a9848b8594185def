"""The CUDA paths against the CPU on the same inputs: the projection, the robot sweep, one
training step and `clasp run --device cuda`. Run with ``pytest -m cuda`` on a machine with a GPU;
skipped where there is none (they have not run on this project's CPU-only CI)."""

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from clitools import run_cli

from clasp_perception.clasp.projection import Constraints, ProjectionConfig, project
from clasp_perception.plugins.pssnet import PSSNet, PSSNetConfig
from clasp_perception.priors.data import DataConfig, make_batch
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device"),
]
REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "shallow_box_log"


def test_the_projection_on_cuda_matches_the_cpu():
    """The shipped PSSNet's sparse projection (VoxelQuery, two-pass gradient) on both devices."""
    results = {}
    for device in ("cpu", "cuda"):
        prior = load_prior("pssnet", "pssnet_aab", device).eval().requires_grad_(False)
        r = prior.resolution
        occupied = torch.zeros(1, r, r, r, device=device)
        free_view = torch.zeros(1, r, r, r, device=device)
        occupied[0, 20, 24:40, 0:20] = 1
        free_view[0, :20, 24:40, 0:20] = 1
        distribution = prior.encode(occupied, free_view)
        latents = distribution.sample(8, torch.Generator().manual_seed(0))[:, 0]
        swept = torch.zeros(r, r, r, dtype=torch.bool, device=device)
        swept[50:] = True
        contact = torch.zeros(r, r, r, dtype=torch.bool, device=device)
        contact[20:23, 30:34, 22:25] = True
        constraints = Constraints(
            swept.reshape(1, -1),
            torch.zeros(8, dtype=torch.long, device=device),
            [contact.reshape(-1).nonzero()[:, 0]],
            (torch.arange(8, device=device) >= 4)[:, None],
        )
        mean, log_var = distribution.mean.expand(8, -1), distribution.log_var.expand(8, -1)
        config = ProjectionConfig(max_steps=25, prior_term="paper")
        results[device] = project(prior, latents, mean, log_var, constraints, config)
    cpu, cuda = results["cpu"], results["cuda"]
    assert cuda.latents.device.type == "cuda"
    assert torch.equal(cpu.outcome, cuda.outcome.cpu()) and torch.equal(cpu.steps, cuda.steps.cpu())
    torch.testing.assert_close(cuda.latents.cpu(), cpu.latents, rtol=0, atol=1e-3)


def test_the_robot_sweep_on_cuda_matches_the_cpu():
    model = RobotModel.load("iiwa14")
    q = np.random.default_rng(0).uniform(model.lower, model.upper, size=(64, model.n_joints))
    T = np.eye(4)
    T[:3, 3] = [-1.0, -1.0, -0.2]
    grids = {}
    for device in ("cpu", "cuda"):
        voxelizer = RobotVoxelizer(model, RobotVoxelSettings(voxel_size=0.02), device=device)
        grids[device] = voxelizer.occupancy(q, (100, 100, 80), T, union=True)
    assert grids["cuda"].device.type == "cuda" and grids["cpu"].sum() > 1000
    differ = int((grids["cuda"].cpu() != grids["cpu"]).sum())
    assert differ <= 1e-3 * int(grids["cpu"].sum())  # float rounding at voxel boundaries only


def test_one_training_step_on_cuda():
    torch.manual_seed(0)
    config = PSSNetConfig(resolution=16, voxel_size=0.028, channels=(4, 8, 8, 16), latent_dim=32, dense=64)
    prior = PSSNet(config).cuda()
    batch = make_batch(DataConfig(dataset="aab", resolution=16, voxel_size=0.028), range(4))
    batch = {k: v.cuda() for k, v in batch.items()}
    optimizers = prior.configure_optimizers(1e-3)
    first = prior.training_step(batch, optimizers)
    for _ in range(20):
        last = prior.training_step(batch, optimizers)
    assert np.isfinite(first["loss"]) and last["loss"] < first["loss"]
    assert all(p.device.type == "cuda" for p in prior.parameters())


def test_clasp_run_on_cuda_matches_the_cpu(tmp_path, capfd):
    rows = {}
    for device in ("cpu", "cuda"):
        out = tmp_path / device
        code, _, err = run_cli(
            ["run", EXAMPLE, "--out", out, "--particles", 4, "--device", device, "--method", "clasp", "-q"], capfd
        )
        assert code == 0, err
        with open(out / "metrics.csv") as f:
            rows[device] = [(r["observation"], r["accepted"], float(r["chamfer_m"])) for r in csv.DictReader(f)]
    assert [r[:2] for r in rows["cuda"]] == [r[:2] for r in rows["cpu"]]
    assert np.allclose([r[2] for r in rows["cuda"]], [r[2] for r in rows["cpu"]], atol=2e-3)  # m
