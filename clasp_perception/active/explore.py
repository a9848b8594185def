"""The closed loop on a simulated scene: perceive, propose from the belief, execute, measure,
update; K times (what ``clasp explore`` runs).

The head camera's frame is perceived once (the camera is static). Each round the belief proposes
probes (active.policies, from the belief alone); the simulator executes the best one against the
TRUE meshes (:func:`execute_probe`: fcl at every sample, the torque model and sample rate of
simulation.motions); its joint samples go through a MeasurementSplitter, and each measurement
they complete updates the estimator (CLASP, or ExploreSettings.method). The robot starts the next
round where the last one ended. When the policy has no safe probe left (policies.NoSafeProbe) the
loop stops there with a note, and the output holds the rounds done (run.json's
``explore.stopped_after``).

Output folder: ``log/`` (the executed trajectory as an ordinary v1 log: the frame, joints.csv with
torques and contact flags, ground truth; ``clasp run OUT/log`` with the same prior, method,
particles, seed and projection settings replays it to the same metrics) and what ``clasp run``
writes (metrics.csv, run.json with an ``explore`` section, observation_<k>/). The perception
reads the frame and ground truth from a log written as the final one is, so the replay sees
exactly the loop's inputs.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from clasp_perception import checks
from clasp_perception.active.policies import NoSafeProbe, propose_probes
from clasp_perception.active.robot import ProbingRobot
from clasp_perception.active.types import POLICIES, ProbeProposal, ProposalConfig
from clasp_perception.clasp.estimator import ShapeEstimator
from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.methods import METHODS
from clasp_perception.clasp.projection import DEFAULT_PRIOR_TERM
from clasp_perception.clasp.run import (
    ObservationCollector,
    RunSettings,
    apply_measurement,
    log_scene,
    make_estimator,
    run_prior,
    run_summary,
    write_run,
)
from clasp_perception.errors import ClaspError
from clasp_perception.io import open_log
from clasp_perception.io.atomic import check_output
from clasp_perception.perception.pipeline import perceive_log
from clasp_perception.priors.interface import checkpoint_file
from clasp_perception.robot.chs import DEFAULT_TORQUE_TOLERANCE
from clasp_perception.robot.contact import Measurement, MeasurementSplitter
from clasp_perception.robot.model import RobotModel
from clasp_perception.simulation.mesh_scene import MeshScene
from clasp_perception.simulation.motions import (
    PlannedContact,
    ProbeMotion,
    ProbingConfig,
    contact_torque,
    motions_to_joint_samples,
    timed_motion,
)
from clasp_perception.simulation.simulator import MAX_NOISE_SIGMA, ROBOT, head_camera_view, write_simulated_log

CONTACT_THRESHOLD = 2.0  # N·m, the simulated log's contact torque threshold (simulation.simulator)


@dataclass
class ExploreSettings:
    """policy: one of POLICIES; probes: rounds K; seed: scene jitter, depth noise, torque noise,
    proposals and the belief; particles, prior, checkpoint: the belief (as ``clasp run``);
    method: how the belief is updated, a name of clasp.methods.METHODS ("clasp", the paper's; or
    "clasp_resample", which redraws depleted particles); noise_sigma: m of depth noise along the
    rays (None: none); proposal, probing: how probes are proposed and executed; torque_tolerance:
    contacts localized by their joint torques, as ``clasp run --localize-contacts`` (default
    robot.chs.DEFAULT_TORQUE_TOLERANCE; None: the paper's CHS); prior_term: CLASP's L_prior, as
    ``clasp run --prior-term``; aim: CLASP's contact term aimed by the torques, as ``clasp run --aim``."""

    policy: str = "ig"
    probes: int = 3
    seed: int = 0
    particles: int = 30
    prior: str = "pssnet"
    checkpoint: str | None = None
    method: str = "clasp"
    noise_sigma: float | None = 0.02
    proposal: ProposalConfig = field(default_factory=ProposalConfig)
    probing: ProbingConfig = field(default_factory=ProbingConfig)
    torque_tolerance: float | None = DEFAULT_TORQUE_TOLERANCE
    prior_term: str = DEFAULT_PRIOR_TERM
    aim: float = 0.0

    def __post_init__(self):
        if self.policy not in POLICIES:
            raise ClaspError(f"--policy must be one of {', '.join(POLICIES)}, got {self.policy!r}")
        checks.count(self.probes, "--probes")
        checks.seed(self.seed)
        checks.count(self.particles, "--particles")
        if self.method not in METHODS:
            raise ClaspError(f"--method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.noise_sigma is not None:
            checks.non_negative(self.noise_sigma, "--noise-sigma (m)", maximum=MAX_NOISE_SIGMA)
        self.probing.validate()

    def run_settings(self) -> RunSettings:
        """The settings of the ``clasp run`` that replays the output's log."""
        return RunSettings(
            prior=self.prior,
            checkpoint=self.checkpoint,
            method=self.method,
            particles=self.particles,
            seed=self.seed,
            torque_tolerance=self.torque_tolerance,
            prior_term=self.prior_term,
            aim=self.aim,
        )

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ExploreRound:
    """One round: the ranked candidates (the executed one first), the motion the simulator
    executed, each object's known-occupied voxels (R, R, R) bool when the probe was chosen, and
    the indices of the measurements its samples completed."""

    candidates: list[ProbeProposal]
    motion: ProbeMotion
    known_occupied: list[torch.Tensor]
    measurements: list[int] = field(default_factory=list)

    @property
    def chosen(self) -> ProbeProposal:
        return self.candidates[0]


@dataclass
class ExploreResult:
    """The rounds, the estimator after the last update and run.json's content."""

    rounds: list[ExploreRound]
    estimator: ShapeEstimator
    summary: dict


def execute_probe(
    world: MeshScene, model: RobotModel, path: np.ndarray, probing: ProbingConfig, rng: np.random.Generator, t0: float
) -> ProbeMotion:
    """The simulator executes the probe path (K, n) (path[0]: where the robot is) from t0 (s):
    along it until fcl reports a sample in collision, where it stops, holds, retraces its samples
    back to path[0] and rests (a contact motion, simulation.motions.timed_motion, its torque
    J_c^T f on the touching link), else to its end, where it rests (a free motion). A collision
    without a contact point carries the contact flag only (no torque)."""
    hit = world.first_collision(path[1:])
    if hit is None:
        return timed_motion("free", path, None, probing, rng, t0, model.n_joints)
    stop = path[hit + 1]
    found = world.contact(stop)
    link, point, index, torque = None, None, None, None
    if found is not None:
        link, point, normal, index = found
        torque = contact_torque(model, stop, link, point, normal, probing.contact_torque)
    torque = np.zeros(model.n_joints) if torque is None else torque
    probe = PlannedContact(path[:1], path[1 : hit + 1], stop, link, point, index, torque)
    return timed_motion("contact", path[:1], probe, probing, rng, t0, model.n_joints)


def explore(
    scene_name: str,
    out: str | Path,
    settings: ExploreSettings | None = None,
    mesh: str | None = None,
    scale=(1.0, 1.0, 1.0),
    recorder=None,
    progress=None,
    force: bool = False,
) -> ExploreResult:
    """Run the closed loop on ``scene_name`` (simulation.scenes; "mesh" with ``mesh`` and
    ``scale``) and write ``out`` (module docstring; io.atomic's rules, checked before any work).
    recorder: a recording.Recorder or None; progress: wraps the iteration over rounds."""
    settings = settings or ExploreSettings()
    run_settings = settings.run_settings()
    run_settings.check()
    inputs = (mesh, checkpoint_file(settings.checkpoint))
    check_output(out, folder=True, inputs=inputs, force=force)
    started = time.perf_counter()
    scene, T_world_camera, frame, _ = head_camera_view(scene_name, settings.seed, settings.noise_sigma, mesh, scale)
    model = RobotModel.load(ROBOT)
    camera = T_world_camera[:3, 3]
    with tempfile.TemporaryDirectory() as tmp:
        vision = Path(tmp) / "log"  # the frame and ground truth as the final log holds them
        write_simulated_log(vision, scene, T_world_camera, frame, [], model.joint_names)
        reader = open_log(vision)
        on_frame = None if recorder is None else recorder.log_frame_result
        observations, segmenter = perceive_log(reader, None, on_frame)
        groundtruth = GroundTruth.from_log(reader)
    perceived = time.perf_counter()
    prior = run_prior(run_settings, len(observations))
    estimator = make_estimator(run_settings, observations, prior, model, groundtruth)
    initialised = time.perf_counter()
    collected = ObservationCollector(estimator, settings.method)
    collected.add(None, 0.0)
    notes: list[str] = []
    if recorder is not None:
        recorder.log_groundtruth(scene.objects)
        log_scene(recorder, estimator, run_settings, 0.0, collected.means[-1])

    def update(m: Measurement) -> None:
        apply_measurement(estimator, m, collected, notes, run_settings, recorder)

    robot = ProbingRobot(model, [scene.table], settings.probing)
    world = MeshScene(model, [o.mesh for o in scene.objects], scene.table, camera)
    splitter = MeasurementSplitter(model.joint_names, CONTACT_THRESHOLD, source="explore")
    propose_rng, torque_rng = np.random.default_rng([settings.seed, 3]), np.random.default_rng([settings.seed, 2])
    q, t0 = robot.home, 0.0
    rounds: list[ExploreRound] = []
    samples = []
    stopped_after = None
    for _ in range(settings.probes) if progress is None else progress(range(settings.probes)):
        known = [o.known_occupied.clone() for o in estimator.scene.objects]
        k = settings.proposal.candidates if recorder is not None else 1
        try:
            candidates = propose_probes(estimator, robot, q, camera, k, settings.policy, settings.proposal, propose_rng)
        except NoSafeProbe as exc:
            stopped_after = len(rounds)
            notes.append(f"round {len(rounds) + 1}: {exc}; the exploration stopped after {len(rounds)} probe(s)")
            break
        motion = execute_probe(world, model, candidates[0].q, settings.probing, torque_rng, t0)
        done = ExploreRound(candidates, motion, known)
        rounds.append(done)
        if recorder is not None:
            recorder.set_time(t0)
            paths = [robot.link_points(c.q, robot.probing.probe_point) for c in candidates]
            recorder.log_probes(paths, [c.score for c in candidates], 0)
            recorder.log_robot(model, motion.q[::10], motion.t[::10])
        for sample in motions_to_joint_samples([motion]):
            samples.append(sample)
            m = splitter.add(sample)
            if m is not None:
                done.measurements.append(m.index)
                update(m)
        q, t0 = motion.q[-1], motion.t[-1] + 1.0 / settings.probing.rate_hz
    last = splitter.finish()
    if last is not None:
        rounds[-1].measurements.append(last.index)
        update(last)

    log = Path(out) / "log"
    source = {
        "log": str(log),
        "segmenter": segmenter,
        "explore": {
            "scene": scene_name,
            "settings": settings.to_dict(),
            "stopped_after": stopped_after,
            "rounds": [
                {
                    **r.chosen.summary(),
                    "contact": r.motion.contact_time is not None,
                    "contact_link": r.motion.contact_link,
                    "measurements": r.measurements,
                    "candidates": len(r.candidates),
                }
                for r in rounds
            ],
        },
    }
    summary = run_summary(source, run_settings, prior, estimator, collected, (started, perceived, initialised), notes)

    def write_log(folder: Path) -> None:
        write_simulated_log(folder / "log", scene, T_world_camera, frame, samples, model.joint_names)

    write_run(out, collected, summary, inputs, force, extra=write_log)
    return ExploreResult(rounds, estimator, summary)
