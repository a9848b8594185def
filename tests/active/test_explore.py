"""The closed loop on a real simulated scene (shallow_box, few particles): safety of every
executed sample against the belief's known-occupied voxels when the probe was chosen, a probe that
touches nothing counts as a measurement, the executed log replays to the same metrics, the CLI."""

import csv
import filecmp
import json

import numpy as np
import pytest
from clitools import assert_recording_holds, run_cli

from clasp_perception.active.explore import ExploreSettings, explore
from clasp_perception.active.types import ProposalConfig
from clasp_perception.clasp.run import run_log
from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings

FAST = dict(particles=4, probes=2)


@pytest.fixture(scope="module")
def ig_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("explore") / "ig"
    return out, explore("shallow_box", out, ExploreSettings(policy="ig", **FAST))


@pytest.fixture(scope="module")
def free_run(tmp_path_factory):
    """One goal probe 15 cm behind the box: the arm reaches it without touching anything."""
    out = tmp_path_factory.mktemp("explore") / "goal"
    settings = ExploreSettings(policy="goal", particles=4, probes=1, proposal=ProposalConfig(behind=0.15))
    return out, explore("shallow_box", out, settings)


def test_no_executed_sample_meets_a_voxel_known_occupied_when_its_probe_was_chosen(ig_run, free_run):
    for _, result in (ig_run, free_run):
        objects = result.estimator.scene.objects
        model = RobotModel.load("iiwa14")
        for r in result.rounds:
            assert len(r.motion.q) > len(r.chosen.q) // 2 or r.motion.contact_time is not None
            # the executed samples are the chosen path's (up to the stop) and their retrace
            chosen = {tuple(q) for q in r.chosen.q}
            assert all(tuple(q) in chosen for q in r.motion.q)
            for o, known in zip(objects, r.known_occupied):
                assert known.any()
                voxelizer = RobotVoxelizer(model, RobotVoxelSettings(voxel_size=o.voxel_size))
                robot = voxelizer.occupancy(r.motion.q, tuple(known.shape), o.T_world_grid)  # every sample
                assert not (robot & known).any()


def test_a_probe_that_touches_nothing_carves_free_space_and_is_a_measurement(free_run):
    out, result = free_run
    (round_,) = result.rounds
    assert round_.motion.contact_time is None and not round_.motion.contact.any()
    assert round_.measurements == [0]
    summary = json.loads((out / "run.json").read_text())
    assert summary["explore"]["rounds"][0]["contact"] is False
    observations = summary["observations"]
    assert len(observations) == 2 and observations[1]["update"]["contact"] is False
    assert result.estimator.scene.measurements == 1
    assert all(o.swept_free.any() for o in result.estimator.scene.objects)


def test_goal_ig_takes_goals_probe_then_igs_once_it_arrived(free_run, tmp_path):
    """The paper's whole A.2 in the loop: from home, goal's probe (the same as the goal run's, which
    reaches its goal touching nothing); from the goal, ig's."""
    settings = ExploreSettings(policy="goal_ig", particles=4, probes=2, proposal=ProposalConfig(behind=0.15))
    result = explore("shallow_box", tmp_path / "goal_ig", settings)
    rounds = result.summary["explore"]["rounds"]
    assert [r["ranked_by"] for r in rounds] == ["goal", "ig"] and not rounds[0]["contact"]
    assert np.array_equal(result.rounds[0].chosen.q, free_run[1].rounds[0].chosen.q)
    assert {r["policy"] for r in rounds} == {"goal_ig"}


def test_the_executed_log_replays_to_the_same_metrics(ig_run, tmp_path):
    out, result = ig_run
    assert [r["policy"] for r in result.summary["explore"]["rounds"]] == ["ig", "ig"]
    settings = ExploreSettings(policy="ig", **FAST).run_settings()
    replay = run_log(out / "log", settings, tmp_path / "replay").summary
    assert filecmp.cmp(out / "metrics.csv", tmp_path / "replay" / "metrics.csv", shallow=False)
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * len(replay["observations"]) and len(replay["observations"]) >= 3
    contacts = [o["update"]["contact"] for o in replay["observations"][1:]]
    assert contacts == [o["update"]["contact"] for o in result.summary["observations"][1:]]
    assert sum(r.motion.contact_time is not None for r in result.rounds) == sum(contacts)


