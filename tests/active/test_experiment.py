"""`clasp explore-eval`: the report of CD against probes on synthetic run folders with hand-computed
numbers, resuming and failures with a fake job runner, bad input, and one tiny real experiment."""

import csv
import json

import pytest
from clitools import run_cli
from explorefakes import fake_explore, spread_run, write_run

from clasp_perception.active import report
from clasp_perception.active.experiment import Experiment, ExperimentSettings, run_experiment
from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import write_json

BOXES = {"shallow_box": "pssnet_aab", "deep_box": "pssnet_aab"}

# per (scene, policy): the CD (cm) of seeds 0 and 1 at probes 0, 1, 2; "failed": a failed job
CURVES = {
    ("shallow_box", "goal"): [[2.0, 1.6, 1.2], [2.0, 1.6, 1.0]],
    ("shallow_box", "ig"): [[2.0, 1.0, 0.6], [2.0, 1.4, 0.8]],
    ("shallow_box", "random"): [[2.0, 1.8, 1.4], [2.0, 1.8, None]],
    ("deep_box", "goal"): [[1.0, 0.9, 0.8], "failed"],
    ("deep_box", "ig"): [[1.0, 0.95, 0.9], [1.0, 0.7, 0.6]],
    ("deep_box", "random"): [[1.0, 0.85, 0.7], [1.0, 0.85, 0.5]],
}


def settings(**kwargs) -> ExperimentSettings:
    values = dict(scenes=list(BOXES), policies=["ig", "goal", "random"], seeds=[0, 1], probes=2, particles=3)
    return ExperimentSettings(**{**values, "checkpoints": BOXES, **kwargs})


@pytest.fixture
def synthetic(tmp_path):
    """An experiment folder of hand-made runs (CURVES); shallow_box ig seed 1 completes two
    measurements in its first probe, so its probe 1 is observation 2."""
    return synthetic_folder(tmp_path, settings(), CURVES)


def synthetic_folder(tmp_path, s: ExperimentSettings, curves: dict):
    for job in s.jobs():
        curve = curves[job.scene, job.method][job.seed]
        folder = tmp_path / "runs" / job.name
        explore = json.loads(json.dumps(s.explore_settings(job).to_dict()))
        if curve == "failed":
            record = {"status": "failed", "error": "ClaspError: no safe probe", "seconds": 0.5}
            write_json(tmp_path / "jobs" / f"{job.name}.json", record)
        elif job.name == "shallow_box_1_ig":
            observations = [[1.9, 2.1, None], [5.0, None, None], [1.3, 1.5, None], [0.7, 0.9, None]]
            write_run(folder, explore, observations, [[0, 1], [2]], contacts=[True, False])
        else:
            spread_run(folder, explore, curve)
            write_json(tmp_path / "jobs" / f"{job.name}.json", {"status": "done", "seconds": 10.0 + job.seed})
    info = {"settings": s.to_dict(), "command": "clasp explore-eval ...", "workers": 1}
    write_json(tmp_path / "experiment.json", {**info, "started": "2025-01-01T00:00:00+00:00", "finished": None})
    return tmp_path


def test_probe_k_is_the_observation_after_the_measurements_its_round_completed():
    summary = {
        "observations": [{"observation": k, "measurement": None if k == 0 else k - 1} for k in range(4)],
        "explore": {"rounds": [{"measurements": []}, {"measurements": [0, 1]}, {"measurements": [2]}]},
    }
    assert report.probe_observations(summary) == [0, 0, 2, 3]


def test_the_checks_match_the_hand_computed_numbers(synthetic):
    data = report.load(synthetic)
    assert data.curves["shallow_box", "ig", 1].observations == [0, 2, 3]
    assert data.curves["shallow_box", "ig", 1].mean_cm == pytest.approx([2.0, 1.4, 0.8])
    assert data.errors == {("deep_box", "goal", 1): "ClaspError: no safe probe"}
    shallow = report.scene_checks(data, "shallow_box")
    assert shallow.goal_final_cm == pytest.approx(1.1)
    assert shallow.reach == {0: 1, 1: 2} and shallow.mean_reach == pytest.approx(1.5) and shallow.reaches
    assert shallow.finals_cm == pytest.approx({"ig": 0.7, "goal": 1.1, "random": 1.4})  # random: seed 0 only
    assert shallow.beats_random == {"ig": True, "goal": True}
    assert shallow.runs == {"ig": 2, "goal": 2, "random": 2}
    deep = report.scene_checks(data, "deep_box")
    assert deep.goal_final_cm == pytest.approx(0.8)  # its seed 1 failed
    assert deep.reach == {0: None, 1: 1} and deep.mean_reach == pytest.approx(2.0)  # (3 + 1) / 2: not < K
    assert deep.reaches is False and deep.beats_random == {"ig": False, "goal": False}
    assert deep.runs == {"ig": 2, "goal": 1, "random": 2}


