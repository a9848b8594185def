"""Depth-sensor noise as in the paper's A.1: a smooth random field of displacements along the
viewing rays.

A (16, 16) field of independent N(0, σ²) values (σ = 2 cm by default) is bilinearly upsampled to
the image and added to each measured point along its ray: a displacement n along the unit ray of
pixel (u, v) changes its z-depth by n / |((u - cx) / fx, (v - cy) / fy, 1)|. Pixels without a
reading stay without one.
"""

from __future__ import annotations

import cv2
import numpy as np

from clasp_perception.types import CameraIntrinsics


def depth_noise_field(
    rng: np.random.Generator, shape: tuple[int, int], sigma: float = 0.02, cells: int = 16
) -> np.ndarray:
    """(H, W) float32 displacements (m) along the rays: a (cells, cells) Gaussian field, bilinear."""
    coarse = rng.normal(0.0, sigma, size=(cells, cells)).astype(np.float32)
    return cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def add_depth_noise(
    depth: np.ndarray, intrinsics: CameraIntrinsics, rng: np.random.Generator, sigma: float = 0.02
) -> np.ndarray:
    """(H, W) float32 z-depth with ray noise added where depth > 0 (clipped at 1 mm from the camera)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    ray_length = np.sqrt(((u - intrinsics.cx) / intrinsics.fx) ** 2 + ((v - intrinsics.cy) / intrinsics.fy) ** 2 + 1)
    noisy = depth + depth_noise_field(rng, depth.shape, sigma) / ray_length
    return np.where(depth > 0, np.maximum(noisy, 1e-3), 0.0).astype(np.float32)
