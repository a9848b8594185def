"""The data of the active-touch stage: how probes are proposed, and what a proposal is."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from clasp_perception import checks
from clasp_perception.errors import ClaspError

if TYPE_CHECKING:
    from clasp_perception.active.experiment import ExperimentSettings

POLICIES = ("ig", "goal", "goal_ig", "random")
"""ig: the candidate with the largest information gain; goal: towards a goal behind the objects
(paper A.2) by the shortest route no earlier contact lies on; goal_ig: the paper's whole
procedure (A.2), goal's move while the robot is at no goal, ig's once it is at one; random: a
random safe candidate (the floor)."""


@dataclass
class ProposalConfig:
    """How probes are proposed from the belief (clasp_perception.active.policies).

    particles: particles (accepted first) whose completed shapes place goals and surface targets
    (the paper's goal generator used 10 sampled worlds). targets: surface targets tried per
    decision. candidates: most candidate probes kept (and, for ig, scored). bin_samples: path
    samples per outcome bin of the information gain. behind: m from the objects' mean to a goal,
    horizontally away from the camera (A.2: 10 cm). standoff, overshoot: m from a surface target
    to the pre-contact probe position outside it and to the end of the approach inside it.
    min_motion: rad, the smallest largest-joint change a probe must make (so that it measures).
    goal_radius: m, how near (horizontally) to a goal the gripper tip must be, no lower than the
    goal and no higher than its highest raise, for the robot to be at it (goal_ig; the paper's
    "satisfies a TSR"). stop_radius: rad, how near (largest joint difference) a route must pass a
    configuration where an earlier contact stopped the robot for that contact to invalidate it
    (goal's planner, the paper's roadmap edges that contact invalidates).
    """

    particles: int = 10
    targets: int = 24
    candidates: int = 20
    bin_samples: int = 5
    behind: float = 0.10
    standoff: float = 0.04
    overshoot: float = 0.05
    min_motion: float = 0.05
    goal_radius: float = 0.03
    stop_radius: float = 0.05

    def __post_init__(self):
        checks.count(self.particles, "ProposalConfig.particles")
        checks.count(self.targets, "ProposalConfig.targets", minimum=0)
        checks.count(self.candidates, "ProposalConfig.candidates")
        checks.count(self.bin_samples, "ProposalConfig.bin_samples")
        for name in ("behind", "standoff", "overshoot", "min_motion", "goal_radius", "stop_radius"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ClaspError(f"ProposalConfig.{name} must be a finite number >= 0, got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ProbeProposal:
    """One probe for a robot stack to execute: move along q, stop at contact or at its end.

    q: (K, n) joint path (rad, model.joint_names order), q[0] the configuration it starts from;
    every sample is IK-reachable, clear of the known obstacles (fcl) and of every known-occupied
    voxel of the belief's objects. score: ig, the expected reduction in the scored particles'
    disagreement (voxels, active.policies) given where each first touches its shape (bins of
    ProposalConfig.bin_samples samples, plus "no contact"); goal, minus the route's joint-space
    length (rad, active.policies.route_length); random, 0 (goal_ig: goal's or ig's, whichever ranked
    it). information: ig, the entropy (bits) of that outcome over the scored particles (None for the
    others). policy: the one that ranked it. ranked_by: goal_ig only, "goal" or "ig", the ranking it
    took (None for the others). kind: "goal" (towards a goal behind the objects) or "surface" (an
    approach to a point of a particle's surface the camera does not see). target: (3,) world m, the
    goal or the surface point. object_id, particle: the object and particle it aimed at (object_id
    None for goals). outcomes: (P,) int, per scored particle the bin of its first contact (-1:
    none); None where the policy does not score. blocked: goal, whether q passes where an earlier
    contact stopped the robot (a route contact invalidated; its first sort key; None for the
    others).
    """

    q: np.ndarray
    score: float
    policy: str
    kind: str
    target: np.ndarray
    object_id: int | None
    particle: int
    outcomes: np.ndarray | None = None
    information: float | None = None
    blocked: bool | None = None
    ranked_by: str | None = None

    def summary(self) -> dict:
        """JSON-ready description (without the path's samples)."""
        return {
            "policy": self.policy,
            "ranked_by": self.ranked_by,
            "kind": self.kind,
            "score": float(self.score),
            "information": None if self.information is None else float(self.information),
            "blocked": self.blocked,
            "samples": int(len(self.q)),
            "target": np.round(self.target, 4).tolist(),
            "object_id": self.object_id,
            "particle": int(self.particle),
        }


@dataclass(frozen=True)
class SeedCurve:
    """One explore run, probe by probe (k = 0..K; 0: vision only, k: after the updates of the
    measurements the k-th probe completed): the observation of metrics.csv that is, the mean
    Chamfer distance of its accepted particles (cm; None: none accepted) and how many were
    accepted, of ``particles``. stopped_after: the probes made by a run that stopped early (no
    safe probe; its later entries repeat the last), None for a run that made all K. contacts: how
    many of the probes made ended in contact (None: its run.json does not say)."""

    observations: list[int]
    mean_cm: list[float | None]
    accepted: list[int]
    particles: int
    stopped_after: int | None = None
    contacts: int | None = None


@dataclass
class ExperimentData:
    """An experiment folder as read (active.experiment's layout): its settings and experiment.json's
    content, the curves of the finished runs and the one-line errors of the failed jobs, by (scene,
    policy, seed), and each job's wall time (s) from its record."""

    settings: ExperimentSettings
    info: dict
    curves: dict[tuple[str, str, int], SeedCurve]
    errors: dict[tuple[str, str, int], str]
    seconds: dict[tuple[str, str, int], float]


@dataclass(frozen=True)
class SceneChecks:
    """One scene's must-shows (active.report.REACH_RULE, RANDOM_RULE). runs: finished runs per
    policy; goal_final_cm: goal's mean over seeds after K probes (None: no valid particle or not
    run); reach: per ig seed (finished or failed), the first probe whose CD ≤ goal_final_cm (None:
    not within K); mean_reach: their mean, a seed not reaching counting K + 1 (None: no goal final
    or no ig seed); reaches: mean_reach < K; finals_cm: policy → its mean after K probes;
    beats_random: ig, goal and goal_ig, those run → final strictly below random's (None: either
    is missing)."""

    runs: dict[str, int]
    goal_final_cm: float | None
    reach: dict[int, int | None]
    mean_reach: float | None
    reaches: bool | None
    finals_cm: dict[str, float | None]
    beats_random: dict[str, bool | None]
