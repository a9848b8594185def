"""The live estimator (clasp.live): the batch path's belief from the same stream, joint samples split
one by one as a reference splitter splits the whole list, the late-frame policy, new objects and
bounded front-end state."""

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.live import LiveConfig, LiveEstimator
from clasp_perception.clasp.run import RunSettings, run_log
from clasp_perception.io import open_log
from clasp_perception.perception.segmentation import MaskSegmenter
from clasp_perception.priors.interface import load_prior
from clasp_perception.priors.resample import orthographic_view
from clasp_perception.robot.contact import MeasurementSplitter, _event, contact_flags, split_measurements
from clasp_perception.robot.sweep import load_log_robot
from clasp_perception.types import CameraIntrinsics, JointSample

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "shallow_box_log"


@pytest.fixture(scope="module")
def prior():
    return load_prior("pssnet", "pssnet_aab").eval().requires_grad_(False)


@pytest.fixture(scope="module")
def log():
    reader = open_log(EXAMPLE)
    model, _ = load_log_robot(reader)
    idx = model.check_joint_names(reader.meta.robot.joints, "meta.json")
    samples = [JointSample(s.t, s.positions[idx], s.tau_ext[idx], s.contact) for s in reader.joints()]
    return reader, model, samples, next(reader.frames())


def _live(prior, log, method, particles, **config):
    reader, model, _, _ = log
    cfg = LiveConfig(method=method, particles=particles, **config)
    return LiveEstimator(prior, MaskSegmenter(), model, cfg, GroundTruth.from_log(reader))


# ---------------------------------------------------------------- the batch path's belief


