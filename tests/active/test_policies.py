"""Probe proposals from the belief: the information gain's score and entropy on a hand-made belief,
the goal generator's placement, random's reproducibility and bad input."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from clasp_perception.active.policies import (
    BeliefGrid,
    Proposer,
    disagreement_reduction,
    outcome_entropy,
    propose_probes,
)
from clasp_perception.active.robot import ProbingRobot
from clasp_perception.active.types import ProbeProposal, ProposalConfig
from clasp_perception.errors import ClaspError
from clasp_perception.robot.model import RobotModel
from clasp_perception.simulation.motions import GOAL_RAISES, joint_line

R, VOXEL = 40, 0.007
ORIGIN = np.array([0.45, -0.14, 0.25])  # m: a grid in front of the robot, on the table top


@pytest.fixture(scope="module")
def robot():
    return ProbingRobot(RobotModel.load("iiwa14"))


def grid_frame(origin=ORIGIN) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = origin
    return T


def fake_estimator(occupied: torch.Tensor, known_occupied: torch.Tensor):
    """What the proposer reads of a ShapeEstimator: one object, particles' occupancy (P, R, R, R)."""
    empty = torch.zeros((R,) * 3, dtype=torch.bool)
    obj = SimpleNamespace(
        object_id=1,
        T_world_grid=grid_frame(),
        voxel_size=VOXEL,
        known_occupied=known_occupied,
        vision_free=empty,
        swept_free=empty,
    )
    return SimpleNamespace(
        accepted=torch.ones(len(occupied), dtype=torch.bool),
        shapes=lambda: occupied.float()[:, None],
        scene=SimpleNamespace(objects=[obj], contacts=[]),
    )


def grid(occupied: torch.Tensor, T_world_grid: np.ndarray) -> BeliefGrid:
    unseen = torch.ones((R,) * 3, dtype=torch.bool)
    return BeliefGrid(1, T_world_grid, VOXEL, torch.zeros((R,) * 3, dtype=torch.bool), unseen, occupied)


def test_entropy_is_in_bits_over_particles():
    assert outcome_entropy(np.array([3, 3, 3])) == 0.0
    assert outcome_entropy(np.array([-1, 2])) == pytest.approx(1.0)
    assert outcome_entropy(np.array([0, 1, 2, 3])) == pytest.approx(2.0)


def test_disagreement_reduction_is_the_between_group_variance():
    """Two pairs of particles whose shapes differ in 10 voxels: an outcome that tells the pairs
    apart removes the whole variance, Σ_v m(1 − m) = 10 · 0.25, and one that splits each pair
    (same shapes on both sides) removes none, though its entropy is the same 1 bit."""
    a = torch.zeros(4, 30)
    a[:2, :10] = 1.0  # particles 0, 1: voxels 0-9
    a[2:, 10:20] = 1.0  # particles 2, 3: voxels 10-19
    a[:, 20:] = 1.0  # all agree on the rest
    assert disagreement_reduction(np.array([0, 0, -1, -1]), [a]) == pytest.approx(20 * 0.25)
    assert disagreement_reduction(np.array([0, -1, 0, -1]), [a]) == pytest.approx(0.0)
    assert disagreement_reduction(np.array([3, 3, 3, 3]), [a]) == 0.0
    # objects add up; a three-way split of particles 0 | 1 | 2, 3 leaves the pair's agreement
    three = np.array([0, 1, 2, 2])
    assert disagreement_reduction(three, [a, a]) == pytest.approx(2 * disagreement_reduction(three, [a]))
    assert disagreement_reduction(three, [a]) == pytest.approx(20 * 0.25)


