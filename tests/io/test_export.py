"""`clasp export`: run folders built by hand (known grids in known frames) exported to OctoMap,
npz and ply and read back with pyoctomap, numpy and open3d; old run folders; bad input; and one
export of a real `clasp run` (about 10 s)."""

import json
import math
from pathlib import Path

import numpy as np
import open3d as o3d
import pyoctomap
import pytest
from clitools import run_cli

from clasp_perception.io.atomic import write_npz

REPO = Path(__file__).resolve().parents[2]
VS = 0.05


def pose(degrees_about_z: float, translation) -> np.ndarray:
    """T_world_grid: a rotation about world z, then a translation (m)."""
    a = math.radians(degrees_about_z)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = translation
    return T


def centre(T: np.ndarray, voxel, voxel_size: float = VS) -> np.ndarray:
    """World centre of a grid voxel (i, j, k)."""
    return T[:3, :3] @ ((np.asarray(voxel) + 0.5) * voxel_size) + T[:3, 3]


def belief(mean, T, variance=None, known_free=None, accepted=3, new=True) -> dict:
    """The arrays `clasp run` writes for one object (``new=False``: as it wrote them before export)."""
    mean = np.asarray(mean, dtype=np.float32)
    arrays = {"mean_occupancy": mean, "voxel_size": np.float64(VS), "T_world_grid": T, "accepted": np.int64(accepted)}
    if new:
        arrays["occupancy_variance"] = np.zeros_like(mean) if variance is None else variance.astype(np.float32)
        arrays["known_free"] = np.zeros(mean.shape, bool) if known_free is None else known_free
    return arrays


def write_run(folder: Path, observations: list[dict[int, dict]], object_ids=None) -> Path:
    """A run folder: run.json and observation_<k>/obj_<id>.npz for each observation's objects."""
    ids = object_ids or sorted({i for obs in observations for i in obs})
    folder.mkdir(parents=True)
    summary = {
        "objects": [{"id": i} for i in ids],
        "observations": [{"observation": k} for k in range(len(observations))],
    }
    (folder / "run.json").write_text(json.dumps(summary))
    for k, objects in enumerate(observations):
        (folder / f"observation_{k}").mkdir()
        for i, arrays in objects.items():
            write_npz(folder / f"observation_{k}" / f"obj_{i}.npz", **arrays)
    return folder


def export(args, capfd):
    return run_cli(["export", *args], capfd)


def read_tree(path: Path):
    if path.suffix == ".ot":
        return pyoctomap.OcTree(0.1).read(str(path))
    tree = pyoctomap.OcTree(0.1)
    assert tree.readBinary(str(path))
    return tree


# one 4³ object, turned 90° about z: occupied, free, conflicting and unknown voxels
T_TURNED = pose(90, (0.1, -0.2, 0.3))
OCCUPIED = {(1, 2, 3): 0.9, (0, 0, 0): 0.6}
FREE = [(3, 3, 3), (2, 0, 1), (3, 0, 0)]  # (3, 0, 0) is also believed occupied: measured free wins
UNKNOWN = [(2, 2, 2), (0, 3, 1)]  # mean 0.2, not measured free


def turned_object() -> dict:
    mean = np.full((4, 4, 4), 0.2)
    for voxel, p in OCCUPIED.items():
        mean[voxel] = p
    mean[3, 0, 0] = 0.95
    free = np.zeros((4, 4, 4), bool)
    for voxel in FREE:
        free[voxel] = True
    return belief(mean, T_TURNED, known_free=free)