def _batch_and_live(prior, log, method, tmp_path):
    reader, _, samples, frame = log
    run_log(EXAMPLE, RunSettings(checkpoint="pssnet_aab", method=method, particles=2), tmp_path / "run")
    with open(tmp_path / "run" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    batch = {}
    for r in rows:
        batch.setdefault(int(r["observation"]), []).append((int(r["accepted"]), float(r["chamfer_m"])))

    live = _live(prior, log, method, 2)
    observed = []

    def observe():
        chamfer = live.estimator.chamfer()
        observed.append([(int(a), round(float(c), 6)) for a, c in zip(live.estimator.accepted, chamfer)])

    live.add(frame)
    live.start()
    observe()
    for s in samples:
        if live.add(s) is not None:
            observe()
    if live.finish() is not None:
        observe()
    return batch, observed


def test_live_stream_gives_the_batch_belief(prior, log, tmp_path):
    batch, observed = _batch_and_live(prior, log, "rejection", tmp_path)
    assert len(observed) == len(batch) == 6
    assert observed == [batch[k] for k in range(len(batch))]


@pytest.mark.slow
def test_live_stream_gives_the_batch_belief_clasp(prior, log, tmp_path):
    batch, observed = _batch_and_live(prior, log, "clasp", tmp_path)
    assert observed == [batch[k] for k in range(len(batch))]


# ---------------------------------------------------------------- joint samples one by one


def _reference_split(samples, joint_names, threshold, rest_speed=1e-3, rest_duration=0.2):
    """The vectorised splitter split_measurements had before streaming: (free_t, contact t or None)."""
    t = np.array([s.t for s in samples])
    q = np.stack([s.positions for s in samples])
    tau = np.stack([s.tau_ext for s in samples]) if samples[0].tau_ext is not None else None
    flag = np.array([bool(s.contact) for s in samples]) if samples[0].contact is not None else None
    in_contact = contact_flags(tau, flag, threshold, "test")
    speed = np.max(np.abs(np.diff(q, axis=0)), axis=1) / np.maximum(np.diff(t), 1e-9)
    still = np.concatenate([[False], speed < rest_speed])
    last_moving = np.maximum.accumulate(np.where(~still, np.arange(len(t)), 0))
    at_rest = still & (t - t[last_moving] >= rest_duration)
    out, start, i = [], 0, 0
    while i < len(samples):
        if in_contact[i]:
            out.append((t[start:i], _event(t[i], q[i], None if tau is None else tau[i], joint_names, threshold)))
            while i < len(samples) and in_contact[i]:
                i += 1
            start = i
            continue
        if at_rest[i] and i > start and not at_rest[i - 1]:
            out.append((t[start : i + 1], None))
            start = i + 1
        i += 1
    if start < len(samples) and not np.all(at_rest[start:]):
        out.append((t[start:], None))
    return out


def _synthetic_samples(seed=0):
    """Moves, rests, contacts (by torque and by flag) and a trailing rest, at 100 Hz."""
    rng = np.random.default_rng(seed)
    t, q, samples = 0.0, np.zeros(3), []
    for phase in ["move", "rest", "move", "contact", "move", "rest", "move", "flag", "rest"] * 2:
        for _ in range(int(rng.integers(5, 60))):
            if phase != "rest":
                q = q + rng.normal(0, 0.01, 3)
            tau = np.array([0.0, 3.0 if phase == "contact" else 0.1, 0.0])
            samples.append(JointSample(t, q.copy(), tau, phase == "flag"))
            t += 0.01
    return samples


@pytest.mark.parametrize("which", ["log", "synthetic"])
def test_samples_one_by_one_split_as_the_reference(log, which):
    model, samples = log[1], log[2]
    names = model.joint_names if which == "log" else ["a", "b", "c"]
    if which == "synthetic":
        samples = _synthetic_samples()
    expected = _reference_split(samples, names, 2.0)
    splitter = MeasurementSplitter(names, 2.0)
    streamed = [m for m in map(splitter.add, samples) if m is not None]
    streamed += [m for m in [splitter.finish()] if m is not None]
    batch = split_measurements(samples, names, 2.0)
    assert len(streamed) == len(batch) == len(expected) > 2
    for s, b, (free_t, event) in zip(streamed, batch, expected):
        assert s.index == b.index
        np.testing.assert_array_equal(s.free_t, free_t)
        np.testing.assert_array_equal(b.free_t, free_t)
        np.testing.assert_array_equal(s.free_q, np.stack([x.positions for x in samples if x.t in set(free_t)]))
        assert (s.contact is None) == (event is None)
        if event is not None:
            assert (s.contact.t, s.contact.distal_joint) == (event.t, event.distal_joint)
            np.testing.assert_array_equal(s.contact.q, event.q)


def test_pending_samples_stay_bounded():
    """A free motion longer than max_pending is handed out in pieces that cover the same samples;
    an idle stretch at rest is dropped."""
    samples = [JointSample(0.01 * i, np.full(2, 0.001 * i), np.zeros(2)) for i in range(250)]
    samples += [JointSample(2.5 + 0.01 * i, np.full(2, 0.249), np.zeros(2)) for i in range(500)]
    splitter = MeasurementSplitter(["a", "b"], 2.0, max_pending=100)
    pieces = [m for m in map(splitter.add, samples) if m is not None]
    assert splitter.finish() is None
    assert all(len(m.free_t) <= 100 for m in pieces)
    moving = np.concatenate([m.free_t for m in pieces if np.ptp(m.free_q) > 0])
    np.testing.assert_array_equal(moving[:250], [s.t for s in samples[:250]])


# ---------------------------------------------------------------- frames after the start


def _deeper(frame, metres):
    """The frame with the object's depth pushed back: the camera now sees free space where it saw
    the object's front."""
    out = dataclasses.replace(frame, depth=frame.depth.copy(), index=frame.index + 1, t=frame.t + 0.1)
    inside = (frame.mask > 0) & (frame.depth > 0)
    out.depth[inside] += metres
    return out


def test_late_frame_constrains_kept_particles(prior, log):
    """Rejection keeps exactly the particles holding less than one voxel of occupancy mass in the
    camera free space the late frame added; the latents are kept."""
    frame = log[3]
    live = _live(prior, log, "rejection", 8, refresh_fraction=None)
    live.add(frame)
    live.start()
    scene = live.estimator.scene
    free_before = scene.objects[0].vision_free.clone()
    latents = live.estimator.belief.latents.clone()
    accepted = live.estimator.accepted.clone()
    report = live.add(_deeper(frame, 0.015))
    new_free = scene.objects[0].vision_free & ~free_before
    assert report is not None and new_free.sum() > 50
    mass = live.estimator.belief.occupancy[:, 0, new_free.reshape(-1)].sum(-1)
    assert torch.equal(live.estimator.belief.latents, latents)
    assert torch.equal(live.estimator.accepted, accepted & (mass < 1.0))
    assert (mass >= 1.0).any()  # the frame did rule some particle out


def test_late_frame_projects_clasp_particles_out(prior, log):
    frame = log[3]
    live = _live(prior, log, "clasp", 8, refresh_fraction=None)
    live.add(frame)
    live.start()
    free_before = live.estimator.scene.objects[0].vision_free.clone()
    shapes_before = live.estimator.shapes()[:, 0].clone()  # shapes() is a view of the belief
    live.add(_deeper(frame, 0.015))
    new_free = live.estimator.scene.objects[0].vision_free & ~free_before
    assert new_free.sum() > 50 and (shapes_before[:, new_free] > 0.5).any()  # voxels to project out
    shapes = live.estimator.shapes()[:, 0]
    accepted = live.estimator.accepted
    assert accepted.any()
    assert (shapes[accepted][:, new_free] > 0.5).sum() == 0


def test_refresh_reencodes_from_the_new_view(prior, log):
    frame = log[3]
    live = _live(prior, log, "rejection", 4, refresh_fraction=None)
    live.add(frame)
    live.start()
    latents = live.estimator.belief.latents.clone()
    live.add(_deeper(frame, 0.015))
    live.refresh()
    o = live.estimator.scene.objects[0]
    view_occ, view_free = orthographic_view(o.known_occupied)
    assert torch.equal(o.view_occupied, view_occ) and torch.equal(o.view_free, view_free)
    assert not torch.equal(live.estimator.belief.latents, latents)
    # a tight threshold re-encodes by itself
    live = _live(prior, log, "rejection", 4, refresh_fraction=1e-4)
    live.add(frame)
    live.start()
    latents = live.estimator.belief.latents.clone()
    live.add(_deeper(frame, 0.015))
    assert not torch.equal(live.estimator.belief.latents, latents)  # rejection keeps latents otherwise
    assert torch.equal(live.estimator.scene.objects[0].view_occupied, orthographic_view(o.known_occupied)[0])


def test_new_object_after_start_gets_its_own_particles(prior, log):
    frame = log[3]
    live = _live(prior, log, "rejection", 3)
    live.add(frame)
    live.start()
    later = dataclasses.replace(frame, mask=frame.mask.copy(), index=1, t=0.1)
    rows, cols = np.nonzero((frame.depth > 0) & (frame.mask == 0))
    patch = (rows > rows.max() - 30) & (cols < cols.min() + 60)  # a patch of table near the camera
    later.mask[rows[patch], cols[patch]] = 9
    live.add(later)
    est = live.estimator
    assert [o.object_id for o in est.scene.objects] == [1, 9]
    assert est.belief.latents.shape[:2] == (3, 2) and est.belief.occupancy.shape[:2] == (3, 2)
    assert est.method.distribution.mean.shape[0] == 2
    # the robot's measurements go on updating both
    swept_before = int(est.scene.objects[1].swept_free.sum())
    for s in log[2]:
        live.add(s)
    live.finish()
    assert int(est.scene.objects[1].swept_free.sum()) >= swept_before
    assert len(est.scene.objects[1].chs) == len(est.scene.objects[0].chs) == len(est.scene.contacts) > 0


# ---------------------------------------------------------------- bounded memory


def _small(frame, k, rng):
    """The frame at a quarter of its resolution, with depth noise (a new point cloud each time)."""
    d = frame.depth[::4, ::4].copy()
    d[d > 0] += rng.normal(0, 0.002, int((d > 0).sum())).astype(np.float32)
    cam = frame.intrinsics
    cam = CameraIntrinsics(cam.width // 4, cam.height // 4, cam.fx / 4, cam.fy / 4, cam.cx / 4, cam.cy / 4)
    return dataclasses.replace(frame, depth=d, mask=frame.mask[::4, ::4], intrinsics=cam, index=k, t=k / 30)


def _state(perception):
    """Per object: grid shapes, the number of point arrays held and of points."""
    return {
        oid: (v.occupied.shape, v.free.shape, len(v.points), len(v.points_world))
        for oid, v in perception.volumes.items()
    }


def test_front_end_state_does_not_grow(log):
    rng = np.random.default_rng(0)
    frame = log[3]
    cycle = [_small(frame, k, rng) for k in range(20)]
    live = LiveEstimator(None, MaskSegmenter(), log[1], LiveConfig())
    for frame in cycle:
        live.add(frame)
    after_one = _state(live.perception)
    assert set(after_one) == {1} and after_one[1][2] == 1
    most = after_one[1][3]
    for k in range(20, 2000):
        live.add(cycle[k % len(cycle)])
        state = _state(live.perception)
        assert state.keys() == after_one.keys() and state[1][:3] == after_one[1][:3]
        most = max(most, state[1][3])
    assert most <= 1.05 * after_one[1][3]  # noisy frames fill a few more cubes, then none
    assert live.splitter.samples == 0 and not live.started
    assert vars(live.perception).keys() == {"segmenter", "config", "volumes"}
