"""Probing motions on a box on a table: hidden contact points, contact flags that agree with fcl at
every logged sample, at most one step of penetration, torques only on joints proximal to the
contact, and a log that the contact reader splits at the planned contacts."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.robot.collision import RobotCollider, mesh_collision_object
from clasp_perception.robot.contact import split_measurements
from clasp_perception.robot.model import RobotModel
from clasp_perception.simulation.motions import (
    ProbeMotion,
    ProbingConfig,
    motions_to_joint_samples,
    plan_probing_motions,
)
from clasp_perception.simulation.tabletop import box_mesh

TABLE_TOP = 0.25
CAMERA = np.array([0.0, 0.0, 0.75])
THRESHOLD = 2.0  # N·m
SEEDS = (0, 1, 2)


def table_mesh() -> o3d.geometry.TriangleMesh:
    """1.2 × 1.2 × 0.05 m, top at z = 0.25, centred at x = 0.75."""
    return o3d.geometry.TriangleMesh.create_box(1.2, 1.2, 0.05).translate([0.15, -0.6, TABLE_TOP - 0.05])


@pytest.fixture(scope="module")
def model():
    return RobotModel.load("iiwa14")


@pytest.fixture(scope="module")
def scene():
    box = box_mesh((0.10, 0.16, 0.12), (0.65, 0.05), TABLE_TOP, yaw=0.3)
    return [box], table_mesh()


@pytest.fixture(scope="module")
def plans(model, scene):
    objects, table = scene
    return {seed: plan_probing_motions(model, objects, table, CAMERA, ProbingConfig(seed=seed)) for seed in SEEDS}


def contact_motions(motions: list[ProbeMotion]) -> list[ProbeMotion]:
    return [m for m in motions if m.kind == "contact"]


@pytest.mark.parametrize("seed", SEEDS)
def test_a_free_sweep_then_contacts_with_points_the_camera_does_not_see(plans, scene, seed):
    motions = plans[seed]
    assert len(motions) == 3
    assert motions[0].kind == "free" and not motions[0].contact.any()
    assert len(contact_motions(motions)) >= 2
    rays = o3d.t.geometry.RaycastingScene()
    rays.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(scene[0][0]))
    for m in contact_motions(motions):
        assert m.contact_link is not None and m.contact_object == 0
        offset = m.contact_point - CAMERA
        dist = np.linalg.norm(offset)
        ray = np.concatenate([CAMERA, offset / dist]).astype(np.float32)[None]
        hit = float(rays.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0])
        assert hit < dist - 0.002, (m.contact_point, hit, dist)


@pytest.mark.parametrize("seed", SEEDS)
def test_contact_flags_agree_with_fcl_and_penetration_is_one_step(model, plans, scene, seed):
    """In collision exactly at the contact samples (the retraction retraces free samples), and the
    sample before a contact is free and at most one planning step away."""
    objects, table = scene
    collider = RobotCollider(model)
    env = [*(mesh_collision_object(o) for o in objects), mesh_collision_object(table)]
    config = ProbingConfig(seed=seed)
    previous_end = None
    for m in plans[seed]:
        if previous_end is not None:
            np.testing.assert_array_equal(m.q[0], previous_end)
        previous_end = m.q[-1]
        assert np.all(m.q >= model.lower - 1e-12) and np.all(m.q <= model.upper + 1e-12)
        changed = np.concatenate([[True], np.any(np.diff(m.q, axis=0) != 0, axis=1)])
        steps = np.abs(np.diff(m.q, axis=0)).max(axis=1)
        assert steps.max() <= config.max_joint_speed / config.rate_hz + 1e-12
        collides = np.zeros(len(m.q), dtype=bool)
        for k in np.flatnonzero(changed):  # rests and holds repeat the previous configuration
            collides[k] = collider.in_collision(m.q[k], env)
        collides = collides[np.maximum.accumulate(np.where(changed, np.arange(len(m.q)), 0))]
        np.testing.assert_array_equal(collides, m.contact)
        if m.kind == "contact":
            first = int(np.flatnonzero(m.contact)[0])
            assert not collider.in_collision(m.q[first - 1], env)
            assert np.abs(m.q[first] - m.q[first - 1]).max() <= config.planning_step
            assert m.contact_link in collider.colliding_links(m.q[first], env)
            # the arm rests rest_time at the end of every motion
            rest = round(config.rest_time * config.rate_hz)
            assert np.all(m.q[-rest:] == m.q[-1])


@pytest.mark.parametrize("seed", SEEDS)
def test_the_log_reader_finds_the_planned_contacts(model, plans, seed):
    motions = plans[seed]
    samples = motions_to_joint_samples(motions)
    assert np.all(np.diff([s.t for s in samples]) > 0)
    measurements = split_measurements(samples, model.joint_names, THRESHOLD)
    events = [m.contact for m in measurements if m.ended_in_contact]
    planned = contact_motions(motions)
    assert [e.t for e in events] == pytest.approx([m.contact_time for m in planned])
    for event, m in zip(events, planned):
        assert m.contact_link in model.links_from_joint(event.distal_joint)
    assert not any(m.ended_in_contact for m in measurements[:1])  # motion 0 ends free


@pytest.mark.parametrize("seed", SEEDS)
def test_only_joints_proximal_to_the_contact_feel_it(model, plans, seed):
    config = ProbingConfig(seed=seed)
    for m in contact_motions(plans[seed]):
        moves = np.array([m.contact_link in model.links_from_joint(j) for j in model.joint_names])
        tau = m.tau_ext[m.contact]
        assert np.all(np.abs(tau[:, ~moves]) < THRESHOLD)
        assert np.abs(tau).max() == pytest.approx(config.contact_torque, abs=5 * config.torque_noise)
        free = m.tau_ext[~m.contact]
        assert np.all(np.abs(free) < THRESHOLD) and np.std(free) == pytest.approx(config.torque_noise, rel=0.2)


def test_torques_are_the_contact_jacobian_transposed_times_a_force(model, plans):
    """tau = J_c^T f: J_c by autograd through forward kinematics of the contact point fixed on the
    contacting link, f along the object's normal (pushing the robot out of the box)."""
    for m in contact_motions(plans[0]):
        first = int(np.flatnonzero(m.contact)[0])
        q = torch.tensor(m.q[first], dtype=torch.float64)
        T = model.forward_kinematics(q)[m.contact_link][0].detach().numpy()
        p_link = np.linalg.solve(T, np.append(m.contact_point, 1.0))
        J = torch.autograd.functional.jacobian(
            lambda q: (model.forward_kinematics(q)[m.contact_link][0] @ torch.from_numpy(p_link))[:3], q
        ).numpy()  # (3, n)
        tau = m.tau_ext[m.contact].mean(axis=0)
        f, *_ = np.linalg.lstsq(J.T, tau, rcond=None)
        assert np.linalg.norm(J.T @ f - tau) < 0.1
        # the push points out of the object: moving the contact point along f leaves the box
        box = o3d.t.geometry.RaycastingScene()
        box.add_triangles(
            o3d.t.geometry.TriangleMesh.from_legacy(box_mesh((0.10, 0.16, 0.12), (0.65, 0.05), TABLE_TOP, yaw=0.3))
        )
        outside = (m.contact_point + 0.005 * f / np.linalg.norm(f)).astype(np.float32)[None]
        assert box.compute_occupancy(o3d.core.Tensor(outside)).numpy()[0] == 0


