"""Hand-eye accuracy: the closed-form solution against the joint refinement on every corner, on
rendered views with known truth.

Views of a 7×5 ChArUco board (4 cm squares) are rendered at known poses
(tests/calib/test_handeye.py's renderer, 640×480), its corners detected and moved by N(0, σ)
pixel noise; the gripper poses follow from the true set-up (eye-to-hand: a fixed camera and the
board on the gripper; eye-in-hand: the camera on the gripper and a fixed board). Per set-up and
seed, the same detections go to calib.handeye.solve_hand_eye (PnP per view, then OpenCV's Park
& Martin) and to calib.refine.refine_hand_eye started from it. Prints each one's error in the
camera pose (mm, degrees) and the refinement's stated 1σ, then the medians over seeds.

    python benchmarks/calibration.py [--views 20] [--sigma 0.3] [--seeds 5]

Goal (issue 18): within 1 mm and 0.05° with at least 15 views and σ = 0.3 px.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
from pathlib import Path

import numpy as np

from clasp_perception.calib.charuco import board_pose_from_corners, detect_board_corners
from clasp_perception.calib.handeye import solve_hand_eye
from clasp_perception.calib.refine import Corners, refine_hand_eye
from clasp_perception.types import invert_transform

REPO = Path(__file__).resolve().parents[1]


def scene():
    """tests/calib/test_handeye.py as a module: the board, camera, true set-ups and renderer."""
    spec = importlib.util.spec_from_file_location("test_handeye", REPO / "tests" / "calib" / "test_handeye.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=20)
    parser.add_argument("--sigma", type=float, default=0.3, help="corner noise, px")
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    s = scene()
    truths = {"eye_to_hand": s.T_WORLD_CAMERA, "eye_in_hand": s.T_GRIPPER_CAMERA}
    figures = {(mode, kind): [] for mode in truths for kind in ("closed form", "refined")}
    print(f"{args.views} views, corner noise {args.sigma} px, seeds 0-{args.seeds - 1}")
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
            boards = [board_pose_from_corners(c.object_points, c.image_points, s.CAMERA) for _, c in views]
            closed = solve_hand_eye(grippers, boards, mode)
            refined = refine_hand_eye(
                mode, closed.camera_pose, closed.board_pose, grippers, [c for _, c in views], s.CAMERA
            )
            line = f"  seed {seed} {mode:11s} ({len(views)} views)"
            for kind, T in (("closed form", closed.camera_pose), ("refined", refined.camera_pose)):
                mm = 1000 * float(np.linalg.norm(T[:3, 3] - truth[:3, 3]))
                deg = s.angle_deg(T[:3, :3], truth[:3, :3])
                figures[mode, kind].append((mm, deg))
                line += f"  {kind} {mm:5.2f} mm {deg:6.3f}°"
            line += f"  (stated 1σ {refined.uncertainty_mm:.2f} mm {refined.uncertainty_deg:.3f}°)"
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


if __name__ == "__main__":
    main()
