"""``clasp perceive``: a recorded log → per-object known-occupied / known-free voxel grids."""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import (
    CameraFrameOption,
    CameraInfoTopicOption,
    DepthTopicOption,
    ForceOption,
    JointsTopicOption,
    MaskTopicOption,
    QuietOption,
    RgbTopicOption,
    UrdfOption,
    WorldFrameOption,
    bag_options,
    check_recording,
    progress,
)
from clasp_perception.errors import ClaspError

# Defaults shown in --help; kept here so that `clasp --help` need not import torch or open3d.
# tests/cli check that they equal GridConfig's.
DEFAULT_RESOLUTION, DEFAULT_VOXEL_SIZE, DEFAULT_BEHIND = 64, 0.007, 0.15


def command(
    log: Path = typer.Argument(..., help="Log folder (format v1 or TUM RGB-D), or a ROS bag (see --depth-topic...)."),
    out: Path = typer.Option(..., "--out", help="Output folder: objects/obj_<id>.npz and summary.json."),
    rrd: Path = typer.Option(None, "--rrd", help="Write a rerun recording to this .rrd file."),
    spawn: bool = typer.Option(False, "--spawn", help="Stream to a spawned rerun viewer."),
    voxel_size: float = typer.Option(DEFAULT_VOXEL_SIZE, "--voxel-size", help="Voxel edge (m)."),
    resolution: int = typer.Option(DEFAULT_RESOLUTION, "--resolution", help="Voxels per grid side."),
    behind: float = typer.Option(DEFAULT_BEHIND, "--behind", help="Grid left behind the visible points (m)."),
    segmenter: str = typer.Option(
        "auto", "--segmenter", help="Segmenter plugin name; auto = masks if the log has them, else table_clusters."
    ),
    device: str = typer.Option("cpu", "--device", help="Torch device for the grids (cpu or cuda)."),
    depth_topic: Optional[str] = DepthTopicOption,
    rgb_topic: Optional[str] = RgbTopicOption,
    camera_info_topic: Optional[str] = CameraInfoTopicOption,
    joints_topic: Optional[str] = JointsTopicOption,
    mask_topic: Optional[str] = MaskTopicOption,
    world_frame: Optional[str] = WorldFrameOption,
    camera_frame: Optional[str] = CameraFrameOption,
    urdf: Optional[str] = UrdfOption,
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """Segment every frame of LOG into objects and fuse each object's known-occupied and known-free
    voxels, in a grid placed in the robot's frame."""
    from clasp_perception import checks
    from clasp_perception.io import open_log
    from clasp_perception.io.atomic import atomic_directory, check_output, write_json
    from clasp_perception.io.objects import write_object
    from clasp_perception.perception.pipeline import PerceptionConfig, perceive_log
    from clasp_perception.perception.voxelize import GridConfig
    from clasp_perception.recording import Recorder

    if voxel_size <= 0 or not math.isfinite(voxel_size):
        raise ClaspError(f"--voxel-size must be positive, got {voxel_size}")
    if resolution < 2:
        raise ClaspError(f"--resolution must be at least 2, got {resolution}")
    checks.memory(16 * resolution**3, f"--resolution {resolution} (per object grid)")
    check_output(out, folder=True, inputs=[log], force=force)
    check_recording(rrd, [log], out)
    bag = bag_options(
        depth_topic, rgb_topic, camera_info_topic, joints_topic, mask_topic, world_frame, camera_frame, urdf
    )
    reader = open_log(log, bag)
    config = PerceptionConfig(grid=GridConfig(resolution, voxel_size, behind), device=device)
    frames = []
    with Recorder(rrd, spawn) if (rrd is not None or spawn) else contextlib.nullcontext() as recorder:

        def on_frame(result) -> None:
            frames.append(result.frame.index)
            if recorder is not None:
                recorder.log_frame_result(result)

        started = time.perf_counter()
        observations, segmenter = perceive_log(
            reader,
            None if segmenter == "auto" else segmenter,
            on_frame,
            lambda items: progress(items, "perceiving", total=len(reader), quiet=quiet),
            config,
        )
        elapsed, n_frames = time.perf_counter() - started, len(frames)
        with atomic_directory(out, [log], force) as tmp:
            (tmp / "objects").mkdir()
            summary_objects = []
            for obs in observations:
                write_object(tmp / "objects" / f"obj_{obs.object_id}.npz", obs)
                summary_objects.append(
                    {
                        "id": obs.object_id,
                        "file": f"objects/obj_{obs.object_id}.npz",
                        "known_occupied_voxels": int(obs.known_occupied.values.sum()),
                        "known_free_voxels": int(obs.known_free.values.sum()),
                        "points": int(len(obs.points_world)),
                        "T_world_grid": obs.T_world_grid.tolist(),
                    }
                )
                if recorder is not None:
                    recorder.log_observation(obs)
            write_json(
                tmp / "summary.json",
                {
                    "log": str(Path(log).resolve()),
                    "frames": n_frames,
                    "segmenter": segmenter,
                    "config": config.to_dict(),
                    "seconds": round(elapsed, 4),
                    "objects": summary_objects,
                },
            )
    if not quiet:
        typer.echo(f"{len(observations)} objects from {n_frames} frames in {elapsed:.2f} s -> {out}")
