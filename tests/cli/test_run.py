"""`clasp run` end to end on the bundled example (a simulated shallow box with ground truth) with
the shipped box prior: outputs, recording, determinism, and bad input."""

import csv
import filecmp
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from clitools import assert_recording_holds, run_cli

from clasp_perception.io.atomic import OUTPUT_MARKER
from clasp_perception.plugins.pssnet import PSSNet, PSSNetConfig
from clasp_perception.plugins.voxel_vae import save_checkpoint

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "shallow_box_log"
FAST = ["--particles", 2, "--bf16", "-q"]


def run(args, capfd):
    return run_cli(["run", *args], capfd)


@pytest.mark.parametrize("method", ["rejection", pytest.param("clasp", marks=pytest.mark.slow)])
def test_run_writes_metrics_shapes_meshes_run_json_and_a_recording(tmp_path, capfd, method):
    out, rrd = tmp_path / "out", tmp_path / "run.rrd"
    code, stdout, err = run(
        [EXAMPLE, "--out", out, "--rrd", rrd, "--particles", 2, "--bf16", "--method", method], capfd
    )
    assert code == 0, err
    summary = json.loads((out / "run.json").read_text())
    observations = summary["observations"]
    assert len(observations) == 6  # vision + 5 measurements (3 motions: free, contact, free, contact, free)
    assert [o["update"]["contact"] for o in observations[1:]] == [False, True, False, True, False]
    assert len(summary["timings_s"]["updates"]) == 5
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["method", "observation", "particle", "accepted", "chamfer_m"]
    assert len(rows) == 2 * 6 and {r["method"] for r in rows} == {method}
    vision = [float(r["chamfer_m"]) for r in rows if r["observation"] == "0"]
    assert all(0.0 < c < 0.2 for c in vision)  # metres: a completion of a 7.7 cm deep box
    with np.load(out / "observation_0" / "obj_1.npz") as shape:
        assert shape["mean_occupancy"].shape == (64, 64, 64) and shape["T_world_grid"].shape == (4, 4)
    assert (out / "observation_0" / "obj_1.ply").stat().st_size > 1000
    assert "observation 0 (vision only): 2 accepted, mean Chamfer" in stdout
    assert_recording_holds(
        rrd,
        {
            "/world/camera": ["Pinhole"],
            "/world/objects/obj_1/grid/particles/before/p_0": ["Points3D"],
            "/world/objects/obj_1/grid/particles/after/p_1": ["Points3D"],
            "/world/objects/obj_1/grid/swept_free": ["Points3D"],
            "/world/objects/obj_1/grid/chs_0": ["Boxes3D"],
            "/world/objects/obj_1/grid/mean_occupancy": ["Points3D"],
            "/world/objects/obj_1/mean_surface": ["Mesh3D"],
            "/world/robot/iiwa_link_7": ["Transform3D"],
        },
    )


@pytest.mark.slow
def test_the_same_seed_gives_the_same_metrics(tmp_path, capfd):
    for name in ("a", "b"):
        code, _, err = run([EXAMPLE, "--out", tmp_path / name, "--seed", 4, *FAST], capfd)
        assert code == 0, err
    assert filecmp.cmp(tmp_path / "a" / "metrics.csv", tmp_path / "b" / "metrics.csv", shallow=False)


def test_a_log_without_robot_measurements_gives_the_vision_only_result(tmp_path, capfd):
    log = tmp_path / "log"
    shutil.copytree(EXAMPLE, log)
    (log / "joints.csv").unlink()
    meta = json.loads((log / "meta.json").read_text())
    del meta["robot"]
    (log / "meta.json").write_text(json.dumps(meta))
    code, _, err = run([log, "--out", tmp_path / "out", "--method", "rejection", *FAST], capfd)
    assert code == 0, err
    summary = json.loads((tmp_path / "out" / "run.json").read_text())
    assert len(summary["observations"]) == 1 and any(n.startswith("vision only") for n in summary["notes"])


def tiny_prior(tmp_path) -> Path:
    """An untrained PSSNet checkpoint whose 16³ grid of 7 mm (11 cm) cannot hold the example box."""
    config = PSSNetConfig(resolution=16, channels=(4, 4), latent_dim=32, dense=64, flow_couplings=2, flow_hidden=(16,))
    return save_checkpoint(PSSNet(config), tmp_path / "tiny.safetensors")


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--method", "bogus"], "unknown method 'bogus'; valid: clasp, direct_edit, rejection"),
        (["--device", "cuda"], "--device cuda: no CUDA device is available here"),
        (["--particles", 0], "--particles must be at least 1"),
        (["--checkpoint", "{tiny}"], "object 1: its visible points reach outside the grid along"),
        (["--prior", "nope"], "unknown shape prior 'nope'"),
    ],
)
def test_bad_input_gives_one_line_error_and_leaves_out_untouched(tmp_path, capfd, args, expected):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("earlier results")
    (out / OUTPUT_MARKER).write_text("a previous output\n")
    args = [str(tiny_prior(tmp_path)) if a == "{tiny}" else a for a in args]
    code, _, err = run([EXAMPLE, "--out", out, *args, "-q"], capfd)
    assert code == 2 and len(err.strip().splitlines()) == 1 and expected in err, err
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []
    assert (out / "keep.txt").read_text() == "earlier results" and len(list(out.iterdir())) == 2


def test_a_privileged_baseline_needs_ground_truth(tmp_path, capfd):
    log = tmp_path / "log"
    shutil.copytree(EXAMPLE, log)
    shutil.rmtree(log / "groundtruth")
    code, _, err = run([log, "--out", tmp_path / "out", "--method", "direct_edit", *FAST], capfd)
    assert code == 2 and "direct_edit" in err and "ground truth" in err, err
