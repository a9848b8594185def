"""Robot voxelization R(q) against analytic volumes, rigid motion, and fcl along a swept motion."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import fcl
import numpy as np
import pytest
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.robot.model import RobotModel, rpy_to_matrix
from clasp_perception.robot.voxelize import (
    AGREEMENT_BAND,
    RobotVoxelizer,
    RobotVoxelSettings,
    shape_signed_distance,
)

DATA = Path(__file__).parent / "data" / "primitives" / "primitives.urdf"
THREE_LINK = Path(__file__).parent / "data" / "three_link" / "urdf" / "three_link.urdf"
VOXEL = 0.01
SHAPE = (100, 100, 80)  # covers everything the links can reach
T_WORLD_GRID = np.eye(4)
T_WORLD_GRID[:3, 3] = [-0.5, -0.5, -0.3]
VOLUMES = {"box_link": 0.10 * 0.08 * 0.06, "cylinder_link": np.pi * 0.04**2 * 0.15}


@pytest.fixture(scope="module")
def model():
    return RobotModel.load(DATA)


@pytest.fixture(scope="module")
def voxelizer(model):
    return RobotVoxelizer(model, RobotVoxelSettings(voxel_size=VOXEL))


def random_q(model, n, seed=0):
    return np.random.default_rng(seed).uniform(model.lower, model.upper, size=(n, model.n_joints))


@pytest.mark.parametrize("link", ["box_link", "cylinder_link"])
def test_link_volume_within_ten_percent_of_analytic(model, voxelizer, link):
    occ = voxelizer.occupancy(random_q(model, 20), SHAPE, T_WORLD_GRID, links=[link])
    volumes = occ.view(20, -1).sum(dim=1).double() * VOXEL**3
    assert torch.all((volumes / VOLUMES[link] - 1).abs() < 0.10), (volumes / VOLUMES[link]).tolist()


def test_voxel_count_stable_under_rigid_motion(model, voxelizer):
    counts = voxelizer.occupancy(random_q(model, 50, seed=1), SHAPE, T_WORLD_GRID).view(50, -1).sum(dim=1).double()
    assert torch.all((counts / counts.mean() - 1).abs() < 0.05), (counts.min().item(), counts.max().item())


def test_union_equals_or_of_per_configuration_grids(model, voxelizer):
    q = random_q(model, 7, seed=2)
    each = voxelizer.occupancy(q, SHAPE, T_WORLD_GRID)
    assert torch.equal(voxelizer.occupancy(q, SHAPE, T_WORLD_GRID, union=True), each.any(dim=0))


def test_voxels_lie_inside_the_posed_geometry(model, voxelizer):
    """Every R(q) voxel centre is inside a link's geometry grown by one voxel (fcl distance)."""
    q = random_q(model, 1, seed=3)[0]
    occ = voxelizer.occupancy(q[None], SHAPE, T_WORLD_GRID)[0]
    centres = (torch.nonzero(occ).numpy() + 0.5) * VOXEL + T_WORLD_GRID[:3, 3]
    shapes = posed_fcl_shapes(model, q, shrink=0.0)
    point = fcl.CollisionObject(fcl.Sphere(1e-6), fcl.Transform())
    for c in centres[:: max(1, len(centres) // 300)]:
        point.setTranslation(c)
        d = min(fcl.distance(point, s, fcl.DistanceRequest(), fcl.DistanceResult()) for s in shapes)
        assert d <= VOXEL


def posed_fcl_shapes(model, q, shrink: float) -> list[fcl.CollisionObject]:
    """fcl primitives of every collision shape at q, each shrunk by ``shrink`` metres on every face."""
    fk = model.forward_kinematics(np.asarray(q, dtype=np.float64)[None])
    objects = []
    for link, shapes in model.collision.items():
        for shape in shapes:
            if shape.kind == "box":
                geometry = fcl.Box(*(np.asarray(shape.size) - 2 * shrink))
            else:
                geometry = fcl.Cylinder(shape.radius - shrink, shape.length - 2 * shrink)
            T = fk[link][0].numpy() @ shape.T_link_shape
            objects.append(fcl.CollisionObject(geometry, fcl.Transform(T[:3, :3], T[:3, 3])))
    return objects


def test_swept_motion_has_no_holes(model, voxelizer):
    """Every voxel whose centre the fcl geometry (shrunk by half a voxel, the discretisation
    tolerance) contains at some configuration of a finely sampled motion is in the swept set."""
    waypoints = np.array([[0.0, 0.0], [1.2, -0.8], [2.0, 0.9]])  # within the joint limits
    swept = voxelizer.swept(waypoints, SHAPE, T_WORLD_GRID)
    # candidates: voxels not swept but near the swept set (only there could a hole hide)
    near = torch.nn.functional.max_pool3d(swept[None, None].float(), 5, stride=1, padding=2)[0, 0] > 0
    candidates = torch.nonzero(near & ~swept).numpy()
    inner = torch.nonzero(swept).numpy()
    centres = (np.concatenate([candidates, inner]) + 0.5) * VOXEL + T_WORLD_GRID[:3, 3]
    manager = fcl.DynamicAABBTreeCollisionManager()
    spheres = [fcl.Sphere(1e-5) for _ in centres]
    manager.registerObjects([fcl.CollisionObject(s, fcl.Transform(c)) for s, c in zip(spheres, centres)])
    manager.setup()
    ids = {id(s): i for i, s in enumerate(spheres)}
    fine = np.concatenate([np.linspace(a, b, 250, endpoint=False) for a, b in zip(waypoints[:-1], waypoints[1:])])
    touched = np.zeros(len(centres), dtype=bool)
    for q in np.concatenate([fine, waypoints[-1:]]):
        for shape in posed_fcl_shapes(model, q, shrink=VOXEL / 2):
            data = fcl.CollisionData(request=fcl.CollisionRequest(num_max_contacts=100000))
            manager.collide(shape, data, fcl.defaultCollisionCallback)
            for contact in data.result.contacts:
                for geometry in (contact.o1, contact.o2):
                    if id(geometry) in ids:
                        touched[ids[id(geometry)]] = True
    assert touched[len(candidates) :].sum() > 500  # the reference does see the swept volume
    holes = touched[: len(candidates)].sum()
    assert holes == 0, f"{holes} voxels inside the moving geometry are missing from the swept set"


def test_analytic_signed_distance_matches_the_tessellated_shapes():
    """Box / cylinder / sphere formulas against Open3D's signed distance of each shape's mesh
    (within the 0.5 mm tessellation tolerance)."""
    import open3d as o3d

    rng = np.random.default_rng(0)
    kinds = set()
    for shapes in RobotModel.load("iiwa14").collision.values():
        for shape in shapes:
            mesh = shape.to_mesh()
            points = np.asarray(mesh.get_center()) + rng.normal(0, 0.08, (1000, 3))
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            reference = scene.compute_signed_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
            assert np.abs(shape_signed_distance(shape, points) - reference).max() < 6e-4, shape.kind
            kinds.add(shape.kind)
    assert {"box", "cylinder"} <= kinds


@pytest.mark.parametrize("reference", [False, True], ids=["columns", "samples"])
def test_an_eroded_robot_keeps_only_voxels_with_centres_inside(model, reference):
    """Eroded by 0.9 voxel, every R(q) voxel centre lies inside a link (fcl signed distance < 0).
    The sample kernel's default erosion keeps voxels whose centres lie just outside; the column
    kernel's keeps the centres inside the geometry itself (at most a float32 rounding outside)."""
    settings = RobotVoxelSettings(voxel_size=VOXEL)
    q = random_q(model, 4, seed=5)
    shapes_by_q = [posed_fcl_shapes(model, qi, shrink=0.0) for qi in q]
    request = fcl.DistanceRequest(enable_signed_distance=True)
    point = fcl.CollisionObject(fcl.Sphere(1e-6), fcl.Transform())

    def deepest_outside(voxelizer) -> float:
        worst = -np.inf
        occupancy = voxelizer.occupancy(q, SHAPE, T_WORLD_GRID, reference=reference)
        for occ, shapes in zip(occupancy, shapes_by_q):
            centres = (torch.nonzero(occ).numpy() + 0.5) * VOXEL + T_WORLD_GRID[:3, 3]
            for c in centres[:: max(1, len(centres) // 400)]:
                point.setTranslation(c)
                d = min(fcl.distance(point, s, request, fcl.DistanceResult()) for s in shapes)
                worst = max(worst, d)
        return worst

    assert deepest_outside(RobotVoxelizer(model, replace(settings, erosion=0.9))) < 0
    if reference:
        assert deepest_outside(RobotVoxelizer(model, settings)) > 0
    else:
        assert deepest_outside(RobotVoxelizer(model, settings)) < 1e-3 * VOXEL


def robot_signed_distance(model, q: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M,) signed distance (m) of world points (M, 3) to the union of the robot's collision
    shapes at configuration q (n,): the least over its shapes."""
    fk = model.forward_kinematics(np.asarray(q, dtype=np.float64)[None])
    distance = np.full(len(points), np.inf)
    for link, shapes in model.collision.items():
        T = fk[link][0].numpy()
        local = (points - T[:3, 3]) @ T[:3, :3]
        for shape in shapes:
            distance = np.minimum(distance, shape_signed_distance(shape, local))
    return distance


@pytest.mark.parametrize("erosion", [0.3, 0.9])
@pytest.mark.parametrize("turned", [False, True], ids=["axis_aligned", "turned_grid"])
def test_column_kernel_agrees_with_the_sample_kernel(model, erosion, turned):
    """The column kernel's R(q) equals the sample kernel's except in voxels whose centre c has
    |s(c) + erosion x voxel| < AGREEMENT_BAND (sqrt(3)/2) voxel, s the signed distance to the
    geometry: the sample kernel holds every voxel deeper than that inside the eroded geometry and
    none farther outside. Those voxels are few (under 12% of the sample kernel's; measured 7.6%
    on these small links, 1.5% on iiwa14), and per configuration the voxel counts agree within 5%
    (measured 0.96-1.01)."""
    T_world_grid = T_WORLD_GRID.copy()
    if turned:  # a grid turned about a skew axis, its centre where the axis-aligned one's is
        R = rpy_to_matrix(0.3, -0.5, 0.8)
        centre = T_world_grid[:3, 3] + np.asarray(SHAPE) * VOXEL / 2
        T_world_grid[:3, :3] = R
        T_world_grid[:3, 3] = centre - R @ (np.asarray(SHAPE) * VOXEL / 2)
    voxelizer = RobotVoxelizer(model, RobotVoxelSettings(voxel_size=VOXEL, erosion=erosion))
    q = random_q(model, 6, seed=7)
    columns = voxelizer.occupancy(q, SHAPE, T_world_grid)
    samples = voxelizer.occupancy(q, SHAPE, T_world_grid, reference=True)
    counts = columns.view(len(q), -1).sum(1).double() / samples.view(len(q), -1).sum(1).double()
    assert torch.all((counts - 1).abs() < 0.05), counts.tolist()
    differ = columns ^ samples
    assert differ.sum() < 0.12 * samples.sum(), (differ.sum().item(), samples.sum().item())
    for qi, d in zip(q, differ):
        index = torch.nonzero(d).numpy()
        centres = ((index + 0.5) * VOXEL) @ T_world_grid[:3, :3].T + T_world_grid[:3, 3]
        band = np.abs(robot_signed_distance(model, qi, centres) / VOXEL + erosion)
        assert band.max() < AGREEMENT_BAND + 1e-3, band.max()


def test_mesh_links_take_the_sample_kernel():
    """A robot with mesh links: occupancy (default) of those links is the sample kernel's R(q)."""
    model = RobotModel.load(THREE_LINK)
    voxelizer = RobotVoxelizer(model, RobotVoxelSettings(voxel_size=VOXEL))
    links = sorted(voxelizer.mesh_links)
    assert len(links) == 2
    q = random_q(model, 3, seed=8)
    occupancy = voxelizer.occupancy(q, SHAPE, T_WORLD_GRID, links=links)
    assert occupancy.any()
    assert torch.equal(occupancy, voxelizer.occupancy(q, SHAPE, T_WORLD_GRID, links=links, reference=True))


@pytest.mark.parametrize(
    "field, value", [("voxel_size", 0.0), ("sample_spacing", -1.0), ("erosion", float("nan")), ("chunk_columns", 0)]
)
def test_settings_are_validated(field, value):
    with pytest.raises(ClaspError, match=field):
        RobotVoxelSettings(**{field: value})


def test_travel_bounds_every_link_point_from_the_start(model, voxelizer):
    """Against sampled points of every link, moved by FK: each lies no farther from where it was at
    q[0] than travel() says, and the bound is not loose by more than a factor of two."""
    q = np.linspace(random_q(model, 1, seed=5)[0], random_q(model, 1, seed=6)[0], 40)
    bound = voxelizer.travel(q)
    assert bound[0] == 0.0 and np.all(np.diff(bound) >= 0)
    fk = model.forward_kinematics(torch.as_tensor(q, dtype=torch.float64))
    moved = np.zeros(len(q))
    for link, samples in voxelizer.samples.items():
        T = fk[link].numpy()
        world = samples.numpy() @ T[:, :3, :3].transpose(0, 2, 1) + T[:, None, :3, 3]  # (K, P, 3)
        moved = np.maximum(moved, np.linalg.norm(world - world[:1], axis=-1).max(axis=1))
    assert np.all(moved <= bound + 1e-12)
    assert moved[-1] > 0.5 * bound[-1]


@pytest.mark.parametrize("robot", ["primitives", "mesh"])
def test_may_meet_is_false_only_where_no_voxel_of_the_box_is_held(model, voxelizer, robot):
    """Against occupancy on the whole grid: wherever R(q) holds a voxel of a box, may_meet says it
    may; and it says so for at most twice as many (configuration, box) pairs as R(q) holds."""
    if robot == "mesh":
        model = RobotModel.load(THREE_LINK)
        voxelizer = RobotVoxelizer(model, RobotVoxelSettings(voxel_size=VOXEL))
    q = random_q(model, 60, seed=9)
    each = voxelizer.occupancy(q, SHAPE, T_WORLD_GRID)
    rng = np.random.default_rng(10)
    held_voxels = torch.nonzero(each.any(dim=0)).numpy()
    ruled_out = held = 0
    for _ in range(12):  # boxes of 3-9 voxels a side, each beside a voxel some configuration holds
        lo = np.maximum(held_voxels[rng.integers(len(held_voxels))] - rng.integers(0, 6, size=3), 0)
        hi = lo + rng.integers(3, 10, size=3)
        inside = each[:, lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]].flatten(1).any(dim=1).numpy()
        near = voxelizer.may_meet(q, T_WORLD_GRID, lo, hi)
        assert not (inside & ~near).any(), np.flatnonzero(inside & ~near)
        ruled_out, held = ruled_out + int((~near).sum()), held + int(inside.sum())
    assert held > 0 and 12 * len(q) - ruled_out <= 2 * held  # not loose by more than a factor of two
