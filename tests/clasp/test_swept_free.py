"""The robot's swept free space agrees with the occupancy rule of the true shapes: a simulated
log's contacts never mark a true voxel free (robot.sweep.NEAR_CONTACT_EROSION), while away from
the contacts the geometry itself sweeps, so almost all of its free space is kept."""

from __future__ import annotations

import pytest

from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.scene import Scene
from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import perceive_log
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot import sweep
from clasp_perception.robot.sweep import load_log_robot
from clasp_perception.robot.voxelize import CENTRE_MARGIN
from clasp_perception.simulation.simulator import SimulationConfig, simulate


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    out = tmp_path_factory.mktemp("shallow_box") / "log"
    simulate("shallow_box", out, SimulationConfig(seed=1))
    return out


def swept_against_truth(log) -> list[tuple[int, int]]:
    """Per measurement (true voxels in the swept free space, swept voxels) of the log's box."""
    reader = open_log(log)
    observations, _ = perceive_log(reader, None)
    model, measurements = load_log_robot(reader)
    scene = Scene(observations, load_prior("pssnet", "pssnet_aab"), GroundTruth.from_log(reader), model)
    (box,) = scene.objects
    counts = []
    for m in measurements:
        scene.add_measurement(m)
        counts.append((int((box.swept_free & box.groundtruth).sum()), int(box.swept_free.sum())))
    return counts


def test_contacts_sweep_no_true_voxel_and_free_motions_keep_their_free_space(log, monkeypatch):
    near_contact = swept_against_truth(log)
    monkeypatch.setattr(sweep, "NEAR_CONTACT_EROSION", CENTRE_MARGIN)  # the geometry itself everywhere
    geometry = swept_against_truth(log)
    assert [true for true, _ in near_contact] == [0] * len(near_contact)
    assert geometry[-1][0] > 0  # what the rule is for: the geometry itself sweeps true voxels at contact
    for (_, kept), (_, swept) in zip(near_contact, geometry, strict=True):
        assert 0.9 * swept <= kept <= swept
