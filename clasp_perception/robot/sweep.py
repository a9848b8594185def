"""Robot measurements of a log on object grids: swept free space (paper eq. 1) and collision
hypothesis sets (eq. 2), per object and measurement — what a CLASP update consumes."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.io.files import resolve_inside
from clasp_perception.priors.data import SURFACE_BAND
from clasp_perception.robot.chs import CollisionHypotheses
from clasp_perception.robot.contact import ContactConfig, Measurement, split_measurements
from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.voxelize import CENTRE_MARGIN, RobotVoxelizer, RobotVoxelSettings
from clasp_perception.types import JointSample, ObjectObservation

LOG_JOINT_TOLERANCE = 0.05
"""Radians (or metres) a recorded joint value may lie outside its URDF limits (encoder and
controller overshoot)."""

NEAR_CONTACT_EROSION = CENTRE_MARGIN + SURFACE_BAND
"""Voxel sizes (RobotVoxelSettings.erosion) for the samples of a free motion near a contact: there
a voxel is swept free only where its centre lay at least SURFACE_BAND deep inside the robot, the
dual of the occupancy rule (an object occupies every voxel whose centre lies within SURFACE_BAND
of its surface, priors.data). Elsewhere the geometry itself sweeps (the default erosion). With the
geometry itself everywhere, the approaches to shallow_box seed 1's two contacts swept 2 and then
14 of the true box's voxels (tests/clasp/test_swept_free.py), which a projection can clear only
by moving a whole face."""

NEAR_CONTACT_TRAVEL = 2.0
"""Voxels: a free sample is near a contact when no link point lies farther than this from where it
is in the contact configuration that ends its motion or that the motion leaves from (bounded by
the links' bounding-box corners, summed over the samples between)."""


def log_urdf(log: Path, urdf: str) -> str | Path:
    """meta.json's robot.urdf: a file inside the log folder, else the name of a shipped robot.
    ClaspError naming meta.json for a path that is absolute or leaves the log (``..``, symlinks)."""
    log = Path(log)
    looks_like_name = "/" not in urdf and "\\" not in urdf and Path(urdf).suffix == ""
    if looks_like_name and not (log / urdf).is_file():
        return urdf
    return resolve_inside(log, urdf, log / "meta.json", None)


def log_robot_model(reader) -> RobotModel:
    """The robot model of a log reader's meta (a v1 log's meta.json, a bag's --urdf). A log folder
    is searched for the URDF's meshes; a single-file log (a bag) has none; a URDF file the user
    names (the reader's ``urdf_file``) finds its meshes beside it, and one the log holds as text
    (``urdf_text``, a bag's /robot_description) only by absolute paths."""
    log = Path(reader.path)
    robot = reader.meta.robot
    if robot is None:
        raise ClaspError("has no 'robot' section: no robot to sweep", log / "meta.json")
    if reader.urdf_file is not None:  # a URDF the user named (a bag's --urdf), not the log
        return RobotModel.load(reader.urdf_file)
    if reader.urdf_text is not None:  # a URDF the log holds as text (a bag's /robot_description)
        return RobotModel.from_text(reader.urdf_text, f"{log}:{robot.urdf}")
    return RobotModel.load(log_urdf(log, robot.urdf), [log] if log.is_dir() else [])


def log_joint_samples(reader, model: RobotModel) -> Iterator[JointSample]:
    """The log's joint states in the model's joint order, lazily; ClaspError for joint names the
    model lacks."""
    idx = model.check_joint_names(reader.meta.robot.joints, str(Path(reader.path) / "meta.json"))
    for s in reader.joints():
        yield JointSample(s.t, s.positions[idx], None if s.tau_ext is None else s.tau_ext[idx], s.contact, s.line)


def load_log_robot(reader, config: ContactConfig | None = None) -> tuple[RobotModel, list[Measurement]]:
    """The robot model of a log reader (:func:`log_robot_model`) and its joint states, checked
    against the model's limits and split into measurements."""
    log = Path(reader.path)
    model = log_robot_model(reader)
    if not reader.meta.has_joints:
        raise ClaspError("not found: the log has no joint states", log / "joints.csv")
    samples = list(log_joint_samples(reader, model))
    if samples:
        q = np.stack([s.positions for s in samples])
        model.check_configurations(q, log / "joints.csv", LOG_JOINT_TOLERANCE, [s.line for s in samples])
    measurements = split_measurements(
        samples, model.joint_names, reader.meta.robot.contact_torque_threshold, config, source=str(log / "joints.csv")
    )
    return model, measurements


@dataclass
class ObjectSweep:
    """One object grid's robot evidence. swept_free: per measurement the cumulative (X, Y, Z) bool
    robot-swept free space; chs: per contact its (X, Y, Z) bool CHS (against the swept space up to
    and including that measurement's free motion); chs_measurement: the measurement of each."""

    object_id: int
    swept_free: list[torch.Tensor] = field(default_factory=list)
    chs: list[torch.Tensor] = field(default_factory=list)
    chs_measurement: list[int] = field(default_factory=list)


@dataclass
class SweptMeasurement:
    """One measurement on the object grids (object id → (X, Y, Z) tensor each): swept, the free
    space swept so far (bool); chs, its contact's CHS (bool; None without contact); residuals,
    the torque residual r of each CHS voxel (float32, inf outside it; robot.chs.CollisionHypotheses.residuals)
    where the CHS was localized by torques that the contact had, else None; warnings, one per empty CHS."""

    swept: dict[int, torch.Tensor]
    chs: dict[int, torch.Tensor] | None = None
    residuals: dict[int, torch.Tensor] | None = None
    warnings: list[str] = field(default_factory=list)


class GridSweeper:
    """Robot evidence on fixed object grids, one measurement at a time (what a live CLASP update
    consumes). grids: object id → (shape (X, Y, Z), T_world_grid (4, 4)), all at voxel_size. A free
    motion sweeps with the geometry itself, its samples near a contact with NEAR_CONTACT_EROSION;
    a CHS takes the robot grown (robot.chs). torque_tolerance: None, the paper's CHS; else each
    contact's CHS is localized by its torques with this tolerance (CollisionHypotheses.localize)."""

    def __init__(
        self,
        model: RobotModel,
        grids: dict,
        voxel_size: float,
        restrict: bool = True,
        torque_tolerance: float | None = None,
    ):
        settings = RobotVoxelSettings(voxel_size=voxel_size)
        self.grids = {i: (tuple(shape), np.asarray(T)) for i, (shape, T) in grids.items()}
        self.voxelizer = RobotVoxelizer(model, settings)
        self.near_contact = RobotVoxelizer(model, replace(settings, erosion=NEAR_CONTACT_EROSION))
        self.left_contact: np.ndarray | None = None  # (n,) the contact configuration of the last measurement
        self.hypotheses: CollisionHypotheses | None = None  # built at the first contact
        self.model, self.settings = model, settings
        self.restrict, self.torque_tolerance = restrict, torque_tolerance
        self.swept = {i: torch.zeros(shape, dtype=torch.bool) for i, (shape, _) in self.grids.items()}

    def add(self, m: Measurement, known_free: dict | None = None) -> SweptMeasurement:
        """Adds measurement m (SweptMeasurement: the swept free space so far, its contact's CHS and
        torque residuals, the warnings). known_free: object id → (X, Y, Z) bool other free space
        (e.g. vision's) the CHS excludes."""
        pieces = self._pieces(m)
        for i, (shape, T) in self.grids.items():
            for voxelizer, q in pieces:
                self.swept[i] = self.swept[i] | voxelizer.swept(q, shape, T)
        self.left_contact = None if m.contact is None else np.asarray(m.contact.q, dtype=np.float64)
        if m.contact is None:
            return SweptMeasurement(dict(self.swept))
        if self.hypotheses is None:
            self.hypotheses = CollisionHypotheses(self.model, self.settings)
        chs = {}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for i, (shape, T) in self.grids.items():
                free = self.swept[i] if known_free is None else self.swept[i] | known_free[i].cpu()
                name = f"contact of measurement {m.index}, object {i}"
                chs[i] = self.hypotheses.build(m.contact, shape, T, free, self.restrict, name)
        residuals = None
        if self.torque_tolerance is not None:
            grids = {i: T for i, (_, T) in self.grids.items()}
            residuals = self.hypotheses.residuals(m.contact, chs, grids, self.restrict)
            chs = self.hypotheses.localize(m.contact, chs, grids, self.torque_tolerance, self.restrict, residuals)
            residuals = {i: r.float() for i, r in residuals.items()} or None
        return SweptMeasurement(dict(self.swept), chs, residuals, [str(w.message) for w in caught])

    def _pieces(self, m: Measurement) -> list[tuple[RobotVoxelizer, np.ndarray]]:
        """m's free motion as contiguous runs of samples (K_i, n), each with the voxelizer that sweeps
        it: NEAR_CONTACT_EROSION's for the samples near the contact it leaves from or ends in
        (NEAR_CONTACT_TRAVEL), the geometry's for the rest; neighbouring runs share a sample."""
        q = np.asarray(m.free_q, dtype=np.float64)
        if not len(q):
            return []
        reach = NEAR_CONTACT_TRAVEL * self.settings.voxel_size
        near = np.zeros(len(q), dtype=bool)
        if self.left_contact is not None:
            near |= self.voxelizer.travel(np.concatenate([self.left_contact[None], q]))[1:] < reach
        if m.contact is not None:
            near |= self.voxelizer.travel(np.concatenate([np.asarray(m.contact.q)[None], q[::-1]]))[1:][::-1] < reach
        starts = np.flatnonzero(np.diff(near.astype(np.int8), prepend=np.int8(2)) != 0)
        ends = np.append(starts[1:] + 1, len(q))
        return [
            (self.near_contact if near[a] else self.voxelizer, q[a : min(b, len(q))])
            for a, b in zip(starts, ends, strict=True)
        ]


def sweep_objects(
    model: RobotModel,
    measurements: list[Measurement],
    observations: list[ObjectObservation],
    restrict: bool = True,
    progress=lambda items: items,
    torque_tolerance: float | None = None,
) -> tuple[dict[int, ObjectSweep], list[str]]:
    """Swept free space and CHS of every measurement on every object grid, and the warnings (one
    per empty CHS). ``progress`` wraps the iteration over measurements, e.g. in a progress bar;
    restrict, torque_tolerance: as GridSweeper takes them."""
    voxel_size = observations[0].voxel_size
    if any(not math.isclose(o.voxel_size, voxel_size) for o in observations):
        raise ClaspError(f"object grids have different voxel sizes {sorted({o.voxel_size for o in observations})}")
    grids = {obs.object_id: (obs.known_free.shape, obs.T_world_grid) for obs in observations}
    sweeper = GridSweeper(model, grids, voxel_size, restrict, torque_tolerance)
    results = {obs.object_id: ObjectSweep(obs.object_id) for obs in observations}
    notes: list[str] = []
    for m in progress(measurements):
        swept = sweeper.add(m)
        notes += swept.warnings
        for i, result in results.items():
            result.swept_free.append(swept.swept[i])
            if swept.chs is not None:
                result.chs.append(swept.chs[i])
                result.chs_measurement.append(m.index)
    return results, notes