def test_ig_picks_the_probe_along_which_the_particles_disagree(robot):
    home = robot.home
    step = robot.step
    down = home.copy()
    down[1] += 0.35  # the hand moves forward and down
    aside = home.copy()
    aside[0] += 0.5  # the hand swings sideways
    paths = [np.concatenate([home[None], joint_line(home, end, step)]) for end in (down, aside)]
    voxelizer = robot.voxelizer(VOXEL)
    T_world_grid = grid_frame([0.3, -0.14, 0.45])  # around the gripper at home
    per_sample = [voxelizer.occupancy(p, (R,) * 3, T_world_grid) for p in paths]  # (K, R, R, R) each
    swept = [s.any(dim=0) for s in per_sample]
    assert swept[0].any() and swept[1].any(), "both paths must pass through the grid"
    only_down, only_aside = swept[0] & ~swept[1], swept[1] & ~swept[0]
    first = torch.zeros_like(only_down)  # particle 0: a block that only the downward path meets
    first[tuple(torch.nonzero(only_down)[len(torch.nonzero(only_down)) // 2])] = True
    both = torch.zeros_like(only_aside)  # both particles: a voxel that only the sideways path meets
    both[tuple(torch.nonzero(only_aside)[-1])] = True
    occupied = torch.stack([first | both, both])
    config = ProposalConfig(bin_samples=1)
    proposer = Proposer(robot, [grid(occupied, T_world_grid)], config, np.random.default_rng(0))
    candidates = [ProbeProposal(p, 0.0, "", "surface", np.zeros(3), 1, 0) for p in paths]
    ranked = proposer.rank(candidates, "ig", home)
    assert ranked[0].q is paths[0]
    # the particles differ in one voxel: the split removes its variance, 0.25
    assert ranked[0].score == pytest.approx(0.25) and ranked[1].score == 0.0
    assert ranked[0].information == pytest.approx(1.0) and ranked[1].information == 0.0
    # the predicted first contact: the first sample whose voxelized robot meets the particle's voxels
    expected = int(torch.nonzero((per_sample[0] & first).flatten(1).any(dim=1))[0])
    assert ranked[0].outcomes.tolist() == [expected, -1]
    hit = int(torch.nonzero((per_sample[1] & both).flatten(1).any(dim=1))[0])
    assert ranked[1].outcomes.tolist() == [hit, hit]


def box_belief(particles: int = 2):
    occupied = torch.zeros((particles,) + (R,) * 3, dtype=torch.bool)
    for p in range(particles):
        occupied[p, 12 : 20 + 2 * p, 10:30, 0:28] = True  # particles disagree on the depth
    known = torch.zeros((R,) * 3, dtype=torch.bool)
    known[12, 10:30, 2:28] = True  # the face the camera saw
    return occupied, known


def test_the_goal_lies_10_cm_behind_the_objects_mean_away_from_the_camera(robot):
    occupied, known = box_belief(1)
    camera = np.array([0.0, 0.0, 0.43])
    proposals = propose_probes(fake_estimator(occupied, known), robot, robot.home, camera, 3, "goal")
    idx = torch.nonzero(occupied[0]).numpy()
    mean = ((idx + 0.5) * VOXEL + ORIGIN).mean(axis=0)
    away = (mean - camera) * [1, 1, 0]
    goal = proposals[0].target
    assert proposals[0].kind == "goal" and proposals[0].policy == "goal"
    np.testing.assert_allclose(goal, mean + 0.10 * away / np.linalg.norm(away), atol=1e-9)
    # the path ends with the gripper tip above the goal (raised as little as needed), pointing down
    tip = robot.link_points(proposals[0].q[-1:], robot.probing.tip_point)[0]
    assert np.linalg.norm(tip[:2] - goal[:2]) < 0.005 and tip[2] >= goal[2] - 0.005
    assert proposals[0].score == pytest.approx(-np.abs(np.diff(proposals[0].q, axis=0)).max(axis=1).sum())


def test_goal_takes_the_shortest_route_until_a_contact_invalidates_it(robot):
    """The goal policy's planner (the paper's roadmap): the particles are no obstacles, so the
    shortest route to a goal, the joint line, comes first even where every particle predicts a
    contact along it. Once a contact has stopped the robot on the line, the line comes after every
    route that keeps stop_radius away from that configuration, and propose_probes reads the stop
    from the estimator's contact records."""
    occupied, known = box_belief(1)
    camera = np.array([0.0, 0.0, 0.43])
    config = ProposalConfig()
    proposer = Proposer(robot, [grid(occupied, grid_frame())], config, np.random.default_rng(0))
    routes = proposer.goals(robot.home, proposer.goal_points(camera), every_route=True)
    assert len(routes) >= 2 and {r.kind for r in routes} == {"goal"}
    line = min(routes, key=lambda r: len(r.q))
    believed = torch.ones((3,) + (R,) * 3, dtype=torch.bool)  # every particle fills the grid: all predict contact
    ranked = Proposer(robot, [grid(believed, grid_frame())], config, np.random.default_rng(0)).rank(
        routes, "goal", robot.home
    )
    assert ranked[0] is line and not any(r.blocked for r in ranked)
    assert [r.score for r in ranked] == sorted((r.score for r in ranked), reverse=True)
    assert line.score == pytest.approx(-np.abs(np.diff(line.q, axis=0)).max(axis=1).sum())
    stop = line.q[len(line.q) * 3 // 4]  # a contact stopped the robot three quarters along the line
    others = [r for r in routes if r is not line]
    clear = [np.abs(r.q - stop).max(axis=1).min() >= config.stop_radius for r in others]
    assert any(clear), "some route must keep away from the stop"
    ranked = Proposer(robot, [grid(occupied, grid_frame())], config, np.random.default_rng(0), stop[None]).rank(
        routes, "goal", robot.home
    )
    assert line.blocked and [r.blocked for r in ranked] == sorted(r.blocked for r in ranked)
    assert [not r.blocked for r in others] == clear and not ranked[0].blocked
    estimator = fake_estimator(occupied, known)
    estimator.scene.contacts = [SimpleNamespace(q=stop), SimpleNamespace(q=None)]  # the second given as points
    chosen = propose_probes(estimator, robot, robot.home, camera, 1, "goal")[0]
    assert not chosen.blocked and np.abs(chosen.q - stop).max(axis=1).min() >= config.stop_radius


def test_goal_ig_heads_for_a_goal_and_takes_igs_probe_once_there(robot):
    """The paper's whole A.2: away from every goal goal_ig proposes goal's probes in goal's order;
    with the gripper tip at a goal (the end of goal's path), ig's in ig's order."""
    occupied, known = box_belief()
    estimator, camera = fake_estimator(occupied, known), np.array([0.0, 0.0, 0.43])

    def propose(q, policy):
        return propose_probes(estimator, robot, q, camera, 3, policy, rng=np.random.default_rng(4))

    away, goal = propose(robot.home, "goal_ig"), propose(robot.home, "goal")
    assert [p.ranked_by for p in away] == ["goal"] * len(away) and {p.policy for p in away} == {"goal_ig"}
    assert len(away) == len(goal) and all(np.array_equal(a.q, b.q) for a, b in zip(away, goal))
    arrived = goal[0].q[-1]
    there, ig = propose(arrived, "goal_ig"), propose(arrived, "ig")
    assert [p.ranked_by for p in there] == ["ig"] * len(there)
    assert len(there) == len(ig) and all(np.array_equal(a.q, b.q) and a.score == b.score for a, b in zip(there, ig))


def test_at_goal_is_within_the_goal_radius_up_to_the_highest_raise(robot):
    occupied, _ = box_belief(1)
    proposer = Proposer(robot, [grid(occupied, grid_frame())], ProposalConfig(), np.random.default_rng(0))
    tip = robot.link_points(robot.home[None], robot.probing.tip_point)[0]
    radius = ProposalConfig().goal_radius
    assert proposer.at_goal(robot.home, [tip + [radius - 1e-3, 0.0, 0.0]])
    assert not proposer.at_goal(robot.home, [tip + [0.0, radius + 1e-3, 0.0]])
    assert proposer.at_goal(robot.home, [tip - [0.0, 0.0, max(GOAL_RAISES)]])  # the tip at the highest raise
    assert not proposer.at_goal(robot.home, [tip - [0.0, 0.0, max(GOAL_RAISES) + radius + 1e-3]])
    assert not proposer.at_goal(robot.home, [tip + [0.0, 0.0, radius + 1e-3]])  # below the goal
    assert not proposer.at_goal(robot.home, [])


def test_no_proposal_meets_a_known_occupied_voxel(robot):
    occupied, known = box_belief()
    estimator = fake_estimator(occupied, known)
    voxelizer = robot.voxelizer(VOXEL)
    for policy in ("ig", "random"):
        proposals = propose_probes(estimator, robot, robot.home, [0.0, 0.0, 0.43], 4, policy)
        for p in proposals:
            assert p.policy == policy and np.abs(np.diff(p.q, axis=0)).max() <= robot.step + 1e-12
            swept = voxelizer.occupancy(p.q, (R,) * 3, grid_frame())
            assert not (swept & known).any()


def test_random_is_reproducible_for_a_seed(robot):
    occupied, known = box_belief()
    estimator = fake_estimator(occupied, known)

    def draw(seed):
        rng = np.random.default_rng(seed)
        return propose_probes(estimator, robot, robot.home, [0.0, 0.0, 0.43], 3, "random", rng=rng)

    a, b = draw(5), draw(5)
    assert len(a) == len(b) and all(np.array_equal(x.q, y.q) for x, y in zip(a, b))
    assert all(p.score == 0.0 and p.policy == "random" for p in a)


def test_bad_input_is_refused(robot):
    occupied, known = box_belief()
    estimator = fake_estimator(occupied, known)
    with pytest.raises(ClaspError, match="unknown probing policy 'best'"):
        propose_probes(estimator, robot, robot.home, [0, 0, 0.43], 1, "best")
    with pytest.raises(ClaspError, match="k \\(probes to propose\\)"):
        propose_probes(estimator, robot, robot.home, [0, 0, 0.43], 0)
    with pytest.raises(ClaspError, match="camera_position"):
        propose_probes(estimator, robot, robot.home, [0, 0], 1)
    with pytest.raises(ClaspError, match="ProposalConfig.candidates"):
        ProposalConfig(candidates=0)


def test_the_safety_check_agrees_with_the_whole_grid(robot):
    """Proposer.safe voxelizes only the samples near the known-occupied voxels, on their bounding
    box: on joint lines from home to random configurations it gives the whole grid's answer."""
    occupied, known = box_belief()
    known[20:26, 14:18, 0:10] = True  # a second patch, so that the bounding box holds free voxels
    belief = BeliefGrid(1, grid_frame(), VOXEL, known, ~known, occupied)
    proposer = Proposer(robot, [belief], ProposalConfig(), np.random.default_rng(0))
    voxelizer = robot.voxelizer(VOXEL)
    rng = np.random.default_rng(3)
    answers = []
    for _ in range(40):
        end = rng.uniform(robot.model.lower, robot.model.upper)
        path = np.concatenate([robot.home[None], joint_line(robot.home, end, robot.step)])
        whole = voxelizer.occupancy(path, (R,) * 3, grid_frame(), union=True)
        answers.append(not (whole & known).any())
        assert proposer.safe(path) == proposer.safe_reference(path) == answers[-1]
    assert 0 < sum(answers) < len(answers)  # both answers occur
