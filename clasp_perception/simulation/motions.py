"""Probing motions for the scene simulator: the joint trajectories a real robot would have executed
to probe a tabletop scene (paper A.2, simplified), with the external torques it would have felt.

Motion 0 sweeps free space from a raised home configuration to the paper's goal: the gripper tip
``behind`` (10 cm) beyond the mean of the objects, horizontally away from the camera, raised
until collision-free. Each later motion aims the probe (by default the outer face of the left
finger) at a point of an object's surface that the camera does not see, first among the points
that another object hides (where vision cannot tell which object is there, so the contact has more
than one candidate, paper 4.3), else among those the object hides itself: a collision-free
pre-contact configuration ``standoff`` outside that point (batched damped-least-squares IK,
clasp_perception.robot.ik, over random restarts, probe position + gripper orientation), a path to
it checked with python-fcl at every logged sample (a joint-space line, else random via-points),
then a joint-space line towards ``overshoot`` through the point that stops at the first sample fcl
reports in collision. The arm holds that configuration ``contact_hold`` s, retraces its approach
back to the pre-contact configuration and rests ``rest_time`` s.

Every logged sample moves each joint by at most ``step = min(planning_step, max_joint_speed /
rate_hz)`` and is the configuration that fcl checked, so a contact penetrates by at most one step
and the contact flags equal fcl's verdict at every sample: the stopping sample and its hold are in
collision, everything else (the retraction retraces free samples) is free of objects and table.
Robot self-collision is not checked.

External torques (N·m): N(0, torque_noise) on every joint; in contact, plus ``J_c(q)^T f`` with
J_c the (3, n) positional Jacobian of the contact point fixed on the contacting link and f along
the object's outward surface normal there (the push on the robot), scaled so that the largest
|tau| is ``contact_torque``. Joints that do not move the contacting link feel only the noise.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import open3d as o3d
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.robot.ik import solve_ik
from clasp_perception.simulation.mesh_scene import MeshScene
from clasp_perception.types import JointSample, invert_transform, transform_points

if TYPE_CHECKING:
    from clasp_perception.robot.model import RobotModel

# Raised home configurations of the shipped robots (radians, joint_names order): gripper tip about
# 0.45 m in front of the base and 0.65 m up, pointing down. Other robots start at q = 0 (clipped).
HOMES = {"iiwa14": (0.0, 0.15, 0.0, -1.1, 0.0, 1.85, 0.0)}

IK_SEEDS = 8  # restarts per IK target (the current configuration and random ones)
TARGETS_PER_BATCH = 8  # occluded surface points solved in one batched IK call
TARGET_BATCHES = 3  # batches tried per object before the next object
ROLLS = (0.0, 0.5, -0.5)  # rad: gripper turned about the surface normal, tried for each target
SURFACE_SAMPLES = 600  # candidate points drawn per object
HIDDEN_MARGIN = 0.01  # m of surface in front of a candidate target along the camera ray
CONTACT_HIDDEN_MARGIN = 0.005  # m, the same for the contact point actually reached
TABLE_MARGIN = 0.03  # m: targets at least this far above the table top
MIN_TARGET_SPACING = 0.03  # m between the contact points of different motions
HANDLE_TARGET_RADIUS = 0.01  # m from a handle point within which a target counts as on the handle
LIFT = 0.15  # m: via-points raise the gripper this far
RANDOM_VIAS = 24  # random via-points tried per blocked connection
GOAL_RAISES = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3)  # m above the goal point, lowest collision-free wins


@dataclass
class ProbingConfig:
    """How the probing motions are generated.

    rate_hz: joint samples per second. max_joint_speed: rad/s. planning_step: rad, the largest
    joint change between two fcl-checked (= logged) samples. rest_time: s the arm rests after each
    motion (≥ 0.3 so a log reader with 0.2 s rest detection splits motions). contact_hold: s the
    arm stays at the contact configuration. torque_noise: N·m std on every joint. contact_torque:
    N·m, the largest |tau| a contact produces (well above the 2 N·m threshold). n_motions: motions
    in all, the first free. seed: all randomness. behind: m from the objects' mean to motion 0's
    goal, away from the camera. standoff, overshoot: m from the target to the pre-contact probe
    position outside the surface and to the end of the approach inside it. home: start
    configuration (rad, joint_names order); None: HOMES[model.name] or q = 0. probe_link: the
    link whose geometry probes; probe_point: (3,) m, the probing point in that link's frame;
    probe_axis: (3,) unit link axis turned into the surface; down_axis: (3,) unit link axis
    turned downwards (the fingers' direction); tip_point: (3,) m, the gripper tip in the link frame.
    target_handles: aim contacts at handles first (surface points within HANDLE_TARGET_RADIUS of
    an object's handle points, plan_probing_motions' ``handles``), then at the other hidden points.
    """

    rate_hz: float = 100.0
    max_joint_speed: float = 0.6
    planning_step: float = 0.01
    rest_time: float = 0.5
    contact_hold: float = 0.1
    torque_noise: float = 0.1
    contact_torque: float = 5.0
    n_motions: int = 3
    seed: int = 0
    behind: float = 0.10
    standoff: float = 0.04
    overshoot: float = 0.03
    home: tuple[float, ...] | None = None
    probe_link: str = "gripper_palm"
    probe_point: tuple[float, float, float] = (0.0, 0.051, 0.10)
    probe_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    down_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    tip_point: tuple[float, float, float] = (0.0, 0.0, 0.12)
    target_handles: bool = False

    def validate(self) -> None:
        """ClaspError naming the first invalid field."""
        positive = ("rate_hz", "max_joint_speed", "planning_step", "contact_torque", "standoff", "overshoot")
        for name in positive:
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ClaspError(f"probing {name} must be positive, got {value}")
        for name in ("contact_hold", "torque_noise", "behind"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ClaspError(f"probing {name} must be >= 0, got {value}")
        if not self.rest_time >= 0.3:
            raise ClaspError(
                f"probing rest_time must be >= 0.3 s (log readers need 0.2 s of rest), got {self.rest_time}"
            )
        if self.n_motions < 1:
            raise ClaspError(f"probing n_motions must be at least 1, got {self.n_motions}")


@dataclass
class ProbeMotion:
    """One probing motion, sampled at the config's rate.

    q: (K, n) joint positions (rad, model.joint_names order). t: (K,) s from the log start.
    tau_ext: (K, n) N·m. contact: (K,) bool, True at the samples in contact (the stopping sample
    and its hold). contact_point: (3,) world point on the object's surface where the robot touched,
    or None. contact_link: the touching link, or None. contact_object: index into the planner's
    objects, or None. kind: "free" or "contact".
    """

    q: np.ndarray
    t: np.ndarray
    tau_ext: np.ndarray
    contact: np.ndarray
    contact_point: np.ndarray | None
    contact_link: str | None
    contact_object: int | None
    kind: str

    @property
    def contact_time(self) -> float | None:
        """t of the first sample in contact, None for a free motion."""
        hits = np.flatnonzero(self.contact)
        return float(self.t[hits[0]]) if len(hits) else None


def plan_probing_motions(
    model: RobotModel,
    objects: Sequence[o3d.geometry.TriangleMesh],
    table: o3d.geometry.TriangleMesh,
    camera_position,
    config: ProbingConfig | None = None,
    object_names: Sequence[str] | None = None,
    handles: Sequence[np.ndarray | None] | None = None,
) -> list[ProbeMotion]:
    """``config.n_motions`` probing motions of the robot in a scene (module docstring).

    objects: watertight world-frame meshes (either winding); table: world-frame mesh (its
    highest vertex is the table top); camera_position: (3,) world. object_names name the objects
    in errors (default "object <index>"). handles: per object (K, 3) world points on its handle, or
    None (for ``config.target_handles``). Deterministic for a seed. Raises ClaspError when the
    home configuration collides, no collision-free goal configuration exists, or no occluded point
    of any object can be touched.
    """
    config = config or ProbingConfig()
    config.validate()
    if not objects:
        raise ClaspError("probing motions need at least one object")
    names = list(object_names) if object_names is not None else [f"object {i}" for i in range(len(objects))]
    if len(names) != len(objects):
        raise ClaspError(f"{len(names)} object names for {len(objects)} objects")
    handles = list(handles) if handles is not None else [None] * len(objects)
    if len(handles) != len(objects):
        raise ClaspError(f"{len(handles)} handle point sets for {len(objects)} objects")
    camera = np.asarray(camera_position, dtype=np.float64)
    if camera.shape != (3,) or not np.all(np.isfinite(camera)):
        raise ClaspError(f"camera_position must be 3 finite numbers, got {np.asarray(camera_position).tolist()}")
    with one_torch_thread():
        planner = _Planner(model, objects, table, camera, config, names, handles)
        return planner.plan()


@contextlib.contextmanager
def one_torch_thread():
    """Run torch on one thread, restoring the count after: the IK's small batched FK is fastest so
    (measured: intra-op threads on a busy 2-core CPU made planning 30 times slower)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def motions_to_joint_samples(motions: Sequence[ProbeMotion]) -> list[JointSample]:
    """Every sample of the motions in order, as joint samples with tau_ext and the contact flag.
    ClaspError if the times are not strictly increasing (motions not from one plan)."""
    samples = [
        JointSample(t=float(t), positions=q.copy(), tau_ext=tau.copy(), contact=bool(c))
        for m in motions
        for t, q, tau, c in zip(m.t, m.q, m.tau_ext, m.contact)
    ]
    times = np.array([s.t for s in samples])
    if len(times) > 1 and not np.all(np.diff(times) > 0):
        bad = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        raise ClaspError(f"probing motions are not in time order: sample {bad} at t={times[bad]} s")
    return samples


# --------------------------------------------------------------------------------------------
# The planner
# --------------------------------------------------------------------------------------------


@dataclass
class PlannedContact:
    """A planned contact: samples after the motion's start up to the pre-contact configuration (path),
    the free approach samples (k, n), the stopping configuration, what it touches and the (n,)
    torque J_c^T f it causes there (module docstring)."""

    path: np.ndarray
    approach: np.ndarray
    stop: np.ndarray
    link: str
    point: np.ndarray
    index: int
    torque: np.ndarray


class _Planner:
    def __init__(self, model, objects, table, camera, config: ProbingConfig, names: list[str], handles: list):
        self.model = model
        self.config = config
        self.names = names
        self.handles = handles
        if config.probe_link not in model.link_names:
            raise ClaspError(f"probing probe_link '{config.probe_link}' is not a link of {model.name}")
        self.scene = MeshScene(model, objects, table, camera)
        self.rng = np.random.default_rng(config.seed)
        self.step = min(config.planning_step, config.max_joint_speed / config.rate_hz)
        self.probe_point = np.asarray(config.probe_point, dtype=np.float64)
        self.probe_axis = np.asarray(config.probe_axis, dtype=np.float64)
        self.down_axis = np.asarray(config.down_axis, dtype=np.float64)
        self.tip_point = np.asarray(config.tip_point, dtype=np.float64)
        self.home = home_configuration(model, config)
        self.hidden_by_other = [self._hidden_by_other(i) for i in range(len(objects))]

    # ---- the motions ------------------------------------------------------------------------

    def plan(self) -> list[ProbeMotion]:
        if not self.scene.free(self.home):
            raise ClaspError(f"the probing home configuration {np.round(self.home, 3).tolist()} is in collision")
        free_path = self._goal_path(self.home)
        segments = [("free", np.concatenate([self.home[None], free_path]), None)]
        q = free_path[-1]
        touched: list[np.ndarray] = []
        for motion in range(1, self.config.n_motions):
            probe = self._probe(q, motion, touched)
            segments.append(("contact", np.concatenate([q[None], probe.path]), probe))
            touched.append(probe.point)
            q = probe.path[-1]
        return self._sample(segments)

    def _sample(self, segments) -> list[ProbeMotion]:
        """Timed motions with rests, contact holds and torques from the planned segments."""
        motions, t0 = [], 0.0
        for kind, path, probe in segments:
            motions.append(timed_motion(kind, path, probe, self.config, self.rng, t0, self.model.n_joints))
            t0 = motions[-1].t[-1] + 1.0 / self.config.rate_hz
        return motions

    # ---- motion 0: to the goal behind the objects ---------------------------------------------

    def _goal_path(self, start: np.ndarray) -> np.ndarray:
        """Samples (K, n) from start (exclusive) to a collision-free configuration with the gripper
        tip ``behind`` beyond the objects' mean, raised as little as needed."""
        centres = np.array([v.mean(axis=0) for v, _ in self.scene.meshes])
        goal = behind_point(centres.mean(axis=0), self.scene.camera, self.config.behind)
        heights = np.repeat(np.asarray(GOAL_RAISES), IK_SEEDS)
        targets = goal + np.outer(heights, [0.0, 0.0, 1.0])
        down = [(self.down_axis, np.tile([0.0, 0.0, -1.0], (len(targets), 1)))]
        for axes in (down, []):  # pointing down, else any orientation
            seeds = self._seeds(start, len(GOAL_RAISES))
            q, ok = solve_ik(self.model, seeds, self.config.probe_link, self.tip_point, targets, axes)
            for row in sorted(by_distance(q, ok, start), key=lambda r: heights[r]):
                if self.scene.clear(q[row]):
                    path = self._connect(start, q[row])
                    if path is not None:
                        return path
        where = ", ".join(f"{v:.3f}" for v in goal)
        raise ClaspError(
            f"no collision-free configuration reaches the goal behind {', '.join(self.names)} "
            f"(gripper tip at ({where}) m, raised up to {GOAL_RAISES[-1]} m)"
        )

    # ---- contact motions ---------------------------------------------------------------------

    def _probe(self, start: np.ndarray, motion: int, touched: list[np.ndarray]) -> PlannedContact:
        """A contact on an occluded point, trying the objects in turn from object (motion - 1),
        those with surface that another object hides first."""
        count = len(self.names)
        turn = [(motion - 1 + k) % count for k in range(count)]
        failures = []
        for index in sorted(turn, key=lambda i: not self.hidden_by_other[i]):
            probe, reason = self._probe_object(start, index, touched)
            if probe is not None:
                return probe
            failures.append(f"{self.names[index]}: {reason}")
        raise ClaspError(f"probing motion {motion}: no occluded point can be touched ({'; '.join(failures)})")

    def _hidden_by_other(self, index: int) -> bool:
        """Whether another object hides part of object ``index``'s surface from the camera (on a
        fixed sample of SURFACE_SAMPLES points, so the motions' random stream is left alone)."""
        points, _ = self.scene.sample_surface(index, SURFACE_SAMPLES, np.random.default_rng(0))
        points = points[self.scene.hidden_depth(points) > HIDDEN_MARGIN]
        seen = self.scene.first_seen(points)
        return bool(((seen != index) & (seen >= 0)).any())

    def _targets(self, index: int, touched: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Occluded surface points (M, 3) of object ``index`` in random order, those on its handle
        first (with ``target_handles``), then those another object hides, and their outward normals."""
        points, normals = self.scene.sample_surface(index, SURFACE_SAMPLES, self.rng)
        keep = (self.scene.hidden_depth(points) > HIDDEN_MARGIN) & (np.abs(normals[:, 2]) < 0.5)
        keep &= points[:, 2] > self.scene.table_top + TABLE_MARGIN
        for p in touched:
            keep &= np.linalg.norm(points - p, axis=1) > MIN_TARGET_SPACING
        points, normals = points[keep], normals[keep]
        seen = self.scene.first_seen(points)
        hidden_by_other = (seen != index) & (seen >= 0)
        on_handle = np.zeros(len(points), dtype=bool)
        handle = self.handles[index]
        if self.config.target_handles and handle is not None and len(points):
            gap = np.linalg.norm(points[:, None, :] - np.asarray(handle)[None], axis=-1).min(axis=1)
            on_handle = gap <= HANDLE_TARGET_RADIUS
        order = np.lexsort((~hidden_by_other, ~on_handle))  # handle points first, then hidden by another
        return points[order], normals[order]

    def _probe_object(self, start: np.ndarray, index: int, touched) -> tuple[PlannedContact | None, str]:
        points, normals = self._targets(index, touched)
        if not len(points):
            return None, "no surface point hidden from the camera away from the table"
        c = self.config
        reachable = False
        for batch in range(TARGET_BATCHES):
            chosen = slice(batch * TARGETS_PER_BATCH, (batch + 1) * TARGETS_PER_BATCH)
            p, n = points[chosen], normals[chosen]
            if not len(p):
                break
            for axes, variants in self._probe_orientations(n):
                per_target = variants * IK_SEEDS
                targets = np.repeat(p + c.standoff * n, per_target, axis=0)
                seeds = self._seeds(start, len(p) * variants)
                q, ok = solve_ik(self.model, seeds, c.probe_link, self.probe_point, targets, axes)
                for i in range(len(p)):
                    rows = slice(i * per_target, (i + 1) * per_target)
                    for row in by_distance(q[rows], ok[rows], start)[:3]:
                        q_pre = q[rows][row]
                        reachable = True
                        if not self.scene.clear(q_pre):
                            continue
                        axes_row = [(a, w[i * per_target + row][None]) for a, w in axes]
                        probe = self._approach(start, q_pre, p[i] - c.overshoot * n[i], axes_row, touched)
                        if probe is not None:
                            return probe, ""
        reason = "no touch of a hidden point" if reachable else "no IK solution for a hidden point"
        return None, f"{reason} ({min(len(points), TARGET_BATCHES * TARGETS_PER_BATCH)} tried)"

    def _probe_orientations(self, n: np.ndarray):
        """IK axis constraints for targets with outward normals n (M, 3), each as (axes with
        (M * variants * IK_SEEDS, 3) world directions, variants): first the probe axis into the
        surface and the fingers down along it, turned by each of ROLLS about the normal; then the
        probe axis alone (the gripper free to pitch, for targets out of reach pointing down)."""
        per_target = len(ROLLS) * IK_SEEDS
        down = np.array([0.0, 0.0, -1.0]) - n[:, 2:3] * n
        down /= np.linalg.norm(down, axis=1, keepdims=True)
        side = np.cross(n, down)
        rolls = np.repeat(np.asarray(ROLLS), IK_SEEDS)[None, :, None]
        fingers = (np.cos(rolls) * down[:, None] + np.sin(rolls) * side[:, None]).reshape(-1, 3)
        yield [(self.probe_axis, np.repeat(-n, per_target, axis=0)), (self.down_axis, fingers)], len(ROLLS)
        yield [(self.probe_axis, np.repeat(-n, IK_SEEDS, axis=0))], 1

    def _approach(self, start, q_pre, through, axes, touched) -> PlannedContact | None:
        """Approach from q_pre towards the probe at ``through`` (keeping the IK axes, (1, 3) each);
        a PlannedContact if it first touches an object at a point hidden from the camera, away from the
        points ``touched`` before, and a free path from start to q_pre exists."""
        q_end, ok = solve_ik(self.model, q_pre[None], self.config.probe_link, self.probe_point, through[None], axes)
        if not ok[0]:
            return None
        line = joint_line(q_pre, q_end[0], self.step)
        hit = self.scene.first_collision(line)
        if hit is None:
            return None
        found = self.scene.contact(line[hit])
        if found is None:
            return None
        link, point, normal, index = found
        if self.scene.hidden_depth(point[None])[0] <= CONTACT_HIDDEN_MARGIN:
            return None
        if any(np.linalg.norm(point - p) <= MIN_TARGET_SPACING for p in touched):
            return None
        torque = contact_torque(self.model, line[hit], link, point, normal, self.config.contact_torque)
        if torque is None:
            return None
        path = self._connect(start, q_pre)
        if path is None:
            return None
        return PlannedContact(path, line[:hit], line[hit], link, point, index, torque)

    # ---- paths -------------------------------------------------------------------------------

    def _connect(self, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray | None:
        """Collision-free samples (K, n) from q_a (exclusive) to q_b: a joint-space line, else via
        the gripper lifted above both ends, else random via-points; None if all are blocked."""
        direct = joint_line(q_a, q_b, self.step)
        if self._all_free(direct):
            return direct
        for vias in lift_vias(self.model, self.config, q_a, q_b, max(self.scene.tops)):
            path = self._through(q_a, vias, q_b)
            if path is not None:
                return path
        mid = 0.5 * (q_a + q_b)
        for attempt in range(RANDOM_VIAS):
            sigma = 0.3 + 0.7 * attempt / max(1, RANDOM_VIAS - 1)
            via = np.clip(mid + self.rng.normal(0.0, sigma, size=mid.shape), self.model.lower, self.model.upper)
            path = self._through(q_a, [via], q_b)
            if path is not None:
                return path
        return None

    def _through(self, q_a, vias, q_b) -> np.ndarray | None:
        points = [q_a, *vias, q_b]
        path = np.concatenate([joint_line(a, b, self.step) for a, b in zip(points[:-1], points[1:])])
        return path if self._all_free(path) else None

    def _all_free(self, samples: np.ndarray) -> bool:
        return all_free(samples, self.scene.free)

    # ---- helpers -----------------------------------------------------------------------------

    def _seeds(self, start: np.ndarray, groups: int) -> np.ndarray:
        return ik_seeds(self.model, start, groups, self.rng)


def joint_line(q_a: np.ndarray, q_b: np.ndarray, step: float) -> np.ndarray:
    """Joint-space line from q_a (exclusive) to q_b (inclusive), (m, n) samples, each joint moving
    at most ``step`` rad between samples; (1, n) = q_b when q_a == q_b."""
    count = max(1, math.ceil(np.abs(q_b - q_a).max() / step - 1e-9))
    fractions = np.arange(1, count + 1) / count
    return q_a + fractions[:, None] * (q_b - q_a)


# --------------------------------------------------------------------------------------------
# Shared with the closed loop (clasp_perception.active): paths, IK seeds, timing and torques
# --------------------------------------------------------------------------------------------


def home_configuration(model: RobotModel, config: ProbingConfig) -> np.ndarray:
    """(n,) rad: config.home, else HOMES[model.name], else q = 0, clipped to the limits; ClaspError
    for a home of the wrong length."""
    home = HOMES.get(model.name) if config.home is None else config.home
    home = np.zeros(model.n_joints) if home is None else np.asarray(home, dtype=np.float64)
    if home.shape != (model.n_joints,):
        raise ClaspError(f"probing home must have {model.n_joints} joint values, got {home.shape}")
    return np.clip(home, model.lower, model.upper)


def all_free(samples: np.ndarray, free) -> bool:
    """Whether ``free(q)`` holds for every sample q of samples (K, n); checks coarse to fine (from
    the end) to fail early."""
    checked = np.zeros(len(samples), dtype=bool)
    for stride in (32, 8, 1):
        for k in range(len(samples) - 1, -1, -stride):
            if not checked[k]:
                checked[k] = True
                if not free(samples[k]):
                    return False
    return True


def behind_point(centre: np.ndarray, camera: np.ndarray, behind: float) -> np.ndarray:
    """(3,) world: ``behind`` m beyond ``centre`` (3,) horizontally away from ``camera`` (3,) (the
    paper's goal, A.2); ``centre`` itself when the camera is straight above it."""
    away = np.asarray(centre, dtype=np.float64) - camera
    away[2] = 0.0
    if np.linalg.norm(away) <= 1e-9:
        return np.asarray(centre, dtype=np.float64).copy()
    return centre + behind * away / np.linalg.norm(away)


def ik_seeds(model: RobotModel, start: np.ndarray, groups: int, rng: np.random.Generator) -> np.ndarray:
    """(groups * IK_SEEDS, n) IK seeds: per group, start and IK_SEEDS - 1 random configurations."""
    lower, upper = model.lower, model.upper
    margin = 0.05 * (upper - lower)
    random = rng.uniform(lower + margin, upper - margin, size=(groups, IK_SEEDS - 1, len(start)))
    return np.concatenate([np.broadcast_to(start, (groups, 1, len(start))), random], axis=1).reshape(-1, len(start))


def by_distance(q: np.ndarray, ok: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Indices of the converged rows of q (B, n), nearest to start (largest joint change) first."""
    rows = np.flatnonzero(ok)
    return rows[np.argsort(np.abs(q[rows] - start).max(axis=1), kind="stable")]


def lift_vias(
    model: RobotModel,
    config: ProbingConfig,
    q_a: np.ndarray,
    q_b: np.ndarray,
    top: float,
    above_ends: bool = True,
) -> list[list[np.ndarray]]:
    """Via-point lists from q_a to q_b: the gripper tip lifted above the middle of both ends, and
    above each end in turn, pointing down (IK, seeded at the ends), LIFT above ``top`` (m, world
    z: the highest obstacle) and, with ``above_ends``, LIFT above the higher end too (out of reach
    when an end is already high, as the iiwa's home is)."""
    tip_point, down_axis = np.asarray(config.tip_point), np.asarray(config.down_axis)
    T = model.forward_kinematics(np.stack([q_a, q_b]))[config.probe_link].numpy()
    tips = T[:, :3, :3] @ tip_point + T[:, :3, 3]
    height = (max(tips[:, 2].max(), top) if above_ends else top) + LIFT
    targets = np.array([[*tips.mean(axis=0)[:2], height], [*tips[0, :2], height], [*tips[1, :2], height]])
    seeds = np.stack([0.5 * (q_a + q_b), q_a, q_b])
    down = np.tile([0.0, 0.0, -1.0], (3, 1))
    q, ok = solve_ik(model, seeds, config.probe_link, tip_point, targets, [(down_axis, down)])
    options = []
    if ok[0]:
        options.append([q[0]])
    if ok[1] and ok[2]:
        options.append([q[1], q[2]])
    return options


def contact_torque(
    model: RobotModel, q: np.ndarray, link: str, point: np.ndarray, normal: np.ndarray, magnitude: float
) -> np.ndarray | None:
    """(n,) N·m external torque of a contact at configuration q (n,): J_c(q)^T f with J_c the
    positional Jacobian of the world point (3,) fixed on ``link`` and f along the object's outward
    ``normal`` (3,), scaled so that its largest |tau| is ``magnitude``; None when the push moves no
    joint (module docstring)."""
    T_world_link = model.forward_kinematics(q)[link][0].numpy()
    point_link = transform_points(invert_transform(T_world_link), point)
    tau = model.jacobian(q, link, point_link)[0, :3].numpy().T @ normal  # push f = normal
    if np.abs(tau).max() < 1e-6:
        return None
    return tau * (magnitude / np.abs(tau).max())


def timed_motion(
    kind: str,
    path: np.ndarray,
    probe: PlannedContact | None,
    config: ProbingConfig,
    rng: np.random.Generator,
    t0: float,
    n_joints: int,
) -> ProbeMotion:
    """One motion sampled at ``config.rate_hz`` from t0 (s): a free one (probe None) follows path
    (K, n) and rests at its end; a contact follows path, the probe's approach to its stop, holds
    there ``contact_hold`` s, retraces the approach and rests at path[-1]. Torques: N(0,
    torque_noise) from ``rng`` on every sample, plus the probe's torque in contact."""
    rest = max(1, round(config.rest_time * config.rate_hz))
    hold = round(config.contact_hold * config.rate_hz)
    if probe is None:
        q = np.concatenate([path, np.repeat(path[-1:], rest, axis=0)])
        contact = np.zeros(len(q), dtype=bool)
    else:
        retract = np.concatenate([probe.approach[::-1], path[-1:]])
        stops = np.repeat(probe.stop[None], 1 + hold, axis=0)
        q = np.concatenate([path, probe.approach, stops, retract, np.repeat(path[-1:], rest, axis=0)])
        contact = np.zeros(len(q), dtype=bool)
        first = len(path) + len(probe.approach)
        contact[first : first + len(stops)] = True
    tau = rng.normal(0.0, config.torque_noise, size=(len(q), n_joints))
    if probe is not None:
        tau[contact] += probe.torque
    t = t0 + np.arange(len(q)) / config.rate_hz
    return ProbeMotion(
        q=q,
        t=t,
        tau_ext=tau,
        contact=contact,
        contact_point=None if probe is None else probe.point,
        contact_link=None if probe is None else probe.link,
        contact_object=None if probe is None else probe.index,
        kind=kind,
    )
