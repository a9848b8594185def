"""Contacts localized by joint torques (robot.chs, beyond the paper) on a simulated log: at every
contact the cut CHS lies inside the paper's, is a fraction of it, and still holds true voxels of
the box touched (the simulator's torques are J_c^T f at the true contact, with noise)."""

from __future__ import annotations

import pytest

from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.scene import Scene
from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import perceive_log
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot.sweep import load_log_robot
from clasp_perception.simulation.simulator import SimulationConfig, simulate


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    out = tmp_path_factory.mktemp("shallow_box") / "log"
    simulate("shallow_box", out, SimulationConfig(seed=1))
    return out


def contact_sets(log, torque_tolerance):
    """Per contact the box's CHS (R, R, R) bool and its true voxels, with the given tolerance."""
    reader = open_log(log)
    observations, _ = perceive_log(reader, None)
    model, measurements = load_log_robot(reader)
    prior = load_prior("pssnet", "pssnet_aab")
    scene = Scene(observations, prior, GroundTruth.from_log(reader), model, torque_tolerance=torque_tolerance)
    (box,) = scene.objects
    for m in measurements:
        scene.add_measurement(m)
    return box.chs, box.groundtruth


def test_localized_chs_is_a_fraction_of_the_papers_and_keeps_true_voxels(log):
    paper, truth = contact_sets(log, None)
    cut, _ = contact_sets(log, 0.1)
    assert len(paper) == len(cut) >= 2
    for full, part in zip(paper, cut, strict=True):
        assert not (part & ~full).any()
        assert int(part.sum()) <= 0.5 * int(full.sum())
        assert (part & truth).any()
