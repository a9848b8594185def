"""Rendering and depth noise against analytic geometry."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from clasp_perception.simulation.noise import add_depth_noise, depth_noise_field
from clasp_perception.simulation.render import look_at, pixel_rays, render_depth_and_labels
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA

CAM = DEFAULT_CAMERA


def test_box_face_depth_matches_ray_plane_intersection_and_masks_match_hits():
    box = o3d.geometry.TriangleMesh.create_box(0.2, 0.3, 0.25).translate([0.6, -0.15, 0.0])  # front face x = 0.6
    T = look_at([0.0, 0.02, 0.13], [1.0, 0.0, 0.1])
    depth, labels = render_depth_and_labels([(3, box)], CAM, T)
    rays = pixel_rays(CAM, T).astype(np.float64)
    origin, direction = rays[..., :3], rays[..., 3:]
    s = (0.6 - origin[..., 0]) / direction[..., 0]  # ray parameter at the plane x = 0.6 = camera z-depth
    hit = origin[..., 1:] + s[..., None] * direction[..., 1:]
    on_face = (np.abs(hit[..., 0]) < 0.15 - 1e-4) & (hit[..., 1] > 1e-4) & (hit[..., 1] < 0.25 - 1e-4)
    assert on_face.sum() > 10000
    assert np.max(np.abs(depth[on_face] - s[on_face])) < 1e-4
    # masks: exactly the pixels whose ray hits the box (checked with a second, independent cast)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
    hits = np.isfinite(scene.cast_rays(o3d.core.Tensor(pixel_rays(CAM, T)))["t_hit"].numpy())
    assert np.array_equal(labels == 3, hits) and np.all(labels[~hits] == 0)


def test_noise_field_is_a_bilinear_upsampled_16x16_gaussian_field():
    """Against torch's bilinear interpolation (same half-pixel convention) of the same draw."""
    import torch

    field = depth_noise_field(np.random.default_rng(0), (480, 640), sigma=0.02)
    coarse = np.random.default_rng(0).normal(0.0, 0.02, size=(16, 16)).astype(np.float32)
    expected = torch.nn.functional.interpolate(
        torch.from_numpy(coarse)[None, None], size=(480, 640), mode="bilinear", align_corners=False
    )[0, 0].numpy()
    assert np.allclose(field, expected, atol=2e-5)


def test_noise_moves_points_along_their_viewing_rays():
    T = look_at([0.0, 0.0, 0.5], [0.7, 0.1, 0.3])
    plane = o3d.geometry.TriangleMesh.create_box(0.02, 2.0, 2.0).translate([0.9, -1.0, -0.7])
    depth, _ = render_depth_and_labels([(1, plane)], CAM, T)
    noisy = add_depth_noise(depth, CAM, np.random.default_rng(1), sigma=0.02)
    assert np.array_equal(noisy > 0, depth > 0)
    v, u = np.nonzero(depth > 0)
    ray = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u, float)], axis=1)
    clean_pts = ray * depth[v, u, None]
    noisy_pts = ray * noisy[v, u, None]
    moved = noisy_pts - clean_pts
    cross = np.linalg.norm(np.cross(moved, ray / np.linalg.norm(ray, axis=1, keepdims=True)), axis=1)
    assert cross.max() < 1e-6  # displacement parallel to the ray
    along = np.linalg.norm(moved, axis=1)
    assert 0.005 < along.mean() < 0.03
