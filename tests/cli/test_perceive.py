"""`clasp perceive` end to end: outputs, the rerun recording, and one-line errors for bad logs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import logfixtures
import numpy as np
import pytest
from clitools import assert_recording_holds, run_cli

from clasp_perception.io.atomic import OUTPUT_MARKER

REPO = Path(__file__).resolve().parents[2]
EXAMPLE_LOG = REPO / "examples" / "multi_object_log"
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def example_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("perceive") / "out"
    rrd = out.parent / "run.rrd"
    proc = subprocess.run(
        [BIN / "clasp", "perceive", EXAMPLE_LOG, "--out", out, "--rrd", rrd, "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return out, rrd


def test_writes_one_object_file_per_object(example_run):
    out, _ = example_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 1 and summary["config"]["grid"]["resolution"] == 64
    assert [o["id"] for o in summary["objects"]] == [1, 2]
    for obj in summary["objects"]:
        with np.load(out / obj["file"]) as data:
            assert data["known_occupied"].shape == data["known_free"].shape == (64, 64, 64)
            assert data["known_occupied"].dtype == data["known_free"].dtype == np.bool_
            assert not np.any(data["known_occupied"] & data["known_free"])
            assert data["T_world_grid"].dtype == np.float64 and data["T_world_grid"].shape == (4, 4)
            assert float(data["voxel_size"]) == pytest.approx(0.007)
            assert data["points_world"].shape[1] == 3
            assert int(data["known_occupied"].sum()) == obj["known_occupied_voxels"] > 100
    assert not list(out.parent.glob(".out.tmp-*"))


def test_recording_verifies_and_holds_the_entity_paths(example_run):
    _, rrd = example_run
    expected = {
        "/world/camera": ["Transform3D", "Pinhole"],
        "/world/camera/rgb": ["Image"],
        "/world/camera/depth": ["DepthImage"],
        "/world/camera/segmentation": ["SegmentationImage", "AnnotationContext"],
        "/world/objects/obj_1/points": ["Points3D"],
        "/world/objects/obj_2/grid": ["Transform3D"],
        "/world/objects/obj_1/grid/known_occupied": ["Boxes3D"],
        "/world/objects/obj_2/grid/known_free": ["Points3D"],
    }
    assert_recording_holds(rrd, expected)


def test_help_defaults_match_the_grid_config():
    from clasp_perception.cli import perceive
    from clasp_perception.perception.voxelize import GridConfig

    assert (perceive.DEFAULT_RESOLUTION, perceive.DEFAULT_VOXEL_SIZE, perceive.DEFAULT_BEHIND) == (
        GridConfig.resolution,
        GridConfig.voxel_size,
        GridConfig.behind,
    )


def test_resolution_and_voxel_size_options(tmp_path, capfd):
    log = logfixtures.write_valid_log(tmp_path / "log")
    code, _, err = run_cli(
        ["perceive", log, "--out", tmp_path / "out", "--resolution", 16, "--voxel-size", 0.01, "-q"], capfd
    )
    assert code == 0, err
    with np.load(tmp_path / "out" / "objects" / "obj_1.npz") as data:
        assert data["known_free"].shape == (16, 16, 16) and float(data["voxel_size"]) == 0.01


@pytest.mark.parametrize(
    "case_id, mutate, expected", logfixtures.BAD_LOG_CASES, ids=[c[0] for c in logfixtures.BAD_LOG_CASES]
)
def test_bad_log_gives_one_line_error_and_keeps_the_output(tmp_path, capfd, case_id, mutate, expected):
    log = logfixtures.write_valid_log(tmp_path / "log")
    mutate(log)
    out = tmp_path / "out"
    (out / "objects").mkdir(parents=True)
    (out / "objects" / "earlier.npz").write_bytes(b"kept")
    (out / OUTPUT_MARKER).write_text("a previous output\n")  # so a successful run may replace it
    code, _, err = run_cli(["perceive", log, "--out", out, "-q"], capfd)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert expected in lines[0]
    assert "Traceback" not in err
    assert sorted(p.name for p in out.rglob("*")) == [OUTPUT_MARKER, "earlier.npz", "objects"]
    assert (out / "objects" / "earlier.npz").read_bytes() == b"kept"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []


@pytest.mark.parametrize("segmenter", ["table_clusters", "masks"])
def test_scene_without_objects_is_refused(tmp_path, capfd, segmenter):
    from clasp_perception.io import LogWriter
    from clasp_perception.simulation.tabletop import (
        DEFAULT_CAMERA,
        TabletopScene,
        box_and_cylinder_scene,
        head_camera_pose,
    )

    empty = TabletopScene(objects=[], table=box_and_cylinder_scene().table, table_height=0.0)
    with LogWriter(tmp_path / "log", DEFAULT_CAMERA, head_camera_pose()) as writer:
        writer.add_frame(empty.render(DEFAULT_CAMERA, head_camera_pose()))
    code, _, err = run_cli(
        ["perceive", tmp_path / "log", "--out", tmp_path / "out", "--segmenter", segmenter, "-q"], capfd
    )
    assert code == 2 and "no objects found" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_subprocess_error_has_no_traceback(tmp_path):
    proc = subprocess.run(
        [BIN / "clasp", "perceive", tmp_path / "missing", "--out", tmp_path / "out"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"error: {tmp_path / 'missing'}: no such log folder"


def test_plugins_list_shows_the_builtin_segmenters_and_commands(capfd):
    code, out, _ = run_cli(["plugins", "list"], capfd)
    assert code == 0
    for name in ["masks", "table_clusters", "perceive", "calibrate", "shape priors"]:
        assert name in out
    assert "failed to load" not in out


def test_clasp_api_example_runs():
    proc = subprocess.run(
        [sys.executable, REPO / "examples" / "clasp_api.py", "--particles", "2", "--method", "rejection"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "vision only: 2 particles mean Chamfer" in proc.stdout and "measurement 4 (free motion)" in proc.stdout


def test_python_api_example_runs(tmp_path):
    proc = subprocess.run(
        [sys.executable, REPO / "examples" / "perceive_api.py", "--rrd", tmp_path / "api.rrd"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "obj_1:" in proc.stdout and "obj_2:" in proc.stdout
    assert (tmp_path / "api.rrd").stat().st_size > 10_000


@pytest.mark.parametrize("scene", ["multi_object", "shallow_box"])
def test_example_logs_are_reproduced_by_their_commands(tmp_path, scene):
    """Each bundled log is what examples/README.md says made it: byte for byte, but for the last
    bits of floating point that differ between CPUs (the logs were made on an Intel machine; an
    AMD one plans joints that differ by 1e-14 rad and rounds one depth pixel of 307,200 the other
    way). So joints.csv is compared as numbers and the depth images pixel by pixel."""
    import filecmp

    import cv2
    import numpy as np

    example = REPO / "examples" / f"{scene}_log"
    proc = subprocess.run(
        [BIN / "clasp", "simulate", scene, "--seed", "0", "--out", tmp_path / "log", "-q"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    files = sorted(p.relative_to(example) for p in example.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "log") for p in (tmp_path / "log").rglob("*") if p.is_file())
    made = tmp_path / "log"
    for f in files:
        if f.name == "joints.csv":
            assert (example / f).read_text().splitlines()[0] == (made / f).read_text().splitlines()[0]
            expected, got = (np.loadtxt(folder / f, delimiter=",", skiprows=1) for folder in (example, made))
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9, err_msg=str(f))
        elif f.parts[0] == "depth":
            expected, got = (
                cv2.imread(str(folder / f), cv2.IMREAD_UNCHANGED).astype(int) for folder in (example, made)
            )
            differ = np.abs(got - expected)
            assert differ.max() <= 1 and (differ > 0).mean() <= 1e-4, f
        else:
            assert filecmp.cmp(example / f, made / f, shallow=False), f


def test_tum_folder_is_perceived_with_table_clustering(tmp_path, capfd):
    """A TUM RGB-D folder (depth scale 5000, poses from groundtruth.txt) goes through the same CLI."""
    import cv2

    from clasp_perception.simulation.tabletop import DEFAULT_CAMERA, box_and_cylinder_scene, head_camera_pose
    from clasp_perception.types import tum_from_transform

    tum = tmp_path / "tum"
    (tum / "rgb").mkdir(parents=True)
    (tum / "depth").mkdir()
    pose = head_camera_pose()
    frame = box_and_cylinder_scene().render(DEFAULT_CAMERA, pose)  # TUM's default camera model
    cv2.imwrite(str(tum / "rgb" / "1.000000.png"), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tum / "depth" / "1.001000.png"), np.round(frame.depth * 5000).astype(np.uint16))
    (tum / "rgb.txt").write_text("# timestamp filename\n1.000000 rgb/1.000000.png\n")
    (tum / "depth.txt").write_text("# timestamp filename\n1.001000 depth/1.001000.png\n")
    (tum / "groundtruth.txt").write_text("1.0005 " + " ".join(f"{v:.9f}" for v in tum_from_transform(pose)) + "\n")
    code, _, err = run_cli(["perceive", tum, "--out", tmp_path / "out", "-q"], capfd)
    assert code == 0, err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["segmenter"] == "table_clusters" and len(summary["objects"]) == 2
