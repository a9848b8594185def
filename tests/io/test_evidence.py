"""Evidence from other stacks (io.evidence, docs/evidence_format.md): ray carving against its
reference and an analytic wall, point-set CHS, bad files, and the bundled simulated log exported
as point sets agreeing with our own front end and robot sweep."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from clitools import run_cli

from clasp_perception.clasp.run import RunSettings, run_log
from clasp_perception.clasp.scene import Scene
from clasp_perception.errors import ClaspError
from clasp_perception.io import open_log
from clasp_perception.io.evidence import (
    Evidence,
    EvidenceGrid,
    PointMeasurement,
    PointView,
    read_evidence,
    write_evidence,
)
from clasp_perception.perception.pipeline import perceive_log
from clasp_perception.perception.segmentation import MaskSegmenter
from clasp_perception.perception.voxelize import GridConfig, known_free_from_rays, known_free_from_rays_reference
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot.chs import CollisionHypotheses
from clasp_perception.robot.sweep import load_log_robot
from clasp_perception.robot.voxelize import RobotVoxelSettings
from clasp_perception.types import ObjectObservation, VoxelGrid, make_transform

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "shallow_box_log"


# --------------------------------------------------------------------------------------------
# Ray carving
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("radius", [None, 0.004])
@pytest.mark.parametrize("per_point", [False, True])
def test_batched_ray_carving_agrees_with_the_one_ray_at_a_time_reference(radius, per_point):
    rng = np.random.default_rng(3)
    T = make_transform(np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), [0.1, -0.05, 0.02])
    points = rng.uniform(-0.15, 0.25, (400, 3))
    origins = rng.uniform(-0.4, 0.5, (400, 3)) if per_point else np.array([-0.3, 0.02, 0.05])
    # rays along the grid axes, some from lattice planes exactly, and rays shorter than the margin
    start = origins[:40] if per_point else np.broadcast_to(origins, (40, 3))
    points[:40] = start + np.eye(3)[np.arange(40) % 3] * 0.3
    points[40:50] = (origins[40:50] if per_point else origins) + 0.005
    args = (points, origins, T, 16, 0.01, 0.01, radius)
    batched, reference = known_free_from_rays(*args), known_free_from_rays_reference(*args)
    assert batched.any() and torch.equal(batched, reference)


def test_a_wall_seen_along_x_frees_the_voxels_in_front_of_it_within_its_shadow_only():
    # grid: identity frame, 20³ voxels of 1 cm; the camera far out on the grid's x axis line through
    # its middle, a wall of points at x = d filling y, z in [0.05, 0.15]
    n, voxel, d, margin = 20, 0.01, 0.155, 0.02
    y, z = np.meshgrid(np.linspace(0.05, 0.15, 101), np.linspace(0.05, 0.15, 101))
    wall = np.stack([np.full(y.size, d), y.ravel(), z.ravel()], axis=1)
    camera = np.array([-20.0, 0.1, 0.1])  # 20 m away: rays are within 0.3° of +x
    for radius in (None, 0.25 * voxel):
        free = known_free_from_rays(wall, camera, np.eye(4), n, voxel, margin, radius).numpy()
        centre = (np.arange(n) + 0.5) * voxel
        x, yc, zc = np.meshgrid(centre, centre, centre, indexing="ij")
        shadow_core = (yc > 0.05 + voxel) & (yc < 0.15 - voxel) & (zc > 0.05 + voxel) & (zc < 0.15 - voxel)
        outside_shadow = (yc < 0.05 - voxel) | (yc > 0.15 + voxel) | (zc < 0.05 - voxel) | (zc > 0.15 + voxel)
        # the segments end at d - margin = 0.135 m: voxels ending before that are free, voxels whose
        # centre lies past it by more than the radius (or that start past it) are not
        assert free[shadow_core & (x + 0.5 * voxel <= d - margin)].all()
        assert not free[x - 0.5 * voxel >= d - margin].any()
        assert not free[outside_shadow].any()


# --------------------------------------------------------------------------------------------
# Point-set measurements on a scene
# --------------------------------------------------------------------------------------------


class _FlatPrior:
    """What Scene reads of a prior, without a network: a 16³ grid of 1 cm, no placement shift."""

    name, resolution, voxel_size = "flat", 16, 0.01


def _scene_of_one_box(monkeypatch) -> Scene:
    import clasp_perception.clasp.scene as scene_module

    monkeypatch.setattr(scene_module, "placed_view", lambda prior, occ, free: (_NoPlacement(), occ, free))
    occupied = torch.zeros((16,) * 3, dtype=torch.bool)
    occupied[8:12, 6:10, 0:4] = True
    free = torch.zeros((16,) * 3, dtype=torch.bool)
    free[:6] = True
    T = make_transform(np.eye(3), [0.3, -0.08, 0.0])
    points = VoxelGrid(occupied, 0.01, T).centers_world(torch.nonzero(occupied).numpy()).astype(np.float32)
    observation = ObjectObservation(1, VoxelGrid(occupied, 0.01, T), VoxelGrid(free, 0.01, T), points)
    return Scene([observation], _FlatPrior())


class _NoPlacement:
    def apply(self, grid):
        return grid

    def frame(self, T_world_grid, voxel_size):
        return T_world_grid


def test_a_point_set_chs_lands_in_the_voxels_holding_the_points_less_swept_and_vision_free(monkeypatch):
    scene = _scene_of_one_box(monkeypatch)
    grid = VoxelGrid(torch.zeros((16,) * 3, dtype=torch.bool), 0.01, scene.objects[0].T_world_grid)
    # swept: a slab of voxels x = 12..13, given as points anywhere inside them (not only centres)
    swept_idx = np.argwhere(np.ones((2, 16, 16))) + [12, 0, 0]
    swept = grid.centers_world(swept_idx) + 0.004
    assert scene.add_point_evidence(swept, None, 0, 1.0) is None
    expected_swept = torch.zeros((16,) * 3, dtype=torch.bool)
    expected_swept[12:14] = True
    assert torch.equal(scene.objects[0].swept_free, expected_swept)
    # contact: points in voxels x = 4..13 of row (y, z) = (7, 2), swept and vision free parts included
    chs_idx = np.array([[i, 7, 2] for i in range(4, 14)])
    record = scene.add_point_evidence(np.empty((0, 3)), grid.centers_world(chs_idx) - 0.004, 1, 2.0)
    expected = torch.zeros((16,) * 3, dtype=torch.bool)
    expected[6:12, 7, 2] = True  # x = 4, 5 vision free, 12, 13 swept
    assert torch.equal(scene.objects[0].chs[0], expected)
    assert record.candidates == [0] and record.t == 2.0 and scene.contacts == [record]
    # a contact nowhere near the object: an empty CHS and a note, as the robot sweeper warns
    scene.add_point_evidence(np.empty((0, 3)), np.array([[5.0, 5.0, 5.0]]), 2, 3.0)
    assert not scene.objects[0].chs[1].any()
    assert scene.notes == [
        "contact of measurement 2, object 0 at t=3.000 s: empty collision hypothesis set on this grid"
    ]


# --------------------------------------------------------------------------------------------
# Bad files
# --------------------------------------------------------------------------------------------


def _small_evidence(tmp_path) -> Path:
    rng = np.random.default_rng(0)
    points = rng.uniform([0.5, -0.05, 0.0], [0.6, 0.05, 0.1], (500, 3)).astype(np.float32)
    view = PointView(points, np.ones(500, dtype=np.int64), np.array([0.0, 0.0, 0.5]))
    measurement = PointMeasurement(0, 1.5, points[:5] - [0.2, 0, 0], points[:3])
    folder = tmp_path / "evidence"
    write_evidence(folder, Evidence({1: 0.0}, [view], [measurement], EvidenceGrid(GridConfig(32, 0.01))))
    return folder


def test_written_evidence_reads_back_the_same(tmp_path):
    folder = _small_evidence(tmp_path)
    evidence = read_evidence(folder)
    assert evidence.objects == {1: 0.0} and evidence.grid.grid.resolution == 32 and evidence.groundtruth is None
    assert evidence.views[0].points_world.shape == (500, 3) and evidence.views[0].origins.tolist() == [0, 0, 0.5]
    m = evidence.measurements[0]
    assert (m.index, m.t, m.swept_points.shape, m.chs_points.shape) == (0, 1.5, (5, 3), (3, 3))
    (observation,) = evidence.observations()
    assert observation.known_occupied.values.any() and observation.known_free.values.any()
    assert not (observation.known_occupied.values & observation.known_free.values).any()


def _rewrite_npz(path: Path, **changes):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays.update(changes)
    for key in [k for k, v in arrays.items() if v is None]:
        del arrays[key]
    np.savez(path, **arrays)


@pytest.mark.parametrize(
    "break_it, where, message",
    [
        (lambda f: (f / "views" / "view_0.npz").unlink(), "views/view_0.npz", "file not found"),
        (lambda f: _rewrite_npz(f / "views" / "view_0.npz", points_world=np.zeros((500, 2))), "view_0.npz", "shape"),
        (
            lambda f: _rewrite_npz(f / "views" / "view_0.npz", points_world=np.full((500, 3), np.nan)),
            "view_0.npz",
            "not finite",
        ),
        (lambda f: _rewrite_npz(f / "views" / "view_0.npz", labels=np.full(500, 7)), "view_0.npz", "labels [7]"),
        (lambda f: _rewrite_npz(f / "views" / "view_0.npz", camera_origin=None), "view_0.npz", "camera_origin"),
        (
            lambda f: _rewrite_npz(f / "measurements" / "m_000.npz", chs_points=np.zeros((3, 4))),
            "m_000.npz",
            "'chs_points' must have shape",
        ),
        (lambda f: _rewrite_npz(f / "measurements" / "m_000.npz", t=None), "m_000.npz", "no array 't'"),
        (lambda f: _edit_json(f, version=2), "evidence.json", "version 2 is not supported"),
        (lambda f: _edit_json(f, views=["../elsewhere.npz"]), "evidence.json", "leaves the folder"),
        (lambda f: _edit_json(f, grid={"voxel_size": -1}), "evidence.json", "voxel_size must be"),
        (lambda f: (f / "evidence.json").unlink(), "evidence.json", "not found"),
    ],
)
def test_bad_evidence_is_refused_naming_the_file(tmp_path, break_it, where, message):
    folder = _small_evidence(tmp_path)
    break_it(folder)
    with pytest.raises(ClaspError) as caught:
        read_evidence(folder)
    text = str(caught.value)
    assert "\n" not in text and message in text and where in str(caught.value.path), text


def _edit_json(folder: Path, **changes):
    path = folder / "evidence.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


def test_clasp_run_refuses_bad_evidence_on_one_line_with_exit_2(tmp_path, capfd):
    folder = _small_evidence(tmp_path)
    _edit_json(folder, version=99)
    code, _, err = run_cli(["run", folder, "--out", tmp_path / "out", "-q"], capfd)
    assert code == 2 and "evidence.json" in err and "version 99" in err and len(err.strip().splitlines()) == 1


# --------------------------------------------------------------------------------------------
# The bundled log, exported as point sets, against our own front end and robot sweep
# --------------------------------------------------------------------------------------------

SETTINGS = dict(prior="pssnet", checkpoint="pssnet_aab", method="rejection", particles=2, bf16=True)


def _export(log: Path, out: Path) -> tuple[list, Scene]:
    """Write the log's evidence as point sets: its frame's whole depth cloud labelled by the mask,
    and per measurement the centres of the voxels our robot sweep adds on the prior's grid and
    of the voxels the robot touches at contact (before free space is removed). Returns our front
    end's observations and the scene our own path built."""
    reader = open_log(log)
    observations, _ = perceive_log(reader)
    (frame,) = list(reader.frames())
    points, pixels = frame.points_world()
    labels = MaskSegmenter().segment(frame).labels[pixels[:, 0], pixels[:, 1]]
    view = PointView(points, labels.astype(np.int64), frame.camera_position)
    prior = load_prior(SETTINGS["prior"], SETTINGS["checkpoint"])
    model, measurements = load_log_robot(reader)
    scene = Scene(observations, prior, None, model)
    touch = CollisionHypotheses(model, RobotVoxelSettings(voxel_size=prior.voxel_size))
    exported = []
    for m in measurements:
        before = [o.swept_free.clone() for o in scene.objects]
        scene.add_measurement(m)
        grids = [VoxelGrid(o.swept_free & ~b, o.voxel_size, o.T_world_grid) for o, b in zip(scene.objects, before)]
        swept = np.concatenate([g.centers_world(g.occupied_indices()) for g in grids])
        chs, t = None, float(m.free_t[-1])
        if m.contact is not None:
            t, links = m.contact.t, touch.candidate_links(m.contact)
            touched = []
            for o in scene.objects:
                voxels = touch.touched_voxels(m.contact.q, o.swept_free.shape, o.T_world_grid, links)
                touched.append(VoxelGrid(voxels, o.voxel_size, o.T_world_grid).centers_world(torch.nonzero(voxels)))
            chs = np.concatenate(touched).astype(np.float32)
        exported.append(PointMeasurement(m.index, t, swept.astype(np.float32), chs))
    evidence = Evidence({o.object_id: None for o in observations}, [view], exported)
    write_evidence(out, evidence, log / "groundtruth")
    return observations, scene


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("exported") / "evidence"
    observations, scene = _export(EXAMPLE, out)
    return out, observations, scene


