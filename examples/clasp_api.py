"""CLASP from Python, as a perception stack would call it: frames into the front end, then one
belief update per robot measurement.

    python examples/clasp_api.py [LOG] [--particles N] [--method M] [--checkpoint C]

Reads LOG (default: the bundled examples/shallow_box_log), perceives its objects, samples their
shapes from the shipped box prior and refines them with each robot measurement of the log,
printing what each update did (and the Chamfer distance where the log has ground truth).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from clasp_perception.clasp.estimator import ShapeEstimator
from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.projection import ProjectionConfig
from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import Perception
from clasp_perception.perception.segmentation import MaskSegmenter
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot.sweep import load_log_robot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", default=Path(__file__).parent / "shallow_box_log")
    parser.add_argument("--particles", type=int, default=8)
    parser.add_argument("--method", default="clasp")
    parser.add_argument("--checkpoint", default="pssnet_aab")
    args = parser.parse_args()

    log = open_log(args.log)
    perception = Perception(MaskSegmenter())
    for frame in log.frames():  # in a live stack: each new RGBDFrame from the camera driver
        perception.add_frame(frame)

    prior = load_prior("pssnet", args.checkpoint).eval().requires_grad_(False)
    robot, measurements = load_log_robot(log)  # live: robot.contact.split_measurements on joint states
    estimator = ShapeEstimator(
        perception.observations(),
        prior,
        method=args.method,
        particles=args.particles,
        seed=0,
        robot=robot,
        groundtruth=GroundTruth.from_log(log),  # None for a real scene: no metrics, nothing else changes
        projection=ProjectionConfig(bf16=True),
    )
    chamfer = estimator.chamfer() if estimator.scene.has_groundtruth else None
    print(f"vision only: {int(estimator.accepted.sum())} particles", _cm(chamfer, estimator.accepted))
    for measurement in measurements:  # live: each motion that ended at rest or in contact
        report = estimator.add_measurement(measurement)
        chamfer = estimator.chamfer() if estimator.scene.has_groundtruth else None
        kind = "contact" if report.contact else "free motion"
        print(
            f"measurement {report.measurement} ({kind}): {report.satisfied}/{report.projections} projections "
            f"satisfied, {report.accepted} particles accepted",
            _cm(chamfer, estimator.accepted),
        )
    for object_id, mean in estimator.mean_occupancy().items():
        if mean is not None:  # (R, R, R) probabilities on the object's grid, placed by T_world_grid
            print(f"obj_{object_id}: {int((mean.values > 0.5).sum())} voxels above 0.5")


def _cm(chamfer, accepted) -> str:
    if chamfer is None:
        return ""
    return f"mean Chamfer {100 * chamfer[accepted.numpy()].mean():.2f} cm" if accepted.any() else "no valid particle"


if __name__ == "__main__":
    main()
