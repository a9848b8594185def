"""The robot as the active stage plans with it: kinematics, the probe, the static obstacles it
knows (world frame = robot base) and its voxelized geometry on the belief's grids."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import open3d as o3d

from clasp_perception.errors import ClaspError
from clasp_perception.robot.collision import RobotCollider, mesh_collision_object
from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings
from clasp_perception.simulation.motions import ProbingConfig, all_free, home_configuration


class ProbingRobot:
    """model: the robot; obstacles: world-frame meshes the robot knows and must not touch (the
    table), checked with fcl; probing: the probe geometry (probe_link, probe_point, probe_axis,
    down_axis, tip_point) and the sample step ``min(planning_step, max_joint_speed / rate_hz)``
    (rad) of its paths, as the simulator's (simulation.motions.ProbingConfig)."""

    def __init__(
        self,
        model: RobotModel,
        obstacles: Sequence[o3d.geometry.TriangleMesh] = (),
        probing: ProbingConfig | None = None,
    ):
        self.probing = probing or ProbingConfig()
        self.probing.validate()
        if self.probing.probe_link not in model.link_names:
            raise ClaspError(f"probing probe_link '{self.probing.probe_link}' is not a link of {model.name}")
        self.model = model
        self.step = min(self.probing.planning_step, self.probing.max_joint_speed / self.probing.rate_hz)
        self.collider = RobotCollider(model)
        self.obstacles = [mesh_collision_object(m) for m in obstacles]
        tops = [float(np.asarray(m.vertices)[:, 2].max()) for m in obstacles]
        self.top = max(tops) if tops else -np.inf  # m, world z of the highest obstacle
        self._voxelizers: dict[float, RobotVoxelizer] = {}

    @property
    def home(self) -> np.ndarray:
        """(n,) rad: the start configuration (simulation.motions.home_configuration)."""
        return home_configuration(self.model, self.probing)

    def voxelizer(self, voxel_size: float) -> RobotVoxelizer:
        """R(q) at ``voxel_size`` m with the swept-space settings (robot.sweep.GridSweeper's), built once."""
        if voxel_size not in self._voxelizers:
            self._voxelizers[voxel_size] = RobotVoxelizer(self.model, RobotVoxelSettings(voxel_size=voxel_size))
        return self._voxelizers[voxel_size]

    def link_points(self, q: np.ndarray, point) -> np.ndarray:
        """(K, 3) world positions along the path q (K, n) of a point (3,) m in the probe link's
        frame (probing.probe_point, tip_point)."""
        T = self.model.forward_kinematics(q)[self.probing.probe_link].numpy()
        return T[:, :3, :3] @ np.asarray(point, dtype=np.float64) + T[:, :3, 3]

    def clear_of_obstacles(self, samples: np.ndarray) -> bool:
        """Whether no sample of samples (K, n) touches an obstacle (fcl, coarse to fine)."""
        if not self.obstacles:
            return True
        return all_free(samples, lambda q: not self.collider.in_collision(q, self.obstacles))
