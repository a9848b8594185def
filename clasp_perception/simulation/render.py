"""Ray-cast depth images and instance masks of triangle meshes through a pinhole camera.

Rays are built per pixel centre as ``d = R_world_camera @ ((u - cx) / fx, (v - cy) / fy, 1)``
(not normalised), so Open3D's hit distance along ``d`` is exactly the z-depth of the camera frame.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from clasp_perception.types import CameraIntrinsics


def pixel_rays(intrinsics: CameraIntrinsics, T_world_camera: np.ndarray) -> np.ndarray:
    """(H, W, 6) float32 rays (world origin, world direction with unit camera-z component)."""
    cam = intrinsics
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    d_cam = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, dtype=np.float64)], -1)
    d_world = d_cam @ T_world_camera[:3, :3].T
    origin = np.broadcast_to(T_world_camera[:3, 3], d_world.shape)
    return np.concatenate([origin, d_world], axis=-1).astype(np.float32)


def render_depth_and_labels(
    meshes: list[tuple[int, o3d.geometry.TriangleMesh]],
    intrinsics: CameraIntrinsics,
    T_world_camera: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Render world-frame meshes.

    meshes: (label, mesh) pairs; label 0 renders depth but no mask label (e.g. the table).
    Returns depth (H, W) float32 metres (0 where no mesh is hit) and labels (H, W) uint16 (the
    label of the mesh each pixel's ray hits first, 0 for none).
    """
    scene = o3d.t.geometry.RaycastingScene()
    label_of_geometry = {}
    for label, mesh in meshes:
        gid = scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        label_of_geometry[gid] = label
    hits = scene.cast_rays(o3d.core.Tensor(pixel_rays(intrinsics, T_world_camera)))
    t_hit = hits["t_hit"].numpy()
    gid = hits["geometry_ids"].numpy().astype(np.int64)
    hit = np.isfinite(t_hit)
    depth = np.where(hit, t_hit, 0.0).astype(np.float32)
    lut = np.zeros(max(label_of_geometry) + 2, dtype=np.uint16)
    for g, label in label_of_geometry.items():
        lut[g] = label
    labels = np.where(hit, lut[np.where(hit, gid, 0)], 0).astype(np.uint16)
    return depth, labels


def look_at(camera_position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) T_world_camera of an OpenCV-frame camera at ``camera_position`` looking at ``target``
    (z forward, x right, y down, with world ``up`` appearing upwards in the image)."""
    eye = np.asarray(camera_position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T
