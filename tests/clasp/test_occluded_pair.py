"""The ambiguous multi-object scene (``occluded_pair``, paper 4.3): every contact touches the back
box where the front box hides it from the camera, so vision cannot say which box is there and the
contact's CHS reaches into both boxes' grids: both are candidates at every contact."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from clasp_perception.clasp.scene import Scene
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
    records = [r for m in measurements if (r := scene.add_measurement(m)) is not None]
    assert len(records) == 2
    for record in records:
        assert sorted(scene.objects[j].object_id for j in record.candidates) == [FRONT, BACK]
