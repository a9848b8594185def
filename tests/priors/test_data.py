"""Training data for shape priors: ground-truth voxels, the 2.5D view along +x, the dataset."""

import itertools
import time

import numpy as np
import open3d as o3d
import pytest
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.priors.data import (
    DataConfig,
    MeshVoxelizer,
    ShapeDataset,
    box_block,
    box_corners,
    make_batch,
    noise_field,
    observe,
    place,
)
from clasp_perception.simulation import shapes

R = 32


def _box_grid(size=(5, 7, 9), offset=(10, 4, 0), resolution=R):
    return place(box_block(size), resolution, offset)


def test_view_of_a_box_without_noise_is_its_front_face():
    target = _box_grid()
    occupied, free = observe(target)
    i = np.arange(R)[:, None, None]
    covered = np.zeros((R, R), bool)
    covered[4:11, 0:9] = True
    assert np.array_equal(occupied, (i == 10) & covered)
    assert np.array_equal(free, ((i < 10) & covered) | ~covered)
    assert not (occupied | free)[11:][:, covered].any()  # nothing behind the face is known
    assert not (occupied & free).any()


def test_noise_moves_the_surface_but_free_stays_in_front_of_it():
    res, front = 64, 20
    target = _box_grid((20, 30, 30), (front, 17, 0), res)
    occupied, free = observe(target, np.random.default_rng(3), noise_sigma=2.0)
    n = noise_field(np.random.default_rng(3), res, 2.0)  # the same field observe drew
    covered = target.any(axis=0)
    first = occupied.argmax(axis=0)
    assert np.array_equal(occupied.sum(axis=0), covered.astype(int))  # one surface voxel a column
    assert not np.all(first[covered] == front)  # the surface moved
    assert np.abs(first[covered] - front).max() <= 8
    assert np.abs(first[covered] - (front + n[covered])).max() <= 0.5
    i = np.arange(res)[:, None, None]
    surface = front + n + 0.5  # the first voxel's centre, moved by the noise
    assert not (free & (i + 0.5 > surface[None]) & covered[None]).any()
    assert free[:, ~covered].all()  # columns that see nothing are free throughout


def test_slit_blanks_a_band_of_columns():
    target = _box_grid((5, 20, 20), (10, 6, 0))
    blanked = 0
    for seed in range(10):
        occupied, free = observe(target, np.random.default_rng(seed), slit=True)
        unknown = ~(occupied | free).any(axis=0)  # (j, k) columns with nothing known
        rows, cols = unknown.all(axis=1), unknown.all(axis=0)
        assert rows.sum() >= R // 16 or cols.sum() >= R // 16
        blanked += unknown.sum()
    assert blanked > 0


@pytest.mark.parametrize("seed", range(4))
def test_analytic_and_raycast_voxels_of_a_box_agree(seed):
    box = shapes.aab_box(np.random.default_rng(seed), 0.007)
    voxelizer = MeshVoxelizer(box.mesh)
    analytic = box_block(box.params["voxels"])
    assert np.array_equal(voxelizer.block(0.007), analytic)
    # on a whole grid, the box's bottom-face centre at a lattice corner (5, 16, 0) + half its footprint
    sx, sy, _ = box.params["voxels"]
    origin = -0.007 * np.array([5 + sx / 2, 16 + sy / 2, 0.0])
    assert np.array_equal(voxelizer.occupancy(origin, (64,) * 3, 0.007), place(analytic, 64, (5, 16, 0)))
    yaw = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90 degrees about z swaps x and y
    assert np.array_equal(voxelizer.block(0.007, yaw), box_block((sy, sx, box.params["voxels"][2])))


def test_mug_voxels_are_solid_walls_around_an_empty_cavity_with_the_handle():
    mug = shapes.mug(np.random.default_rng(0), wall=0.003)  # a wall under half a voxel thick
    p, v = mug.params, 0.007
    voxelizer = MeshVoxelizer(mug.mesh)
    block = voxelizer.block(v)
    lo = np.asarray(mug.mesh.vertices).min(axis=0)

    def at(points):
        idx = np.floor((np.atleast_2d(points) - lo) / v).astype(int)
        return block[tuple(idx.T)]

    angles = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    for z in np.linspace(2 * p["wall"] + v, p["height"] - v, 5):
        r = p["radius"] - p["wall"] / 2
        assert at(np.stack([r * np.cos(angles), r * np.sin(angles), np.full_like(angles, z)], 1)).all()
    assert not at([0.0, 0.0, p["height"] / 2]).any()  # the cavity
    r = p["radius"] / 3
    assert not at(np.stack([r * np.cos(angles), r * np.sin(angles), np.full_like(angles, p["height"] / 2)], 1)).any()
    assert at([0.0, p["radius"] + p["handle_radius"], p["handle_z"]]).all()  # the handle's far side on +y
    assert block.shape[1] * v > 2 * p["radius"] + p["handle_radius"]


