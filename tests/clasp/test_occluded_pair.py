"""The ambiguous multi-object scene (``occluded_pair``, paper 4.3): every contact touches the back
box where the front box hides it from the camera, so vision cannot say which box is there and the
contact's CHS reaches into both boxes' grids: both are candidates at every contact."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import torch

from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.methods import make_method
from clasp_perception.clasp.metrics import chamfer_distance, occupied_centres
from clasp_perception.clasp.scene import Scene, hidden_columns
from clasp_perception.io import LogReader, open_log
from clasp_perception.perception.pipeline import perceive_log
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot.sweep import load_log_robot
from clasp_perception.simulation.simulator import SimulationConfig, simulate

FRONT, BACK = 1, 2  # object ids (the scene's labels)


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    out = tmp_path_factory.mktemp("occluded_pair") / "log"
    return out, simulate("occluded_pair", out, SimulationConfig(seed=0))


def test_every_contact_touches_the_back_box_where_the_front_box_hides_it(log):
    out, summary = log
    reader = LogReader(out)
    camera = reader.T_world_camera[:3, 3]
    objects = {obj["id"]: obj for obj in reader.groundtruth()}
    rays = o3d.t.geometry.RaycastingScene()
    geometry = {}
    for object_id, obj in objects.items():
        mesh = o3d.io.read_triangle_mesh(str(obj["mesh"])).transform(obj["T_world_object"])
        geometry[rays.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))] = object_id
    contacts = [m for m in summary["motions"] if m["kind"] == "contact"]
    assert len(contacts) == 2
    for motion in contacts:
        assert motion["contact_object"] == BACK
        point = np.asarray(motion["contact_point"])
        ray = np.concatenate([camera, (point - camera) / np.linalg.norm(point - camera)]).astype(np.float32)
        hit = rays.cast_rays(o3d.core.Tensor(ray[None]))
        assert geometry[int(hit["geometry_ids"].numpy()[0])] == FRONT
        assert float(hit["t_hit"].numpy()[0]) < np.linalg.norm(point - camera) - 0.02  # well in front


def test_both_boxes_are_candidates_at_every_contact(log):
    out, _ = log
    reader = open_log(out)
    observations, _ = perceive_log(reader, None)
    assert sorted(o.object_id for o in observations) == [FRONT, BACK]
    model, measurements = load_log_robot(reader)
    scene = Scene(observations, load_prior("pssnet", "pssnet_aab"), model=model)
    records = [(m, r) for m in measurements if (r := scene.add_measurement(m)) is not None]
    assert len(records) == 2
    for m, record in records:
        assert sorted(scene.objects[j].object_id for j in record.candidates) == [FRONT, BACK]
        np.testing.assert_array_equal(record.q, m.contact.q)  # where the contact stopped the robot


def test_the_columns_hidden_from_the_back_box_are_those_the_front_box_blocks(log):
    """Against ray casting from the camera to the true front box: the columns hidden_columns marks
    on the back box's grid are those whose ray, at the back box's nearest seen depth, meets the
    front box first (up to the one-column margin and the rule's orthographic stand-in for rays)."""
    out, _ = log
    reader = open_log(out)
    camera = reader.T_world_camera[:3, 3]
    observations, _ = perceive_log(reader, None)
    prior = load_prior("pssnet", "pssnet_aab")
    scene = Scene(observations, prior)
    front, back = (next(o for o in scene.objects if o.object_id == i) for i in (FRONT, BACK))
    hidden = hidden_columns(back, [front]).numpy()
    R, size = prior.resolution, prior.voxel_size
    depth = int(np.argwhere(back.view_occupied.numpy())[:, 0].min())
    j, k = np.meshgrid(np.arange(R), np.arange(R), indexing="ij")
    local = np.stack([np.full(j.shape, depth + 0.5), j + 0.5, k + 0.5], axis=-1).reshape(-1, 3) * size
    targets = local @ back.T_world_grid[:3, :3].T + back.T_world_grid[:3, 3]
    obj = next(o for o in reader.groundtruth() if o["id"] == FRONT)
    mesh = o3d.io.read_triangle_mesh(str(obj["mesh"])).transform(obj["T_world_object"])
    rays = o3d.t.geometry.RaycastingScene()
    rays.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    length = np.linalg.norm(targets - camera, axis=1)
    direction = (targets - camera) / length[:, None]
    cast = np.concatenate([np.broadcast_to(camera, targets.shape), direction], axis=1).astype(np.float32)
    blocked = (rays.cast_rays(o3d.core.Tensor(cast))["t_hit"].numpy() < length).reshape(R, R)
    assert blocked.sum() > 100  # the front box hides a strip of the back box's grid
    # seed 0: 717 of the 780 blocked columns are hidden; 95 of the 812 hidden ones are not blocked
    assert (blocked & hidden).sum() >= 0.9 * blocked.sum()
    assert (hidden & ~blocked).sum() <= 0.2 * hidden.sum()


def back_box_chamfer(reader, observations, checkpoint: str, particles: int = 16) -> float:
    """Mean Chamfer distance (m) to the true back box of the vision-only particles of ``checkpoint``."""
    prior = load_prior("pssnet", checkpoint)
    scene = Scene(observations, prior, GroundTruth.from_log(reader))
    back = next(j for j, o in enumerate(scene.objects) if o.object_id == BACK)
    belief = make_method("clasp", prior).initialise(scene, particles, torch.Generator().manual_seed(0))
    o = scene.objects[back]
    truth = occupied_centres(o.groundtruth, o.voxel_size, o.T_world_grid)
    shapes = belief.occupancy[:, back].reshape(particles, *o.groundtruth.shape)
    return float(np.mean([chamfer_distance(occupied_centres(s, o.voxel_size, o.T_world_grid), truth) for s in shapes]))


def test_a_prior_trained_with_slits_completes_the_back_box_behind_the_front_one(log):
    """Against the true back box: pssnet_aab reads the columns the front box hides as free and
    completes the back box only as wide as it is seen; pssnet_aab_slit, trained on views with
    slits, reads them as unknown and comes nearer the truth (seed 0, 16 particles: 2.96 against
    2.30 cm)."""
    out, _ = log
    reader = open_log(out)
    observations, _ = perceive_log(reader, None)
    plain, slit = (back_box_chamfer(reader, observations, c) for c in ("pssnet_aab", "pssnet_aab_slit"))
    assert slit < 0.85 * plain, (plain, slit)
