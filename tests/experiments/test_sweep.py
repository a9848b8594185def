"""`clasp eval`'s sweep: job bookkeeping, resuming, failures, workers and Ray, on the bundled example
log (a simulated shallow box with ground truth) and on fake jobs."""

import csv
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from clitools import run_cli

from clasp_perception.errors import ClaspError
from clasp_perception.experiments import sweep as sw
from clasp_perception.experiments.types import JobRecord, ResultRow
from clasp_perception.io.atomic import write_json

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "shallow_box_log"


def settings(tmp_path, methods=("rejection",), seeds=(0,), particles=2, **kwargs) -> sw.EvalSettings:
    """Settings whose (shallow_box, seed) logs are copies of the example log (which is seed 0)."""
    logs = tmp_path / "logs"
    for seed in seeds:
        if not (logs / f"shallow_box_{seed}").exists():
            shutil.copytree(EXAMPLE, logs / f"shallow_box_{seed}")
    return sw.EvalSettings(
        ["shallow_box"],
        list(methods),
        list(seeds),
        particles,
        checkpoints={"shallow_box": "pssnet_aab"},
        bf16=True,
        logs=str(logs),
        **kwargs,
    )


def fake_result(s: sw.EvalSettings, job: sw.Job, status="done") -> dict:
    error = None if status == "done" else "boom"
    record = JobRecord(**vars(job), **s.job_settings(job), status=status, error=error, seconds=1.0)
    rows = [ResultRow(job.scene, job.seed, job.method, "p", 0, "vision", p, True, 0.01, 100.0) for p in range(2)]
    return {"record": record, "rows": rows if status == "done" else []}


def old_record(s: sw.EvalSettings, job: sw.Job, kind="done") -> dict:
    """A job's record as the sweep wrote it before JobRecord, in its key order: a job that was done, one that
    raised (not a ClaspError) or one whose worker died."""
    ending = {
        "done": {"status": "done", "error": None, "seconds": 41.5, "update_seconds": [1.25, 2.0], "notes": ["bf16"]},
        "raised": {"status": "failed", "error": "RuntimeError: boom", "seconds": 0.5, "traceback": "Traceback ..."},
        "died": {"status": "failed", "error": "worker process died (exit code 3)", "seconds": None},
    }[kind]
    return {"scene": job.scene, "seed": job.seed, "method": job.method, **s.job_settings(job), **ending}


def test_seeds_and_checkpoints_parse_and_bad_values_name_themselves():
    assert sw.parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert sw.parse_seeds("0,3-4,7") == [0, 3, 4, 7]
    for bad in ("a", "2-x", "1,1", ""):
        with pytest.raises(ClaspError, match="--seeds"):
            sw.parse_seeds(bad)
    scenes = ["shallow_box", "mug"]
    assert sw.parse_checkpoints("x", scenes, "pssnet") == {"shallow_box": "x", "mug": "x"}
    assert sw.parse_checkpoints("mug=m.safetensors", scenes, "pssnet")["mug"] == "m.safetensors"
    assert sw.parse_checkpoints(None, scenes, "pssnet")["shallow_box"] == "pssnet_aab"
    with pytest.raises(ClaspError, match="SCENE=NAME with SCENE one of shallow_box, mug"):
        sw.parse_checkpoints("cup=x", scenes, "pssnet")
    # each prior's own checkpoint of the scene's object class (the VAE-GAN was given PSSNet's before)
    # PSSNet names its mug checkpoint for the class (ShapePrior.class_checkpoints)
    assert sw.parse_checkpoints(None, scenes, "pssnet") == {"shallow_box": "pssnet_aab", "mug": "pssnet_mugs_7mm_cvae"}
    assert sw.parse_checkpoints(None, [*scenes, "pitcher"], "vae_gan") == {
        "shallow_box": "vae_gan_aab",
        "mug": "vae_gan_mugs",
        "pitcher": "vae_gan_aab",  # no VAE-GAN pitcher checkpoint ships: its first one
    }


def test_unknown_scene_or_method_lists_the_valid_names(tmp_path, capfd):
    code, _, err = run_cli(["eval", "--out", tmp_path, "--scenes", "shallow_box,cereal"], capfd)
    assert code == 2 and "unknown scene 'cereal'; valid: shallow_box, deep_box, mug" in err
    code, _, err = run_cli(["eval", "--out", tmp_path, "--methods", "clasp,magic"], capfd)
    assert code == 2 and "unknown method 'magic'; valid: clasp, direct_edit, rejection" in err
    assert "Traceback" not in err and not (tmp_path / "results.csv").exists()