def test_goal_ig_is_checked_against_random_beside_the_must_shows(tmp_path):
    """The paper's whole A.2 (goal_ig) gets its own verdict against random; the must-shows (ig and
    goal) stay as they are."""
    goal_ig = {("shallow_box", "goal_ig"): [[2.0, 1.2, 0.9], [2.0, 1.4, 1.1]]}
    goal_ig["deep_box", "goal_ig"] = [[1.0, 0.9, 0.7], [1.0, 0.9, 0.6]]
    s = settings(policies=["ig", "goal", "goal_ig", "random"])
    data = report.load(synthetic_folder(tmp_path, s, {**CURVES, **goal_ig}))
    assert report.scene_checks(data, "shallow_box").beats_random == {"ig": True, "goal": True, "goal_ig": True}
    deep = report.scene_checks(data, "deep_box")
    assert deep.finals_cm["goal_ig"] == pytest.approx(0.65) and deep.finals_cm["random"] == pytest.approx(0.6)
    assert deep.beats_random == {"ig": False, "goal": False, "goal_ig": False}
    text = report.report_markdown(data)
    assert "goal_ig (the paper's whole A.2, not a must-show) beats random on 1 of 2 (shallow_box)." in text
    assert (
        "| shallow_box | 2/2/2/2 | 1.100 | 0: 1, 1: 2 | 1.50 | met | 0.700 vs 1.400: met | 1.100 vs 1.400: met | met |"
        in text
    )


def test_the_report_tables_verdicts_csv_and_figure(synthetic, monkeypatch):
    monkeypatch.setattr(report, "MIN_SEEDS", 2)
    monkeypatch.setattr(report, "MIN_SCENES", 1)
    path = report.write_report(synthetic)
    text = path.read_text()
    assert "| ig | 2.00 ± 0.00 | 1.20 ± 0.20 | 0.70 ± 0.10 |" in text
    assert "| random | 2.00 ± 0.00 | 1.80 ± 0.00 | 1.40 ± 0.00; none (1/2 seeds) |" in text
    assert "| goal | 1.00 ± 0.00; failed (1/2) | 0.90 ± 0.00; failed (1/2) | 0.80 ± 0.00; failed (1/2) |" in text
    assert (
        "| shallow_box | 2/2/2 | 1.100 | 0: 1, 1: 2 | 1.50 | met | 0.700 vs 1.400: met | 1.100 vs 1.400: met | met |"
        in text
    )
    assert "| deep_box | 2/1/2 | 0.800 | 0: >2, 1: 1 | 2.00 | not met |" in text
    assert "every policy on every scene: **not met**, 1 of 2 (shallow_box) scenes" in text
    assert "on at least 1 scenes: **met**, 1 of 2 (shallow_box) scenes" in text
    assert "| deep_box | 1 | goal | ClaspError: no safe probe |" in text
    # contacts: only shallow_box ig seed 1's rounds say (its first of two probes touched)
    assert "| shallow_box | 1/2 | n/a | n/a |" in text and "| deep_box | n/a | n/a | n/a |" in text
    with open(synthetic / "probes.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 5 * 2 * 3 + 3  # 11 finished runs, 3 probes each
    assert rows[9] == {  # jobs scene by scene, seed by seed, policy by policy
        "scene": "shallow_box", "policy": "ig", "seed": "1", "probe": "0", "observation": "0", "accepted": "2",
        "particles": "3", "mean_chamfer_cm": "2.0000",
    }  # fmt: skip
    assert [r["mean_chamfer_cm"] for r in rows if r["seed"] == "1" and r["policy"] == "random"][:3] == [
        "2.0000",
        "1.8000",
        "",
    ]
    assert (synthetic / report.FIGURE).read_bytes()[:4] == b"\x89PNG"
    assert report.write_report(synthetic).read_text() == text  # a pure function of the files


def test_an_experiment_from_before_localization_reads_as_the_papers_chs(synthetic):
    info = json.loads((synthetic / "experiment.json").read_text())
    assert info["settings"]["torque_tolerance"] == 0.1  # the default
    assert "localized by the joint torques, tolerance 0.1" in report.report_markdown(report.load(synthetic))
    del info["settings"]["torque_tolerance"]
    write_json(synthetic / "experiment.json", info)
    assert report.experiment_settings(synthetic).torque_tolerance is None


def test_a_bad_run_file_is_named(synthetic):
    (synthetic / "runs" / "deep_box_0_ig" / "metrics.csv").write_text("method,observation\n")
    with pytest.raises(ClaspError, match="deep_box_0_ig/metrics.csv: expected the columns"):
        report.load(synthetic)


@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])  # 2: spawned worker processes
def test_the_experiment_resumes_skipping_finished_runs_and_retries_failed_ones(tmp_path, workers):
    s = settings(scenes=["shallow_box"])
    first = run_experiment(Experiment(s, tmp_path, workers=workers), runner=fake_explore)
    assert len(first) == 6 and [(r.seed, r.method) for r in first if r.status == "failed"] == [(1, "goal")]
    failed = json.loads((tmp_path / "jobs" / "shallow_box_1_goal.json").read_text())
    assert failed["status"] == "failed" and failed["error"] == "ClaspError: no safe probe"
    again = run_experiment(Experiment(s, tmp_path, workers=workers), runner=fake_explore)
    assert [(r.seed, r.method) for r in again] == [(1, "goal")]
    assert (tmp_path / "calls.txt").read_text().splitlines().count("shallow_box_1_goal") == 2
    assert len((tmp_path / "calls.txt").read_text().splitlines()) == 7
    info = json.loads((tmp_path / "experiment.json").read_text())
    assert info["finished"] is not None and info["settings"]["probes"] == 2
    with pytest.raises(ClaspError, match="finished with other settings: particles 3 \\(now 4\\)"):
        Experiment(settings(scenes=["shallow_box"], particles=4), tmp_path).todo()


