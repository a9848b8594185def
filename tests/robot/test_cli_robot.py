"""`clasp robot inspect` and `clasp robot fk`: outputs, and one-line errors (exit 2) for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from clitools import run_cli

DATA = Path(__file__).resolve().parent / "data"
THREE_LINK = DATA / "three_link" / "urdf" / "three_link.urdf"
BIN = Path(sys.executable).parent
ZEROS = "0,0,0,0,0,0,0"


def test_fk_json_straight_up_arm():
    """Through the installed `clasp` script: the straight-up iiwa14 has its flange 1.306 m up."""
    proc = subprocess.run(
        [BIN / "clasp", "robot", "fk", "iiwa14", "--q", ZEROS, "--json"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    poses = json.loads(proc.stdout)  # nothing but the JSON on stdout
    flange = np.array(poses["iiwa_flange"])
    assert flange.shape == (4, 4)
    expected = 0.1575 + 0.2025 + 0.2045 + 0.2155 + 0.1845 + 0.2155 + 0.081 + 0.045
    assert np.allclose(flange[:3, 3], [0.0, 0.0, expected], atol=1e-12) and expected == pytest.approx(1.306)
    assert np.allclose(flange[:3, :3], np.eye(3), atol=1e-12)
    assert set(poses) >= {"iiwa_link_0", "iiwa_link_7", "gripper_tip"}


def test_fk_text_and_negative_values(capfd):
    code, out, err = run_cli(["robot", "fk", THREE_LINK, "--q", "-0.3, 0.5, -0.01"], capfd)
    assert code == 0, err
    assert "T_world_tip =" in out and "T_world_base =" in out


def test_inspect_lists_joints_links_and_shapes(capfd):
    code, out, err = run_cli(["robot", "inspect", THREE_LINK], capfd)
    assert code == 0, err
    for text in ("three_link", "j2", "prismatic", "link_1.obj", "link_2.stl", "scale 1 2 1", "box size 0.04"):
        assert text in out, text
    code, out, _ = run_cli(["robot", "inspect", "iiwa14"], capfd)
    assert code == 0 and "iiwa_joint_7" in out and "175.0°" in out and "gripper_tip" in out


def _broken_mesh_urdf(tmp_path: Path) -> Path:
    urdf = tmp_path / "lost_mesh.urdf"
    link_1 = DATA / "three_link" / "meshes" / "link_1.obj"  # absolute here, so that only link 2 fails
    text = THREE_LINK.read_text().replace("package://three_link/meshes/link_1.obj", str(link_1))
    text = text.replace("../meshes/link_2.stl", "../meshes/missing_part.stl")
    urdf.write_text(text)
    return urdf


@pytest.mark.parametrize(
    "case",
    ["missing", "malformed", "mesh_missing", "unknown_robot", "wrong_count", "nan", "not_a_number"],
)
def test_bad_input_one_line_exit_2(case, tmp_path, capfd):
    if case == "missing":
        args, names = ["fk", tmp_path / "nope.urdf", "--q", "0"], ["nope.urdf", "not found"]
    elif case == "malformed":
        bad = tmp_path / "broken.urdf"
        bad.write_text("<robot name='x'><link name='a'></robot>")
        args, names = ["inspect", bad], ["broken.urdf:1:", "XML"]
    elif case == "mesh_missing":
        urdf = _broken_mesh_urdf(tmp_path)
        args, names = ["inspect", urdf], ["lost_mesh.urdf", "missing_part.stl", "link_2"]
    elif case == "unknown_robot":
        args, names = ["fk", "ur5", "--q", "0"], ["ur5", "shipped: iiwa14"]
    elif case == "wrong_count":
        args, names = ["fk", "iiwa14", "--q", "0,0,0"], ["--q has 3 values", "7 joints", "iiwa_joint_1"]
    elif case == "nan":
        args, names = ["fk", "iiwa14", "--q", "0,0,nan,0,0,0,0"], ["--q value 3", "nan"]
    else:
        args, names = ["fk", "iiwa14", "--q", "0,0,zero,0,0,0,0"], ["--q value 3 'zero' is not a number"]
    code, out, err = run_cli(["robot", *args], capfd)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for name in names:
        assert name in lines[0], (name, lines[0])