def test_results_table_is_in_sweep_order_whatever_order_jobs_finish_in(tmp_path):
    s = settings(tmp_path, methods=("clasp", "rejection"), seeds=(0, 1))
    forward, backward = sw.Sweep(s, tmp_path / "a"), sw.Sweep(s, tmp_path / "b")
    for job in forward.jobs:
        forward.save(fake_result(s, job))
    for job in reversed(backward.jobs):
        backward.save(fake_result(s, job))
    table = (tmp_path / "a" / "results.csv").read_text()
    assert table == (tmp_path / "b" / "results.csv").read_text()
    rows = list(csv.reader(table.splitlines()))
    assert tuple(rows[0]) == sw.RESULT_COLUMNS
    assert [(r[1], r[2]) for r in rows[1::2]] == [
        ("0", "clasp"),
        ("0", "rejection"),
        ("1", "clasp"),
        ("1", "rejection"),
    ]
    assert forward.todo() == []


def test_failed_jobs_are_run_again_and_jobs_of_other_settings_are_refused(tmp_path):
    s = settings(tmp_path, seeds=(0, 1))
    sweep = sw.Sweep(s, tmp_path / "out")
    sweep.save(fake_result(s, sweep.jobs[0]))
    sweep.save(fake_result(s, sweep.jobs[1], status="failed"))
    assert sweep.todo() == [sweep.jobs[1]]
    assert [r["status"] for r in json.loads((tmp_path / "out" / "jobs.json").read_text())] == ["done", "failed"]
    other = sw.Sweep(settings(tmp_path, seeds=(0, 1), particles=5), tmp_path / "out")
    with pytest.raises(ClaspError, match=r"particles 2 \(now 5\)"):
        other.todo()


def test_a_worker_that_dies_fails_its_job_and_the_sweep_goes_on(tmp_path):
    from jobfakes import crash_on_seed_1

    s = settings(tmp_path, seeds=(0, 1, 2))
    results = []
    sw.run_in_processes(s.jobs(), s, tmp_path, 2, results.append, target=crash_on_seed_1)
    by_seed = {r["record"].seed: r["record"] for r in results}
    assert sorted(by_seed) == [0, 1, 2]
    assert by_seed[1].status == "failed" and by_seed[1].error == "worker process died (exit code 3)"
    assert by_seed[0].status == by_seed[2].status == "done"


def test_a_job_that_raises_is_failed_with_its_error(tmp_path):
    s = settings(tmp_path)
    (Path(s.logs) / "shallow_box_0" / "meta.json").write_text("{ not json")
    result = sw.execute(sw.Job("shallow_box", 0, "rejection"), s, str(tmp_path))
    assert result["rows"] == [] and result["record"].status == "failed"
    assert "meta.json" in result["record"].error and result["record"].traceback is None  # a ClaspError


def test_a_job_collects_metrics_events_and_likelihood_of_its_run(tmp_path):
    s = settings(tmp_path)
    result = sw.execute(sw.Job("shallow_box", 0, "rejection"), s, str(tmp_path))
    assert result["record"].status == "done", result["record"].error
    assert len(result["record"].update_seconds) == 5 and result["record"].seconds > 0
    rows = result["rows"]
    assert len(rows) == 2 * 6  # 2 particles × (vision + 5 measurements)
    events = [r.event for r in rows[::2]]
    assert events == ["vision", "free", "contact", "free", "contact", "free"]
    with open(tmp_path / "runs" / "shallow_box_0_rejection" / "metrics.csv") as f:
        metrics = list(csv.DictReader(f))
    assert [f"{r.chamfer_m:.6f}" for r in rows] == [m["chamfer_m"] for m in metrics]
    for k in range(6):  # A.4: mean over accepted particles of 1 / CD
        accepted = [float(m["chamfer_m"]) for m in metrics if m["observation"] == str(k) and m["accepted"] == "1"]
        expected = sum(1 / c for c in accepted) / len(accepted) if accepted else 0.0
        assert rows[2 * k].likelihood == pytest.approx(expected, rel=1e-4)  # metrics.csv rounds CD to 1 µm


