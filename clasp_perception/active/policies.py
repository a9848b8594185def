"""Probe proposals from the belief alone: where to touch next (no ground truth anywhere).

Candidates, each a joint path from the current configuration q (world = robot base):

- goals (paper A.2): per placing particle (ProposalConfig.particles, accepted first) the mean of
  its completed objects' occupied voxel centres, moved ``behind`` (10 cm) horizontally away from
  the camera; the gripper tip there, pointing down, raised as little as needed (GOAL_RAISES);
- surface targets: voxels of the placing particles' shapes on their surface (an occupied voxel
  with a free neighbour) in the region the camera did not see (neither known occupied nor known
  free nor swept), on side faces (outward normal from the blurred occupancy's gradient within 60°
  of horizontal) above the obstacles; the probe (ProbingConfig's probe point and axis, fingers
  down, else the probe axis alone) ``standoff`` outside the point, then a joint-space line
  through it to ``overshoot`` inside.

A path is a joint-space line, else through via-points with the gripper lifted above the belief
(simulation.motions.lift_vias), between IK solutions; each sample moves each joint at most the
robot's step. A candidate is kept only if its voxelized robot at every sample (robot.voxelize, the swept-space
settings) meets no known-occupied voxel of any object, and fcl finds no sample touching a known
obstacle (the table).

Policies rank the candidates: ``ig`` by the expected reduction in the particles' disagreement.
The scored particles are the accepted ones (all, when none is); for each, the outcome of a probe
is the first path sample whose voxelized robot meets a voxel its shape occupies (p > 0.5) — the
contact it predicts — binned by ``bin_samples`` samples, with "no contact" a bin of its own, and
certain given the particle. Observing the outcome keeps the particles that predicted it, so the
expected disagreement left is the within-group occupancy variance, and the score is what the
outcome removes of it: Σ_g (n_g / P) · Σ_v (m_g,v − m_v)², in voxels, with m the particles' mean
occupancy and m_g that of the n_g particles of outcome g (the between-group part of the total
variance Σ_v m_v (1 − m_v)). Unlike the entropy of the outcome (:func:`outcome_entropy`, kept in
ProbeProposal.information), it weighs a split by how much the two groups' shapes differ, not
only by how evenly it splits them. Ties go to the shorter path. ``goal``: goals only, by every
route (the line and the lifted ones), as the paper's roadmap planner (A.2): the particles are no
obstacles, so the shortest route (joint-space length) to any goal comes first, through the belief
and into whatever it touches; a contact invalidates the routes through it, so a route passing
within ``stop_radius`` of a configuration where an earlier contact stopped the robot (the
estimator's contact records) comes after every other, and the robot goes round instead of
pushing into the same place again. It expects the robot to have backed away from each contact
before it asks (clasp explore's contact motions retrace to where they started): from a start
within stop_radius of a stop, every route counts as invalidated.
``goal_ig``: the paper's whole procedure (A.2). While the gripper tip is at no goal (within
ProposalConfig.goal_radius of one horizontally, between it and its highest raise: the paper's
"satisfies a TSR"), goal's candidates and ranking, so the robot heads for a goal; once it is at
one, ig's candidates and ranking. The paper ends the task when the robot satisfies every goal; a
loop with probes left goes on with ig's instead. ``random``: a random order (the floor). All
randomness comes from the numpy Generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import islice

import numpy as np
import torch
import torch.nn.functional as F

from clasp_perception.active.robot import ProbingRobot
from clasp_perception.active.types import POLICIES, ProbeProposal, ProposalConfig
from clasp_perception.errors import ClaspError
from clasp_perception.robot.ik import solve_ik
from clasp_perception.simulation.motions import (
    GOAL_RAISES,
    IK_SEEDS,
    TABLE_MARGIN,
    behind_point,
    by_distance,
    ik_seeds,
    joint_line,
    lift_vias,
    one_torch_thread,
)
from clasp_perception.types import make_transform

MAX_NORMAL_Z = 0.5  # |n_z| of a surface target's outward normal: side faces only


@dataclass
class BeliefGrid:
    """One object of the belief as the proposer reads it, on its prior grid (frame T_world_grid,
    voxel_size m): known_occupied (R, R, R) bool, unseen (R, R, R) bool (neither known occupied,
    vision free nor swept free), occupied (P, R, R, R) bool, the scored particles' shapes (p > 0.5)."""

    object_id: int
    T_world_grid: np.ndarray
    voxel_size: float
    known_occupied: torch.Tensor
    unseen: torch.Tensor
    occupied: torch.Tensor

    def centres(self, idx: np.ndarray) -> np.ndarray:
        """(M, 3) world centres of voxel indices (M, 3)."""
        local = (idx + 0.5) * self.voxel_size
        return local @ self.T_world_grid[:3, :3].T + self.T_world_grid[:3, 3]