def _iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_exported_point_sets_give_the_grids_of_our_own_path(exported):
    folder, ours, our_scene = exported
    evidence = read_evidence(folder)
    theirs = evidence.observations()
    assert [o.object_id for o in theirs] == [o.object_id for o in ours] == [1]
    (a,), (b,) = ours, theirs
    np.testing.assert_allclose(b.T_world_grid, a.T_world_grid, atol=1e-9)
    assert torch.equal(b.known_occupied.values, a.known_occupied.values)
    # ray carving (voxel centres within a quarter voxel of a ray) against the projective carving of
    # the depth image (voxel centres in front of the 3x3-eroded depth): 0.962 on this log
    assert _iou(b.known_free.values, a.known_free.values) >= 0.95
    # the same measurements through Scene.add_point_evidence, on our observations: equal swept
    # space and CHS (the CHS less the swept and the vision free space, as add_measurement)
    prior = load_prior(SETTINGS["prior"], SETTINGS["checkpoint"])
    scene = Scene(ours, prior)
    for m in evidence.measurements:
        scene.add_point_evidence(m.swept_points, m.chs_points, m.index, m.t)
    assert len(scene.contacts) == len(our_scene.contacts) == 2
    assert [c.candidates for c in scene.contacts] == [c.candidates for c in our_scene.contacts]
    for o, ref in zip(scene.objects, our_scene.objects):
        assert torch.equal(o.swept_free, ref.swept_free)
        assert len(o.chs) == 2 and all(torch.equal(c, r) and c.any() for c, r in zip(o.chs, ref.chs))


