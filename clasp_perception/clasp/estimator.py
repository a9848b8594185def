"""The CLASP stage as a perception stack calls it: built once from the perceived objects, then
one call per robot measurement."""

from __future__ import annotations

import time

import numpy as np
import torch

from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.methods import (
    Belief,
    Clasp,
    Rejection,
    UpdateReport,
    make_method,
    violations,
)
from clasp_perception.clasp.metrics import chamfer_distance, occupied_centres
from clasp_perception.clasp.projection import ProjectionConfig, hinge_floor
from clasp_perception.clasp.scene import Scene
from clasp_perception.errors import ClaspError
from clasp_perception.priors.interface import LatentDistribution, ShapePrior
from clasp_perception.robot.chs import DEFAULT_TORQUE_TOLERANCE
from clasp_perception.robot.contact import Measurement
from clasp_perception.robot.model import RobotModel
from clasp_perception.types import ObjectObservation, VoxelGrid


class ShapeEstimator:
    """A belief over the shapes of the perceived objects, refined by robot measurements.

    observations: the front end's objects (perception.Perception.observations()); prior: a loaded
    ShapePrior; method: a name of clasp.methods.METHODS; robot: the robot model whose
    measurements will arrive; groundtruth: true objects, for metrics and the privileged
    baselines; restrict, torque_tolerance: how a contact's CHS is built (robot.sweep.GridSweeper;
    torque_tolerance None: the paper's; default robot.chs.DEFAULT_TORQUE_TOLERANCE). Same seed, same results on CPU.
    """

    def __init__(
        self,
        observations: list[ObjectObservation],
        prior: ShapePrior,
        method: str = "clasp",
        particles: int = 100,
        seed: int = 0,
        robot: RobotModel | None = None,
        groundtruth: GroundTruth | None = None,
        projection: ProjectionConfig | None = None,
        restrict: bool = True,
        torque_tolerance: float | None = DEFAULT_TORQUE_TOLERANCE,
    ):
        if particles < 1:
            raise ClaspError(f"particles must be at least 1, got {particles}")
        self.scene = Scene(observations, prior, groundtruth, robot, restrict, torque_tolerance)
        self.method = make_method(method, prior, projection)
        if self.method.privileged and not self.scene.has_groundtruth:
            raise ClaspError(
                f"method '{method}' uses the true contact voxels (privileged, as in the paper): it needs a log with "
                "ground truth (groundtruth/objects.json)"
            )
        self.generator = torch.Generator().manual_seed(seed)
        self.belief: Belief = self.method.initialise(self.scene, particles, self.generator)
        self.reports: list[UpdateReport] = []

    @property
    def object_ids(self) -> list[int]:
        return [o.object_id for o in self.scene.objects]

    def add_measurement(self, measurement: Measurement) -> UpdateReport:
        """Condition the belief on one robot measurement (a motion that ended free or in contact)."""
        self.scene.add_measurement(measurement)
        return self._update()

    def add_point_evidence(
        self, swept_points: np.ndarray, chs_points: np.ndarray | None = None, t: float | None = None
    ) -> UpdateReport:
        """Condition the belief on one robot measurement given as world-frame points (m) by another
        stack (io.evidence): swept_points (N, 3) the robot passed through free of contact,
        chs_points (K, 3) its points at contact (None: no contact), t its time (s). Needs no robot
        model (clasp.scene.Scene.add_point_evidence)."""
        self.scene.add_point_evidence(swept_points, chs_points, self.scene.measurements, t)
        return self._update()

    def add_object(self, observation: ObjectObservation) -> None:
        """Adds an object first seen after the belief started (clasp.live): P particles of its own,
        sampled from the prior given its view as at the start, that explain no earlier contact
        (clasp.scene.Scene.add_object)."""
        o = self.scene.add_object(observation)
        distribution = self.method.encode(o.view_occupied[None], o.view_free[None])
        self._extend_distribution(distribution)
        belief = self.belief
        latents = distribution.sample(belief.particles, self.generator)  # (P, 1, D)
        belief.latents = torch.cat([belief.latents, latents], dim=1)
        belief.occupancy = torch.cat([belief.occupancy, self.method.decode(latents)], dim=1)
        P, C, _ = belief.assigned.shape
        belief.assigned = torch.cat([belief.assigned, torch.zeros((P, C, 1), dtype=torch.bool)], dim=2)

    def _extend_distribution(self, distribution: LatentDistribution) -> None:
        """Appends one object's latent distribution (1, D) to the method's (and CLASP's hinge floor)."""
        method = self.method
        method.distribution = LatentDistribution(
            torch.cat([method.distribution.mean, distribution.mean]),
            torch.cat([method.distribution.log_var, distribution.log_var]),
        )
        if getattr(method, "floor", None) is not None:
            cfg = method.config
            floor = hinge_floor(method.prior, distribution, cfg.hinge_samples, cfg.hinge_quantile, self.generator)
            method.floor = torch.cat([method.floor, floor])

    def add_views(
        self, observations: dict[int, ObjectObservation], condition: bool = True
    ) -> tuple[UpdateReport | None, dict[int, int]]:
        """Fuses grown front-end grids of objects already in the belief (object index → its
        observation): the camera free space they add constrains the shapes as swept free space
        does (clasp.scene.Scene.update_view). With ``condition``, and where any voxel became free,
        the belief is updated on it at once (the report; projection for CLASP, rejection for the
        rejection baselines); otherwise at the next measurement's update (report None). Also
        returns, per object index, the voxels newly known (occupied or free)."""
        gains = {j: self.scene.update_view(j, obs) for j, obs in observations.items()}
        new_free = sum(free for free, _ in gains.values())
        report = self._update() if condition and new_free else None
        return report, {j: known for j, (_, known) in gains.items()}

    def redraw(self) -> UpdateReport:
        """Re-encodes every object from its current view (clasp.scene.Scene.refresh_views) and draws
        the belief afresh, then re-applies the robot evidence so far: for CLASP and its variants
        each contact is assigned to one of its candidates uniformly and every particle is projected
        onto every constraint (as clasp_resample redraws); for rejection its samples are checked.
        ClaspError for the other methods (their edits need the measurements one by one)."""
        if not isinstance(self.method, (Clasp, Rejection)):
            raise ClaspError(f"method '{self.method.name}' cannot redraw its belief (clasp and rejection can)")
        self.scene.refresh_views()
        self.scene.last_measurement, self.scene.last_contact = None, None
        started = time.perf_counter()
        report = UpdateReport(measurement=None, contact=False)
        fresh = self.method.initialise(self.scene, self.belief.particles, self.generator)
        if isinstance(self.method, Clasp):
            fresh.assigned = self.belief.assigned  # which contacts some particle explained
            self.method.redraw(fresh, self.scene, self.generator, report)
        else:
            fresh.accepted = violations(fresh.occupancy, self.scene)[0]
        self.belief = fresh
        report.accepted = int(fresh.accepted.sum())
        report.seconds = time.perf_counter() - started
        self.reports.append(report)
        return report

    def _update(self) -> UpdateReport:
        """Update the belief on the measurement just added to the scene."""
        report = self.method.update(self.belief, self.scene, self.generator)
        self.reports.append(report)
        return report

    def propose_probes(self, robot, q, camera_position, k: int = 1, policy: str = "ig", config=None, rng=None) -> list:
        """Up to k ranked probes (best first) from configuration q (n,) rad, chosen from this belief
        alone: robot an active.robot.ProbingRobot, camera_position (3,) world m, policy one of
        active.types.POLICIES, config an active.types.ProposalConfig, rng a numpy Generator (all
        randomness). A list of active.types.ProbeProposal: joint paths (K, n) with their scores
        (clasp_perception.active.policies)."""
        from clasp_perception.active.policies import propose_probes

        return propose_probes(self, robot, q, camera_position, k, policy, config, rng)

    def shapes(self) -> torch.Tensor:
        """(P, J, R, R, R) float32 occupancy of every particle's objects (rejected ones too)."""
        R = self.method.prior.resolution
        return self.method.shapes(self.belief, self.scene).reshape(self.belief.particles, -1, R, R, R)

    @property
    def accepted(self) -> torch.Tensor:
        """(P,) bool: particles consistent with every measurement so far."""
        return self.belief.accepted

    def mean_occupancy(self) -> dict[int, VoxelGrid | None]:
        """Per object id: the mean occupancy (R, R, R) over accepted particles on its prior grid
        (None when no particle is accepted)."""
        return self._over_accepted(lambda occupancy: occupancy.mean(0))

    def occupancy_variance(self) -> dict[int, VoxelGrid | None]:
        """Per object id: the variance (R, R, R) over accepted particles of their occupancy
        probabilities (population variance, in [0, 0.25]) on its prior grid: how much the
        particles disagree; None when no particle is accepted."""
        return self._over_accepted(lambda occupancy: torch.var(occupancy, dim=0, correction=0))

    def _over_accepted(self, statistic) -> dict[int, VoxelGrid | None]:
        """Per object id: ``statistic`` of its accepted particles' occupancy (K, R, R, R) → (R, R, R),
        as a grid in the object's frame (None when no particle is accepted)."""
        shapes, accepted = self.shapes(), self.accepted
        if not accepted.any():
            return {o.object_id: None for o in self.scene.objects}
        return {
            o.object_id: VoxelGrid(statistic(shapes[accepted, j]), o.voxel_size, o.T_world_grid)
            for j, o in enumerate(self.scene.objects)
        }

    def chamfer(self) -> np.ndarray:
        """(P,) metric Chamfer distance of each particle's scene (p > 0.5 voxels of all objects,
        world frame) to the ground-truth voxels; needs ground truth."""
        if not self.scene.has_groundtruth:
            raise ClaspError("no ground truth: the log has no groundtruth/objects.json")
        truth = np.concatenate([o.groundtruth_points() for o in self.scene.objects])
        shapes = self.shapes()
        out = np.empty(self.belief.particles)
        for p in range(self.belief.particles):
            points = [
                occupied_centres(shapes[p, j], o.voxel_size, o.T_world_grid) for j, o in enumerate(self.scene.objects)
            ]
            out[p] = chamfer_distance(np.concatenate(points), truth)
        return out
