"""The CLASP stage as a perception stack calls it: built once from the perceived objects, then
one call per robot measurement."""

from __future__ import annotations

import numpy as np
import torch

from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.methods import Belief, UpdateReport, make_method
from clasp_perception.clasp.metrics import chamfer_distance, occupied_centres
from clasp_perception.clasp.projection import ProjectionConfig
from clasp_perception.clasp.scene import Scene
from clasp_perception.errors import ClaspError
from clasp_perception.priors.interface import ShapePrior
from clasp_perception.robot.contact import Measurement
from clasp_perception.robot.model import RobotModel
from clasp_perception.types import ObjectObservation, VoxelGrid


class ShapeEstimator:
    """A belief over the shapes of the perceived objects, refined by robot measurements.

    observations: the front end's objects (perception.Perception.observations()); prior: a loaded
    ShapePrior; method: a name of clasp.methods.METHODS; robot: the robot model whose
    measurements will arrive; groundtruth: true objects, for metrics and the privileged
    baselines. Same seed, same results on CPU.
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
    ):
        if particles < 1:
            raise ClaspError(f"particles must be at least 1, got {particles}")
        self.scene = Scene(observations, prior, groundtruth, robot, restrict)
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

    def _update(self) -> UpdateReport:
        """Update the belief on the measurement just added to the scene."""
        report = self.method.update(self.belief, self.scene, self.generator)
        self.reports.append(report)
        return report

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