def test_samples_are_deterministic_and_splits_differ():
    for dataset in ("aab", "mugs"):
        cfg = DataConfig(dataset, resolution=R, shapes=4, seed=7)
        train, val = ShapeDataset(cfg, "train"), ShapeDataset(cfg, "val")
        a, b = train[3], ShapeDataset(cfg, "train")[3]
        assert set(a) == {"known_occupied", "known_free", "target", "box_corners"}
        for key in a:
            assert a[key].dtype == torch.float32
            assert torch.equal(a[key], b[key])
        assert a["target"].shape == (R, R, R) and a["box_corners"].shape == (8, 3)
        assert not torch.equal(a["target"], val[3]["target"])
        assert not torch.equal(a["target"], train[4]["target"])


def test_dataset_targets_match_their_views_and_corners():
    cfg = DataConfig("mugs", resolution=R, shapes=3, noise_sigma=0.0)
    batch = make_batch(cfg, range(6))
    assert batch["target"].shape == (6, R, R, R) and batch["box_corners"].shape == (6, 8, 3)
    views = zip(batch["target"], batch["known_occupied"], batch["known_free"], batch["box_corners"])
    for target, occupied, free, corners in views:
        t = target.numpy().astype(bool)
        o, f = observe(t)
        assert np.array_equal(o, occupied.numpy().astype(bool)) and np.array_equal(f, free.numpy().astype(bool))
        assert not (free.bool() & target.bool()).any()
        idx = np.argwhere(t)
        lo, hi = idx.min(axis=0), idx.max(axis=0) + 1
        expected = [[(lo, hi)[a][0], (lo, hi)[b][1], (lo, hi)[c][2]] for a, b, c in itertools.product((0, 1), repeat=3)]
        assert np.array_equal(corners.numpy(), np.array(expected, np.float32))
        assert lo[2] == 0  # resting on the grid floor
    assert not box_corners(np.zeros((4, 4, 4), bool)).any()  # an empty grid has all-zero corners


def test_translations_stay_in_the_grid_and_never_cut_the_object():
    cfg = DataConfig("aab", resolution=64, box_voxels=(41, 41), translation=30, noise_sigma=0.0)
    data = ShapeDataset(cfg, length=40)
    starts = []
    for n in range(40):
        s = data[n]
        assert s["target"].sum() == 41**3
        corners = s["box_corners"]
        assert corners.min() >= 0 and corners.max() <= 64
        assert torch.equal(corners[7] - corners[0], torch.tensor([41.0, 41.0, 41.0]))
        starts.append(corners[0, :2].tolist())
    assert len({tuple(x) for x in starts}) > 10  # the shifts vary
    small = ShapeDataset(DataConfig("aab", resolution=64, box_voxels=(10, 10), noise_sigma=0.0), length=200)
    xy = np.array([small[n]["box_corners"][0, :2].numpy() for n in range(200)])
    assert xy[:, 1].min() == 27 - 10 and xy[:, 1].max() == 27 + 10  # centred in y, shifted by up to ±10


def test_meshes_dataset_reads_a_folder_and_refuses_bad_ones(tmp_path):
    with pytest.raises(ClaspError, match="aab, mugs, pitchers, meshes"):
        DataConfig("spheres")
    with pytest.raises(ClaspError, match="mesh_folder"):
        DataConfig("meshes")
    (tmp_path / "junk.obj").write_text("not a mesh\n")
    with pytest.raises(ClaspError, match=str(tmp_path)):
        ShapeDataset(DataConfig("meshes", mesh_folder=tmp_path))
    with pytest.raises(ClaspError, match="not found"):
        ShapeDataset(DataConfig("meshes", mesh_folder=tmp_path / "missing"))
    sub = tmp_path / "ycb" / "box"
    sub.mkdir(parents=True)
    mesh = shapes.box((0.07, 0.14, 0.21)).mesh
    o3d.io.write_triangle_mesh(str(sub / "box.ply"), mesh)
    cfg = DataConfig("meshes", mesh_folder=tmp_path, resolution=R, yaw_step=90, tilt_step=90, noise_sigma=0.0)
    data = ShapeDataset(cfg)
    extents = [data[n]["box_corners"][7] - data[n]["box_corners"][0] for n in range(12)]
    sizes = {tuple(sorted(e.tolist())) for e in extents}
    assert sizes == {(5.0, 10.0, 15.0)}  # 0.07 / 0.14 / 0.21 m at 14 mm, in every rotation


def test_aab_generation_rate():
    data = ShapeDataset(DataConfig("aab", resolution=64))
    data[0]
    n = 100
    start = time.perf_counter()
    for i in range(n):
        data[i]
    rate = n / (time.perf_counter() - start)
    print(f"\n64³ AAB samples: {rate:.0f}/s on one core")
    assert rate >= 50
