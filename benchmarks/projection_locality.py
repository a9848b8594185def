"""How much of a particle a CLASP contact update changes: per particle, its Chamfer distance before
and after each measurement and the voxels (p > 0.5) the projection removed and added, split into
true and false ones, with how many of its voxels lay in the new constraints.

A well-placed particle that holds a few voxels of newly swept free space should lose about those
few; issue 13's deep_box finding is that it loses thousands (the latent step moves the whole
shape). Simulates the scene into a temporary folder, perceives it and runs ShapeEstimator.

    python benchmarks/projection_locality.py [--scene deep_box] [--seed 2] [--particles 32] [--best 5]
        [--keep-weight W] [--max-steps 100]
        [--prior-term paper|hinge|none]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from clasp_perception import registry
from clasp_perception.clasp.estimator import ShapeEstimator
from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.projection import ProjectionConfig
from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import Perception
from clasp_perception.perception.segmentation import default_segmenter_name
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot.sweep import load_log_robot
from clasp_perception.simulation.simulator import SimulationConfig, simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="deep_box")
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--particles", type=int, default=32)
    parser.add_argument("--checkpoint", default="pssnet_aab")
    parser.add_argument("--best", type=int, default=5, help="particles shown per measurement (lowest CD first)")
    parser.add_argument("--keep-weight", type=float, default=0.0, help="weight of L_keep (ProjectionConfig)")
    parser.add_argument("--max-steps", type=int, default=100, help="the projection's step limit")
    parser.add_argument("--prior-term", default="paper", help="CLASP's L_prior: paper, hinge or none")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        simulate(args.scene, Path(tmp) / "log", SimulationConfig(seed=args.seed))
        reader = open_log(Path(tmp) / "log")
        perception = Perception(registry.load("segmenters", default_segmenter_name(reader))())
        for frame in reader.frames():
            perception.add_frame(frame)
        robot, measurements = load_log_robot(reader)
        groundtruth = GroundTruth.from_log(reader)
    prior = load_prior("pssnet", args.checkpoint).eval().requires_grad_(False)
    estimator = ShapeEstimator(
        perception.observations(),
        prior,
        particles=args.particles,
        seed=args.seed,
        robot=robot,
        groundtruth=groundtruth,
        projection=ProjectionConfig(keep_weight=args.keep_weight, max_steps=args.max_steps, prior_term=args.prior_term),
    )
    print(
        f"{args.scene} seed {args.seed}, {args.particles} particles, CLASP with {args.checkpoint}, "
        f"prior term {args.prior_term}, keep weight {args.keep_weight}, {args.max_steps} steps; first object"
    )
    obj = estimator.scene.objects[0]
    truth = obj.groundtruth.bool()
    for k, m in enumerate(measurements):
        before = estimator.shapes()[:, 0].clone() > 0.5  # shapes() is a view of the belief
        cd_before = estimator.chamfer()
        report = estimator.add_measurement(m)
        after = estimator.shapes()[:, 0] > 0.5
        cd_after = estimator.chamfer()
        free = obj.swept_free.bool()
        kind = "contact" if report.contact else "free motion"
        print(
            f"measurement {k} ({kind}): {report.satisfied}/{report.projections} projections satisfied {report.outcomes}"
        )
        for p in np.argsort(cd_before)[: args.best]:
            removed, added = before[p] & ~after[p], after[p] & ~before[p]
            print(
                f"  particle {p:2d}: CD {100 * cd_before[p]:.2f} -> {100 * cd_after[p]:.2f} cm; "
                f"{int(before[p].sum())} -> {int(after[p].sum())} voxels, {int((before[p] & free).sum())} of them "
                f"in swept free space before; removed {int(removed.sum())} ({int((removed & truth).sum())} true), "
                f"added {int(added.sum())} ({int((added & truth).sum())} true)"
            )


if __name__ == "__main__":
    main()
