"""``clasp calibrate``: hand-eye calibration from ChArUco board images and robot poses."""

from __future__ import annotations

import csv
import json
import sys
from enum import Enum
from pathlib import Path

import typer
from clasp_perception.cli.common import QuietOption, progress

from clasp_perception.errors import ClaspError

# OpenCV, torch (through clasp_perception.types) and the solvers are imported where used, so that
# `clasp --help` stays fast.

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
POSE_COLUMNS = ["image", "tx", "ty", "tz", "qx", "qy", "qz", "qw"]
CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy")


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
    squares_x: int = typer.Option(..., "--squares-x", help="Board squares along its x (columns)."),
    squares_y: int = typer.Option(..., "--squares-y", help="Board squares along its y (rows)."),
    square_length: float = typer.Option(..., "--square-length", help="Chessboard square side, metres."),
    marker_length: float = typer.Option(..., "--marker-length", help="ArUco marker side, metres."),
    dictionary: str = typer.Option("DICT_5X5_100", "--dictionary", help="OpenCV ArUco dictionary."),
    quiet: bool = QuietOption,
) -> None:
    """Calibrate the camera against the robot from images of a ChArUco board.

    eye-to-hand solves T_world_camera (world = robot base); eye-in-hand solves T_gripper_camera.

    Images where the board is not found are skipped with a warning.

    For eye-to-hand, write --out LOG/calibration.json to override the T_world_camera of LOG/meta.json.
    """
    import cv2
    from clasp_perception.calib.charuco import MIN_CORNERS, CharucoBoard, detect_board_pose
    from clasp_perception.calib.handeye import MIN_POSES, solve_hand_eye

    from clasp_perception.io.atomic import write_json

    camera = _read_intrinsics(intrinsics)
    gripper_poses = _read_robot_poses(robot_poses)
    image_paths = _list_images(images)
    names = {p.name for p in image_paths}
    for name, (_, line) in gripper_poses.items():
        if name not in names:
            raise ClaspError(f"image '{name}' is not in {images}", robot_poses, line)
    unposed = [p.name for p in image_paths if p.name not in gripper_poses]
    if unposed:
        raise ClaspError(f"no row for {', '.join(unposed)} (images in {images})", robot_poses)
    if out.is_dir():
        raise ClaspError("output is a folder, expected a JSON file name", out)
    board = CharucoBoard(squares_x, squares_y, square_length, marker_length, dictionary)

    used, skipped, T_world_gripper, T_camera_board = [], [], [], []
    for path in progress(image_paths, "detecting board", total=len(image_paths), quiet=quiet):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise ClaspError("cannot read image", path)
        if image.shape != (camera.height, camera.width):
            raise ClaspError(
                f"image is {image.shape[1]}x{image.shape[0]} but the intrinsics ({intrinsics}) are for "
                f"{camera.width}x{camera.height}",
                path,
            )
        pose = detect_board_pose(image, board, camera)
        if pose is None:
            skipped.append(path.name)
            continue
        used.append(path.name)
        T_world_gripper.append(gripper_poses[path.name][0])
        T_camera_board.append(pose)
    for name in skipped:
        warning = f"warning: {images / name}: board not found (fewer than {MIN_CORNERS} corners), skipped"
        print(warning, file=sys.stderr)
    if len(used) < MIN_POSES:
        raise ClaspError(
            f"the board was found in only {len(used)} of {len(image_paths)} images; need at least "
            f"{MIN_POSES} (check --squares-x/--squares-y/--dictionary against the printed board)",
            images,
        )

    result = solve_hand_eye(T_world_gripper, T_camera_board, mode.value.replace("-", "_"))
    residuals = [
        {"image": name, "translation_mm": float(t), "rotation_deg": float(r)}
        for name, t, r in zip(used, result.translation_residuals_mm, result.rotation_residuals_deg)
    ]
    calibration = {
        "format": "clasp-calibration",
        "version": 1,
        "mode": result.mode,
        result.camera_pose_name: result.camera_pose.tolist(),
        result.board_pose_name: result.board_pose.tolist(),
        "intrinsics": camera.to_dict(),
        "board": board.to_dict(),
        "residuals": residuals,
        "mean_translation_mm": float(result.translation_residuals_mm.mean()),
        "mean_rotation_deg": float(result.rotation_residuals_deg.mean()),
    }
    try:
        write_json(out, calibration)
    except OSError as exc:
        raise ClaspError(f"cannot write calibration ({exc.strerror})", out) from None
    if not quiet:
        _print_residuals(calibration, result.board_pose_name, out)