def test_same_seed_same_motions(model, scene, plans):
    objects, table = scene
    again = plan_probing_motions(model, objects, table, CAMERA, ProbingConfig(seed=0))
    assert len(again) == len(plans[0])
    for a, b in zip(again, plans[0]):
        for name in ("q", "t", "tau_ext", "contact"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert a.contact_link == b.contact_link


def test_an_object_without_a_reachable_hidden_surface_is_named(model):
    """A 2 cm slab: every hidden point is too close to the table to probe."""
    slab = box_mesh((0.2, 0.2, 0.02), (0.6, 0.0), TABLE_TOP)
    with pytest.raises(ClaspError, match="slab.*hidden"):
        plan_probing_motions(model, [slab], table_mesh(), CAMERA, ProbingConfig(), object_names=["slab"])


def test_an_object_out_of_reach_is_refused(model):
    far = box_mesh((0.1, 0.1, 0.1), (2.5, 0.0), TABLE_TOP)
    table = o3d.geometry.TriangleMesh.create_box(3.0, 1.2, 0.05).translate([0.15, -0.6, TABLE_TOP - 0.05])
    with pytest.raises(ClaspError, match="far box"):
        plan_probing_motions(model, [far], table, CAMERA, ProbingConfig(), object_names=["far box"])


def test_bad_config_and_mixed_motions_are_refused(model, scene, plans):
    objects, table = scene
    with pytest.raises(ClaspError, match="rest_time"):
        plan_probing_motions(model, objects, table, CAMERA, ProbingConfig(rest_time=0.1))
    with pytest.raises(ClaspError, match="time order"):
        motions_to_joint_samples(plans[0] + plans[1])


def test_handle_targets_put_the_first_contact_on_the_hidden_handle(model):
    """mug_handle (SceneSpec.probe_handles): the planner aims at surface points within
    HANDLE_TARGET_RADIUS of the handle first, so the first contact lands there, on a point the
    camera does not see; without target_handles the same scene's first contact is elsewhere on
    the mug for at least one seed (the planner's ordinary random hidden targets)."""
    from clasp_perception.simulation.motions import HANDLE_TARGET_RADIUS
    from clasp_perception.simulation.scenes import SCENES, build_scene
    from clasp_perception.simulation.simulator import ROBOT

    assert SCENES["mug_handle"].probe_handles and not SCENES["mug"].probe_handles
    arm = RobotModel.load(ROBOT)
    plain_gaps = []
    for seed in (0, 1):
        scene, T_head = build_scene("mug_handle", seed)
        mug = scene.objects[0]
        for aim in (True, False):
            config = ProbingConfig(n_motions=2, seed=seed, target_handles=aim)
            (first,) = contact_motions(
                plan_probing_motions(arm, [mug.mesh], scene.table, T_head[:3, 3], config, handles=[mug.handle_points])
            )
            gap = float(np.linalg.norm(mug.handle_points - first.contact_point, axis=1).min())
            if aim:
                assert gap <= HANDLE_TARGET_RADIUS + 0.005, (seed, gap)
            else:
                plain_gaps.append(gap)
    assert max(plain_gaps) > 0.02
    with pytest.raises(ClaspError, match="1 handle point sets for 2 objects"):
        plan_probing_motions(arm, [mug.mesh, mug.mesh], scene.table, T_head[:3, 3], handles=[None])