class NoSafeProbe(ClaspError):
    """The belief leaves no safe probe from the robot's configuration (the policy has nothing to do)."""


def belief_grids(estimator) -> tuple[list[BeliefGrid], np.ndarray]:
    """The estimator's objects as BeliefGrids and the indices (P,) of the scored particles (the
    accepted ones; all when none is)."""
    accepted = estimator.accepted
    scored = torch.nonzero(accepted).flatten() if accepted.any() else torch.arange(len(accepted))
    shapes = estimator.shapes()  # a view of the belief: indexed below, so copied
    grids = []
    for j, o in enumerate(estimator.scene.objects):
        unseen = ~(o.known_occupied | o.vision_free | o.swept_free)
        occupied = shapes[scored, j] > 0.5
        grids.append(BeliefGrid(o.object_id, o.T_world_grid, o.voxel_size, o.known_occupied.clone(), unseen, occupied))
    return grids, scored.numpy()


def propose_probes(
    estimator,
    robot: ProbingRobot,
    q: np.ndarray,
    camera_position,
    k: int = 1,
    policy: str = "ig",
    config: ProposalConfig | None = None,
    rng: np.random.Generator | None = None,
) -> list[ProbeProposal]:
    """Up to ``k`` ranked probes (best first) from configuration q (n,) (rad) for the belief of
    ``estimator`` (a clasp.estimator.ShapeEstimator), with the camera at camera_position (3,)
    world m (module docstring). rng: all randomness (default np.random.default_rng(0)).
    ClaspError for an unknown policy, k < 1 or a start configuration outside the limits;
    NoSafeProbe (a ClaspError) when no candidate is safe."""
    if policy not in POLICIES:
        raise ClaspError(f"unknown probing policy {policy!r} (valid: {', '.join(POLICIES)})")
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ClaspError(f"k (probes to propose) must be an integer >= 1, got {k!r}")
    camera = np.asarray(camera_position, dtype=np.float64)
    if camera.shape != (3,) or not np.all(np.isfinite(camera)):
        raise ClaspError(f"camera_position must be 3 finite numbers, got {np.asarray(camera_position).tolist()}")
    q = np.asarray(q, dtype=np.float64)
    robot.model.check_configurations(q, "start configuration")
    grids, scored = belief_grids(estimator)
    with one_torch_thread():
        stops = [c.q for c in estimator.scene.contacts if c.q is not None]
        proposer = Proposer(robot, grids, config or ProposalConfig(), rng or np.random.default_rng(0), stops)
        goals = proposer.goal_points(camera)
        ranking = policy
        if policy == "goal_ig":
            ranking = "ig" if proposer.at_goal(q, goals[0]) else "goal"
        candidates = proposer.goals(q, goals, every_route=ranking == "goal")
        if ranking != "goal":
            candidates += proposer.surface_probes(q)
        ranked = proposer.rank(candidates, ranking, q)
        if policy == "goal_ig":
            for c in ranked:
                c.policy, c.ranked_by = policy, ranking
        chosen = proposer.clear(ranked, k)
    if not chosen:
        raise NoSafeProbe(
            f"no safe probe from the configuration {np.round(q, 3).tolist()} (policy {policy}): every candidate "
            "is unreachable or meets known-occupied voxels or an obstacle"
        )
    for c in chosen:
        c.particle = int(scored[c.particle])
    return chosen


def route_length(path: np.ndarray) -> float:
    """rad: the joint-space length of path (K, n), the sum of its steps' largest joint changes
    (the goal planner's route cost)."""
    return float(np.abs(np.diff(path, axis=0)).max(axis=1).sum()) if len(path) > 1 else 0.0


def outcome_entropy(outcomes: np.ndarray) -> float:
    """Entropy (bits) of the outcomes (P,) int over equally weighted particles."""
    _, counts = np.unique(outcomes, return_counts=True)
    f = counts / counts.sum()
    return float(-(f * np.log2(f)).sum())


