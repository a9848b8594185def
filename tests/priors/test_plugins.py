"""First-party shape priors (PSSNet, VAE-GAN): shapes, gradients, training, checkpoints, the box
flow, and plugin discovery through entry points (installed and throw-away packages)."""

from __future__ import annotations

import json
import pathlib
import pickle
import sys
import textwrap

import pytest
import torch
from clitools import run_cli

from clasp_perception import registry
from clasp_perception.errors import ClaspError
from clasp_perception.plugins.pssnet import PSSNet, PSSNetConfig
from clasp_perception.plugins.vae_gan import VAEGAN, VAEGANConfig
from clasp_perception.plugins.voxel_vae import RealNVP, box_corners_from_target, save_checkpoint
from clasp_perception.priors.interface import load_prior

R = 16
SMALL = dict(resolution=R, voxel_size=0.028, channels=(4, 8, 8, 16), latent_dim=32, dense=64)


def small_pssnet() -> PSSNet:
    torch.manual_seed(0)
    return PSSNet(PSSNetConfig(**SMALL, flow_couplings=4, flow_hidden=(32, 32)))


def small_vae_gan() -> VAEGAN:
    torch.manual_seed(0)
    return VAEGAN(VAEGANConfig(**SMALL, critic_channels=(4, 8, 8, 16), gan_weight=10.0))


