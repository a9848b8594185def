"""A whole recorded log through the pipeline: perception → prior → particles → one update per
robot measurement → metrics, mean shapes and meshes per observation (observation 0 = vision only).

Outputs (written into a temporary folder and renamed into place when complete):

- ``metrics.csv``: method,observation,particle,accepted,chamfer_m (logs with ground truth);
- ``observation_<k>/obj_<id>.npz``, on the object's prior grid (frame ``T_world_grid`` (4, 4)
  world-from-grid, ``voxel_size`` m), where any particle is accepted: ``mean_occupancy`` (R, R, R)
  float32 and ``occupancy_variance`` (R, R, R) float32, the mean and population variance of the
  accepted particles' occupancy probabilities; ``known_free`` (R, R, R) bool, the camera's known
  free space and the robot's swept free space so far; ``accepted``, the number of accepted
  particles (``clasp export`` turns these into planner maps; runs before it lack the variance and
  known_free); ``observation_<k>/obj_<id>.ply``: the p = 0.5 surface of the mean (world frame),
  where the mean reaches 0.5;
- ``run.json``: settings, per-update timings and projection counts, notes.
"""

from __future__ import annotations

import csv
import io
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
import torch

from clasp_perception import checks
from clasp_perception.clasp.estimator import ShapeEstimator
from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.methods import METHODS
from clasp_perception.clasp.metrics import likelihood
from clasp_perception.clasp.projection import CONTACT_TERMS, DEFAULT_PRIOR_TERM, PRIOR_TERMS, ProjectionConfig
from clasp_perception.clasp.scene import TORQUE_WEIGHT_SCALE
from clasp_perception.errors import ClaspError
from clasp_perception.io import open_log
from clasp_perception.io.atomic import atomic_directory, check_output, write_json, write_npz
from clasp_perception.io.bag import BagOptions
from clasp_perception.io.export import occupancy_mesh
from clasp_perception.perception.pipeline import perceive_log
from clasp_perception.priors.interface import checkpoint_file, load_prior
from clasp_perception.robot.chs import DEFAULT_TORQUE_TOLERANCE
from clasp_perception.robot.contact import Measurement
from clasp_perception.robot.sweep import load_log_robot
from clasp_perception.types import METRIC_COLUMNS, MetricRow, VoxelGrid


@dataclass(frozen=True)
class RunResult:
    """What a run wrote: ``summary``, run.json's content, and ``rows``, metrics.csv's rows (empty
    for a log without ground truth)."""

    summary: dict
    rows: list[MetricRow]


