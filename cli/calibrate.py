"""``clasp calibrate``: hand-eye calibration from ChArUco board images and robot poses."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from clasp_perception.cli.common import QuietOption, check_recording, progress
from clasp_perception.errors import ClaspError

# OpenCV, torch (through clasp_perception.types) and the solvers are imported where used, so that
# `clasp --help` stays fast.


class Mode(str, Enum):
    eye_to_hand = "eye-to-hand"
    eye_in_hand = "eye-in-hand"


def command(
    images: Path = typer.Option(..., "--images", help="Folder of PNG/JPG board images, used in name order."),
    robot_poses: Path = typer.Option(
        ...,
        "--robot-poses",
        help="CSV with header image,tx,ty,tz,qx,qy,qz,qw: per image file name, the gripper pose "
        "T_world_gripper (metres, unit quaternion, TUM order).",
    ),
    intrinsics: Path = typer.Option(
        ...,
        "--intrinsics",
        help="JSON with width,height,fx,fy,cx,cy[,depth_scale], or a clasp log's meta.json.",
    ),
    out: Path = typer.Option(..., "--out", help="Calibration JSON to write, e.g. LOG/calibration.json."),
    mode: Mode = typer.Option(
        Mode.eye_to_hand,
        "--mode",
        help="eye-to-hand: fixed camera, board on the gripper. eye-in-hand: camera on the gripper, fixed board.",
    ),
    gripper_link: Optional[str] = typer.Option(
        None,
        "--gripper-link",
        help="The URDF link whose pose --robot-poses gives (e.g. iiwa_flange); needed for eye-in-hand, where the "
        "log reader places the camera on it by forward kinematics.",
    ),
    squares_x: int = typer.Option(..., "--squares-x", help="Board squares along its x (columns)."),
    squares_y: int = typer.Option(..., "--squares-y", help="Board squares along its y (rows)."),
    square_length: float = typer.Option(..., "--square-length", help="Chessboard square side, metres."),
    marker_length: float = typer.Option(..., "--marker-length", help="ArUco marker side, metres."),
    dictionary: str = typer.Option("DICT_5X5_100", "--dictionary", help="OpenCV ArUco dictionary."),
    refine: bool = typer.Option(
        True, "--refine/--no-refine", help="Refine the closed-form solution on every corner of every view."
    ),
    refine_intrinsics: bool = typer.Option(
        False,
        "--refine-intrinsics",
        help="Also refine the pinhole intrinsics fx, fy, cx, cy, starting from --intrinsics; distortion is not "
        "modelled (the images are taken as undistorted). Needs the board in at least 5 images (tilted ones); "
        "calibration.json then holds the refined intrinsics and their 1σ (px).",
    ),
    drop_outliers: bool = typer.Option(
        False, "--drop-outliers", help="Solve again without the views whose reprojection error is flagged."
    ),
    loss: str = typer.Option(
        "soft_l1", "--loss", help="Robust loss of the refinement: linear, soft_l1, huber, cauchy."
    ),
    rrd: Optional[Path] = typer.Option(
        None,
        "--rrd",
        help="Write a rerun recording: each view's camera frustum, board pose, detected vs reprojected corners "
        "and reprojection RMS.",
    ),
    quiet: bool = QuietOption,
) -> None:
    """Calibrate the camera against the robot from images of a ChArUco board.

    eye-to-hand solves T_world_camera (world = robot base); eye-in-hand solves T_gripper_camera.

    Images where the board is not found are skipped with a warning.

    Write --out LOG/calibration.json for the log reader to apply it: eye-to-hand overrides the
    T_world_camera of LOG/meta.json; eye-in-hand places the camera per frame on --gripper-link
    at the joint states of LOG/joints.csv.
    """
    import contextlib

    from clasp_perception.calib.charuco import CharucoBoard
    from clasp_perception.calib.session import calibrate
    from clasp_perception.io.atomic import check_output, write_json
    from clasp_perception.recording import Recorder

    inputs = [images, robot_poses, intrinsics]
    check_output(out, folder=False, inputs=inputs, suffix=".json")
    check_recording(rrd, [*inputs, out])
    board = CharucoBoard(squares_x, squares_y, square_length, marker_length, dictionary)
    with Recorder(rrd) if rrd is not None else contextlib.nullcontext() as recorder:
        calibration = calibrate(
            images,
            robot_poses,
            intrinsics,
            board,
            mode.value.replace("-", "_"),
            progress=lambda paths: progress(paths, "detecting board", total=len(paths), quiet=quiet),
            refine=refine,
            drop_outliers=drop_outliers,
            loss=loss,
            gripper_link=gripper_link,
            recorder=recorder,
            refine_intrinsics=refine_intrinsics,
        )
    try:
        write_json(out, calibration)
    except OSError as exc:
        raise ClaspError(f"cannot write calibration ({exc.strerror})", out) from None
    if not quiet:
        _print_residuals(calibration, out, rrd)


def _print_residuals(calibration: dict, out: Path, rrd: Optional[Path]) -> None:
    from rich.console import Console
    from rich.table import Table

    refinement = calibration.get("refinement")
    table = Table()
    table.add_column("image")
    table.add_column("translation (mm)", justify="right")
    table.add_column("rotation (°)", justify="right")
    if refinement:
        table.add_column("reprojection RMS (px)", justify="right")
    for r in calibration["residuals"]:
        cells = [r["image"], f"{r['translation_mm']:.2f}", f"{r['rotation_deg']:.3f}"]
        if refinement:
            cells.append(f"{r['reprojection_rms_px']:.2f}" + (" outlier" if r["outlier"] else ""))
        table.add_row(*cells)
    table.add_section()
    mean_mm, mean_deg = calibration["mean_translation_mm"], calibration["mean_rotation_deg"]
    table.add_row(
        "mean",
        f"{mean_mm:.2f}",
        f"{mean_deg:.3f}",
        *([f"{refinement['reprojection_rms_px']:.2f}"] if refinement else []),
    )
    console = Console()
    board_pose = "T_gripper_board" if calibration["mode"] == "eye_to_hand" else "T_world_board"
    console.print(f"Residuals: each image's implied {board_pose} against the solution's.")
    console.print(table)
    used = len(calibration["residuals"])
    recording = f", recording {rrd}" if rrd else ""
    console.print(f"{calibration['mode']} calibration from {used} images written to {out}{recording}")
    if refinement:
        console.print(
            f"refined on every corner: 1σ uncertainty {refinement['uncertainty_mm']:.2f} mm, "
            f"{refinement['uncertainty_deg']:.3f}°"
            + (f"; dropped {', '.join(refinement['dropped'])}" if refinement["dropped"] else "")
        )
    if refinement and "intrinsics" in refinement:
        sigma, K = refinement["intrinsics"]["uncertainty_px"], calibration["intrinsics"]
        console.print("refined intrinsics (px, ±1σ): " + ", ".join(f"{k} {K[k]:.2f} ± {sigma[k]:.2f}" for k in sigma))