def test_the_prior_term_reaches_each_run_and_its_record():
    job = settings().jobs()[0]
    for term in ("hinge", "paper"):
        s = settings(prior_term=term)
        assert s.explore_settings(job).run_settings().projection().prior_term == term
        assert s.job_settings(job)["prior_term"] == term
    assert settings().prior_term == "hinge"  # clasp.projection.DEFAULT_PRIOR_TERM


@pytest.mark.parametrize(
    "args, message",
    [
        (["--scenes", "nope"], "unknown scene 'nope'"),
        (["--policies", "ig,best"], "unknown policy 'best'"),
        (["--policies", "ig,ig"], "--policies must name distinct values"),
        (["--seeds", "2-x"], "--seeds must look like 0-4"),
        (["--probes", 0], "--probes must be at least 1"),
        (["--method", "magic"], "unknown method 'magic'"),
        (["--prior-term", "soft"], "--prior-term must be one of paper, hinge, none, got 'soft'"),
        (["--workers", 0], "--workers must be at least 1"),
        (["--report-only"], "missing experiment.json"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capfd, args, message):
    code, _, err = run_cli(["explore-eval", "--scenes", "shallow_box", *args, "--out", tmp_path / "out", "-q"], capfd)
    assert code == 2 and message in err and "Traceback" not in err, err


def test_report_only_rebuilds_the_report(synthetic, capfd):
    code, out, err = run_cli(["explore-eval", "--out", synthetic, "--report-only"], capfd)
    assert code == 0, err
    assert (synthetic / "report.md").is_file() and "report.md" in out


@pytest.mark.slow
def test_a_tiny_real_experiment_end_to_end(tmp_path, capfd):
    out = tmp_path / "eval"
    args = ["explore-eval", "--scenes", "shallow_box", "--policies", "ig,random", "--seeds", "0", "--probes", 1]
    code, stdout, err = run_cli([*args, "--particles", 3, "--method", "clasp_resample", "--out", out], capfd)
    assert code == 0, err
    assert "[2/2] shallow_box seed 0 random" in stdout
    data = report.load(out)
    assert set(data.curves) == {("shallow_box", "ig", 0), ("shallow_box", "random", 0)}
    for curve in data.curves.values():
        assert curve.particles == 3 and len(curve.mean_cm) == 2 and curve.mean_cm[0] is not None
    run = json.loads((out / "runs" / "shallow_box_0_ig" / "run.json").read_text())
    assert run["settings"]["method"] == "clasp_resample" and run["explore"]["settings"]["checkpoint"] == "pssnet_aab"
    code, stdout, _ = run_cli([*args, "--particles", 3, "--method", "clasp_resample", "--out", out], capfd)
    assert code == 0 and "2 runs (2 already finished" in stdout


def test_a_run_from_before_a_probing_option_resumes_with_its_default(tmp_path):
    """run.json records the probing settings; one written before ProbingConfig.target_handles
    existed lacks the key and was made with its default, so the experiment still counts it."""
    s = settings(scenes=["shallow_box"])
    run_experiment(Experiment(s, tmp_path), runner=fake_explore)
    path = tmp_path / "runs" / "shallow_box_0_ig" / "run.json"
    saved = json.loads(path.read_text())
    probing = saved["explore"]["settings"]["probing"]
    assert probing.pop("target_handles") is False
    path.write_text(json.dumps(saved))
    experiment = Experiment(s, tmp_path)
    job = next(j for j in experiment.jobs if j.name == "shallow_box_0_ig")
    assert experiment.finished(job)
    probing["target_handles"] = True  # a different value is still another run
    path.write_text(json.dumps(saved))
    with pytest.raises(ClaspError, match="finished with other settings: probing"):
        experiment.finished(job)
