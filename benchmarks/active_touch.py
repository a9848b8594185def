"""Active touch speed: one decision of clasp_perception.active.policies.propose_probes (paper A.2's
goal generator and an information-gain ranking) on the belief of a simulated scene.

The scene ``shallow_box`` (seed 0) is simulated into a temporary folder and perceived; a CLASP
belief of P particles (--particles, default 30) is drawn with the shipped PSSNet; from the robot's
home configuration each policy proposes up to --candidates (default 20) candidate probes (goals
behind the objects and approaches to unseen surface points of the particles' shapes, every sample
checked against the known-occupied voxels and the table) and ranks them: ``ig`` scores every
candidate by the expected reduction in the particles' disagreement (where each predicts first
contact splits them into groups), ``random`` only shuffles them (the baseline: candidate
generation and safety checks without scoring). The figure is the median wall time of one
decision (k = 1) over --repeats runs, each with its own seed. Then the safety check is timed
against its whole-grid reference on the same paths (:func:`safety_check`).

    python benchmarks/active_touch.py [--particles 30] [--candidates 20] [--repeats 3]

Goal (issue 16): ig ≤ 5 s per decision on CPU (2 cores), 20 candidates, 30 particles.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from clasp_perception.active.policies import Proposer, belief_grids, propose_probes
from clasp_perception.active.robot import ProbingRobot
from clasp_perception.active.types import ProposalConfig
from clasp_perception.clasp.estimator import ShapeEstimator
from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import perceive_log
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot.model import RobotModel
from clasp_perception.simulation.motions import joint_line
from clasp_perception.simulation.scenes import table_mesh
from clasp_perception.simulation.simulator import ROBOT, SimulationConfig, simulate

GOAL_S = 5.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=30)
    parser.add_argument("--candidates", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "log"
        simulate("shallow_box", log, SimulationConfig(seed=0, motions=1))
        reader = open_log(log)
        observations, _ = perceive_log(reader)
        camera = reader.T_world_camera[:3, 3]
    prior = load_prior("pssnet").eval().requires_grad_(False)
    model = RobotModel.load(ROBOT)
    estimator = ShapeEstimator(observations, prior, "clasp", args.particles, 0, model)
    robot = ProbingRobot(model, [table_mesh()])
    config = ProposalConfig(candidates=args.candidates)
    print(f"shallow_box, {args.particles} particles, up to {args.candidates} candidates, {args.repeats} repeats")
    medians = {}
    for policy in ("random", "ig"):
        times, found = [], []
        for seed in range(args.repeats):
            started = time.perf_counter()
            best = propose_probes(estimator, robot, robot.home, camera, 1, policy, config, np.random.default_rng(seed))
            times.append(time.perf_counter() - started)
            found.append(f"{best[0].kind} {best[0].score:.2f}")
        medians[policy] = statistics.median(times)
        runs = [round(t, 2) for t in times]
        print(f"  {policy:6s}: {medians[policy]:.2f} s per decision (median; runs {runs}), best: {found}")
    safety_check(estimator, robot, config, camera, args.repeats)
    met = "met" if medians["ig"] <= GOAL_S else "NOT met"
    ig, baseline = medians["ig"], medians["random"]
    print(f"goal: ig <= {GOAL_S:g} s per decision: {met} ({ig:.2f} s; random baseline {baseline:.2f} s)")


def safety_check(estimator, robot: ProbingRobot, config: ProposalConfig, camera, repeats: int) -> None:
    """Proposer.safe (the samples near the known-occupied voxels, on their bounding box) against
    Proposer.safe_reference (every sample, whole grids) on the same paths, in two groups: the
    candidates a random decision keeps (all safe and ending at the object, so most samples are
    near it: the case a decision pays for) and 40 joint lines from home to random configurations
    (mostly far from it). Median over ``repeats`` of each group's total time."""
    kept = propose_probes(estimator, robot, robot.home, camera, config.candidates, "random", config)
    rng = np.random.default_rng(0)
    ends = rng.uniform(robot.model.lower, robot.model.upper, size=(40, robot.model.n_joints))
    groups = {
        "kept candidates": [p.q for p in kept],
        "random joint lines": [np.concatenate([robot.home[None], joint_line(robot.home, e, robot.step)]) for e in ends],
    }
    proposer = Proposer(robot, belief_grids(estimator)[0], config, np.random.default_rng(0))
    for group, paths in groups.items():
        times, answers = {}, {}
        for check in (proposer.safe, proposer.safe_reference):
            runs = []
            for _ in range(repeats):
                started = time.perf_counter()
                answers[check.__name__] = [check(path) for path in paths]
                runs.append(time.perf_counter() - started)
            times[check.__name__] = statistics.median(runs)
        if answers["safe"] != answers["safe_reference"]:
            raise SystemExit(f"the safety check and its reference disagree on the {group}")
        fast, reference = times["safe"], times["safe_reference"]
        print(
            f"  safety check, {len(paths)} {group} ({sum(answers['safe'])} safe): {fast:.2f} s, "
            f"whole-grid reference {reference:.2f} s ({reference / fast:.2f}x)"
        )


if __name__ == "__main__":
    main()
