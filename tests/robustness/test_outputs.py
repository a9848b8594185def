"""Outputs never touch inputs: --out and --rrd that are, contain or lie inside an input are refused
before any work; an existing folder is replaced only when it is a previous clasp output or with
--force; recordings are written under a temporary name and appear only when complete."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from clitools import run_cli
from harness import assert_refused, snapshot
from logfixtures import write_valid_log

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import OUTPUT_MARKER, atomic_directory, check_output

REPO = Path(__file__).resolve().parents[2]
CHECKPOINT = REPO / "plugins" / "weights" / "pssnet_aab.safetensors"


@pytest.fixture
def log(tmp_path) -> Path:
    return write_valid_log(tmp_path / "data" / "log")


def _perceive(log: Path, out: Path, *extra) -> list:
    return ["perceive", log, "--out", out, "-q", *extra]


def _run(log: Path, out: Path, *extra) -> list:
    return ["run", log, "--checkpoint", "pssnet_aab", "--particles", "2", "--out", out, "-q", *extra]


# --- an output never destroys an input ---------------------------------------------------------------


@pytest.mark.parametrize(
    "where, words",
    [
        (lambda log: log, "is the input"),
        (lambda log: log.parent, "contains the input"),
        (lambda log: log.parent.parent, "contains the input"),
        (lambda log: log / "objects", "lies inside the input"),
    ],
    ids=["log-itself", "parent-of-log", "grandparent-of-log", "inside-log"],
)
@pytest.mark.parametrize("command", [_perceive, _run], ids=["perceive", "run"])
def test_out_touching_the_log_is_refused(log, capfd, where, words, command):
    out = where(log)
    assert_refused(command(log, out), capfd, inputs=[log], mentions=["--out", words])


def test_out_through_a_symlink_to_the_log_is_refused(log, tmp_path, capfd):
    link = tmp_path / "link"
    link.symlink_to(log, target_is_directory=True)
    assert_refused(_perceive(log, link), capfd, inputs=[log, link], mentions=["--out", "is the input"])


def test_out_holding_the_checkpoint_is_refused(log, tmp_path, capfd):
    weights = tmp_path / "weights"
    weights.mkdir()
    for suffix in (".safetensors", ".json"):
        shutil.copy(CHECKPOINT.with_suffix(suffix), weights / f"box{suffix}")
    args = ["run", log, "--checkpoint", weights / "box.safetensors", "--particles", "2", "--out", weights, "-q"]
    assert_refused(args, capfd, inputs=[log, weights], mentions=["contains the input"])


def test_robot_sweep_out_inside_the_objects_folder_is_refused(log, tmp_path, capfd):
    perceived = tmp_path / "perceived"
    code, _, err = run_cli(_perceive(log, perceived), capfd)
    assert code == 0, err
    args = ["robot", "sweep", log, "--objects", perceived, "--out", perceived / "sweep", "-q"]
    assert_refused(args, capfd, inputs=[log, perceived], mentions=["lies inside the input"])


def test_an_unrelated_folder_is_kept_unless_forced(log, tmp_path, capfd):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_bytes(b"precious")
    assert_refused(_perceive(log, out), capfd, inputs=[log, out], mentions=["--force", OUTPUT_MARKER])

    code, _, err = run_cli(_perceive(log, out, "--force"), capfd)
    assert code == 0, err
    assert not (out / "holiday.jpg").exists() and (out / "summary.json").is_file()


def test_a_previous_output_or_an_empty_folder_is_replaced(log, tmp_path, capfd):
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run_cli(_perceive(log, empty), capfd)
    assert code == 0, err
    assert (empty / OUTPUT_MARKER).is_file() and (empty / "summary.json").is_file()
    (empty / "objects" / "stale.npz").write_bytes(b"old")
    code, _, err = run_cli(_perceive(log, empty), capfd)  # a previous output: no --force needed
    assert code == 0, err
    assert not (empty / "objects" / "stale.npz").exists()
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def test_out_dot_and_the_folders_above_it_are_refused(log, tmp_path, capfd, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    for out in (".", "..", str(work)):
        assert_refused(_perceive(log, out), capfd, inputs=[log], outputs=[work], mentions=["current folder"])
    assert sorted(os.listdir(work)) == []


def test_an_output_that_is_a_file_is_refused(log, tmp_path, capfd):
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    assert_refused(_perceive(log, notes), capfd, inputs=[log, notes], mentions=["not a folder"])
    args = ["eval", "--scenes", "shallow_box", "--methods", "clasp", "--seeds", "0", "--out", notes, "-q"]
    assert_refused(args, capfd, inputs=[notes], mentions=["--out", "not a folder"])


def test_eval_refuses_a_logs_file_and_a_foreign_out_folder(tmp_path, capfd):
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    base = ["eval", "--scenes", "shallow_box", "--methods", "clasp", "--seeds", "0", "-q"]
    assert_refused([*base, "--out", tmp_path / "eval", "--logs", notes], capfd, inputs=[notes], mentions=["--logs"])
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("chapter 1")
    assert_refused([*base, "--out", foreign], capfd, inputs=[foreign], mentions=[OUTPUT_MARKER])


# --- recordings --------------------------------------------------------------------------------------


def test_rrd_over_an_input_is_refused(log, tmp_path, capfd):
    for rrd, words in ((log / "frames.csv", ".rrd file"), (log / "log.rrd", "lies inside the input")):
        args = _perceive(log, tmp_path / "out", "--rrd", rrd)
        assert_refused(args, capfd, inputs=[log], outputs=[tmp_path / "out"], mentions=["--rrd", words])


def test_rrd_inside_out_is_refused(log, tmp_path, capfd):
    out = tmp_path / "out"
    args = _perceive(log, out, "--rrd", out / "rec.rrd")
    assert_refused(args, capfd, inputs=[log], outputs=[out], mentions=["--rrd lies inside --out"])


def test_a_failed_command_leaves_no_partial_recording(log, tmp_path, capfd):
    """Frame 1's depth breaks after frame 0 was recorded: the earlier recording stays as it was
    and no temporary file is left."""
    rrd = tmp_path / "rec.rrd"
    rrd.write_bytes(b"an earlier recording")
    (log / "depth" / "000001.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    assert_refused(
        _perceive(log, tmp_path / "out", "--rrd", rrd),
        capfd,
        inputs=[log, rrd],
        outputs=[tmp_path / "out"],
        mentions=["000001.png"],
    )
    assert rrd.read_bytes() == b"an earlier recording"


def test_a_recording_appears_whole_on_success(log, tmp_path, capfd):
    rrd = tmp_path / "rec.rrd"
    code, _, err = run_cli(_perceive(log, tmp_path / "out", "--rrd", rrd), capfd)
    assert code == 0, err
    assert rrd.stat().st_size > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "out", "rec.rrd"]


@pytest.mark.slow
def test_demo_recording_follows_out(tmp_path, capfd, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(["demo", "--out", tmp_path / "mine" / "demo", "--particles", "2", "-q"], capfd)
    assert code == 0, err
    assert (tmp_path / "mine" / "demo.rrd").is_file() and not (tmp_path / "out").exists()


# --- file outputs ------------------------------------------------------------------------------------


def test_complete_refuses_a_folder_or_its_input_as_out(log, tmp_path, capfd):
    perceived = tmp_path / "perceived"
    code, _, err = run_cli(_perceive(log, perceived), capfd)
    assert code == 0, err
    obj = perceived / "objects" / "obj_1.npz"
    base = ["complete", obj, "--prior", "pssnet", "--checkpoint", "pssnet_aab", "--samples", "2", "-q"]
    assert_refused([*base, "--out", tmp_path], capfd, inputs=[perceived], mentions=["is a folder"])
    assert_refused([*base, "--out", obj], capfd, inputs=[perceived], mentions=["is the input"])


def test_voxelize_and_calibrate_outputs_need_their_file_type(tmp_path, capfd):
    urdf = REPO / "tests" / "robot" / "data" / "three_link" / "urdf" / "three_link.urdf"
    args = ["robot", "voxelize", urdf, "--q", "0,0,0", "--out", tmp_path / "voxels.txt"]
    assert_refused(args, capfd, inputs=[urdf], mentions=[".npz file"])
    poses = tmp_path / "poses.csv"
    poses.write_text("image,tx,ty,tz,qx,qy,qz,qw\n")
    args = [
        "calibrate", "--images", tmp_path, "--robot-poses", poses, "--intrinsics", poses, "--out", poses,
        "--squares-x", "5", "--squares-y", "7", "--square-length", "0.04", "--marker-length", "0.03",
    ]  # fmt: skip
    assert_refused(args, capfd, inputs=[poses], mentions=[".json file"])


# --- numbers that would exhaust memory or overflow ---------------------------------------------------


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--particles", str(10**9)], "GiB"),
        (["--seed", str(2**70)], "--seed"),
        (["--seed", "-1"], "--seed"),
        (["--particles", "0"], "--particles"),
    ],
    ids=["particles-1e9", "seed-2**70", "seed-negative", "particles-0"],
)
def test_run_refuses_numbers_it_cannot_honour(log, tmp_path, capfd, extra, words):
    args = ["run", log, "--checkpoint", "pssnet_aab", "--out", tmp_path / "out", "-q", *extra]
    assert_refused(args, capfd, inputs=[log], outputs=[tmp_path / "out"], mentions=[words])


def test_complete_and_perceive_refuse_numbers_they_cannot_honour(log, tmp_path, capfd):
    perceived = tmp_path / "perceived"
    code, _, err = run_cli(_perceive(log, perceived), capfd)
    assert code == 0, err
    obj = perceived / "objects" / "obj_1.npz"
    base = ["complete", obj, "--prior", "pssnet", "--checkpoint", "pssnet_aab", "--out", tmp_path / "c.npz", "-q"]
    for extra, words in ((["--samples", str(10**9)], "GiB"), (["--seed", str(2**70)], "--seed")):
        assert_refused([*base, *extra], capfd, inputs=[perceived], outputs=[tmp_path / "c.npz"], mentions=[words])
    args = _perceive(log, tmp_path / "big", "--resolution", "100000")
    assert_refused(args, capfd, inputs=[log], outputs=[tmp_path / "big"], mentions=["--resolution", "GiB"])


@pytest.mark.parametrize(
    "extra, words",
    [(["--seed", "-1"], "--seed"), (["--noise-sigma", "-0.02"], "--noise-sigma"), (["--motions", "0"], "--motions")],
    ids=["seed-negative", "noise-negative", "motions-0"],
)
def test_simulate_refuses_bad_numbers(tmp_path, capfd, extra, words):
    out = tmp_path / "log"
    assert_refused(["simulate", "shallow_box", "--out", out, "-q", *extra], capfd, outputs=[out], mentions=[words])


# --- the library's own guarantee ---------------------------------------------------------------------


def test_atomic_directory_keeps_the_previous_output_when_writing_fails(tmp_path):
    out = tmp_path / "out"
    with atomic_directory(out) as tmp:
        (tmp / "a.txt").write_text("first")
    before = snapshot([tmp_path])
    with pytest.raises(RuntimeError), atomic_directory(out) as tmp:
        (tmp / "a.txt").write_text("second, half")
        raise RuntimeError("interrupted")
    assert snapshot([tmp_path]) == before


def test_check_output_names_an_unusable_path():
    with pytest.raises(ClaspError, match="not a usable path"):
        check_output("bad\0name", folder=True)


def test_train_refuses_an_out_over_its_inputs_or_a_foreign_folder(tmp_path, capfd):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "cup.obj").write_text("v 0 0 0\n")
    base = ["train", "pssnet", "--steps", "1", "--quiet"]
    args = [*base, "--dataset", "meshes", "--mesh-folder", meshes, "--out", meshes / "run"]
    assert_refused(args, capfd, inputs=[meshes], mentions=["lies inside the input"])
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert_refused([*base, "--out", foreign], capfd, inputs=[foreign], mentions=["--force"])
    assert_refused(
        [*base, "--seed", "-1", "--out", tmp_path / "run"], capfd, outputs=[tmp_path / "run"], mentions=["--seed"]
    )
