"""Hand-eye accuracy: the closed-form solution against the joint refinement on every corner, on
rendered views with known truth.

Views of a 7×5 ChArUco board (4 cm squares) are rendered at known poses
(tests/calib/test_handeye.py's renderer, 640×480), its corners detected and moved by N(0, σ)
pixel noise; the gripper poses follow from the true set-up (eye-to-hand: a fixed camera and the
board on the gripper; eye-in-hand: the camera on the gripper and a fixed board). Per set-up and
seed, the same detections go to calib.handeye.solve_hand_eye (PnP per view, then OpenCV's Park
& Martin) and to calib.refine.refine_hand_eye started from it. Prints each one's error in the
camera pose (mm, degrees) and the refinement's stated 1σ, then the medians over seeds.

    python benchmarks/calibration.py [--views 20] [--sigma 0.3] [--seeds 5] [--refine-intrinsics]

Goal (issue 18): within 1 mm and 0.05° with at least 15 views and σ = 0.3 px.

--refine-intrinsics: every solver starts from intrinsics off the rendering camera's by +1.5 % fx,
−1 % fy, +4 px cx, −3 px cy (PnP of the closed form included), and a third solver refines fx, fy,
cx, cy with the hand-eye (refine_intrinsics=True); its intrinsics' error is printed too.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import statistics
import sys
from pathlib import Path

import numpy as np

from clasp_perception.calib.charuco import board_pose_from_corners, detect_board_corners
from clasp_perception.calib.handeye import solve_hand_eye
from clasp_perception.calib.refine import Corners, refine_hand_eye
from clasp_perception.types import invert_transform

REPO = Path(__file__).resolve().parents[1]


def scene():
    """tests/calib/test_handeye.py as a module: the board, camera, true set-ups and renderer."""
    if str(REPO / "tests") not in sys.path:  # its helpers (clitools) import as under pytest
        sys.path.insert(0, str(REPO / "tests"))
    spec = importlib.util.spec_from_file_location("test_handeye", REPO / "tests" / "calib" / "test_handeye.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=20)
    parser.add_argument("--sigma", type=float, default=0.3, help="corner noise, px")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument(
        "--refine-intrinsics", action="store_true", help="start from perturbed intrinsics; also refine them"
    )
    args = parser.parse_args()
    s = scene()
    truths = {"eye_to_hand": s.T_WORLD_CAMERA, "eye_in_hand": s.T_GRIPPER_CAMERA}
    kinds = ("closed form", "refined", *(("+ intrinsics",) if args.refine_intrinsics else ()))
    figures = {(mode, kind): [] for mode in truths for kind in kinds}
    true_camera = s.CAMERA
    camera = true_camera
    if args.refine_intrinsics:
        camera = dataclasses.replace(
            true_camera,
            fx=true_camera.fx * 1.015,
            fy=true_camera.fy * 0.99,
            cx=true_camera.cx + 4,
            cy=true_camera.cy - 3,
        )
    print(f"{args.views} views, corner noise {args.sigma} px, seeds 0-{args.seeds - 1}, start intrinsics {camera}")
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        detections = [
            (T, detect_board_corners(s.render(T), s.BOARD)) for T in s.board_views(args.views, seed=100 + seed)
        ]
        for mode, truth in truths.items():
            # fresh noise per set-up (the two problems are equivariant: equal noise gives equal errors)
            views = [
                (T, Corners(found[0], found[1] + rng.normal(0.0, args.sigma, found[1].shape)))
                for T, found in detections
                if found is not None
            ]
            if mode == "eye_to_hand":
                grippers = [s.T_WORLD_CAMERA @ T @ invert_transform(s.T_GRIPPER_BOARD) for T, _ in views]
            else:
                grippers = [
                    s.T_WORLD_BOARD @ invert_transform(T) @ invert_transform(s.T_GRIPPER_CAMERA) for T, _ in views
                ]
            boards = [board_pose_from_corners(c.object_points, c.image_points, camera) for _, c in views]
            closed = solve_hand_eye(grippers, boards, mode)
            start = (mode, closed.camera_pose, closed.board_pose, grippers, [c for _, c in views], camera)
            refined = refine_hand_eye(*start)
            solutions = [("closed form", closed.camera_pose), ("refined", refined.camera_pose)]
            if args.refine_intrinsics:
                with_intrinsics = refine_hand_eye(*start, refine_intrinsics=True)
                solutions.append(("+ intrinsics", with_intrinsics.camera_pose))
            line = f"  seed {seed} {mode:11s} ({len(views)} views)"
            for kind, T in solutions:
                mm = 1000 * float(np.linalg.norm(T[:3, 3] - truth[:3, 3]))
                deg = s.angle_deg(T[:3, :3], truth[:3, :3])
                figures[mode, kind].append((mm, deg))
                line += f"  {kind} {mm:5.2f} mm {deg:6.3f}°"
            line += f"  (stated 1σ {refined.uncertainty_mm:.2f} mm {refined.uncertainty_deg:.3f}°)"
            if args.refine_intrinsics:
                K, sigma = with_intrinsics.intrinsics, with_intrinsics.intrinsics_uncertainty_px
                line += (
                    f"  + intrinsics 1σ {with_intrinsics.uncertainty_mm:.2f} mm {with_intrinsics.uncertainty_deg:.3f}°;"
                    f" fx {100 * (K.fx / true_camera.fx - 1):+.2f}% fy {100 * (K.fy / true_camera.fy - 1):+.2f}%"
                    f" cx {K.cx - true_camera.cx:+.2f} cy {K.cy - true_camera.cy:+.2f} px"
                    f" (1σ {sigma['fx']:.2f} {sigma['fy']:.2f} {sigma['cx']:.2f} {sigma['cy']:.2f} px)"
                )
            print(line)
    for mode in truths:
        closed_mm, closed_deg = (statistics.median(v) for v in zip(*figures[mode, "closed form"]))
        mm, deg = (statistics.median(v) for v in zip(*figures[mode, "refined"]))
        within = sum(a < 1.0 and b < 0.05 for a, b in figures[mode, "refined"])
        closed_within = sum(a < 1.0 and b < 0.05 for a, b in figures[mode, "closed form"])
        print(
            f"{mode}: median closed form {closed_mm:.2f} mm {closed_deg:.3f}°, refined {mm:.2f} mm {deg:.3f}° "
            f"({closed_mm / mm:.1f}x, {closed_deg / deg:.1f}x); within 1 mm and 0.05°: refined {within} of "
            f"{args.seeds} seeds, closed form {closed_within} of {args.seeds}"
        )
        if args.refine_intrinsics:
            free_mm, free_deg = (statistics.median(v) for v in zip(*figures[mode, "+ intrinsics"]))
            free_within = sum(a < 1.0 and b < 0.05 for a, b in figures[mode, "+ intrinsics"])
            print(
                f"{mode}: median refined with intrinsics {free_mm:.2f} mm {free_deg:.3f}°; within 1 mm and 0.05°: "
                f"{free_within} of {args.seeds} seeds"
            )


if __name__ == "__main__":
    main()