@pytest.mark.slow
def test_an_interrupted_eval_resumes_to_the_same_results(tmp_path):
    """Kill `clasp eval` after its first job, rerun it, and compare with an uninterrupted run."""
    args = ["--scenes", "shallow_box", "--seeds", "0", "--methods", "rejection,direct_edit,clasp"]
    args += ["--particles", "2", "--bf16", "--no-report", "-q"]
    for name in ("whole", "interrupted"):
        shutil.copytree(EXAMPLE, tmp_path / name / "logs" / "shallow_box_0")
    clasp = [Path(sys.executable).parent / "clasp"]
    subprocess.run([*clasp, "eval", "--out", tmp_path / "whole", *args], check=True, timeout=600)
    first = subprocess.Popen([*clasp, "eval", "--out", tmp_path / "interrupted", *args])
    jobs = tmp_path / "interrupted" / "jobs"
    while not list(jobs.glob("*.json")) and first.poll() is None:
        time.sleep(0.2)
    children = [
        Path(f"/proc/{pid}")
        for f in Path(f"/proc/{first.pid}/task").glob("*/children")
        for pid in f.read_text().split()
    ]
    workers = [c for c in children if b"spawn_main" in (c / "cmdline").read_bytes()]
    first.terminate()  # SIGTERM: the sweep stops its workers as it exits
    assert first.wait(timeout=60) != 0
    time.sleep(1)
    assert len(workers) == 1 and not workers[0].exists()
    finished = sorted(p.name for p in jobs.glob("*.json"))
    assert 1 <= len(finished) < 3  # killed part-way
    subprocess.run([*clasp, "eval", "--out", tmp_path / "interrupted", *args], check=True, timeout=600)
    whole = (tmp_path / "whole" / "results.csv").read_text()
    assert (tmp_path / "interrupted" / "results.csv").read_text() == whole
    assert len(whole.splitlines()) == 1 + 3 * 2 * 6


@pytest.mark.slow
def test_ray_tasks_give_the_same_rows_as_worker_processes(tmp_path):
    pytest.importorskip("ray", reason="the [ray] extra is not installed")
    s = settings(tmp_path, methods=("rejection", "direct_edit"))
    by_ray, by_process = [], []
    sw.run_on_ray(s.jobs(), s, tmp_path / "ray", "local", by_ray.append)
    sw.run_in_processes(s.jobs(), s, tmp_path / "processes", 1, by_process.append)
    key = lambda r: r["record"].method  # noqa: E731
    assert [r["rows"] for r in sorted(by_ray, key=key)] == [r["rows"] for r in sorted(by_process, key=key)]
    assert all(r["record"].status == "done" for r in by_ray)


def test_eval_on_a_folder_of_meshes_simulates_one_scene_per_mesh(tmp_path, capfd):
    import open3d as o3d

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    o3d.io.write_triangle_mesh(str(meshes / "cereal.ply"), o3d.geometry.TriangleMesh.create_box(0.06, 0.16, 0.21))
    out = tmp_path / "out"
    args = ["eval", "--objects", meshes, "--methods", "rejection", "--seeds", "0", "--particles", 2, "--out", out]
    code, stdout, err = run_cli([*args, "--bf16"], capfd)
    assert code == 0, err
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["scene"] for r in rows} == {"mesh:cereal"} and len(rows) == 2 * len({r["observation"] for r in rows})
    assert json.loads((out / "eval.json").read_text())["meshes"] == {"mesh:cereal": str(meshes / "cereal.ply")}
    (truth,) = json.loads((out / "logs" / "mesh_cereal_0" / "groundtruth" / "objects.json").read_text())
    assert truth["name"] == "cereal" and truth["class"] == "mesh"
    assert (out / "figures" / "mesh_cereal_chamfer.png").is_file() and "mesh:cereal" in (out / "report.md").read_text()


def test_a_method_label_can_carry_its_prior_term(tmp_path, capfd):
    s = settings(tmp_path, methods=("clasp", "clasp:paper"))
    plain, paper = s.jobs()
    assert s.job_settings(plain)["prior_term"] == "hinge" and s.job_settings(paper)["prior_term"] == "paper"
    assert paper.name == "shallow_box_0_clasp-paper"
    code, _, err = run_cli(["eval", "--out", tmp_path / "x", "--methods", "clasp:strong"], capfd)
    assert code == 2 and "method 'clasp:strong': unknown prior term 'strong'; valid: paper, hinge, none" in err
    code, _, err = run_cli(["eval", "--out", tmp_path / "x", "--prior-term", "soft"], capfd)
    assert code == 2 and "--prior-term must be one of paper, hinge, none, got 'soft'" in err