@dataclass(kw_only=True)
class RunSettings:
    """prior/checkpoint: the shape prior; method: a name of METHODS; particles, seed; device:
    cpu or cuda; bf16: decode under bfloat16 autocast; prior_term: "hinge" (the default) or "paper"
    (CLASP's L_prior); segmenter: None = the log's default; logged_particles: particles drawn in rerun;
    contact_term: "log" or "paper" (CLASP's L_occ, clasp.projection); keep_weight: the weight of
    L_keep (0: the paper's loss); max_steps: the projection's step limit; aim: the torque-residual
    scale at which L_occ aims at the voxels the torques favour (clasp.projection; 0: off, the
    paper's); torque_tolerance: each
    contact's CHS localized by its joint torques with this tolerance (robot.chs, the default; None:
    the paper's CHS); bag: how to read a ROS bag (io.bag.BagOptions; None = its defaults)."""

    prior: str = "pssnet"
    checkpoint: str | None = None
    method: str = "clasp"
    particles: int = 100
    seed: int = 0
    device: str = "cpu"
    bf16: bool = False
    prior_term: str = DEFAULT_PRIOR_TERM
    segmenter: str | None = None
    logged_particles: int = 8
    contact_term: str = "log"
    keep_weight: float = 0.0
    max_steps: int = 100
    aim: float = 0.0
    torque_tolerance: float | None = DEFAULT_TORQUE_TOLERANCE
    bag: BagOptions | None = None

    def check(self) -> None:
        if self.method not in METHODS:
            raise ClaspError(f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        checks.count(self.particles, "--particles")
        checks.seed(self.seed)
        checks.count(self.logged_particles, "--logged-particles", minimum=0)
        if self.prior_term not in PRIOR_TERMS:
            raise ClaspError(f"--prior-term must be one of {', '.join(PRIOR_TERMS)}, got {self.prior_term!r}")
        if self.contact_term not in CONTACT_TERMS:
            raise ClaspError(f"--contact-term must be one of {', '.join(CONTACT_TERMS)}, got {self.contact_term!r}")
        checks.non_negative(self.keep_weight, "--keep-weight")
        checks.count(self.max_steps, "--max-steps")
        checks.non_negative(self.aim, "--aim")
        if self.aim and self.torque_tolerance is None:
            raise ClaspError("--aim needs the CHS localized by the joint torques (not --localize-contacts off)")
        if self.torque_tolerance is not None:
            checks.non_negative(self.torque_tolerance, "--localize-contacts (torque tolerance)")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ClaspError(f"--device must be cpu or cuda, got {self.device!r}")
        if self.device.startswith("cuda") and not torch.cuda.is_available():
            raise ClaspError(f"--device {self.device}: no CUDA device is available here (use --device cpu)")

    def projection(self) -> ProjectionConfig:
        """CLASP's projection as these settings choose it."""
        return ProjectionConfig(
            prior_term=self.prior_term,
            bf16=self.bf16,
            contact_term=self.contact_term,
            keep_weight=self.keep_weight,
            max_steps=self.max_steps,
            aim=self.aim,
        )


def make_estimator(settings: RunSettings, observations, prior, model, groundtruth) -> ShapeEstimator:
    """The ShapeEstimator that ``settings`` describe (method, particles, seed, projection, the CHS
    rule) over the perceived objects, with the robot model (None: vision only) and ground truth."""
    return ShapeEstimator(
        observations,
        prior,
        settings.method,
        settings.particles,
        settings.seed,
        model,
        groundtruth,
        settings.projection(),
        torque_tolerance=settings.torque_tolerance,
    )


def _robot(reader, notes: list[str]):
    meta = reader.meta
    if meta is None or meta.robot is None or not meta.has_joints:
        notes.append("vision only: the log has no robot measurements (no robot section or joints.csv)")
        return None, []
    model, measurements = load_log_robot(reader)
    if not measurements:
        notes.append("vision only: joints.csv holds no robot measurement")
    return model, measurements


class ObservationCollector:
    """Collects, per observation, the metrics rows, per object the occupancy mean and variance
    over accepted particles and the known free space, and the summary."""

    def __init__(self, estimator: ShapeEstimator, method: str):
        self.estimator, self.method = estimator, method
        self.rows: list[MetricRow] = []
        self.means: list[dict[int, VoxelGrid | None]] = []
        self.variances: list[dict[int, VoxelGrid | None]] = []
        self.known_free: list[dict[int, torch.Tensor]] = []
        self.summaries: list[dict] = []

    def add(self, measurement: int | None, t: float, report=None) -> dict:
        est = self.estimator
        k = len(self.means)
        accepted = est.accepted.numpy()
        summary = {"observation": k, "measurement": measurement, "t": t, "accepted": int(accepted.sum())}
        if report is not None:
            summary["update"] = asdict(report)
        if est.scene.has_groundtruth:
            chamfer = est.chamfer()
            self.rows += [
                MetricRow(self.method, k, p, bool(a), float(c)) for p, (a, c) in enumerate(zip(accepted, chamfer))
            ]
            summary["mean_chamfer_m"] = float(chamfer[accepted].mean()) if accepted.any() else None
            summary["likelihood"] = likelihood(chamfer[accepted]) if accepted.any() else 0.0
        self.means.append(est.mean_occupancy())
        self.variances.append(est.occupancy_variance())
        self.known_free.append({o.object_id: o.vision_free | o.swept_free for o in est.scene.objects})
        self.summaries.append(summary)
        return summary

    def metrics_csv(self) -> str:
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(METRIC_COLUMNS)
        writer.writerows(row.csv_cells() for row in self.rows)
        return out.getvalue()


def run_prior(settings: RunSettings, objects: int):
    """The settings' shape prior, frozen, once the particles' memory for ``objects`` is checked."""
    prior = load_prior(settings.prior, settings.checkpoint, settings.device).eval().requires_grad_(False)
    # a particle holds one float32 grid per object, about six times over in the update
    grids = settings.particles * objects * prior.resolution**3
    checks.memory(24 * grids, f"--particles {settings.particles} ({objects} objects, {prior.resolution}³)")
    return prior


def apply_measurement(
    estimator: ShapeEstimator,
    m: Measurement,
    collected: ObservationCollector,
    notes: list[str],
    settings: RunSettings,
    recorder=None,
    model=None,
):
    """One robot measurement into the estimator as a run takes it: at its time (the contact's, else
    the end of its free motion), the particles before and after it in rerun (with the robot's
    motion when ``model`` is given), a note when no object can explain its contact, and the
    observation collected. The update report."""
    t = float(m.contact.t if m.contact is not None else (m.free_t[-1] if len(m.free_t) else 0.0))
    if recorder is not None:
        recorder.set_time(t)
        if model is not None and len(m.free_q):
            recorder.log_robot(model, m.free_q, m.free_t)
        log_scene(recorder, estimator, settings, t)
    report = estimator.add_measurement(m)
    if report.unexplained:
        notes.append(unexplained_note(m.index, t, report))
    collected.add(m.index, t, report)
    if recorder is not None:
        log_scene(recorder, estimator, settings, t, collected.means[-1])
    return report


def unexplained_note(measurement: int, t: float, report) -> str:
    """run.json's note for a contact that no object could explain."""
    return (
        f"contact of measurement {measurement} (t={t:.3f} s): no object can explain it "
        f"(candidates {report.candidates}); the belief kept only its free-space update"
    )


def run_summary(source: dict, settings: RunSettings, prior, estimator, collected, times, notes) -> dict:
    """run.json's content: ``source`` (what was read), the settings, prior, projection, objects,
    per-observation summaries, timings from ``times`` = (started, perceived, initialised)
    perf_counter stamps, and the notes with the scene's."""
    started, perceived, initialised = times
    return {
        **source,
        "settings": asdict(settings),
        "prior": {"name": prior.name, "resolution": prior.resolution, "voxel_size": prior.voxel_size},
        "projection": settings.projection().to_dict(),
        "objects": [{"id": o.object_id, "has_groundtruth": o.groundtruth is not None} for o in estimator.scene.objects],
        "observations": collected.summaries,
        "timings_s": {
            "perception": perceived - started,
            "initial_belief": initialised - perceived,
            "updates": [s["update"]["seconds"] for s in collected.summaries[1:]],
            "total": time.perf_counter() - started,
        },
        "notes": notes + estimator.scene.notes,
    }


def run_log(
    log: str | Path, settings: RunSettings, out: str | Path, recorder=None, progress=None, force: bool = False
) -> RunResult:
    """Run ``settings.method`` on ``log`` and write ``out``; returns run.json's content and the
    metrics rows.
    recorder: a recording.Recorder or None; progress: wraps the measurement iteration. ``out``
    follows io.atomic's rules (never an input; an existing folder that is no previous output is
    replaced only with ``force``), checked before any work."""
    settings.check()
    inputs = (log, checkpoint_file(settings.checkpoint), settings.bag and settings.bag.groundtruth)
    check_output(out, folder=True, inputs=inputs, force=force)
    started = time.perf_counter()
    notes: list[str] = []
    reader = open_log(log, settings.bag)
    on_frame = None if recorder is None else recorder.log_frame_result
    observations, segmenter = perceive_log(reader, settings.segmenter, on_frame)
    perceived = time.perf_counter()
    prior = run_prior(settings, len(observations))
    model, measurements = _robot(reader, notes)
    groundtruth = GroundTruth.from_log(reader)
    if groundtruth is None:
        notes.append("no ground truth (groundtruth/objects.json): no metrics.csv")
    estimator = make_estimator(settings, observations, prior, model, groundtruth)
    if estimator.method.privileged:
        notes.append(f"{settings.method} uses the true contact voxels from the log's ground truth (privileged)")
    initialised = time.perf_counter()
    collected = ObservationCollector(estimator, settings.method)
    collected.add(None, 0.0)
    if recorder is not None:
        log_scene(recorder, estimator, settings, 0.0, collected.means[-1])
    for m in measurements if progress is None else progress(measurements):
        apply_measurement(estimator, m, collected, notes, settings, recorder, model)
    source = {"log": str(log), "segmenter": segmenter}
    summary = run_summary(source, settings, prior, estimator, collected, (started, perceived, initialised), notes)
    write_run(out, collected, summary, inputs, force)
    return RunResult(summary, collected.rows)


def write_run(out, collected: ObservationCollector, summary: dict, inputs, force: bool, extra=None) -> None:
    """Write the run's outputs (module doc) into ``out`` atomically; ``extra(folder)``, if given,
    adds files of its own to the folder before it lands."""
    with atomic_directory(out, inputs, force) as tmp:
        if extra is not None:  # extra(folder) adds files of its own (clasp explore's log)
            extra(tmp)
        if collected.rows:
            (tmp / "metrics.csv").write_text(collected.metrics_csv())
        for k, means in enumerate(collected.means):
            folder = tmp / f"observation_{k}"
            folder.mkdir()
            for object_id, grid in means.items():
                if grid is None:
                    continue
                write_npz(
                    folder / f"obj_{object_id}.npz",
                    mean_occupancy=grid.values.float().numpy().astype(np.float32),
                    occupancy_variance=collected.variances[k][object_id].values.float().numpy().astype(np.float32),
                    known_free=collected.known_free[k][object_id].numpy(),
                    voxel_size=np.float64(grid.voxel_size),
                    T_world_grid=grid.T_world_grid,
                    accepted=np.int64(collected.summaries[k]["accepted"]),
                )
                mesh = occupancy_mesh(grid)
                if mesh is not None:
                    o3d.io.write_triangle_mesh(str(folder / f"obj_{object_id}.ply"), mesh)
        write_json(tmp / "run.json", summary)


def log_scene(recorder, estimator: ShapeEstimator, settings: RunSettings, t: float, means: dict | None = None) -> None:
    """Particles before an update (means None) or after it (means: the observation's mean
    occupancy per object id), and after it the robot evidence and the mean occupancy."""
    stage = "before" if means is None else "after"
    recorder.set_time(t)
    shapes, accepted = estimator.shapes(), estimator.accepted
    shown = min(settings.logged_particles, len(accepted))
    scene = estimator.scene
    if stage == "after":  # the CHS shaded by the torques
        scale = settings.aim or TORQUE_WEIGHT_SCALE
        torque_weights = [scene.aim_weights(c, scale, swept=True) for c in range(len(scene.contacts))]
    for j, o in enumerate(scene.objects):
        for p in range(shown):
            occupied = VoxelGrid(shapes[p, j] > 0.5, o.voxel_size, o.T_world_grid)
            recorder.log_particle(o.object_id, stage, p, occupied, bool(accepted[p]))
        if stage != "after":
            continue
        recorder.log_swept_free(o.object_id, o.swept_free, o.voxel_size, o.T_world_grid)
        for c, chs in enumerate(o.chs):
            weight = torque_weights[c][j].exp().numpy() if o.chs_residual[c] is not None else None
            recorder.log_chs(o.object_id, c, chs, o.voxel_size, o.T_world_grid, weight)
        mean = means[o.object_id]
        recorder.log_mean_occupancy(o.object_id, mean, occupancy_mesh(mean) if mean is not None else None)


# --------------------------------------------------------------------------------------------
# Evidence from other stacks (io.evidence): the same run without our front end or robot model
# --------------------------------------------------------------------------------------------


def run_evidence(
    folder: str | Path, settings: RunSettings, out: str | Path, recorder=None, progress=None, force: bool = False
) -> RunResult:
    """:func:`run_log` on an evidence folder (docs/evidence_format.md): its point clouds carved into
    object grids, one update per point-set measurement; writes the same ``out`` and returns the same
    result ("log" names the folder, "input" is "evidence", "segmenter" is None). ClaspError for
    settings that only a log takes (segmenter, ROS bag options)."""
    from clasp_perception.io.evidence import read_evidence

    settings.check()
    if settings.segmenter is not None or (settings.bag is not None and settings.bag.given()):
        raise ClaspError("a segmenter and ROS bag options are for logs: an evidence folder is segmented", folder)
    inputs = (folder, checkpoint_file(settings.checkpoint))
    check_output(out, folder=True, inputs=inputs, force=force)
    started = time.perf_counter()
    evidence = read_evidence(folder)
    observations = evidence.observations()
    perceived = time.perf_counter()
    prior = run_prior(settings, len(observations))
    notes: list[str] = [] if evidence.measurements else ["vision only: the evidence holds no robot measurement"]
    groundtruth = GroundTruth(evidence.groundtruth) if evidence.groundtruth else None
    if groundtruth is None:
        notes.append("no ground truth (groundtruth/objects.json): no metrics.csv")
    estimator = make_estimator(settings, observations, prior, None, groundtruth)
    initialised = time.perf_counter()
    collected = ObservationCollector(estimator, settings.method)
    collected.add(None, 0.0)
    if recorder is not None:
        log_scene(recorder, estimator, settings, 0.0, collected.means[-1])
    measurements = evidence.measurements
    for m in measurements if progress is None else progress(measurements):
        if recorder is not None:
            log_scene(recorder, estimator, settings, m.t)
        report = estimator.add_point_evidence(m.swept_points, m.chs_points, m.t)
        if report.unexplained:
            notes.append(unexplained_note(m.index, m.t, report))
        collected.add(m.index, m.t, report)
        if recorder is not None:
            log_scene(recorder, estimator, settings, m.t, collected.means[-1])
    source = {"log": str(folder), "input": "evidence", "segmenter": None, "grid": evidence.grid.to_dict()}
    summary = run_summary(source, settings, prior, estimator, collected, (started, perceived, initialised), notes)
    write_run(out, collected, summary, inputs, force)
    return RunResult(summary, collected.rows)
