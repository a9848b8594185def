"""Forward kinematics and point Jacobians of a URDF tree in numpy float64.

IK, the robot voxelizer and fcl's placement call them thousands of times per active-touch
decision, mostly at small batches, where pytorch-kinematics' per-call cost (its tree walk as
torch operations, about 2 ms a call on this project's reference CPU) dominates. This kernel walks
the same tree level by level with numpy (one batched matmul per depth). pytorch-kinematics stays
the reference (RobotModel.forward_kinematics_reference, jacobian_reference) and the path for
autograd and for other devices; tests/robot/test_kinematics.py checks that the two agree.

Frames: world = the base link. A pose T_world_link (4, 4) maps link coordinates to world
coordinates; a joint's axis is given in its child link's frame (URDF).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from clasp_perception.robot.model import JointSpec


class TreeKinematics:
    """The tree of ``joints`` (every URDF joint by name), its links in ``link_names`` order (base
    first) and q's columns in ``joint_names`` order (the movable joints)."""

    def __init__(self, joints: dict[str, JointSpec], link_names: list[str], joint_names: list[str]):
        index = {link: i for i, link in enumerate(link_names)}
        by_child = {spec.child: spec for spec in joints.values()}
        columns = {name: c for c, name in enumerate(joint_names)}
        L = len(link_names)
        self.n_links, self.n_joints = L, len(joint_names)
        self.parent = np.full(L, -1, dtype=np.int64)
        self.T_parent_child = np.tile(np.eye(4), (L, 1, 1))
        self.axis = np.zeros((L, 3))
        self.column = np.full(L, -1, dtype=np.int64)  # q's column that moves each link's joint
        self.revolute = np.zeros(L, dtype=bool)
        for i, link in enumerate(link_names):
            spec = by_child.get(link)
            if spec is None:
                continue  # the base
            self.parent[i] = index[spec.parent]
            self.T_parent_child[i] = spec.T_parent_child
            self.axis[i] = spec.axis
            if spec.name in columns:
                self.column[i] = columns[spec.name]
                self.revolute[i] = spec.type != "prismatic"
        self.order = _parents_first(self.parent)
        x, y, z = self.axis.T
        zero = np.zeros(L)
        K = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=1).reshape(L, 3, 3)  # [axis]×
        # R_parent_child R_joint = R_pc + sin θ R_pc K + (1 - cos θ) R_pc K² (Rodrigues), as one
        # (3, 9) block [R_pc | R_pc K | R_pc K²] that a parent's rotations multiply in one product
        R_pc = self.T_parent_child[:, :3, :3]
        self.blocks = np.concatenate([R_pc, R_pc @ K, R_pc @ K @ K], axis=2)  # (L, 3, 9)
        # per link: the links whose movable joints move it (itself included), base to tip
        self.movers = []
        for i in range(L):
            chain, j = [], i
            while j >= 0:
                if self.column[j] >= 0:
                    chain.append(j)
                j = self.parent[j]
            self.movers.append(np.asarray(chain[::-1], dtype=np.int64))

    def poses(self, q: np.ndarray) -> np.ndarray:
        """(L, B, 4, 4) float64 T_world_link of every link for q (B, n) float64: link by link,
        parents first, R = R_parent R_parent_child R_joint and t = t_parent + R_parent
        t_parent_child (+ R a d for a prismatic joint of axis a, value d). Each product with a
        parent's (B, 3, 3) rotations is one (3B, 3) matrix product, not B small ones."""
        q = np.asarray(q, dtype=np.float64)
        B = len(q)
        out = np.zeros((self.n_links, B, 4, 4))
        out[..., 3, 3] = 1.0
        R, t = out[..., :3, :3], out[..., :3, 3]
        t_pc = self.T_parent_child[:, :3, 3]
        for i in self.order:
            p, c = self.parent[i], self.column[i]
            if p < 0:
                R[i], t[i] = self.T_parent_child[i, :3, :3], t_pc[i]
                continue
            rows = R[p].reshape(3 * B, 3)
            t[i] = t[p] + (rows @ t_pc[i]).reshape(B, 3)
            if c >= 0 and self.revolute[i]:
                fixed, sine, cosine = (rows @ self.blocks[i]).reshape(B, 3, 3, 3).transpose(2, 0, 1, 3)
                value = q[:, c, None, None]
                R[i] = fixed + np.sin(value) * sine + (1.0 - np.cos(value)) * cosine
            else:
                R[i] = (rows @ self.blocks[i, :, :3]).reshape(B, 3, 3)
                if c >= 0:  # prismatic
                    t[i] += (R[i].reshape(3 * B, 3) @ self.axis[i]).reshape(B, 3) * q[:, c, None]
        return out

    def jacobian(self, q: np.ndarray, link: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J (B, 6, n) and T (B, 4, 4) for points (3,) or (B, 3) fixed on link index ``link`` (its
        frame, m) at q (B, n): rows 0-2 the points' world velocity per joint velocity (a × (p - o)
        for a revolute joint of world axis a through o, a for a prismatic one), rows 3-5 the link's
        world angular velocity; T the link's world pose moved to the points."""
        world = self.poses(q)
        B = world.shape[1]
        T = world[link].copy()
        p = np.broadcast_to(np.asarray(points, dtype=np.float64), (B, 3))
        T[:, :3, 3] += (T[:, :3, :3] @ p[..., None])[..., 0]
        J = np.zeros((B, 6, self.n_joints))
        movers = self.movers[link]
        if not len(movers):
            return J, T
        frames = world[movers]  # (k, B, 4, 4)
        a = (frames[..., :3, :3] @ self.axis[movers][:, None, :, None])[..., 0]  # (k, B, 3) world axes
        rev = self.revolute[movers][:, None, None]
        linear = np.where(rev, np.cross(a, T[None, :, :3, 3] - frames[..., :3, 3]), a)
        J[:, :3, self.column[movers]] = linear.transpose(1, 2, 0)
        J[:, 3:, self.column[movers]] = np.where(rev, a, 0.0).transpose(1, 2, 0)
        return J, T


def _parents_first(parent: np.ndarray) -> list[int]:
    """Link indices ordered so that each comes after its parent (parent: (L,), -1 for the base)."""
    order, placed = [], set()
    while len(order) < len(parent):
        for i, p in enumerate(parent):
            if i not in placed and (p < 0 or p in placed):
                order.append(i)
                placed.add(i)
    return order
