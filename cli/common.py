"""Options and helpers shared by the CLI commands."""

from __future__ import annotations

from typing import Iterable, Iterator, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

T = TypeVar("T")

QuietOption = typer.Option(False, "--quiet", "-q", help="No progress bars or summaries.")
ForceOption = typer.Option(
    False, "--force", help="Replace an existing --out folder even if it is not a previous clasp output."
)
LocalizeContactsOption = typer.Option(
    None,
    "--localize-contacts",
    metavar="TOL|off",
    help="Beyond the paper: cut each contact's CHS to the voxels where one force explains the joint torques "
    "within TOL (relative residual) of the best voxel; default 0.1 (robot.chs.DEFAULT_TORQUE_TOLERANCE). "
    "off: the paper's CHS.",
)
AimOption = typer.Option(
    0.0,
    "--aim",
    metavar="S",
    help="Beyond the paper: CLASP's contact term aims at the CHS voxels where one force explains the joint "
    "torques, at this scale of the relative torque residual (0.01 in docs/results/aim; 0: off).",
)
PriorTermOption = typer.Option(
    None,
    "--prior-term",
    metavar="hinge|paper|none",
    help="CLASP's L_prior: hinge, the original code's clipped −log p / 10 (the default, "
    "clasp.projection.DEFAULT_PRIOR_TERM); paper, α·−log p; none.",
)


def check_recording(rrd, inputs, out=None) -> None:
    """Refuse an ``--rrd`` path that is no .rrd file, touches an input, or lies inside the folder
    ``out``, which is replaced as a whole (ClaspError naming it); before any work is done."""
    from pathlib import Path

    from clasp_perception.errors import ClaspError
    from clasp_perception.io.atomic import check_output

    if rrd is None:
        return
    check_output(rrd, folder=False, inputs=inputs, option="--rrd", suffix=".rrd")
    if out is not None and Path(rrd).resolve().is_relative_to(Path(out).resolve()):
        raise ClaspError("--rrd lies inside --out, which is replaced as a whole: put the recording beside it", rrd)


def progress(items: Iterable[T], description: str, total: int | None = None, quiet: bool = False) -> Iterator[T]:
    """Iterate ``items`` behind a rich progress bar on stderr (none when ``quiet``)."""
    if quiet:
        yield from items
        return
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    with Progress(*columns, transient=True, console=Console(stderr=True)) as bar:
        task = bar.add_task(description, total=total)
        for item in items:
            yield item
            bar.advance(task)


def parse_scale(text: str, option: str) -> tuple[float, float, float]:
    """ "sx,sy,sz" → three positive floats; ClaspError naming ``option`` otherwise."""
    from clasp_perception.errors import ClaspError

    try:
        scale = tuple(float(v) for v in text.split(","))
    except ValueError:
        scale = ()
    if len(scale) != 3 or min(scale) <= 0:
        raise ClaspError(f"{option} must be three positive numbers sx,sy,sz, got {text!r}")
    return scale


# ROS bags: where the pipeline's inputs are (see clasp_perception.io.bag); ignored for other logs
DepthTopicOption = typer.Option(None, "--depth-topic", help="ROS bag: depth image topic (default: by type).")
RgbTopicOption = typer.Option(None, "--rgb-topic", help="ROS bag: colour image topic (default: by type).")
CameraInfoTopicOption = typer.Option(
    None, "--camera-info-topic", help="ROS bag: CameraInfo topic (default: the one beside the depth topic)."
)
JointsTopicOption = typer.Option(None, "--joints-topic", help="ROS bag: JointState topic (default: by type).")
MaskTopicOption = typer.Option(None, "--mask-topic", help="ROS bag: 16-bit instance-mask topic (default: none).")
WorldFrameOption = typer.Option(None, "--world-frame", help="ROS bag: tf world frame (default: the tf tree's root).")
CameraFrameOption = typer.Option(
    None, "--camera-frame", help="ROS bag: tf optical frame of the depth camera (default: CameraInfo's frame_id)."
)
UrdfOption = typer.Option(
    None, "--urdf", help="ROS bag: the robot, a name the package ships (e.g. iiwa14) or a URDF file; default: none."
)
GroundtruthOption = typer.Option(
    None, "--groundtruth", help="ROS bag: a folder with objects.json and meshes (as a log's groundtruth/)."
)


def bag_options(
    depth_topic=None,
    rgb_topic=None,
    camera_info_topic=None,
    joints_topic=None,
    mask_topic=None,
    world_frame=None,
    camera_frame=None,
    urdf=None,
    groundtruth=None,
):
    """The BagOptions of a command's ROS-bag flags (checked: ClaspError naming a bad one)."""
    from clasp_perception.io.bag import BagOptions

    return BagOptions(
        depth_topic,
        rgb_topic,
        camera_info_topic,
        joints_topic,
        mask_topic,
        world_frame,
        camera_frame,
        urdf,
        None if groundtruth is None else str(groundtruth),
    )
