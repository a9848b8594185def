"""Robot voxelization R(q) against analytic volumes, rigid motion, and fcl along a swept motion."""

from __future__ import annotations

from pathlib import Path

import fcl
import numpy as np
import pytest
import torch

from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.voxelize import RobotVoxelizer, RobotVoxelSettings

DATA = Path(__file__).parent / "data" / "primitives" / "primitives.urdf"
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

    from clasp_perception.robot.voxelize import shape_signed_distance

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


def test_free_space_voxels_have_their_centres_inside_the_robot(model):
    """With the free-space erosion every R(q) voxel centre lies inside a link (fcl signed distance
    < 0): a link grazing an object frees none of the voxels the object's surface passes through.
    The default erosion keeps voxels whose centres lie just outside."""
    settings = RobotVoxelSettings(voxel_size=VOXEL)
    q = random_q(model, 4, seed=5)
    shapes_by_q = [posed_fcl_shapes(model, qi, shrink=0.0) for qi in q]
    request = fcl.DistanceRequest(enable_signed_distance=True)
    point = fcl.CollisionObject(fcl.Sphere(1e-6), fcl.Transform())

    def deepest_outside(voxelizer) -> float:
        worst = -np.inf
        occupancy = voxelizer.occupancy(q, SHAPE, T_WORLD_GRID)
        for occ, shapes in zip(occupancy, shapes_by_q):
            centres = (torch.nonzero(occ).numpy() + 0.5) * VOXEL + T_WORLD_GRID[:3, 3]
            for c in centres[:: max(1, len(centres) // 400)]:
                point.setTranslation(c)
                d = min(fcl.distance(point, s, request, fcl.DistanceResult()) for s in shapes)
                worst = max(worst, d)
        return worst

    assert deepest_outside(RobotVoxelizer(model, settings.free())) < 0
    assert deepest_outside(RobotVoxelizer(model, settings)) > 0
