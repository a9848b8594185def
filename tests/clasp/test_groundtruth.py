"""Ground-truth voxels on posed grids, object matching and true contact voxels
(clasp_perception.clasp.groundtruth)."""

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch
import torch.nn.functional as F
from logfixtures import write_valid_log

from clasp_perception.clasp.groundtruth import GroundTruth, contacted_voxels, match_objects
from clasp_perception.errors import ClaspError
from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import perceive_frames
from clasp_perception.perception.segmentation import MaskSegmenter, default_segmenter_name
from clasp_perception.priors.data import SURFACE_BAND
from clasp_perception.types import invert_transform, make_transform, transform_points

EXAMPLE_LOG = Path(__file__).resolve().parents[2] / "examples" / "multi_object_log"
BOX = np.array([0.12, 0.08, 0.06])  # m
VOXEL = 0.005
SHAPE = (48, 48, 48)


def rotation(axis, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def dilate(voxels: torch.Tensor) -> torch.Tensor:
    return F.max_pool3d(voxels[None, None].float(), kernel_size=3, stride=1, padding=1)[0, 0] > 0


T_WORLD_OBJECT = make_transform(rotation([1.0, 2.0, 3.0], 0.7), [0.5, -0.2, 0.3])
BOX_CENTRE_WORLD = transform_points(T_WORLD_OBJECT, np.array([0.0, 0.0, BOX[2] / 2]))
R_WORLD_GRID = rotation([0.0, 0.0, 1.0], 0.3) @ rotation([1.0, 0.0, 0.0], 0.2)
# The grid's centre on the box's centre.
T_WORLD_GRID = make_transform(R_WORLD_GRID, BOX_CENTRE_WORLD - R_WORLD_GRID @ (np.array(SHAPE) * VOXEL / 2))


@pytest.fixture(params=["sized", "scaled"])
def box_groundtruth(request, tmp_path) -> GroundTruth:
    """A BOX-sized box, bottom face centred on its frame's origin, at T_WORLD_OBJECT: a mesh of that
    size, or a unit box with "scale" BOX."""
    size = BOX if request.param == "sized" else np.ones(3)
    mesh = o3d.geometry.TriangleMesh.create_box(*size).translate([-size[0] / 2, -size[1] / 2, 0.0])
    path = tmp_path / "box.ply"
    o3d.io.write_triangle_mesh(str(path), mesh)
    entry = {"id": 7, "name": "box", "class": "box", "mesh": path, "T_world_object": T_WORLD_OBJECT}
    if request.param == "scaled":
        entry["scale"] = BOX
    return GroundTruth([entry])


def test_box_voxels_on_a_rotated_grid(box_groundtruth):
    voxels = box_groundtruth.voxels(7, SHAPE, VOXEL, T_WORLD_GRID)
    assert voxels.dtype == torch.bool and tuple(voxels.shape) == SHAPE
    # Occupied = centre in the box grown by r = SURFACE_BAND voxels: its volume by Steiner's formula.
    r = SURFACE_BAND * VOXEL
    a, b, c = BOX
    grown = a * b * c + 2 * (a * b + b * c + c * a) * r + math.pi * r**2 * (a + b + c) + 4 / 3 * math.pi * r**3
    assert int(voxels.sum()) == pytest.approx(grown / VOXEL**3, rel=0.03)

    T_object_grid = invert_transform(T_WORLD_OBJECT) @ T_WORLD_GRID
    centres = transform_points(T_object_grid, (np.indices(SHAPE).reshape(3, -1).T + 0.5) * VOXEL)
    lo, hi = np.array([-a / 2, -b / 2, 0.0]), np.array([a / 2, b / 2, c])
    occupied = voxels.numpy().reshape(-1)
    assert np.all((centres[occupied] > lo - r) & (centres[occupied] < hi + r))
    inside = np.all((centres > lo + 1e-4) & (centres < hi - 1e-4), axis=1)
    assert np.all(occupied[inside])


def test_box_outside_the_grid_gives_no_voxels(box_groundtruth):
    T_far = T_WORLD_GRID.copy()
    T_far[:3, 3] += [1.0, 0.0, 0.0]
    voxels = box_groundtruth.voxels(7, (16, 20, 24), VOXEL, T_far)
    assert tuple(voxels.shape) == (16, 20, 24) and not voxels.any()


def test_unknown_id_is_refused(box_groundtruth):
    with pytest.raises(ClaspError, match=r"no ground-truth object with id 3 \(ids: \[7\]\)"):
        box_groundtruth.voxels(3, SHAPE, VOXEL, T_WORLD_GRID)


@pytest.fixture(scope="module")
def example():
    """The bundled simulated log: its ground truth and its observations (mask segmenter)."""
    log = open_log(EXAMPLE_LOG)
    assert default_segmenter_name(log) == "masks"
    return GroundTruth.from_log(log), perceive_frames(log.frames(), MaskSegmenter())


def test_example_log_observations_lie_on_their_ground_truth(example):
    groundtruth, observations = example
    mapping = match_objects(observations, groundtruth)
    assert mapping == {1: 1, 2: 2}
    for obs in observations:
        gt = groundtruth.voxels(mapping[obs.object_id], obs.known_occupied.shape, obs.voxel_size, obs.T_world_grid)
        assert gt.any()
        seen = obs.known_occupied.values
        near = (seen & dilate(gt)).sum() / seen.sum()
        assert near >= 0.8, f"object {obs.object_id}: {float(near):.2f} of known-occupied voxels near the truth"


def test_match_objects_by_distance_when_ids_differ(example):
    groundtruth, observations = example
    relabelled = [dataclasses.replace(obs, object_id=obs.object_id + 100) for obs in reversed(observations)]
    assert match_objects(relabelled, groundtruth) == {101: 1, 102: 2}
    swapped = [dataclasses.replace(obs, object_id=3 - obs.object_id + 10) for obs in observations]
    assert match_objects(swapped, groundtruth) == {12: 1, 11: 2}
    drill_only = GroundTruth([entry for entry in open_log(EXAMPLE_LOG).groundtruth() if entry["id"] == 2])
    assert match_objects(relabelled, drill_only) == {101: 2, 102: 2}  # ground truth ran out: the nearest


def test_from_log_without_ground_truth_is_none(tmp_path):
    assert GroundTruth.from_log(None) is None
    assert GroundTruth.from_log(open_log(write_valid_log(tmp_path / "log"))) is None


def test_unreadable_mesh_is_refused_naming_it(tmp_path):
    log = tmp_path / "log"
    shutil.copytree(EXAMPLE_LOG, log)
    (log / "groundtruth" / "box_1.ply").write_bytes(b"not a mesh\n")
    with pytest.raises(ClaspError, match=r"box_1\.ply: cannot read a triangle mesh"):
        GroundTruth.from_log(open_log(log))


def test_contacted_voxels():
    gt = torch.zeros(5, 5, 5, dtype=torch.bool)
    gt[1:3, 1:3, 1:3] = True

    def chs_at(*indices):
        chs = torch.zeros_like(gt)
        for index in indices:
            chs[index] = True
        return chs

    overlapping = chs_at((2, 2, 2), (3, 2, 2))
    assert torch.equal(contacted_voxels(gt, overlapping), chs_at((2, 2, 2)))
    beside = chs_at((3, 1, 1))  # touches the face i = 2 of the block
    assert torch.equal(contacted_voxels(gt, beside), chs_at((2, 1, 1), (2, 1, 2), (2, 2, 1), (2, 2, 2)))
    assert torch.equal(contacted_voxels(gt, chs_at((3, 3, 3))), chs_at((2, 2, 2)))  # across a corner
    assert not contacted_voxels(gt, chs_at((4, 4, 4))).any()  # two voxels away
    assert not contacted_voxels(gt, torch.zeros_like(gt)).any()
    assert not contacted_voxels(torch.zeros_like(gt), beside).any()