@pytest.mark.slow  # about 10 s
def test_clasp_run_on_exported_evidence_gives_the_metrics_of_clasp_run_on_the_log(exported, tmp_path, capfd):
    folder = exported[0]
    ours = run_log(EXAMPLE, RunSettings(**SETTINGS), tmp_path / "log_run").summary
    options = [f"--{k.replace('_', '-')}" if v is True else (f"--{k}", v) for k, v in SETTINGS.items()]
    args = [a for o in options for a in (o if isinstance(o, tuple) else (o,))]
    code, _, err = run_cli(["run", folder, "--out", tmp_path / "evidence_run", *args, "-q"], capfd)
    assert code == 0, err
    theirs = json.loads((tmp_path / "evidence_run" / "run.json").read_text())
    assert theirs["input"] == "evidence" and theirs["segmenter"] is None
    assert [o["accepted"] for o in theirs["observations"]] == [o["accepted"] for o in ours["observations"]]
    rows = {}
    for name in ("log_run", "evidence_run"):
        with open(tmp_path / name / "metrics.csv") as f:
            rows[name] = [
                (r["observation"], r["particle"], r["accepted"], float(r["chamfer_m"])) for r in csv.DictReader(f)
            ]
    assert [r[:3] for r in rows["log_run"]] == [r[:3] for r in rows["evidence_run"]]
    # the same particles (the prior reads the equal known-occupied grids): Chamfer within 1 mm
    np.testing.assert_allclose([r[3] for r in rows["evidence_run"]], [r[3] for r in rows["log_run"]], atol=1e-3)
    assert {p.name for p in (tmp_path / "evidence_run").rglob("*.npz")} == {
        p.name for p in (tmp_path / "log_run").rglob("*.npz")
    }
