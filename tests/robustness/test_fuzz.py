"""Property-based fuzzing of the readers: bytes mutated from a valid file (bits flipped, bytes
inserted, deleted or overwritten, the file truncated) are either read or refused with a
ClaspError; no other exception escapes, and nothing reaches stderr (libpng).

Budget: FUZZ_EXAMPLES per reader in the default suite, SLOW_FUZZ_EXAMPLES with ``-m slow``;
derandomized, so every run tries the same inputs.
"""

from __future__ import annotations

import dataclasses
import shutil
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from logfixtures import write_valid_log

from clasp_perception.errors import ClaspError
from clasp_perception.io import LogReader
from clasp_perception.io.objects import read_object
from clasp_perception.io.png import read_frame_images, read_png

FUZZ_EXAMPLES = 60
SLOW_FUZZ_EXAMPLES = 2000
BUDGETS = [
    pytest.param(FUZZ_EXAMPLES, id="default"),
    pytest.param(SLOW_FUZZ_EXAMPLES, id="slow", marks=pytest.mark.slow),
]


@st.composite
def mutated(draw, original: bytes) -> bytes:
    """``original`` after 1 to 4 random edits."""
    data = bytearray(original)
    for _ in range(draw(st.integers(1, 4))):
        edit = draw(st.sampled_from(["flip", "insert", "delete", "overwrite", "truncate"]))
        at = draw(st.integers(0, len(data)))
        if edit == "flip" and at < len(data):
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif edit == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif edit == "delete":
            del data[at : at + draw(st.integers(1, 16))]
        elif edit == "overwrite":
            chunk = draw(st.binary(min_size=1, max_size=8))
            data[at : at + len(chunk)] = chunk
        elif edit == "truncate":
            del data[at:]
    return bytes(data)


def fuzz(path: Path, budget: int, read, capfd=None, repair=lambda data: data) -> None:
    """Write mutations of the file at ``path`` (passed through ``repair``) over it and call
    ``read()`` on each: it may return or raise ClaspError, and (with ``capfd``) print nothing to
    stderr. ``path`` is restored."""
    original = path.read_bytes()

    @settings(
        max_examples=budget,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )
    @given(mutated(original))
    def check(data: bytes) -> None:
        path.write_bytes(repair(data))
        try:
            read()
        except ClaspError:
            pass
        if capfd is not None:
            assert capfd.readouterr().err == ""

    try:
        check()
    finally:
        path.write_bytes(original)


@pytest.fixture(scope="module")
def log_template(tmp_path_factory) -> Path:
    return write_valid_log(tmp_path_factory.mktemp("fuzz") / "log", with_groundtruth=True)


@pytest.fixture
def log(tmp_path, log_template) -> Path:
    return Path(shutil.copytree(log_template, tmp_path / "log", symlinks=True))


def read_log(log: Path) -> None:
    reader = LogReader(log)
    list(reader.frames())
    list(reader.joints())
    reader.groundtruth()


# --------------------------------------------------------------------------------------------
# PNG
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("budget", BUDGETS)
@pytest.mark.parametrize(
    "image",
    [
        pytest.param(np.arange(16 * 12, dtype=np.uint16).reshape(12, 16) * 300, id="depth16"),
        pytest.param(np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8), id="rgb8"),
    ],
)
def test_fuzz_read_png(tmp_path, capfd, image, budget):
    path = tmp_path / "image.png"
    path.write_bytes(cv2.imencode(".png", image)[1].tobytes())
    fuzz(path, budget, lambda: read_png(path, (16, 12)), capfd)
    fuzz(path, budget // 4, lambda: read_png(path), capfd)
    fuzz(path, budget, lambda: read_png(path, (16, 12)), capfd, repair=fix_png_crcs)


def fix_png_crcs(data: bytes) -> bytes:
    """``data`` with the CRC of every complete chunk recomputed, so that mutations reach the
    checks behind the CRCs (and libpng, were they to let anything through)."""
    out, pos = bytearray(data), 8
    while pos + 12 <= len(out):
        (length,) = struct.unpack(">I", out[pos : pos + 4])
        end = pos + 8 + length
        if end + 4 > len(out):
            break
        out[end : end + 4] = struct.pack(">I", zlib.crc32(out[pos + 4 : end]))
        pos = end + 4
    return bytes(out)


@pytest.mark.parametrize("budget", BUDGETS)
def test_fuzz_read_frame_images(log, capfd, budget):
    reader = LogReader(log)
    depth, rgb, mask = (log / name / "000000.png" for name in ("depth", "rgb", "masks"))
    fuzz(depth, budget, lambda: read_frame_images(reader.intrinsics, depth, rgb, mask), capfd)


# --------------------------------------------------------------------------------------------
# CSV and JSON of a log
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("budget", BUDGETS)
@pytest.mark.parametrize(
    "name", ["frames.csv", "joints.csv", "meta.json", "calibration.json", "groundtruth/objects.json"]
)
def test_fuzz_log_files(log, budget, name):
    if name == "calibration.json":
        (log / name).write_text(
            '{"format": "clasp-calibration", "version": 1, "mode": "eye_to_hand", '
            '"T_world_camera": [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.8], [0, 0, 0, 1]]}'
        )
    fuzz(log / name, budget, lambda: read_log(log))


# --------------------------------------------------------------------------------------------
# Object files and checkpoints
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("budget", BUDGETS)
@pytest.mark.parametrize("compressed", [False, True], ids=["stored", "deflated"])
def test_fuzz_read_object(tmp_path, budget, compressed):
    n = 8
    occupied = np.zeros((n, n, n), bool)
    occupied[2:5, 2:5, 0:3] = True
    arrays = dict(
        object_id=np.int64(1),
        known_occupied=occupied,
        known_free=~occupied,
        voxel_size=np.float64(0.01),
        T_world_grid=np.eye(4),
        points_world=np.zeros((4, 3), np.float32),
    )
    path = tmp_path / "obj_1.npz"
    (np.savez_compressed if compressed else np.savez)(path, **arrays)
    fuzz(path, budget, lambda: read_object(path))


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A PSSNet checkpoint on a 16³ grid with thin channels (fast to load)."""
    from clasp_perception.plugins.pssnet import PSSNet, PSSNetConfig
    from clasp_perception.plugins.voxel_vae import save_checkpoint

    config = dataclasses.replace(PSSNetConfig.cpu(), resolution=16, voxel_size=0.028, channels=(4, 4, 8, 16))
    return save_checkpoint(PSSNet(config), tmp_path_factory.mktemp("ckpt") / "tiny")


@pytest.mark.parametrize("budget", BUDGETS)
@pytest.mark.parametrize("suffix", [".safetensors", ".json"])
def test_fuzz_checkpoint(tmp_path, tiny_checkpoint, budget, suffix):
    from clasp_perception.plugins.pssnet import PSSNet

    checkpoint = tmp_path / "tiny.safetensors"
    shutil.copyfile(tiny_checkpoint, checkpoint)
    shutil.copyfile(tiny_checkpoint.with_suffix(".json"), checkpoint.with_suffix(".json"))
    fuzz(checkpoint.with_suffix(suffix), budget, lambda: PSSNet.load(checkpoint))