def _read_intrinsics(path: Path):
    """CameraIntrinsics from a camera JSON or a clasp log's meta.json (its "camera" key)."""
    from clasp_perception.types import CameraIntrinsics

    data = _read_json(path)
    camera = data.get("camera", data) if isinstance(data, dict) else None
    if not isinstance(camera, dict):
        raise ClaspError('expected a JSON object with width,height,fx,fy,cx,cy or a "camera" object', path)
    missing = [k for k in CAMERA_KEYS if k not in camera]
    if missing:
        raise ClaspError(f"camera intrinsics lack {', '.join(missing)}", path)
    keys = CAMERA_KEYS + (("depth_scale",) if "depth_scale" in camera else ())
    try:
        return CameraIntrinsics(**{k: camera[k] for k in keys})
    except ClaspError as exc:
        raise ClaspError(str(exc), path) from None


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ClaspError("no such file", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ClaspError(f"cannot read ({getattr(exc, 'strerror', None) or exc})", path) from None
    except json.JSONDecodeError as exc:
        raise ClaspError(f"invalid JSON ({exc.msg})", path, exc.lineno) from None


def _read_robot_poses(path: Path) -> dict:
    """{image name: ((4, 4) T_world_gripper, CSV line)} from the robot-poses CSV."""
    from clasp_perception.types import transform_from_tum

    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise ClaspError("no such file", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ClaspError(f"cannot read ({getattr(exc, 'strerror', None) or exc})", path) from None
    if not rows or [c.strip() for c in rows[0]] != POSE_COLUMNS:
        header = ",".join(rows[0]) if rows else "nothing"
        raise ClaspError(f"header must be {','.join(POSE_COLUMNS)}, got {header}", path, 1)
    poses = {}
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(POSE_COLUMNS):
            raise ClaspError(f"expected {len(POSE_COLUMNS)} columns, got {len(row)}", path, line)
        name = row[0].strip()
        if not name:
            raise ClaspError("empty image name", path, line)
        if name in poses:
            raise ClaspError(f"image '{name}' already has a pose on line {poses[name][1]}", path, line)
        try:
            values = [float(v) for v in row[1:]]
        except ValueError:
            raise ClaspError(f"pose values must be numbers, got {','.join(row[1:])}", path, line) from None
        try:
            poses[name] = (transform_from_tum(*values), line)
        except ClaspError as exc:
            raise ClaspError(str(exc), path, line) from None
    if not poses:
        raise ClaspError("no poses", path)
    return poses


def _list_images(folder: Path) -> list[Path]:
    """PNG/JPG files of ``folder``, sorted by name."""
    if not folder.is_dir():
        raise ClaspError("no such folder" if not folder.exists() else "not a folder", folder)
    paths = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise ClaspError("no PNG/JPG images", folder)
    return paths


def _print_residuals(calibration: dict, board_pose_name: str, out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table()
    table.add_column("image")
    table.add_column("translation (mm)", justify="right")
    table.add_column("rotation (°)", justify="right")
    for r in calibration["residuals"]:
        table.add_row(r["image"], f"{r['translation_mm']:.2f}", f"{r['rotation_deg']:.3f}")
    table.add_section()
    mean_mm, mean_deg = calibration["mean_translation_mm"], calibration["mean_rotation_deg"]
    table.add_row("mean", f"{mean_mm:.2f}", f"{mean_deg:.3f}")
    console = Console()
    console.print(f"Residuals: each image's implied {board_pose_name} against their mean.")
    console.print(table)
    used = len(calibration["residuals"])
    console.print(f"{calibration['mode']} calibration from {used} images written to {out}")
