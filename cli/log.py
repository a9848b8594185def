"""``clasp log info``: what a ROS bag holds and which of its topics the pipeline would read."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import (
    CameraFrameOption,
    CameraInfoTopicOption,
    DepthTopicOption,
    JointsTopicOption,
    MaskTopicOption,
    RgbTopicOption,
    UrdfOption,
    WorldFrameOption,
    bag_options,
)

app = typer.Typer(help="Recorded logs: what a ROS bag holds.", no_args_is_help=True)


@app.command("info")
def info(
    bag: Path = typer.Argument(..., help="ROS bag: a rosbag2 folder, or a .db3, .mcap or ROS 1 .bag file."),
    depth_topic: Optional[str] = DepthTopicOption,
    rgb_topic: Optional[str] = RgbTopicOption,
    camera_info_topic: Optional[str] = CameraInfoTopicOption,
    joints_topic: Optional[str] = JointsTopicOption,
    mask_topic: Optional[str] = MaskTopicOption,
    world_frame: Optional[str] = WorldFrameOption,
    camera_frame: Optional[str] = CameraFrameOption,
    urdf: Optional[str] = UrdfOption,
) -> None:
    """List BAG's topics (type, messages, rate in receive time), then the topics, frames and
    camera that `clasp run BAG` with the same flags would use, or why it cannot."""
    from clasp_perception.io.bag import BagReader, bag_topics

    options = bag_options(
        depth_topic, rgb_topic, camera_info_topic, joints_topic, mask_topic, world_frame, camera_frame, urdf
    )
    topics = bag_topics(bag)
    width = max(len(t.topic) for t in topics) if topics else 5
    typer.echo(f"{'topic':<{width}}  {'type':<32}  {'messages':>8}  {'rate':>9}")
    for t in topics:
        rate = "-" if t.rate_hz is None else f"{t.rate_hz:.2f} Hz"
        typer.echo(f"{t.topic:<{width}}  {t.msgtype:<32}  {t.count:>8}  {rate:>9}")
    reader = BagReader(bag, options)  # a bag the pipeline cannot read: its ClaspError, after the list
    typer.echo("uses:")
    for role, topic in reader.topics.items():
        typer.echo(f"  {role:<12} {topic or '-'}")
    cam = reader.intrinsics
    typer.echo(f"  {'tf':<12} {reader.world_frame} -> {reader.camera_frame}")
    typer.echo(f"  {'camera':<12} {cam.width}x{cam.height}, fx {cam.fx:g}, fy {cam.fy:g}, cx {cam.cx:g}, cy {cam.cy:g}")
    robot = reader.meta.robot
    typer.echo(f"  {'robot':<12} {'-' if robot is None else f'{robot.urdf}, joints ' + ', '.join(robot.joints)}")
    typer.echo(f"{len(reader)} frames")