@pytest.mark.parametrize("suffix", [".bt", ".ot"])
def test_octomap_holds_occupied_free_and_unknown_cells_at_their_world_coordinates(tmp_path, capfd, suffix):
    run = write_run(tmp_path / "run", [{5: turned_object()}])
    out = tmp_path / f"map{suffix}"
    code, stdout, err = export([run, "--out", out], capfd)
    assert code == 0, err
    assert "2 occupied" in stdout and "3 free" in stdout
    tree = read_tree(out)
    assert tree.getResolution() == pytest.approx(VS)
    for voxel, p in OCCUPIED.items():
        node = tree.search(centre(T_TURNED, voxel))
        assert node is not None and tree.isNodeOccupied(node), voxel
        if suffix == ".ot":  # the probabilities survive as log-odds
            assert node.getLogOdds() == pytest.approx(math.log(p / (1 - p)), abs=1e-5)
    for voxel in FREE:
        node = tree.search(centre(T_TURNED, voxel))
        assert node is not None and not tree.isNodeOccupied(node), voxel
        assert node.getLogOdds() == pytest.approx(tree.getClampingThresMinLog())
    for voxel in UNKNOWN + [(-1, 0, 0), (0, 4, 0), (0, 0, -1)]:  # the last three: outside the grid
        assert tree.search(centre(T_TURNED, voxel)) is None, voxel


def test_occupied_above_makes_less_likely_cells_occupied_at_the_occupancy_threshold(tmp_path, capfd):
    run = write_run(tmp_path / "run", [{5: turned_object()}])
    out = tmp_path / "map.ot"
    code, _, err = export([run, "--out", out, "--occupied-above", 0.1], capfd)
    assert code == 0, err
    tree = read_tree(out)
    for voxel in UNKNOWN:
        node = tree.search(centre(T_TURNED, voxel))
        assert node is not None and tree.isNodeOccupied(node) and node.getLogOdds() == 0.0


def two_objects(rng) -> dict[int, dict]:
    """Two 4³ objects: 1 axis-aligned at the origin, 2 turned by 90° about z and a metre away."""
    objects = {}
    for i, T in ((1, pose(0, (0.0, 0.0, 0.0))), (2, pose(90, (1.0, 0.5, 0.05)))):
        mean = rng.uniform(0, 1, (4, 4, 4))
        objects[i] = belief(mean, T, variance=mean * (1 - mean) * rng.uniform(0, 1, mean.shape), known_free=mean < 0.3)
    return objects


def test_scene_npz_holds_both_objects_in_the_world_frame(tmp_path, capfd):
    objects = two_objects(np.random.default_rng(0))
    run = write_run(tmp_path / "run", [objects])
    out = tmp_path / "scene.npz"
    code, _, err = export([run, "--out", out], capfd)
    assert code == 0, err
    with np.load(out) as scene:
        T_scene, voxel_size = scene["T_world_grid"], float(scene["voxel_size"])
        assert voxel_size == VS and np.allclose(T_scene[:3, :3], np.eye(3))
        assert scene["object_ids"].tolist() == [1, 2] and int(scene["observation"]) == 0
        assert scene["covered"].sum() == 2 * 4**3
        for arrays in objects.values():
            for voxel in np.ndindex(4, 4, 4):
                cell = tuple(np.floor((centre(arrays["T_world_grid"], voxel) - T_scene[:3, 3]) / VS).astype(int))
                assert scene["covered"][cell]
                assert scene["mean_occupancy"][cell] == pytest.approx(arrays["mean_occupancy"][voxel], abs=1e-6)
                assert scene["occupancy_variance"][cell] == pytest.approx(arrays["occupancy_variance"][voxel], abs=1e-6)
                assert scene["known_free"][cell] == arrays["known_free"][voxel]


def test_overlapping_objects_fuse_as_independent_shapes(tmp_path, capfd):
    # every voxel: object 1's particles say 0.2 or 0.6, object 2's 0.5 or 1.0
    particles = {1: np.array([0.2, 0.6]), 2: np.array([0.5, 1.0])}
    free = {1: (0, 0, 0), 2: (1, 1, 1)}
    objects = {}
    for i, p in particles.items():
        known_free = np.zeros((2, 2, 2), bool)
        known_free[free[i]] = True
        objects[i] = belief(np.full((2, 2, 2), p.mean()), np.eye(4), np.full((2, 2, 2), p.var()), known_free)
    union = 1 - np.outer(1 - particles[1], 1 - particles[2])  # some object occupies the voxel, per particle pair
    run = write_run(tmp_path / "run", [objects])
    code, _, err = export([run, "--out", tmp_path / "scene.npz"], capfd)
    assert code == 0, err
    with np.load(tmp_path / "scene.npz") as scene:
        assert scene["mean_occupancy"].shape == (2, 2, 2)
        np.testing.assert_allclose(scene["mean_occupancy"], union.mean(), atol=1e-6)
        np.testing.assert_allclose(scene["occupancy_variance"], union.var(), atol=1e-6)
        assert np.argwhere(scene["known_free"]).tolist() == [[0, 0, 0], [1, 1, 1]]


