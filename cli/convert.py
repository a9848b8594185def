"""``clasp convert``: a ROS bag → a version-1 log folder."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import (
    CameraFrameOption,
    CameraInfoTopicOption,
    DepthTopicOption,
    ForceOption,
    GroundtruthOption,
    JointsTopicOption,
    MaskTopicOption,
    QuietOption,
    RgbTopicOption,
    UrdfOption,
    WorldFrameOption,
    bag_options,
    progress,
)


def command(
    bag: Path = typer.Argument(..., help="ROS bag: a rosbag2 folder, or a .db3, .mcap or ROS 1 .bag file."),
    out: Path = typer.Option(..., "--out", help="Output log folder (format v1)."),
    depth_topic: Optional[str] = DepthTopicOption,
    rgb_topic: Optional[str] = RgbTopicOption,
    camera_info_topic: Optional[str] = CameraInfoTopicOption,
    joints_topic: Optional[str] = JointsTopicOption,
    mask_topic: Optional[str] = MaskTopicOption,
    world_frame: Optional[str] = WorldFrameOption,
    camera_frame: Optional[str] = CameraFrameOption,
    urdf: Optional[str] = UrdfOption,
    groundtruth: Optional[Path] = GroundtruthOption,
    force: bool = ForceOption,
    quiet: bool = QuietOption,
) -> None:
    """Write BAG's frames (each with its tf camera pose), joint states (with --urdf) and the
    --groundtruth objects as a log folder that every clasp command reads."""
    from clasp_perception.io.atomic import check_output
    from clasp_perception.io.bag import BagReader, convert_bag

    options = bag_options(
        depth_topic,
        rgb_topic,
        camera_info_topic,
        joints_topic,
        mask_topic,
        world_frame,
        camera_frame,
        urdf,
        groundtruth,
    )
    check_output(out, folder=True, inputs=[bag, groundtruth], force=force)
    reader = BagReader(bag, options)
    convert_bag(reader, out, force, lambda frames: progress(frames, "converting", total=len(reader), quiet=quiet))
    if not quiet:
        joints = len(list(reader.joints())) if reader.meta.has_joints else 0
        typer.echo(f"{len(reader)} frames, {joints} joint states -> {out}")
