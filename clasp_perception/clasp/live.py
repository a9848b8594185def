"""CLASP on a live stream: RGBD frames, joint samples and robot measurements interleaved, in the
order they happen, for as long as the robot runs.

Before the belief starts, frames fuse into the perception front end (perception.pipeline). The
belief starts on the first robot measurement (a joint sample that completes one, or a
Measurement given whole) or on :meth:`LiveEstimator.start`, from the objects seen so far.

Frames after the start still fuse into the front end's grids. Policy for the particles then:
**keep them, and constrain them by the new camera free space.** The voxels a late frame shows
free, on each object's grid as placed at the start, join its swept free space (the free space of
paper eq. 1 that L_free and rejection check shapes against), and the belief is updated on it at
once (``LiveConfig.condition_frames``; else at the next robot measurement): CLASP projects the
particles out of it as it does for swept space, the rejection baselines reject those inside it.
Why: re-encoding on every frame would cost a full CLASP projection of every particle onto every
constraint so far, per frame, and redraw latents that the contacts so far had already pinned
down (their assignments are kept, the projected latents are not); keeping costs one update only
when a frame adds free space, and the belief stays consistent with all evidence that can rule
shapes out. What keeping does not do is move the prior's proposal: a frame that reveals much new
surface leaves particles drawn from the old view. So the belief is re-encoded (each object's view
refreshed, particles redrawn, contacts re-assigned and every particle projected onto every
constraint, ShapeEstimator.redraw) when asked (:meth:`LiveEstimator.refresh`) and by itself when
some object's known voxels (occupied or free, on its prior grid) grew by more than
``LiveConfig.refresh_fraction`` of its grid since the belief was drawn. A new object (a segment
first seen after the start) gets particles of its own from the prior given its view; the robot's
free space counts on its grid from then on (no robot history is kept to re-sweep it).

Memory stays bounded on streams of any length: the front end keeps per object two grids and its
points thinned to one per ``LiveConfig.point_spacing`` cube (perception.pipeline.thin_points),
and no frames; the joint-sample splitter holds the samples of the measurement in progress only,
at most ``LiveConfig.max_pending_samples`` (robot.contact.MeasurementSplitter); update reports are
kept for the last ``LiveConfig.keep_reports`` updates. What grows is the belief's own evidence:
one contact record, per object one (R, R, R) bool CHS (R³ bytes: 262 kB at 64³) and per particle
J assignment flags for each contact event, which CLASP needs for every later update.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from clasp_perception import checks
from clasp_perception.clasp.estimator import ShapeEstimator
from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.methods import METHODS, UpdateReport
from clasp_perception.clasp.projection import ProjectionConfig
from clasp_perception.errors import ClaspError
from clasp_perception.perception.pipeline import Perception, PerceptionConfig
from clasp_perception.perception.segmentation import Segmenter
from clasp_perception.perception.voxelize import GridConfig
from clasp_perception.priors.interface import ShapePrior
from clasp_perception.robot.chs import DEFAULT_TORQUE_TOLERANCE
from clasp_perception.robot.contact import ContactConfig, Measurement, MeasurementSplitter
from clasp_perception.robot.model import RobotModel
from clasp_perception.types import JointSample, RGBDFrame


def _default_perception() -> PerceptionConfig:
    grid = GridConfig()
    return PerceptionConfig(grid=grid, point_spacing=grid.voxel_size / 2)


@dataclass
class LiveConfig:
    """Settings of a live estimator.

    method, particles, seed, projection, restrict, torque_tolerance: as ShapeEstimator takes them
    (torque_tolerance None: the paper's CHS; default robot.chs.DEFAULT_TORQUE_TOLERANCE). perception: the
    front end's settings (default: its defaults with points thinned to half a voxel).
    torque_threshold: N·m on any joint that signals contact (paper A.2: 2), unless
    contact.torque_threshold overrides it. max_pending_samples: the most joint samples held for
    the measurement in progress. condition_frames: update the belief at once on the free space of
    a late frame (else at the next measurement). refresh_fraction: re-encode the belief when an
    object's known voxels grew by more than this fraction of its grid since it was drawn (None:
    only on refresh()). keep_reports: update reports kept.
    """

    method: str = "clasp"
    particles: int = 100
    seed: int = 0
    projection: ProjectionConfig | None = None
    restrict: bool = True
    torque_tolerance: float | None = DEFAULT_TORQUE_TOLERANCE
    perception: PerceptionConfig = field(default_factory=_default_perception)
    contact: ContactConfig = field(default_factory=ContactConfig)
    torque_threshold: float = 2.0
    max_pending_samples: int = 100_000
    condition_frames: bool = True
    refresh_fraction: float | None = 0.05
    keep_reports: int = 100

    def __post_init__(self):
        if self.method not in METHODS:
            raise ClaspError(f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        if self.particles < 1:
            raise ClaspError(f"particles must be at least 1, got {self.particles}")
        if not self.torque_threshold > 0:
            raise ClaspError(f"torque_threshold must be a positive number of N·m, got {self.torque_threshold}")
        if self.torque_tolerance is not None:
            checks.non_negative(self.torque_tolerance, "torque_tolerance")
        if self.refresh_fraction is not None and not 0 < self.refresh_fraction <= 1:
            raise ClaspError(f"refresh_fraction must lie in (0, 1], got {self.refresh_fraction}")
        if self.keep_reports < 1:
            raise ClaspError(f"keep_reports must be at least 1, got {self.keep_reports}")


class LiveEstimator:
    """A shape belief fed by a live stream (module docstring); :meth:`add` takes any item.

    prior: a loaded ShapePrior; segmenter: the front end's segmenter; robot: the robot whose joint
    samples and measurements arrive (None: vision only); joint samples come in its joint order
    (robot.joint_names). groundtruth: true objects, for metrics and the privileged baselines.
    """

    def __init__(
        self,
        prior: ShapePrior,
        segmenter: Segmenter,
        robot: RobotModel | None = None,
        config: LiveConfig | None = None,
        groundtruth: GroundTruth | None = None,
    ):
        self.config = config or LiveConfig()
        self.prior, self.robot, self.groundtruth = prior, robot, groundtruth
        self.perception = Perception(segmenter, self.config.perception)
        self.splitter = (
            MeasurementSplitter(
                robot.joint_names,
                self.config.torque_threshold,
                self.config.contact,
                "joint states",
                self.config.max_pending_samples,
            )
            if robot is not None
            else None
        )
        self.estimator: ShapeEstimator | None = None
        self.notes: list[str] = []
        self._grown: dict[int, int] = {}  # object id → known voxels gained since the belief was drawn

    @property
    def started(self) -> bool:
        return self.estimator is not None

    def add(self, item: RGBDFrame | JointSample | Measurement) -> UpdateReport | None:
        """Takes a frame, a joint sample or a measurement; returns the report of the update it
        caused, if any."""
        if isinstance(item, RGBDFrame):
            return self.add_frame(item)
        if isinstance(item, JointSample):
            return self.add_joint_sample(item)
        if isinstance(item, Measurement):
            return self.add_measurement(item)
        raise ClaspError(f"a live estimator takes RGBDFrame, JointSample or Measurement, got {type(item).__name__}")

    def start(self) -> None:
        """Starts the belief from the objects seen so far (ClaspError if none was seen)."""
        if self.started:
            return
        cfg = self.config
        self.estimator = ShapeEstimator(
            self.perception.observations(),
            self.prior,
            cfg.method,
            cfg.particles,
            cfg.seed,
            self.robot,
            self.groundtruth,
            cfg.projection,
            cfg.restrict,
            cfg.torque_tolerance,
        )
        self._grown = {}

    def add_frame(self, frame: RGBDFrame) -> UpdateReport | None:
        """Fuses a frame; after the start, applies the late-frame policy (module docstring)."""
        result = self.perception.add_frame(frame)
        if not self.started:
            return None
        estimator = self.estimator
        index = {o.object_id: j for j, o in enumerate(estimator.scene.objects)}
        grown = {}
        for oid in sorted(set(result.object_points) & set(self.perception.volumes)):
            obs = self.perception.observation(oid)
            if oid not in index:
                estimator.add_object(obs)
                self.notes.append(f"object {oid} first seen in frame {frame.index}: particles of its own")
            else:
                grown[index[oid]] = obs
        report, known = estimator.add_views(grown, self.config.condition_frames)
        for j, gained in known.items():
            oid = estimator.scene.objects[j].object_id
            self._grown[oid] = self._grown.get(oid, 0) + gained
        limit = self.config.refresh_fraction
        if limit is not None and any(n > limit * self.prior.resolution**3 for n in self._grown.values()):
            return self.refresh()
        return self._kept(report)

    def add_joint_sample(self, sample: JointSample) -> UpdateReport | None:
        """Feeds one joint sample (robot joint order); updates on the measurement it completes."""
        if self.splitter is None:
            raise ClaspError("this live estimator has no robot model: it cannot take joint samples")
        m = self.splitter.add(sample)
        return None if m is None else self.add_measurement(m)

    def add_measurement(self, m: Measurement) -> UpdateReport | None:
        """Conditions the belief on one robot measurement, starting it first if needed; None (and a
        note) while no object has been seen: there is nothing for it to constrain."""
        if not self.started:
            if not self.perception.volumes:
                self.notes.append(f"measurement {m.index} before any object was seen: dropped")
                return None
            self.start()
        return self._kept(self.estimator.add_measurement(m))

    def finish(self) -> UpdateReport | None:
        """At the end of the stream: the update on the free motion still open, if any."""
        m = None if self.splitter is None else self.splitter.finish()
        return None if m is None else self.add_measurement(m)

    def refresh(self) -> UpdateReport:
        """Re-encodes the belief from the current views and re-applies the robot evidence so far
        (ShapeEstimator.redraw); starts it first if needed."""
        self.start()
        self._grown = {}
        return self._kept(self.estimator.redraw())

    def _kept(self, report: UpdateReport | None) -> UpdateReport | None:
        """``report``, with the estimator's reports cut to the last keep_reports."""
        del self.estimator.reports[: -self.config.keep_reports]
        return report


__all__ = ["LiveConfig", "LiveEstimator"]