def block_object(T) -> dict:
    mean = np.zeros((5, 5, 5))
    mean[1:3, 1:3, 1:3] = 1.0
    return belief(mean, T)


def grid_points(T, points):
    return (points - T[:3, 3]) @ T[:3, :3]


def test_ply_holds_the_mean_surfaces_in_the_world_frame(tmp_path, capfd):
    frames = {1: pose(0, (0.0, 0.0, 0.0)), 2: pose(30, (1.0, 0.0, 0.0))}
    run = write_run(tmp_path / "run", [{i: block_object(T) for i, T in frames.items()}])
    code, _, err = export([run, "--out", tmp_path / "scene.ply"], capfd)
    assert code == 0, err
    code, _, err = export([run, "--out", tmp_path / "two.ply", "--object", 2], capfd)
    assert code == 0, err
    scene = np.asarray(o3d.io.read_triangle_mesh(str(tmp_path / "scene.ply")).vertices)
    two = np.asarray(o3d.io.read_triangle_mesh(str(tmp_path / "two.ply")).vertices)
    assert len(scene) > len(two) > 0
    for i, T in frames.items():
        # the block of voxels 1..2 has its p = 0.5 surface on the voxel faces 1·VS and 3·VS
        near = grid_points(T, scene[np.abs(scene[:, 0] - T[0, 3]) < 0.5])
        np.testing.assert_allclose(near.min(axis=0), VS, atol=1e-6)
        np.testing.assert_allclose(near.max(axis=0), 3 * VS, atol=1e-6)
    assert np.all(two[:, 0] > 0.5)


def test_npz_of_one_object_round_trips_its_grid_at_the_chosen_observation(tmp_path, capfd):
    rng = np.random.default_rng(1)
    observations = [two_objects(rng), two_objects(rng)]
    run = write_run(tmp_path / "run", observations)
    for k, option in ((1, []), (0, ["--observation", 0])):
        out = tmp_path / f"obj2_{k}.npz"
        code, stdout, err = export([run, "--out", out, "--object", 2, *option], capfd)
        assert code == 0, err
        assert f"object 2 at observation {k}" in stdout
        expected = observations[k][2]
        with np.load(out) as exported:
            for key, value in expected.items():
                np.testing.assert_array_equal(exported[key], value, err_msg=key)
            assert exported["object_ids"].tolist() == [2] and int(exported["observation"]) == k