def box_batch(n: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    """Axis-aligned boxes on the grid floor, seen along +x: the first occupied voxel of each
    (j, k) column is known occupied, the voxels in front of it known free."""
    g = torch.Generator().manual_seed(seed)
    target = torch.zeros(n, R, R, R)
    for b in range(n):
        size = torch.randint(3, 9, (3,), generator=g)
        lo = [int(torch.randint(1, R - int(s), (1,), generator=g)) for s in size[:2]]
        target[b, lo[0] : lo[0] + size[0], lo[1] : lo[1] + size[1], : size[2]] = 1
    hit = target.cumsum(1) > 0
    known_occupied = (hit & (hit.cumsum(1) == 1)).float()
    known_free = (~hit).float()
    return {
        "known_occupied": known_occupied,
        "known_free": known_free,
        "target": target,
        "box_corners": box_corners_from_target(target),
    }


@pytest.mark.parametrize("make", [small_pssnet, small_vae_gan])
def test_encode_decode_shapes_and_latent_gradient(make):
    prior = make()
    batch = box_batch(3)
    dist = prior.encode(batch["known_occupied"], batch["known_free"])
    assert dist.mean.shape == dist.log_var.shape == (3, prior.latent_dim)
    latent = dist.mean.detach().clone().requires_grad_(True)
    occupancy = prior.decode(latent)
    assert occupancy.shape == (3, R, R, R)
    assert 0 <= occupancy.min() and occupancy.max() <= 1
    occupancy.sum().backward()
    assert torch.isfinite(latent.grad).all() and latent.grad.abs().sum() > 0
    assert prior.log_prob(dist.sample(5), dist).shape == (5, 3)
    with pytest.raises(ClaspError, match="resample"):
        prior.encode(torch.zeros(1, 8, 8, 8), torch.zeros(1, 8, 8, 8))


def voxel_sets(resolution: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Voxel subsets of an R³ grid: a slab (clustered, as swept free space is), scattered voxels,
    one voxel, and the whole grid."""
    g = torch.Generator().manual_seed(seed)
    r = resolution
    slab = torch.zeros(r, r, r, dtype=torch.bool)
    slab[r // 2 :, : r // 3] = True
    return {
        "slab": slab.reshape(-1).nonzero()[:, 0],
        "scattered": torch.randperm(r**3, generator=g)[: r**3 // 50],
        "one": torch.tensor([r**3 - 1]),
        "whole grid": torch.arange(r**3),
    }


@pytest.mark.parametrize("keep_all", [0.0, 0.9, 1.01])  # always keep all children, the default, always gather
@pytest.mark.parametrize("make", [small_pssnet, small_vae_gan, lambda: load_prior("pssnet", "pssnet_aab")])
def test_the_voxel_query_equals_the_dense_decoder_with_its_gradient(make, keep_all):
    """VoxelQuery (the octree path) against the ConvTranspose3d decoder, values and gradients."""
    from clasp_perception.plugins.voxel_vae import VoxelQuery

    prior = make().eval()
    torch.manual_seed(1)
    latent = torch.randn(3, prior.latent_dim)
    dense = prior.decoder(latent).flatten(1).detach()
    scale = float(dense.abs().max())
    for name, voxels in voxel_sets(prior.resolution).items():
        query = VoxelQuery(prior.decoder, voxels, keep_all)
        got = query.voxels
        assert len(got.unique()) == len(got) and torch.isin(voxels, got).all(), name
        if keep_all > 1:
            assert torch.equal(got.sort().values, voxels.unique()), name  # gathering everywhere: those asked for
        torch.testing.assert_close(query.logits(latent), dense[:, got], rtol=0, atol=1e-6 * scale, msg=name)
        weight = torch.randn(len(got))  # a loss that weighs every voxel differently
        x = latent.clone().requires_grad_(True)
        (grad,) = torch.autograd.grad((query(x) * weight).sum(), x)
        y = latent.clone().requires_grad_(True)
        (reference,) = torch.autograd.grad((prior.decode(y).flatten(1)[:, got] * weight).sum(), y)
        torch.testing.assert_close(grad, reference, rtol=1e-4, atol=1e-4 * float(reference.abs().max()), msg=name)
    assert isinstance(prior.decoder_at(torch.arange(5)), VoxelQuery)
    with pytest.raises(ValueError, match="voxel indices"):
        VoxelQuery(prior.decoder, torch.tensor([prior.resolution**3]))


@pytest.mark.parametrize("make, key", [(small_pssnet, "loss"), (small_vae_gan, "vae")])
def test_training_steps_decrease_the_loss(make, key):
    prior = make()
    batch = box_batch(4)
    optimizers = prior.configure_optimizers(1e-2)
    losses = [prior.training_step(batch, optimizers)[key] for _ in range(40)]
    assert all(map(lambda v: v == v, losses))
    assert sum(losses[-3:]) < 0.97 * sum(losses[:3])
    metrics = prior.validation_metrics(batch, n_samples=3, generator=torch.Generator().manual_seed(0))
    assert set(metrics) == {"iou", "best_iou"}
    assert all(0 <= v <= 1 for v in metrics.values())


def test_vae_gan_critic_sees_binary_occupancy_and_its_gradient_reaches_the_decoder():
    """A critic fed soft fakes beside binary reals can tell them apart by value alone: every grid
    the critic scores in a training step must be 0/1, and the adversarial term must still move
    the decoder (straight-through)."""
    prior = small_vae_gan()
    seen: list[torch.Tensor] = []
    prior.critic.register_forward_pre_hook(lambda _module, args: seen.append(args[1].detach().clone()))
    prior.training_step(box_batch(3), prior.configure_optimizers(1e-3))
    assert len(seen) == 4  # critic step: real, fake, gradient-penalty mix; generator step: fake
    for grid in (seen[0], seen[1], seen[3]):  # the mix lies between two 0/1 grids by design
        assert set(grid.unique().tolist()) <= {0.0, 1.0}
    prior.zero_grad(set_to_none=True)
    batch = box_batch(3)
    views = prior._views(batch["known_occupied"], batch["known_free"])
    _, fake = prior._vae_terms(batch["known_occupied"], batch["known_free"], batch["target"])
    prior.critic(views, fake).sum().backward()
    assert prior.decoder.dense.weight.grad is not None and prior.decoder.dense.weight.grad.abs().sum() > 0


def test_pssnet_loss_terms_and_box_decode():
    prior = small_pssnet()
    batch = box_batch(2)
    terms = prior.loss(batch["known_occupied"], batch["known_free"], batch["target"], batch["box_corners"])
    assert set(terms) == {"bce", "kl", "box_nll", "flow_nll", "loss"}
    assert torch.isclose(terms["loss"], terms["bce"] + terms["kl"] + terms["box_nll"] + terms["flow_nll"])
    code, _ = prior.flow.to_code(batch["box_corners"].reshape(2, 24))
    latent = torch.cat([torch.zeros(2, SMALL["latent_dim"] - 24), code], dim=-1)
    torch.testing.assert_close(prior.decode_box(latent), batch["box_corners"], atol=1e-4, rtol=0)


def test_box_corners_from_target_convention():
    target = torch.zeros(1, R, R, R)
    target[0, 2:6, 3:7, 4:8] = 1
    corners = box_corners_from_target(target)[0]
    assert corners.shape == (8, 3)
    assert corners[0].tolist() == [2, 3, 4] and corners[7].tolist() == [6, 7, 8]
    assert corners[4].tolist() == [6, 3, 4] and corners[1].tolist() == [2, 3, 8]
    with pytest.raises(ValueError, match=r"\[1\]"):
        box_corners_from_target(torch.cat([target, torch.zeros(1, R, R, R)]))


def test_realnvp_is_invertible_and_its_log_det_is_the_jacobian():
    torch.manual_seed(0)
    flow = RealNVP(6, couplings=4, hidden=(8, 8), offset=1.0, scale=0.5).double()
    for coupling in flow.couplings:  # leave the identity start
        torch.nn.init.normal_(coupling.net[-1].weight, std=0.5)
    x = torch.randn(5, 6, dtype=torch.float64)
    code, log_det = flow.to_code(x)
    torch.testing.assert_close(flow.to_box(code), x)
    for b in range(len(x)):
        jac = torch.autograd.functional.jacobian(lambda v: flow.to_code(v[None])[0][0], x[b])
        torch.testing.assert_close(log_det[b], torch.linalg.slogdet(jac).logabsdet)


@pytest.mark.parametrize("make", [small_pssnet, small_vae_gan])
def test_checkpoint_round_trip(make, tmp_path):
    prior = make().eval()
    path = prior.save(tmp_path / "prior", {"training": {"steps": 0}})
    assert path == tmp_path / "prior.safetensors"
    meta = json.loads((tmp_path / "prior.json").read_text())
    assert meta["plugin"] == prior.name and meta["training"] == {"steps": 0}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["prior.json", "prior.safetensors"]
    loaded = load_prior(prior.name, path)
    assert type(loaded) is type(prior) and loaded.config == prior.config
    batch = box_batch(2)
    a = prior.encode(batch["known_occupied"], batch["known_free"])
    b = loaded.encode(batch["known_occupied"], batch["known_free"])
    assert torch.equal(a.mean, b.mean) and torch.equal(a.log_var, b.log_var)
    assert torch.equal(prior.decode(a.mean), loaded.decode(a.mean))
    assert loaded.unknown_columns is False


class _Touch:
    """Unpickling this creates ``path``: proof that a file was unpickled."""

    def __init__(self, path: pathlib.Path):
        self.path = path

    def __reduce__(self):
        return (pathlib.Path.touch, (self.path,))


def test_load_refuses_bad_checkpoints(tmp_path, monkeypatch):
    def no_torch_load(*args, **kwargs):
        raise AssertionError("torch.load called")

    monkeypatch.setattr(torch, "load", no_torch_load)
    vae_gan_path = save_checkpoint(small_vae_gan(), tmp_path / "vg")
    with pytest.raises(ClaspError, match=r"vg\.json.*'vae_gan', not 'pssnet'"):
        PSSNet.load(vae_gan_path)

    path = save_checkpoint(small_pssnet(), tmp_path / "ps")
    meta = json.loads((tmp_path / "ps.json").read_text())
    meta["config"]["channels"] = [4, 8, 8, 32]
    (tmp_path / "ps.json").write_text(json.dumps(meta))
    with pytest.raises(ClaspError, match=r"ps\.safetensors.*do not match the config"):
        PSSNet.load(path)
    meta["config"]["resolution"] = 15
    (tmp_path / "ps.json").write_text(json.dumps(meta))
    with pytest.raises(ClaspError, match=r"ps\.json.*resolution 15"):
        PSSNet.load(path)
    meta["config"] = {**SMALL, "colour": "red"}
    (tmp_path / "ps.json").write_text(json.dumps(meta))
    with pytest.raises(ClaspError, match=r"ps\.json.*unknown config keys \['colour'\]"):
        PSSNet.load(path)

    marker = tmp_path / "unpickled"
    evil = tmp_path / "evil.safetensors"
    evil.write_bytes(pickle.dumps({"encoder.dense.weight": _Touch(marker)}))
    (tmp_path / "evil.json").write_text(json.dumps({"plugin": "pssnet", "config": small_pssnet().config.to_dict()}))
    with pytest.raises(ClaspError, match=r"evil\.safetensors.*not a safetensors file"):
        PSSNet.load(evil)
    assert not marker.exists()

    with pytest.raises(ClaspError, match=r"missing\.safetensors: checkpoint file not found"):
        PSSNet.load(tmp_path / "missing.safetensors")
    (tmp_path / "ps.json").unlink()
    with pytest.raises(ClaspError, match=r"ps\.json: checkpoint config missing"):
        PSSNet.load(path)
    with pytest.raises(ClaspError, match="no checkpoint 'nonesuch' for pssnet"):
        PSSNet.load("nonesuch")


def test_installed_plugins_are_discovered():
    entries = {e.name: e for e in registry.discover("shape_priors")}
    for name, cls in (("pssnet", PSSNet), ("vae_gan", VAEGAN)):
        assert entries[name].ok and entries[name].obj is cls
        assert entries[name].package == "clasp-perception"
        assert cls.checkpoints() == [] or all(isinstance(c, str) for c in cls.checkpoints())


@pytest.fixture
def throwaway_plugins(tmp_path, monkeypatch):
    """A package 'clasp-test-priors' on sys.path with a working prior and one whose import raises."""
    (tmp_path / "clasp_test_good_prior.py").write_text(
        textwrap.dedent(
            '''
            from clasp_perception.priors.interface import ShapePrior

            class GoodPrior(ShapePrior):
                """A prior for the discovery test."""

                name = "test_good"

                def encode(self, known_occupied, known_free): ...

                def decode(self, latent): ...

                @classmethod
                def load(cls, checkpoint, device="cpu"): ...

                @classmethod
                def checkpoints(cls):
                    return ["tiny"]
            '''
        )
    )
    (tmp_path / "clasp_test_broken_prior.py").write_text('raise RuntimeError("broken on purpose")\n')
    dist_info = tmp_path / "clasp_test_priors-0.1.dist-info"
    dist_info.mkdir()
    (dist_info / "METADATA").write_text("Metadata-Version: 2.1\nName: clasp-test-priors\nVersion: 0.1\n")
    (dist_info / "entry_points.txt").write_text(
        "[clasp_perception.shape_priors]\n"
        "test_good = clasp_test_good_prior:GoodPrior\n"
        "test_broken = clasp_test_broken_prior:Missing\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    for module in ("clasp_test_good_prior", "clasp_test_broken_prior"):
        sys.modules.pop(module, None)


def test_throwaway_plugins_are_discovered(throwaway_plugins):
    entries = {e.name: e for e in registry.discover("shape_priors")}
    assert {"pssnet", "vae_gan", "test_good", "test_broken"} <= set(entries)
    good, broken = entries["test_good"], entries["test_broken"]
    assert good.ok and good.package == "clasp-test-priors" and good.obj.checkpoints() == ["tiny"]
    assert not broken.ok and broken.error == "RuntimeError: broken on purpose"
    with pytest.raises(ClaspError, match="test_broken' failed to load: RuntimeError"):
        load_prior("test_broken")


def test_plugins_list_shows_the_broken_plugin_and_exits_0(throwaway_plugins, capfd, monkeypatch):
    monkeypatch.setenv("COLUMNS", "250")
    code, out, err = run_cli(["plugins", "list"], capfd)
    assert code == 0, err
    lines = {line.split("│")[1].strip(): line for line in out.splitlines() if line.count("│") >= 3}
    assert "failed to load: RuntimeError: broken on purpose" in lines["test_broken"]
    assert "checkpoints: tiny" in lines["test_good"]
    assert "clasp-test-priors" in lines["test_good"]
    assert "checkpoints: pssnet_aab" in lines["pssnet"] and "checkpoints: vae_gan_aab" in lines["vae_gan"]


def test_a_prior_that_is_no_trainable_prior_is_refused_by_training(throwaway_plugins):
    """test_good implements ShapePrior only: training names the missing contract."""
    from clasp_perception.priors.interface import TrainablePrior
    from clasp_perception.priors.train import TrainConfig, build_prior

    assert issubclass(type(small_pssnet()), TrainablePrior) and issubclass(type(small_vae_gan()), TrainablePrior)
    with pytest.raises(ClaspError, match="'test_good' cannot be trained \\(not a TrainablePrior\\)"):
        build_prior(TrainConfig(plugin="test_good"))


def test_loading_one_plugin_imports_no_other(throwaway_plugins):
    assert registry.load("shape_priors", "test_good").checkpoints() == ["tiny"]
    assert "clasp_test_broken_prior" not in sys.modules  # the broken one was never imported
    with pytest.raises(
        ClaspError, match=r"unknown shape prior 'nope' \(valid: pssnet, test_broken, test_good, vae_gan"
    ):
        registry.load("shape_priors", "nope")