def disagreement_reduction(outcomes: np.ndarray, shapes: list[torch.Tensor]) -> float:
    """Voxels: Σ_g (n_g / P) · Σ_v (m_g,v − m_v)² (module docstring) of the outcomes (P,) int, over
    the objects' shapes, each (P, M) float occupancy of the same P particles (voxels on which they
    all agree add nothing, so callers may leave them out)."""
    labels, group = np.unique(outcomes, return_inverse=True)
    if len(labels) < 2:
        return 0.0
    members = torch.zeros(len(labels), len(outcomes), dtype=torch.float64)
    members[torch.from_numpy(group), torch.arange(len(outcomes))] = 1.0  # (G, P) one-hot
    counts = members.sum(dim=1, keepdim=True)  # (G, 1)
    total = 0.0
    for occupancy in shapes:
        occupancy = occupancy.double()  # a no-op for the float64 shapes rank passes
        between = (members @ occupancy) / counts - occupancy.mean(dim=0)  # (G, M): m_g − m
        total += float((counts / len(outcomes) * between**2).sum())
    return total


class Proposer:
    """Candidate probes and their scores for one decision (module docstring). grids: the belief
    (:func:`belief_grids`); the scored particles' shapes are the grids' ``occupied``. stops: C
    configurations (n,) rad where earlier contacts stopped the robot (none by default)."""

    def __init__(
        self,
        robot: ProbingRobot,
        grids: list[BeliefGrid],
        config: ProposalConfig,
        rng: np.random.Generator,
        stops=(),
    ):
        self.robot, self.model, self.probing = robot, robot.model, robot.probing
        self.grids, self.config, self.rng = grids, config, rng
        self.placing = min(config.particles, len(grids[0].occupied))
        self.voxelizers = [robot.voxelizer(g.voxel_size) for g in grids]
        self.top = max([robot.top, *(self._top(g) for g in grids)])  # m: highest obstacle or belief voxel
        self._crops = [crop_to(g.occupied, g) for g in grids]  # the scored shapes, for outcomes
        self._shapes = [None if c is None else c.voxels.flatten(1).float() for c in self._crops]  # (P, M) each
        self._known = [crop_to(g.known_occupied[None], g) for g in grids]  # for the safety check
        self.stops = np.asarray(stops, dtype=np.float64).reshape(-1, self.model.n_joints)  # (C, n)

    # ---- safety ------------------------------------------------------------------------------

    def safe(self, path: np.ndarray) -> bool:
        """Whether no sample of path (K, n) meets a known-occupied voxel (voxelized robot). Only the
        samples that may reach the known-occupied voxels' bounding box (RobotVoxelizer.may_meet)
        are voxelized, on that box alone: the same answer as the whole grid's."""
        for crop, voxelizer in zip(self._known, self.voxelizers):
            if crop is None:
                continue
            near = voxelizer.may_meet(path, crop.T_world_crop, (0, 0, 0), crop.shape)
            if not near.any():
                continue
            swept = voxelizer.occupancy(path[near], crop.shape, crop.T_world_crop, union=True)
            if (swept & crop.voxels).any():
                return False
        return True

    def blocked(self, path: np.ndarray) -> bool:
        """Whether a sample of path (K, n) comes within ProposalConfig.stop_radius (largest joint
        difference) of a configuration where an earlier contact stopped the robot: a route that
        contact invalidated (the goal policy's planner)."""
        if not len(self.stops):
            return False
        gaps = np.abs(path[:, None, :] - self.stops[None]).max(axis=2)  # (K, C)
        return bool(gaps.min() < self.config.stop_radius)

    def safe_reference(self, path: np.ndarray) -> bool:
        """:meth:`safe` the plain way, every sample voxelized on every whole grid: the reference
        it is tested (tests/active) and timed (benchmarks/active_touch.py) against."""
        for g, voxelizer in zip(self.grids, self.voxelizers):
            if g.known_occupied.any():
                swept = voxelizer.occupancy(path, tuple(g.known_occupied.shape), g.T_world_grid, union=True)
                if (swept & g.known_occupied).any():
                    return False
        return True

    def _free_config(self, q: np.ndarray) -> bool:
        return self.safe(q[None]) and self.robot.clear_of_obstacles(q[None])

    def clear(self, ranked: list[ProbeProposal], k: int) -> list[ProbeProposal]:
        """The first k of ``ranked`` whose every sample is clear of the obstacles (fcl: checked
        last, on the ranked candidates only, being the costliest check)."""
        out = []
        for candidate in ranked:
            if len(out) == k:
                break
            if self.robot.clear_of_obstacles(candidate.q):
                out.append(candidate)
        return out

    def routes(self, q_a: np.ndarray, q_b: np.ndarray, above_ends=(True,)):
        """The safe paths (K, n) from q_a (inclusive) to q_b, lazily: the joint-space line, then
        each route via the gripper lifted above the belief (simulation.motions.lift_vias), for
        each of its ``above_ends`` values in turn."""
        step = self.robot.step
        direct = np.concatenate([q_a[None], joint_line(q_a, q_b, step)])
        if self.safe(direct):
            yield direct
        for above in above_ends:
            for vias in lift_vias(self.model, self.probing, q_a, q_b, self.top, above):
                points = [q_a, *vias, q_b]
                path = np.concatenate([q_a[None], *(joint_line(a, b, step) for a, b in zip(points[:-1], points[1:]))])
                if self.safe(path):
                    yield path

    def connect(self, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray | None:
        """The first of :meth:`routes` (the line if it is safe); None if every route is blocked."""
        return next(self.routes(q_a, q_b), None)

    # ---- candidates --------------------------------------------------------------------------

    def goal_points(self, camera: np.ndarray) -> tuple[list[np.ndarray], list[int]]:
        """The placing particles' distinct goals (1 cm apart), world (3,) m each (module docstring),
        and the particle that placed each."""
        points, particles = [], []
        for p in range(self.placing):
            centres = [g.centres(torch.nonzero(g.occupied[p]).numpy()) for g in self.grids]
            centres = np.concatenate(centres)
            if not len(centres):
                continue
            goal = behind_point(centres.mean(axis=0), camera, self.config.behind)
            if all(np.linalg.norm(goal - other) > 0.01 for other in points):
                points.append(goal)
                particles.append(p)
        return points, particles

    def at_goal(self, q: np.ndarray, points: list[np.ndarray]) -> bool:
        """Whether the gripper tip at configuration q (n,) is at one of the goals ``points`` (module
        docstring: goal_radius horizontally, from the goal up to its highest raise)."""
        tip = self.robot.link_points(q[None], self.probing.tip_point)[0]
        radius = self.config.goal_radius
        return any(
            np.linalg.norm(tip[:2] - g[:2]) <= radius and g[2] - radius <= tip[2] <= g[2] + max(GOAL_RAISES) + radius
            for g in points
        )

    def goals(self, q: np.ndarray, goals: tuple[list[np.ndarray], list[int]], every_route: bool = False):
        """Paths to the goals ``goals`` (:meth:`goal_points`: the points and the particles that
        placed them), per goal the first of :meth:`routes`, or with ``every_route`` all of them,
        lifted above the ends or above the belief only (the goal policy's planner chooses among
        them); a list of ProbeProposal."""
        points, particles = goals
        if not points:
            return []
        heights = np.repeat(np.asarray(GOAL_RAISES), IK_SEEDS)
        targets = (np.asarray(points)[:, None, :] + np.outer(heights, [0.0, 0.0, 1.0])[None]).reshape(-1, 3)
        down = [(np.asarray(self.probing.down_axis), np.tile([0.0, 0.0, -1.0], (len(targets), 1)))]
        seeds = ik_seeds(self.model, q, len(points) * len(GOAL_RAISES), self.rng)
        tip = np.asarray(self.probing.tip_point)
        q_goal, ok = solve_ik(self.model, seeds, self.probing.probe_link, tip, targets, down)
        per_goal = len(heights)
        out = []
        for i, (goal, p) in enumerate(zip(points, particles)):
            rows = slice(i * per_goal, (i + 1) * per_goal)
            for row in sorted(by_distance(q_goal[rows], ok[rows], q), key=lambda r: heights[r]):
                end = q_goal[rows][row]
                if np.abs(end - q).max() < self.config.min_motion or not self._free_config(end):
                    continue
                routes = self.routes(q, end, (True, False) if every_route else (True,))
                paths = list(routes) if every_route else list(islice(routes, 1))
                out += [ProbeProposal(path, 0.0, "", "goal", goal, None, p) for path in paths]
                if paths:
                    break
        return out

    def surface_targets(self) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
        """Up to ``targets`` random surface targets of the placing particles (module docstring):
        world points (M, 3), outward unit normals (M, 3) and (object index, particle) of each."""
        points, normals, owners = [], [], []
        for j, g in enumerate(self.grids):
            occupied = g.occupied[: self.placing]
            if not occupied.any():
                continue
            solid = occupied.float()[:, None]
            near_free = F.max_pool3d(1.0 - solid, 3, stride=1, padding=1)[:, 0] > 0
            blurred = F.avg_pool3d(solid, 3, stride=1, padding=1)[:, 0]
            surface = occupied & near_free & g.unseen[None]
            idx = torch.nonzero(surface)  # (M, 4): particle, i, j, k
            if not len(idx):
                continue
            R = occupied.shape[1]
            gradient = []
            for axis in range(3):
                up, down = idx.clone(), idx.clone()
                up[:, 1 + axis] = (up[:, 1 + axis] + 1).clamp(max=R - 1)
                down[:, 1 + axis] = (down[:, 1 + axis] - 1).clamp(min=0)
                gradient.append(blurred[tuple(up.T)] - blurred[tuple(down.T)])
            n = -torch.stack(gradient, dim=1).double().numpy() @ g.T_world_grid[:3, :3].T
            length = np.linalg.norm(n, axis=1)
            centres = g.centres(idx[:, 1:].numpy())
            keep = (length > 1e-6) & (np.abs(n[:, 2]) < MAX_NORMAL_Z * np.maximum(length, 1e-12))
            keep &= centres[:, 2] > self.robot.top + TABLE_MARGIN
            points.append(centres[keep])
            normals.append(n[keep] / length[keep, None])
            owners += [(j, int(p)) for p in idx[keep, 0].tolist()]
        if not owners:
            return np.zeros((0, 3)), np.zeros((0, 3)), []
        points, normals = np.concatenate(points), np.concatenate(normals)
        chosen = self.rng.choice(len(owners), size=min(self.config.targets, len(owners)), replace=False)
        return points[chosen], normals[chosen], [owners[i] for i in chosen]

    def surface_probes(self, q: np.ndarray) -> list[ProbeProposal]:
        """Approaches to the surface targets (module docstring), up to ``candidates``."""
        points, normals, owners = self.surface_targets()
        if not owners:
            return []
        c, probing = self.config, self.probing
        point = np.asarray(probing.probe_point)
        down = np.array([0.0, 0.0, -1.0]) - normals[:, 2:3] * normals
        down /= np.linalg.norm(down, axis=1, keepdims=True)
        pre = points + c.standoff * normals
        starts, fingers = {}, {}
        # the probe axis into the surface with the fingers down, else the probe axis alone
        for down_too in (True, False):
            todo = np.asarray([i for i in range(len(points)) if i not in starts], dtype=np.int64)
            if not len(todo):
                break
            axes = self._probe_axes(normals[todo], down[todo] if down_too else None, IK_SEEDS)
            seeds = ik_seeds(self.model, q, len(todo), self.rng)
            q_pre, ok = solve_ik(self.model, seeds, probing.probe_link, point, np.repeat(pre[todo], IK_SEEDS, 0), axes)
            for n, i in enumerate(todo):
                rows = slice(n * IK_SEEDS, (n + 1) * IK_SEEDS)
                for row in by_distance(q_pre[rows], ok[rows], q)[:3]:
                    if self._free_config(q_pre[rows][row]):
                        starts[int(i)], fingers[int(i)] = q_pre[rows][row], down_too
                        break
        if not starts:
            return []
        chosen = np.asarray(sorted(starts))
        q_end = np.empty((len(chosen), self.model.n_joints))
        ok = np.zeros(len(chosen), dtype=bool)
        through = points - c.overshoot * normals
        for down_too in (True, False):
            rows = np.flatnonzero([fingers[int(i)] == down_too for i in chosen])
            if not len(rows):
                continue
            picked = chosen[rows]
            axes = self._probe_axes(normals[picked], down[picked] if down_too else None, 1)
            seeds = np.asarray([starts[int(i)] for i in picked])
            q_end[rows], ok[rows] = solve_ik(self.model, seeds, probing.probe_link, point, through[picked], axes)
        out = []
        for i, end, converged in zip(chosen, q_end, ok):
            start = starts[int(i)]
            if len(out) == c.candidates:
                break
            if not converged:
                continue
            transit = self.connect(q, start)
            if transit is None:
                continue
            path = np.concatenate([transit, joint_line(start, end, self.robot.step)])
            if np.abs(path - q).max() < c.min_motion or not self.safe(path):
                continue
            j, p = owners[i]
            out.append(ProbeProposal(path, 0.0, "", "surface", points[i], self.grids[j].object_id, p))
        return out

    def _probe_axes(self, normals: np.ndarray, down: np.ndarray | None, repeat: int) -> list:
        """IK axis constraints for targets with outward normals (M, 3), each row repeated: the
        probe axis into the surface and, unless ``down`` is None, the fingers along down (M, 3)."""
        axes = [(np.asarray(self.probing.probe_axis), np.repeat(-normals, repeat, axis=0))]
        if down is not None:
            axes.append((np.asarray(self.probing.down_axis), np.repeat(down, repeat, axis=0)))
        return axes

    # ---- scores ------------------------------------------------------------------------------

    def outcomes(self, path: np.ndarray) -> np.ndarray:
        """(P,) int: per scored particle the bin (bin_samples samples) of the first sample of path
        (K, n) whose voxelized robot meets a voxel of its shape (-1: none) (module docstring)."""
        P = len(self.grids[0].occupied)
        first = np.full(P, len(path), dtype=np.int64)
        for crop, occupied, voxelizer in zip(self._crops, self._shapes, self.voxelizers):
            if crop is None:
                continue
            robot = voxelizer.occupancy(path, crop.shape, crop.T_world_crop).reshape(len(path), -1).float()
            hits = (robot @ occupied.T) > 0  # (K, P)
            touched = hits.any(dim=0).numpy()
            index = hits.int().argmax(dim=0).numpy()
            first = np.where(touched, np.minimum(first, index), first)
        return np.where(first < len(path), first // self.config.bin_samples, -1)

    def rank(self, candidates: list[ProbeProposal], policy: str, q: np.ndarray) -> list[ProbeProposal]:
        """The candidates scored and ordered by ``policy`` (module docstring)."""
        for c in candidates:
            c.policy = policy
        if policy == "goal":
            for c in candidates:
                c.score = -route_length(c.q)
                c.blocked = self.blocked(c.q)
            return sorted(candidates, key=lambda c: (c.blocked, -c.score))
        if policy == "random":
            return [candidates[i] for i in self.rng.permutation(len(candidates))]
        # the particles' occupancy where they disagree: the only voxels a split can change
        shapes = [f[:, f.amin(dim=0) < f.amax(dim=0)].double() for f in self._shapes if f is not None]
        for c in candidates:
            c.outcomes = self.outcomes(c.q)
            c.score = disagreement_reduction(c.outcomes, shapes)
            c.information = outcome_entropy(c.outcomes)
        return sorted(candidates, key=lambda c: (-c.score, len(c.q)))

    # ---- helpers -----------------------------------------------------------------------------

    @staticmethod
    def _top(g: BeliefGrid) -> float:
        """m, world z of the highest voxel centre known occupied or occupied by a scored particle."""
        idx = torch.nonzero(g.known_occupied | g.occupied.any(dim=0)).numpy()
        return float(g.centres(idx)[:, 2].max()) if len(idx) else -np.inf


@dataclass
class Crop:
    """The smallest box of whole voxels of a BeliefGrid's grid holding every voxel of a mask:
    ``voxels`` (B, X, Y, Z) bool, the mask on the box, whose frame T_world_crop is the grid's
    moved to the box's first voxel."""

    voxels: torch.Tensor
    T_world_crop: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.voxels.shape[1:])


def crop_to(mask: torch.Tensor, g: BeliefGrid) -> Crop | None:
    """The Crop of mask (B, R, R, R) bool on g's grid (None when it is empty): what the proposer
    voxelizes the robot on, the particles' shapes for :meth:`Proposer.outcomes`, the known-occupied
    voxels for :meth:`Proposer.safe`."""
    idx = torch.nonzero(mask.any(dim=0))
    if not len(idx):
        return None
    lo, hi = idx.min(dim=0).values.numpy(), idx.max(dim=0).values.numpy() + 1
    voxels = mask[:, lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    return Crop(voxels, g.T_world_grid @ make_transform(np.eye(3), lo * g.voxel_size))