def record_without(tmp_path, method: str, *missing: str):
    """The record of a finished ``method`` job written before the fields ``missing`` existed, as a
    sweep reads it back (it must still count as finished)."""
    sweep = sw.Sweep(settings(tmp_path, methods=(method,)), tmp_path / "old")
    (job,) = sweep.jobs
    record = old_record(sweep.settings, job)
    for name in missing:
        del record[name]
    (tmp_path / "old" / "jobs" / f"{job.name}.json").write_text(json.dumps(record))
    assert sweep.finished(job)
    return sweep.record(job)


def test_a_method_label_can_carry_its_contact_term_and_old_records_read_as_the_paper_term(tmp_path, capfd):
    s = settings(tmp_path, methods=("clasp", "clasp:occ=paper", "clasp:hinge:occ=paper"))
    plain, paper, both = s.jobs()
    assert s.job_settings(plain)["contact_term"] == "log" and s.job_settings(paper)["contact_term"] == "paper"
    assert s.job_settings(both) == {**s.job_settings(plain), "prior_term": "hinge", "contact_term": "paper"}
    code, _, err = run_cli(["eval", "--out", tmp_path / "x", "--methods", "clasp:occ=soft"], capfd)
    assert code == 2 and "method 'clasp:occ=soft': unknown contact term 'soft'; valid: log, paper" in err
    # a record written before contact terms existed ran with the paper's
    assert record_without(tmp_path, "clasp:occ=paper", "contact_term").contact_term == "paper"


def test_a_method_label_can_carry_the_keep_weight_and_step_limit(tmp_path, capfd):
    s = settings(tmp_path, methods=("clasp", "clasp:keep=50:steps=400", "clasp:hinge:keep=0.5"))
    plain, kept, both = s.jobs()
    assert (s.job_settings(plain)["keep_weight"], s.job_settings(plain)["max_steps"]) == (0.0, 100)
    assert s.job_settings(kept) == {**s.job_settings(plain), "keep_weight": 50.0, "max_steps": 400}
    assert s.job_settings(both) == {**s.job_settings(plain), "prior_term": "hinge", "keep_weight": 0.5}
    assert kept.name == "shallow_box_0_clasp-keep=50-steps=400"
    for label, message in [
        ("clasp:keep=-1", "unknown keep weight '-1'; valid: a number ≥ 0"),
        ("clasp:keep=lots", "unknown keep weight 'lots'"),
        ("clasp:steps=0", "unknown step limit '0'; valid: a whole number ≥ 1"),
        ("clasp:steps=2.5", "unknown step limit '2.5'"),
        ("clasp:keep=1:keep=2", "the keep weight is given twice"),
    ]:
        code, _, err = run_cli(["eval", "--out", tmp_path / "x", "--methods", label], capfd)
        assert code == 2 and f"method {label!r}: {message}" in err, err
    # records written before the keep term ran without one, at the paper's 100 steps
    record = record_without(tmp_path, "clasp", "keep_weight", "max_steps")
    assert (record.keep_weight, record.max_steps) == (0.0, 100)


def test_aim_is_off_by_default_a_label_sets_its_scale_and_old_records_read_as_unaimed(tmp_path, capfd):
    s = settings(tmp_path, methods=("clasp", "clasp:aim=0.01"))
    plain, aimed = s.jobs()
    assert s.job_settings(plain)["aim"] == 0.0
    assert s.job_settings(aimed) == {**s.job_settings(plain), "aim": 0.01}
    for label, message in [
        ("clasp:aim=-0.01", "unknown aim scale '-0.01'; valid: a number ≥ 0"),
        ("clasp:aim=0.01:aim=0.02", "the aim scale is given twice"),
    ]:
        code, _, err = run_cli(["eval", "--out", tmp_path / "x", "--methods", label], capfd)
        assert code == 2 and f"method {label!r}: {message}" in err, err
    assert record_without(tmp_path, "clasp", "aim").aim == 0.0


