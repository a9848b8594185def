"""Perception front end speed: one 640×480 RGBD frame → three 64³ object grids.

Times, as medians over repeated runs on the same frame:

- ``clasp``: Perception.add_frame with the mask segmenter (back-projection, grid placement,
  known-occupied and known-free carving of three objects), on fresh grids each run;
- ``clasp, fused frame``: the same frame integrated into grids that already exist (steady state of
  a stream); ``clasp, table_clusters``: with RANSAC + Euclidean clustering instead of masks;
- each clasp row with torch's default thread count and with one thread (on a shared 2-core
  machine, waking a second thread for 64³ element-wise kernels often costs more than it saves);
- ``open3d``: Open3D's path for the same three 64³ grids: VoxelGrid.create_dense +
  VoxelGrid.carve_depth_map with the frame's depth and camera.

    python benchmarks/perception.py [--runs 30] [--device cpu|cuda]

(with --device cuda the clasp rows carve on the GPU; Open3D stays on the CPU)

Prints medians and minima and the ratio open3d / clasp (medians). Goal (issue 2): ≤ 10 ms per frame on 2 CPU cores
and ≥ 20× the Open3D path.
"""

from __future__ import annotations

import argparse
import os
import statistics

import numpy as np
import open3d as o3d
import torch
from timing import check_device, device_argument, run_times

from clasp_perception.perception.pipeline import Perception, PerceptionConfig
from clasp_perception.perception.segmentation import MaskSegmenter, TablePlaneClusterSegmenter
from clasp_perception.simulation.tabletop import (
    DEFAULT_CAMERA,
    SceneObject,
    box_and_cylinder_scene,
    box_mesh,
    head_camera_pose,
)
from clasp_perception.types import invert_transform


def three_object_frame():
    scene = box_and_cylinder_scene()
    scene.objects.append(SceneObject(3, "small_box", box_mesh((0.06, 0.06, 0.09), (0.62, 0.0), 0.0, yaw=-0.4), "box"))
    return scene.render(DEFAULT_CAMERA, head_camera_pose())


def timed_ms(fn, runs: int, device: str = "cpu") -> tuple[float, float]:
    """(median, minimum) milliseconds of ``fn`` over ``runs`` calls after one warm-up."""
    times = run_times(fn, runs, device)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def open3d_carve(frame, grids) -> None:
    """Open3D's dense-grid carving of each grid with the frame's depth."""
    cam = frame.intrinsics
    params = o3d.camera.PinholeCameraParameters()
    params.intrinsic = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    params.extrinsic = invert_transform(frame.T_world_camera)
    depth = o3d.geometry.Image(frame.depth)
    for origin, side, voxel in grids:
        grid = o3d.geometry.VoxelGrid.create_dense(origin, np.zeros(3), voxel, side, side, side)
        grid.carve_depth_map(depth, params)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    device_argument(parser)
    args = parser.parse_args()
    check_device(parser, args.device)

    frame = three_object_frame()
    config = PerceptionConfig(device=args.device)
    fresh = lambda: Perception(MaskSegmenter(), config).add_frame(frame)  # noqa: E731
    perception = Perception(MaskSegmenter(), config)
    perception.add_frame(frame)
    assert len(perception.volumes) == 3, "the benchmark scene must give three objects"
    grids = [(vol.T_world_grid[:3, 3], vol.config.side, vol.config.voxel_size) for vol in perception.volumes.values()]

    few = max(5, args.runs // 3)
    rows = []
    for threads in sorted({torch.get_num_threads(), 1}, reverse=True):
        torch.set_num_threads(threads)
        rows += [
            (f"clasp, masks, new grids ({threads} torch threads)", timed_ms(fresh, args.runs, args.device)),
            (
                f"clasp, masks, fused frame ({threads} torch threads)",
                timed_ms(lambda: perception.add_frame(frame), args.runs, args.device),
            ),
        ]
    rows += [
        (
            "clasp, table_clusters, new grids (1 thread)",
            timed_ms(lambda: Perception(TablePlaneClusterSegmenter(), config).add_frame(frame), few, args.device),
        ),
        ("open3d create_dense + carve_depth_map", timed_ms(lambda: open3d_carve(frame, grids), few)),
    ]
    print(
        f"640x480 frame -> three 64^3 grids on {args.device}; {os.cpu_count()} cpus; {args.runs} runs "
        f"({few} for the slow rows)"
    )
    print(f"  {'':52s} {'median':>9s} {'min':>9s}")
    for name, (median, fastest) in rows:
        print(f"  {name:52s} {median:7.2f}ms {fastest:7.2f}ms")
    best_clasp = min(median for name, (median, _) in rows if "new grids" in name and "masks" in name)
    open3d_ms = rows[-1][1][0]
    print(f"  ratio open3d / clasp (medians, best thread count): {open3d_ms / best_clasp:.1f}x")
    print(
        f"  goal <= 10 ms per frame: {'met' if best_clasp <= 10 else 'not met'} ({best_clasp:.2f} ms); "
        f">= 20x open3d: {'met' if open3d_ms / best_clasp >= 20 else 'not met'}"
    )


if __name__ == "__main__":
    main()