@pytest.mark.slow
def test_a_loop_with_localized_aimed_and_weighted_contacts_replays_with_the_same_settings(tmp_path):
    """The torque-aimed contact term and clasp_weighted's resampling by the torques replay alike."""
    settings = ExploreSettings(policy="ig", torque_tolerance=0.1, aim=0.01, method="clasp_weighted", **FAST)
    result = explore("shallow_box", tmp_path / "loop", settings)
    assert result.summary["settings"]["torque_tolerance"] == 0.1 and result.summary["settings"]["aim"] == 0.01
    assert result.estimator.method.config.aim == 0.01 and result.estimator.method.name == "clasp_weighted"
    assert any(r.motion.contact_time is not None for r in result.rounds)
    assert any(o["update"]["contact"] and o["update"]["resampled"] for o in result.summary["observations"][1:])
    run_log(tmp_path / "loop" / "log", settings.run_settings(), tmp_path / "replay")
    assert filecmp.cmp(tmp_path / "loop" / "metrics.csv", tmp_path / "replay" / "metrics.csv", shallow=False)


def test_explore_is_deterministic_for_a_seed(free_run, tmp_path):
    out, result = free_run
    again = explore(
        "shallow_box",
        tmp_path / "again",
        ExploreSettings(policy="goal", particles=4, probes=1, proposal=ProposalConfig(behind=0.15)),
    )
    assert np.array_equal(again.rounds[0].motion.q, result.rounds[0].motion.q)
    assert filecmp.cmp(out / "log" / "joints.csv", tmp_path / "again" / "log" / "joints.csv", shallow=False)


@pytest.mark.slow
def test_the_cli_writes_the_log_metrics_and_a_recording_of_the_candidates(tmp_path, capfd):
    out, rrd = tmp_path / "out", tmp_path / "explore.rrd"
    args = ["explore", "shallow_box", "--policy", "ig", "--probes", 1, "--particles", 3, "--out", out, "--rrd", rrd]
    code, stdout, err = run_cli(args, capfd)
    assert code == 0, err
    assert "probe 0:" in stdout and (out / "log" / "joints.csv").is_file() and (out / "metrics.csv").is_file()
    probes = {"/world/probes/candidates": ["LineStrips3D"], "/world/probes/chosen": ["LineStrips3D"]}
    assert_recording_holds(rrd, probes)


@pytest.mark.parametrize(
    "args, message",
    [
        (["nope"], "unknown scene 'nope'"),
        (["shallow_box", "--probes", 0], "--probes must be at least 1"),
        (["shallow_box", "--policy", "best"], "--policy must be one of ig, goal, goal_ig, random"),
        (["shallow_box", "--particles", 0], "--particles must be at least 1"),
        (["shallow_box", "--method", "magic"], "--method must be one of clasp,"),
        (["mesh"], "scene 'mesh' needs a mesh file"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capfd, args, message):
    code, _, err = run_cli(["explore", *args, "--out", tmp_path / "out", "-q"], capfd)
    assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_policy_left_without_a_safe_probe_stops_the_loop_and_keeps_what_it_did(tmp_path, monkeypatch):
    """From the second round on every candidate is unsafe: the run writes its one probe, a note
    and explore.stopped_after = 1, and the experiment's reader carries its belief to K probes."""
    from clasp_perception.active import explore as explore_module
    from clasp_perception.active.policies import NoSafeProbe
    from clasp_perception.active.report import read_run

    real, calls = explore_module.propose_probes, []

    def only_once(*args, **kwargs):
        calls.append(1)
        if len(calls) > 1:
            raise NoSafeProbe("no safe probe from here")
        return real(*args, **kwargs)

    monkeypatch.setattr(explore_module, "propose_probes", only_once)
    out = tmp_path / "stopped"
    settings = ExploreSettings(policy="goal", particles=4, probes=3, proposal=ProposalConfig(behind=0.15))
    result = explore("shallow_box", out, settings)
    assert len(result.rounds) == 1 and len(calls) == 2
    summary = json.loads((out / "run.json").read_text())
    assert summary["explore"]["stopped_after"] == 1 and len(summary["explore"]["rounds"]) == 1
    assert any(
        "round 2: no safe probe from here; the exploration stopped after 1 probe(s)" in n for n in summary["notes"]
    )
    curve = read_run(out, 3)
    assert curve.stopped_after == 1 and len(curve.mean_cm) == 4
    assert curve.mean_cm[1] == curve.mean_cm[2] == curve.mean_cm[3] and curve.observations[1:] == [1, 1, 1]


@pytest.mark.slow
def test_goal_does_not_push_into_the_same_contact_again(tmp_path):
    """The goal planner in the loop: the first probe runs the joint line into the box (the
    particles are no obstacles), and the second, from where the first started, keeps stop_radius
    away from the configuration that contact stopped the robot at."""
    settings = ExploreSettings(policy="goal", particles=4, probes=2)
    result = explore("shallow_box", tmp_path / "goal", settings)
    first, second = result.rounds
    assert first.motion.contact_time is not None
    (record,) = [c for c in result.estimator.scene.contacts if c.measurement in first.measurements]
    assert np.abs(second.chosen.q - record.q).max(axis=1).min() >= settings.proposal.stop_radius