def test_contacts_are_localized_by_default_a_label_sets_the_tolerance_or_off_and_old_records_read_as_the_papers_chs(
    tmp_path, capfd
):
    from clasp_perception.robot.chs import DEFAULT_TORQUE_TOLERANCE

    s = settings(tmp_path, methods=("clasp", "no_disambiguation:localize=0.05", "clasp:localize=off"))
    plain, localized, paper = s.jobs()
    assert s.job_settings(plain)["torque_tolerance"] == DEFAULT_TORQUE_TOLERANCE == 0.1
    assert s.job_settings(localized) == {**s.job_settings(plain), "torque_tolerance": 0.05}
    assert s.job_settings(paper) == {**s.job_settings(plain), "torque_tolerance": None}
    assert sw.split_method(localized.method) == ("no_disambiguation", "localize=0.05")
    for label, message in [
        ("clasp:localize=-0.1", "unknown torque tolerance '-0.1'; valid: a number ≥ 0 or off"),
        ("clasp:localize=none", "unknown torque tolerance 'none'; valid: a number ≥ 0 or off"),
        ("clasp:localize=0.1:localize=0.2", "the torque tolerance is given twice"),
    ]:
        code, _, err = run_cli(["eval", "--out", tmp_path / "x", "--methods", label], capfd)
        assert code == 2 and f"method {label!r}: {message}" in err, err
    # a record written before localization existed ran with the paper's CHS: it is that label's,
    # and a sweep of the default label refuses to mix it in
    assert record_without(tmp_path, "clasp:localize=off", "torque_tolerance").torque_tolerance is None
    with pytest.raises(ClaspError, match="torque_tolerance None \\(now 0.1\\); use another --out"):
        record_without(tmp_path / "default", "clasp", "torque_tolerance")


def test_run_settings_choose_the_projection():
    from clasp_perception.clasp.run import RunSettings

    config = RunSettings(prior_term="hinge", contact_term="paper", keep_weight=50.0, max_steps=400).projection()
    assert (config.prior_term, config.contact_term, config.keep_weight, config.max_steps) == ("hinge", "paper", 50, 400)
    with pytest.raises(ClaspError, match="--keep-weight must be a number"):
        RunSettings(keep_weight=-1.0).check()
    with pytest.raises(ClaspError, match="--max-steps must be at least 1"):
        RunSettings(max_steps=0).check()
    with pytest.raises(ClaspError, match="--localize-contacts \\(torque tolerance\\) must be a number"):
        RunSettings(torque_tolerance=-0.5).check()


def test_job_records_written_before_the_dataclass_load_and_round_trip_unchanged(tmp_path):
    s = settings(tmp_path, seeds=(0, 1, 2))
    sweep, jobs = sw.Sweep(s, tmp_path / "out"), tmp_path / "out" / "jobs"
    old = [old_record(s, job, kind) for job, kind in zip(sweep.jobs, ("done", "raised", "died"))]
    for job, record in zip(sweep.jobs, old):
        write_json(jobs / f"{job.name}.json", record)  # as the sweep always wrote them
    (jobs / f"{sweep.jobs[0].name}.csv").write_text("")
    texts = {p.name: p.read_text() for p in jobs.glob("*.json")}
    records = [sweep.record(job) for job in sweep.jobs]
    assert [list(r.to_dict().items()) for r in records] == [list(r.items()) for r in old]  # keys in order
    assert sweep.todo() == sweep.jobs[1:]
    for record in records:  # written back: the same files, byte for byte
        sweep.save({"record": record, "rows": []})
    assert {p.name: p.read_text() for p in jobs.glob("*.json")} == texts
    assert json.loads((tmp_path / "out" / "jobs.json").read_text()) == old
    assert [sw.Sweep(s, tmp_path / "out").record(job) for job in sweep.jobs] == records


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda r: {**r, "status": "finished"}, "job status must be 'done' or 'failed', got 'finished'"),
        (lambda r: {k: v for k, v in r.items() if k not in ("seed", "error")}, "job record lacks seed, error"),
        (lambda r: {**r, "retries": 2}, "job record has unknown keys retries"),
        (lambda r: [r], "a job record must be a JSON object, got \\["),
        (lambda r: {**r, "bf16": "yes"}, "job bf16 must be true or false, got 'yes'"),
        (lambda r: {**r, "error": "boom"}, "job error must be null for a done job, got 'boom'"),
        (lambda r: {**r, "seed": "0"}, "job seed must be an integer from 0 to 2\\*\\*63 - 1, got '0'"),
        (lambda r: {**r, "update_seconds": [1.0, "x"]}, "job update_seconds must be a number from 0 to inf, got 'x'"),
    ],
    ids=["status", "missing", "unknown", "list", "bf16", "error", "seed", "update_seconds"],
)
def test_a_malformed_job_record_names_its_file_and_the_bad_value(tmp_path, edit, message):
    s = settings(tmp_path)
    sweep = sw.Sweep(s, tmp_path / "out")
    (job,) = sweep.jobs
    path = tmp_path / "out" / "jobs" / f"{job.name}.json"
    write_json(path, edit(old_record(s, job)))
    with pytest.raises(ClaspError, match=message) as error:
        sweep.todo()
    assert error.value.path == path and "delete it to rerun the job" in str(error.value)