def test_a_run_folder_from_before_export_gives_the_mean_or_names_the_missing_array(tmp_path, capfd):
    run = write_run(tmp_path / "run", [{1: belief(np.full((4, 4, 4), 0.7), np.eye(4), new=False)}])
    code, stdout, err = export([run, "--out", tmp_path / "old.npz"], capfd)
    assert code == 0, err
    assert "no occupancy_variance or known_free" in stdout
    with np.load(tmp_path / "old.npz") as exported:
        assert "occupancy_variance" not in exported and "known_free" not in exported
        np.testing.assert_allclose(exported["mean_occupancy"], 0.7)
    code, stdout, err = export([run, "--out", tmp_path / "old.bt"], capfd)
    assert code == 2 and stdout == ""
    assert err.count("\n") == 1 and "observation_0: no known_free array" in err
    assert not (tmp_path / "old.bt").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["{tmp}/nothing", "--out", "{tmp}/a.npz"], "no such run folder"),
        (
            ["{run}", "--out", "{tmp}/a.npz", "--observation", 3],
            "--observation 3 is out of range: the run has observations 0 to 2",
        ),
        (["{run}", "--out", "{tmp}/a.npz", "--observation", 2], "observation_2: no object has a belief here"),
        (["{run}", "--out", "{tmp}/a.npz", "--object", 7], "--object 7: no such object in the run (objects: 1, 2)"),
        (
            ["{run}", "--out", "{tmp}/a.npz", "--object", 2, "--observation", 0],
            "observation_0: object 2 has no belief here",
        ),
        (["{run}", "--out", "{run}/observation_0/a.npz"], "--out lies inside the input"),
        (["{run}", "--out", "{run}/run.json", "--format", "npz"], "--out lies inside the input"),
        (["{run}", "--out", "{run}", "--format", "npz"], "--out is a folder"),
        (["{run}", "--out", "{tmp}/exists.npz"], "--out exists: pass --force"),
        (["{run}", "--out", "{tmp}/a.npz", "--format", "octomap"], "--format octomap writes .bt or .ot files"),
        (["{run}", "--out", "{tmp}/a.txt"], "--out must end in one of .npz, .bt, .ot, .ply"),
        (["{run}", "--out", "{tmp}/a.npz", "--format", "pcd"], "--format must be one of npz, octomap, ply"),
        (["{run}", "--out", "{tmp}/a.ot", "--occupied-above", 0], "--occupied-above must be above 0"),
    ],
)
def test_bad_input_is_one_line_error_exit_2(tmp_path, capfd, args, message):
    run = write_run(tmp_path / "run", [{1: turned_object()}, {1: turned_object(), 2: turned_object()}, {}], [1, 2])
    (tmp_path / "exists.npz").write_text("mine")
    code, stdout, err = export([str(a).format(tmp=tmp_path, run=run) for a in args], capfd)
    assert code == 2 and stdout == "", err
    assert err.startswith("error: ") and err.count("\n") == 1 and message in err, err
    assert (tmp_path / "exists.npz").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exists.npz", "run"]


def test_force_replaces_an_existing_file(tmp_path, capfd):
    run = write_run(tmp_path / "run", [{1: turned_object()}])
    (tmp_path / "map.bt").write_text("old")
    code, _, err = export([run, "--out", tmp_path / "map.bt", "--force", "-q"], capfd)
    assert code == 0, err
    assert read_tree(tmp_path / "map.bt").getResolution() == pytest.approx(VS)


def test_a_real_run_exports_its_belief_and_known_free_space(tmp_path, capfd):
    run = tmp_path / "run"
    code, _, err = run_cli(
        ["run", REPO / "examples" / "shallow_box_log", "--out", run, "--particles", 2, "--bf16", "-q"], capfd
    )
    assert code == 0, err
    with np.load(run / "observation_1" / "obj_1.npz") as two_accepted:
        m, v = two_accepted["mean_occupancy"], two_accepted["occupancy_variance"]
        assert int(two_accepted["accepted"]) == 2 and v.max() > 0
        assert np.all(v <= m * (1 - m) + 1e-6)  # Var[p] ≤ m(1 − m) for p in [0, 1]
    with np.load(run / "observation_5" / "obj_1.npz") as written:
        mean, free = written["mean_occupancy"], written["known_free"]
        T, vs = written["T_world_grid"], float(written["voxel_size"])
    assert free.shape == (64, 64, 64) and free.dtype == bool and free.any()
    code, _, err = export([run, "--out", tmp_path / "map.bt"], capfd)
    assert code == 0, err
    tree = read_tree(tmp_path / "map.bt")
    # a lattice cell takes the state of the grid voxel holding its centre (the grid is turned about z)
    rng = np.random.default_rng(0)
    states = {"free": 0, "occupied": 0}
    for voxel in np.argwhere(free | (mean >= 0.5))[rng.choice(int((free | (mean >= 0.5)).sum()), 400)]:
        cell_centre = (np.floor(centre(T, voxel, vs) / vs) + 0.5) * vs
        source = tuple(np.floor(grid_points(T, cell_centre) / vs).astype(int))
        if not all(0 <= i < 64 for i in source):
            continue
        node = tree.search(cell_centre)
        if free[source]:
            assert node is not None and not tree.isNodeOccupied(node)
            states["free"] += 1
        elif mean[source] >= 0.5:
            assert node is not None and tree.isNodeOccupied(node)
            states["occupied"] += 1
        else:
            assert node is None
    assert min(states.values()) > 0, states
