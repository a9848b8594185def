"""Malformed-input corpus: every reader, driven through the CLI, refuses each broken input with one
``error:`` line naming the culprit (exit 2), no traceback, no library noise on stderr, its inputs
untouched and nothing written (tests/robustness/harness.py)."""

from __future__ import annotations

import functools
import json
import shutil
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import safetensors.torch
from clitools import run_cli
from harness import assert_refused
from logfixtures import BAD_LOG_CASES, write_valid_log

from clasp_perception.io.png import PNG_SIGNATURE

WEIGHTS = Path(__file__).resolve().parents[2] / "plugins" / "weights"
IIWA_JOINTS = [f"iiwa_joint_{i}" for i in range(1, 8)]

# --------------------------------------------------------------------------------------------
# Building broken inputs
# --------------------------------------------------------------------------------------------


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def crafted_png(width: int, height: int, raw: bytes, bit_depth: int = 16, colour: int = 0) -> bytes:
    """A PNG with valid CRCs whose IHDR claims width x height and whose IDAT inflates to ``raw``."""
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    return (
        PNG_SIGNATURE + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", zlib.compress(raw, 9)) + png_chunk(b"IEND", b"")
    )


@functools.lru_cache(maxsize=1)
def bomb_png() -> bytes:
    """About 800 KB claiming 20000 x 20000 16-bit pixels (800 MB inflated)."""
    deflate, block = zlib.compressobj(9), bytes(1 << 24)
    compressed = b"".join(deflate.compress(block) for _ in range(20000 * 40001 // len(block)))
    compressed += deflate.compress(bytes(20000 * 40001 % len(block))) + deflate.flush()
    ihdr = struct.pack(">IIBBBBB", 20000, 20000, 16, 0, 0, 0, 0)
    return PNG_SIGNATURE + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", compressed) + png_chunk(b"IEND", b"")


def bad_filter_png(_: Path) -> bytes:
    """64x48 16-bit grey whose rows carry filter type 7 (libpng: 'bad adaptive filter value')."""
    return crafted_png(64, 48, (b"\x07" + b"\x03\x20" * 64) * 48)


def short_data_png(_: Path) -> bytes:
    return crafted_png(64, 48, (b"\x00" + b"\x03\x20" * 64) * 47)


def palette_png(_: Path) -> bytes:
    return crafted_png(64, 48, (b"\x00" + bytes(64)) * 48, bit_depth=8, colour=3)


def write_file(relative: str, content):
    """Mutation writing ``content`` (bytes, or a function of the log path giving them)."""

    def mutate(log: Path) -> None:
        (log / relative).write_bytes(content(log) if callable(content) else content)

    return mutate


def edit_meta_text(old: str, new: str):
    def mutate(log: Path) -> None:
        text = (log / "meta.json").read_text()
        assert old in text
        (log / "meta.json").write_text(text.replace(old, new, 1))

    return mutate


def edit_camera(**values):
    def mutate(log: Path) -> None:
        meta = json.loads((log / "meta.json").read_text())
        meta["camera"].update(values)
        (log / "meta.json").write_text(json.dumps(meta))

    return mutate


def frames_depth(name: str):
    """Set frame 1's depth path (frames.csv line 3) to ``name``."""

    def mutate(log: Path) -> None:
        lines = (log / "frames.csv").read_text().splitlines()
        cells = lines[2].split(",")
        cells[lines[0].split(",").index("depth")] = name
        lines[2] = ",".join(cells)
        (log / "frames.csv").write_text("\n".join(lines) + "\n")

    return mutate


def camera_x(x: float):
    """Move meta.json's camera to ``x`` along the world x axis."""

    def mutate(log: Path) -> None:
        meta = json.loads((log / "meta.json").read_text())
        meta["T_world_camera"][0][3] = x
        (log / "meta.json").write_text(json.dumps(meta))

    return mutate


def pose_column(column: str, value: str):
    """Add identity-rotation pose columns to frames.csv (camera 0.8 m up), ``column`` of line 3 set
    to ``value``."""

    def mutate(log: Path) -> None:
        lines = (log / "frames.csv").read_text().splitlines()
        header = [*lines[0].split(","), "tx", "ty", "tz", "qx", "qy", "qz", "qw"]
        rows = [[*line.split(","), "0", "0", "0.8", "1", "0", "0", "0"] for line in lines[1:]]
        rows[1][header.index(column)] = value
        (log / "frames.csv").write_text("\n".join(",".join(r) for r in [header, *rows]) + "\n")

    return mutate


def symlink_loop(log: Path) -> None:
    (log / "depth" / "loop.png").symlink_to(log / "depth" / "loop.png")
    frames_depth("depth/loop.png")(log)


def calibration(text: str):
    return write_file("calibration.json", text.encode())


RIGID_CALIBRATION = {"format": "clasp-calibration", "version": 1, "mode": "eye_to_hand"}

EXTRA_LOG_CASES = [
    ("width_10e400", edit_meta_text('"width": 64', '"width": 1' + "0" * 400), "camera width"),
    ("width_5000_digits", edit_meta_text('"width": 64', '"width": 1' + "0" * 5000), "meta.json: invalid JSON"),
    ("width_fraction", edit_camera(width=64.5), "camera width must be an integer"),
    ("width_bool", edit_camera(width=True), "camera width must be a number"),
    ("width_string", edit_camera(width="64"), "camera width must be a number"),
    ("width_huge", edit_camera(width=10**6), "camera width must be an integer in 1..100000"),
    ("depth_scale_tiny", edit_camera(depth_scale=1e-300), "depth_scale 1e-300"),
    ("depth_scale_huge", edit_camera(depth_scale=1e30), "depth_scale 1e+30"),
    ("fx_tiny", edit_camera(fx=1e-300), "camera fx 1e-300"),
    ("fy_huge", edit_camera(fy=1e300), "camera fy 1e+300"),
    ("cx_huge", edit_camera(cx=1e300), "camera cx 1e+300"),
    ("cy_far_off_image", edit_camera(cy=-1000.0), "camera cy -1000.0"),
    ("meta_not_object", write_file("meta.json", b"[1, 2]"), "meta.json: must hold a JSON object"),
    ("meta_bad_utf8", write_file("meta.json", b'{"format": "\xff"}'), "meta.json: invalid JSON"),
    ("frames_path_nul", frames_depth("depth/000001.png\0x"), "frames.csv:3: path"),
    ("frames_symlink_loop", symlink_loop, "frames.csv:3: path 'depth/loop.png' cannot be resolved"),
    ("frames_empty", write_file("frames.csv", b""), "frames.csv: empty file"),
    ("frames_bad_utf8", write_file("frames.csv", b"t,rgb,depth\n\xff,rgb/a.png,depth/a.png\n"), "frames.csv"),
    (
        "depth_png_bomb",
        write_file("depth/000001.png", lambda log: bomb_png()),
        "image is 20000x20000 but the camera is 64x48",
    ),
    ("depth_bad_filter", write_file("depth/000001.png", bad_filter_png), "000001.png: corrupt PNG (invalid row"),
    ("depth_short_data", write_file("depth/000001.png", short_data_png), "000001.png: corrupt PNG"),
    ("rgb_palette", write_file("rgb/000001.png", palette_png), "rgb/000001.png: palette PNGs are not supported"),
    ("rgb_empty", write_file("rgb/000001.png", b""), "rgb/000001.png: not a PNG file"),
    ("mask_signature_only", write_file("masks/000001.png", b"\x89PNG\r\n\x1a\n"), "masks/000001.png: truncated"),
    ("camera_far_away", camera_x(1e300), "meta.json: T_world_camera puts the camera at [1e+300"),
    ("pose_far_away", pose_column("tx", "1e30"), "frames.csv:3: pose puts the camera at [1e+30"),
    ("calibration_invalid_json", calibration("{"), "calibration.json: invalid JSON"),
    (
        "calibration_not_rigid",
        calibration(json.dumps({**RIGID_CALIBRATION, "T_world_camera": np.diag([2.0, 1, 1, 1]).tolist()})),
        "calibration.json: T_world_camera rotation part",
    ),
    (
        "calibration_nan",
        calibration(json.dumps({**RIGID_CALIBRATION, "T_world_camera": np.full((4, 4), np.nan).tolist()})),
        "calibration.json: T_world_camera has non-finite entries",
    ),
    ("calibration_mode", calibration(json.dumps({**RIGID_CALIBRATION, "mode": "x"})), "calibration.json: mode is 'x'"),
]


@pytest.mark.parametrize(
    "mutate, expected", [pytest.param(m, e, id=i) for i, m, e in [*BAD_LOG_CASES, *EXTRA_LOG_CASES]]
)
def test_perceive_refuses_bad_log(tmp_path, capfd, mutate, expected):
    log = write_valid_log(tmp_path / "log")
    mutate(log)
    out = tmp_path / "out"
    assert_refused(["perceive", log, "--out", out, "-q"], capfd, inputs=[log], outputs=[out], mentions=[expected])


def test_png_bomb_is_refused_cheaply(tmp_path):
    """The IHDR size is compared before anything is inflated: no large allocation."""
    import time
    import tracemalloc

    from clasp_perception.errors import ClaspError
    from clasp_perception.io.png import read_png

    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(bomb_png())
    for size in ((64, 48), None):
        tracemalloc.start()
        started = time.perf_counter()
        with pytest.raises(ClaspError, match="20000x20000"):
            read_png(bomb, size)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert time.perf_counter() - started < 1.0 and peak < 16 << 20, peak


# --------------------------------------------------------------------------------------------
# Groundtruth in a log (read by `clasp run`)
# --------------------------------------------------------------------------------------------


def edit_objects(change):
    def mutate(log: Path) -> None:
        path = log / "groundtruth" / "objects.json"
        objects = json.loads(path.read_text())
        change(log, objects[0])
        path.write_text(json.dumps(objects))

    return mutate


def garbage_ply(log: Path, obj: dict) -> None:
    (log / "groundtruth" / "meshes" / "box.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_heade")
    obj["mesh"] = "meshes/box.ply"


GROUNDTRUTH_CASES = [
    ("gt_mesh_leaves_log", edit_objects(lambda log, o: o.update(mesh="../../log/meta.json")), "leaves the folder"),
    ("gt_mesh_missing", edit_objects(lambda log, o: o.update(mesh="meshes/none.obj")), "mesh file 'meshes/none.obj'"),
    ("gt_bad_id", edit_objects(lambda log, o: o.update(id=70000)), "objects.json: object 0 id must be"),
    ("gt_garbage_ply", edit_objects(garbage_ply), "box.ply: cannot read a triangle mesh"),
]


@pytest.mark.parametrize("mutate, expected", [pytest.param(m, e, id=i) for i, m, e in GROUNDTRUTH_CASES])
def test_run_refuses_bad_groundtruth(tmp_path, capfd, mutate, expected):
    log = write_valid_log(tmp_path / "log", with_joints=False, with_groundtruth=True)
    mutate(log)
    out = tmp_path / "out"
    args = ["run", log, "--particles", "2", "--out", out, "-q"]
    assert_refused(args, capfd, inputs=[log], outputs=[out], mentions=[expected])


# --------------------------------------------------------------------------------------------
# TUM RGB-D folders
# --------------------------------------------------------------------------------------------


def write_tum(root: Path) -> Path:
    """Two frames of the default 640x480 TUM camera: a flat scene 1 m away."""
    depth_lines, rgb_lines = [], []
    for i, t in enumerate((1.0, 1.1)):
        for kind, image, lines in (
            ("depth", np.full((480, 640), 5000, np.uint16), depth_lines),
            ("rgb", np.zeros((480, 640, 3), np.uint8), rgb_lines),
        ):
            (root / kind).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / kind / f"{i}.png"), image)
            lines.append(f"{t:.6f} {kind}/{i}.png")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    return root


def tum_line(name: str, line: str):
    """Replace line 2 of ``name`` with ``line``."""

    def mutate(root: Path) -> None:
        lines = (root / name).read_text().splitlines()
        lines[1] = line
        (root / name).write_text("\n".join(lines) + "\n")

    return mutate


def tum_loop(root: Path) -> None:
    (root / "depth" / "loop.png").symlink_to(root / "depth" / "loop.png")
    tum_line("depth.txt", "1.100000 depth/loop.png")(root)


def tum_bomb(root: Path) -> None:
    (root / "depth" / "1.png").write_bytes(bomb_png())


TUM_CASES = [
    ("tum_depth_bomb", tum_bomb, "depth/1.png: image is 20000x20000 but the camera is 640x480"),
    ("tum_symlink_loop", tum_loop, "depth.txt:2: path 'depth/loop.png' cannot be resolved"),
    ("tum_leaves_folder", tum_line("depth.txt", "1.100000 ../x.png"), "depth.txt:2: path '../x.png' leaves"),
    ("tum_bad_time", tum_line("rgb.txt", "abc rgb/1.png"), "rgb.txt:2: timestamp 'abc' is not a number"),
    ("tum_field_count", tum_line("rgb.txt", "1.1 rgb/1.png extra"), "rgb.txt:2: expected 'timestamp filename'"),
    ("tum_truncated_rgb", lambda r: (r / "rgb/1.png").write_bytes(b"\x89PNG\r\n\x1a\n\0"), "rgb/1.png: truncated"),
    (
        "tum_gt_far_away",
        lambda r: (r / "groundtruth.txt").write_text("1.0 1e9 0 0 0 0 0 1\n"),
        "groundtruth.txt:1: pose puts the camera at [1000000000.0",
    ),
    ("tum_bad_gt", lambda r: (r / "groundtruth.txt").write_text("1.0 0 0 0 0 0 0 5\n"), "groundtruth.txt:1:"),
]


@pytest.mark.parametrize("mutate, expected", [pytest.param(m, e, id=i) for i, m, e in TUM_CASES])
def test_perceive_refuses_bad_tum_folder(tmp_path, capfd, mutate, expected):
    root = write_tum(tmp_path / "tum")
    mutate(root)
    out = tmp_path / "out"
    assert_refused(["perceive", root, "--out", out, "-q"], capfd, inputs=[root], outputs=[out], mentions=[expected])


# --------------------------------------------------------------------------------------------
# Object files (read by `clasp complete` and `clasp robot sweep --objects`)
# --------------------------------------------------------------------------------------------


def object_arrays(n: int = 16) -> dict[str, np.ndarray]:
    occupied = np.zeros((n, n, n), bool)
    occupied[4:8, 4:8, 0:4] = True
    return {
        "object_id": np.int64(1),
        "known_occupied": occupied,
        "known_free": np.zeros((n, n, n), bool),
        "voxel_size": np.float64(0.028),
        "T_world_grid": np.eye(4),
        "points_world": np.zeros((5, 3), np.float32),
    }


def obj_with(**changes) -> dict[str, np.ndarray]:
    arrays = {**object_arrays(), **changes}
    return {k: v for k, v in arrays.items() if v is not None}


def write_obj(path: Path, arrays: dict | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(arrays, bytes):
        path.write_bytes(arrays)
    else:
        np.savez(path, **arrays)
    return path


GRID_3 = np.zeros((64, 64, 3), bool)
OBJECT_CASES = [
    ("voxel_size_pair", obj_with(voxel_size=np.array([0.01, 0.02])), "voxel_size must be a single number"),
    ("voxel_size_string", obj_with(voxel_size=np.array("0.01")), "voxel_size must be a single number"),
    ("voxel_size_huge", obj_with(voxel_size=np.float64(1e300)), "voxel_size 1e+300"),
    ("voxel_size_nan", obj_with(voxel_size=np.float64(np.nan)), "voxel_size nan"),
    ("object_id_string", obj_with(object_id=np.array("one")), "object_id must be a single integer"),
    ("grid_empty", obj_with(known_occupied=np.zeros((0, 0, 0), bool), known_free=np.zeros((0, 0, 0), bool)), "N×N×N"),
    ("grid_flat", obj_with(known_occupied=GRID_3, known_free=GRID_3), "known_occupied (64, 64, 3)"),
    ("grid_single", obj_with(known_occupied=np.ones((1, 1, 1), bool), known_free=np.zeros((1, 1, 1), bool)), "N×N×N"),
    ("grid_not_bool", obj_with(known_free=np.zeros((16, 16, 16), np.uint8)), "known_free must be a bool grid"),
    ("grids_differ", obj_with(known_free=np.zeros((8, 8, 8), bool)), "known_free (8, 8, 8)"),
    ("T_not_rigid", obj_with(T_world_grid=np.diag([2.0, 1, 1, 1])), "T_world_grid rotation part"),
    ("T_wrong_shape", obj_with(T_world_grid=np.eye(3)), "T_world_grid must be 4x4"),
    ("points_wrong_shape", obj_with(points_world=np.zeros((5, 2), np.float32)), "points_world must be"),
    ("points_nan", obj_with(points_world=np.full((5, 3), np.nan, np.float32)), "points_world must be finite"),
    ("missing_grid", obj_with(known_free=None), "missing array 'known_free'"),
    ("not_a_zip", b"PK\x03\x04 not really", "not a readable .npz object file"),
    ("pickled_object", obj_with(object_id=np.array([None], dtype=object)), "object_id"),
]


def _cases(cases):
    return [pytest.param(a, e, id=i) for i, a, e in cases]


@pytest.mark.parametrize("arrays, expected", _cases(OBJECT_CASES))
def test_complete_refuses_bad_object_file(tmp_path, capfd, arrays, expected):
    obj = write_obj(tmp_path / "obj_1.npz", arrays)
    out = tmp_path / "X.npz"
    args = ["complete", obj, "--prior", "pssnet", "--checkpoint", "pssnet_aab", "--samples", "2", "--out", out]
    assert_refused(args, capfd, inputs=[obj], outputs=[out], mentions=["obj_1.npz", expected])


def iiwa_log(path: Path) -> Path:
    """write_valid_log's log with the shipped iiwa14 robot (its joints renamed)."""
    log = write_valid_log(path)
    meta = json.loads((log / "meta.json").read_text())
    meta["robot"].update(urdf="iiwa14", joints=IIWA_JOINTS)
    (log / "meta.json").write_text(json.dumps(meta))
    text = (log / "joints.csv").read_text()
    for i in range(1, 8):
        text = text.replace(f"panda_joint{i}", f"iiwa_joint_{i}")
    (log / "joints.csv").write_text(text)
    return log


@pytest.mark.parametrize(
    "arrays, expected", _cases([c for c in OBJECT_CASES if c[0] in ("grid_flat", "voxel_size_pair", "not_a_zip")])
)
def test_sweep_refuses_bad_object_file(tmp_path, capfd, arrays, expected):
    log = iiwa_log(tmp_path / "log")
    obj = write_obj(tmp_path / "perceived" / "objects" / "obj_1.npz", arrays)
    out = tmp_path / "out"
    args = ["robot", "sweep", log, "--objects", tmp_path / "perceived", "--out", out, "-q"]
    assert_refused(args, capfd, inputs=[log, obj], outputs=[out], mentions=["obj_1.npz", expected])


# --------------------------------------------------------------------------------------------
# The robot of a log (`clasp robot sweep`)
# --------------------------------------------------------------------------------------------


def set_urdf(urdf: str):
    def mutate(log: Path) -> None:
        meta = json.loads((log / "meta.json").read_text())
        meta["robot"]["urdf"] = urdf
        (log / "meta.json").write_text(json.dumps(meta))

    return mutate


def joint_value(line: int, joint: int, value: str):
    """Set joint ``joint`` (1-based) of joints.csv line ``line`` to ``value``."""

    def mutate(log: Path) -> None:
        lines = (log / "joints.csv").read_text().splitlines()
        cells = lines[line - 1].split(",")
        cells[joint] = value
        lines[line - 1] = ",".join(cells)
        (log / "joints.csv").write_text("\n".join(lines) + "\n")

    return mutate


def urdf_outside(log: Path) -> None:
    shutil.copyfile(
        Path(__file__).resolve().parents[2] / "clasp_perception/robot/assets/iiwa14/iiwa14.urdf", log.parent / "r.urdf"
    )
    set_urdf("../r.urdf")(log)


ROBOT_LOG_CASES = [
    ("urdf_etc_passwd", set_urdf("../../etc/passwd"), "path '../../etc/passwd' leaves the folder"),
    ("urdf_beside_log", urdf_outside, "path '../r.urdf' leaves the folder"),
    ("urdf_absolute", set_urdf("/etc/passwd"), "meta.json: absolute path '/etc/passwd'"),
    ("urdf_unknown_name", set_urdf("panda"), "no shipped robot of that name"),
    ("joint_1e300", joint_value(3, 2, "1e300"), "joints.csv:3: iiwa_joint_2 = 1e+300 is beyond ±1000"),
    ("joint_past_limit", joint_value(4, 1, "3.5"), "joints.csv:4: iiwa_joint_1 = 3.5 is outside its"),
    ("joint_nan", joint_value(2, 7, "nan"), "joints.csv:2: iiwa_joint_7 is 'nan' (must be finite)"),
    ("joint_text", joint_value(2, 7, "x"), "joints.csv:2: iiwa_joint_7 'x' is not a number"),
]


@pytest.mark.parametrize("mutate, expected", [pytest.param(m, e, id=i) for i, m, e in ROBOT_LOG_CASES])
def test_sweep_refuses_bad_robot_data(tmp_path, capfd, mutate, expected):
    log = iiwa_log(tmp_path / "log")
    obj = write_obj(tmp_path / "perceived" / "objects" / "obj_1.npz", object_arrays())
    mutate(log)
    out = tmp_path / "out"
    args = ["robot", "sweep", log, "--objects", tmp_path / "perceived", "--out", out, "-q"]
    assert_refused(args, capfd, inputs=[log, obj], outputs=[out], mentions=[expected])


# --------------------------------------------------------------------------------------------
# Checkpoints (`clasp complete --checkpoint PATH.safetensors`)
# --------------------------------------------------------------------------------------------


def nan_tensor(path: Path) -> None:
    tensors = safetensors.torch.load_file(path)
    name = sorted(tensors)[0]
    tensors[name].fill_(float("nan"))
    safetensors.torch.save_file(tensors, path)


def edit_config(path: Path) -> None:
    config = path.with_suffix(".json")
    meta = json.loads(config.read_text())
    meta["config"].update(latent_dim=64, dense=128)
    config.write_text(json.dumps(meta))


CHECKPOINT_CASES = [
    ("nan_tensor", nan_tensor, "ckpt.safetensors: tensor '"),
    ("truncated", lambda p: p.write_bytes(p.read_bytes()[:1000]), "ckpt.safetensors: not a safetensors file"),
    ("garbage", lambda p: p.write_bytes(b"\xff" * 64), "ckpt.safetensors: not a safetensors file"),
    ("wrong_config", edit_config, "ckpt.safetensors: tensors do not match the config in ckpt.json"),
    ("missing_json", lambda p: p.with_suffix(".json").unlink(), "ckpt.json: checkpoint config missing"),
    ("json_invalid", lambda p: p.with_suffix(".json").write_text("{"), "ckpt.json: not a readable JSON config"),
    ("json_other_plugin", lambda p: p.with_suffix(".json").write_text('{"plugin": "x"}'), "ckpt.json: checkpoint is"),
]


@pytest.mark.parametrize("mutate, expected", [pytest.param(m, e, id=i) for i, m, e in CHECKPOINT_CASES])
def test_complete_refuses_bad_checkpoint(tmp_path, capfd, mutate, expected):
    checkpoint = tmp_path / "ckpt.safetensors"
    shutil.copyfile(WEIGHTS / "pssnet_aab.safetensors", checkpoint)
    shutil.copyfile(WEIGHTS / "pssnet_aab.json", checkpoint.with_suffix(".json"))
    mutate(checkpoint)
    obj = write_obj(tmp_path / "obj_1.npz", object_arrays())
    out = tmp_path / "X.npz"
    args = ["complete", obj, "--prior", "pssnet", "--checkpoint", checkpoint, "--samples", "2", "--out", out]
    assert_refused(args, capfd, inputs=[obj, checkpoint.parent], outputs=[out], mentions=[expected])


# --------------------------------------------------------------------------------------------
# URDF files and the numbers of `clasp robot fk / voxelize`
# --------------------------------------------------------------------------------------------


def two_link_urdf(geometry: str = '<sphere radius="0.1"/>', limit: str = 'lower="-1" upper="1"', kind="revolute"):
    return f"""<robot name="two">
      <link name="a"/>
      <link name="b"><collision><geometry>{geometry}</geometry></collision></link>
      <joint name="j" type="{kind}"><parent link="a"/><child link="b"/>
        <origin xyz="0 0 0.5"/><axis xyz="0 0 1"/><limit {limit} effort="1" velocity="1"/></joint>
    </robot>"""


URDF_CASES = [
    ("malformed_xml", "<robot name='x'><link name='a'>", "robot.urdf:1: URDF is not well-formed XML"),
    ("missing_mesh", two_link_urdf('<mesh filename="nowhere.stl"/>'), "mesh 'nowhere.stl' of link 'b' not found"),
    ("garbage_ply_mesh", two_link_urdf('<mesh filename="part.ply"/>'), "part.ply: cannot read a triangle mesh"),
    ("limits_reversed", two_link_urdf(limit='lower="1" upper="-1"'), "joint 'j' has lower limit 1.0 above upper"),
    ("limit_nan", two_link_urdf(limit='lower="nan" upper="1"'), "lower='nan' is not 1 finite numbers"),
    ("limit_text", two_link_urdf(limit='lower="low" upper="1"'), "lower='low' is not 1 numbers"),
    ("not_utf8", "<robot name='\xff'/>", "robot.urdf: cannot read URDF"),
]


@pytest.mark.parametrize("text, expected", [pytest.param(t, e, id=i) for i, t, e in URDF_CASES])
def test_robot_inspect_refuses_bad_urdf(tmp_path, capfd, text, expected):
    urdf = tmp_path / "robot.urdf"
    urdf.write_bytes(text.encode("latin-1"))
    (tmp_path / "part.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n")
    assert_refused(
        ["robot", "inspect", urdf],
        capfd,
        inputs=[tmp_path],
        mentions=["robot.urdf" if "ply" not in expected else "part.ply", expected],
    )


Q_CASES = [
    (
        "fk_past_limit",
        ["fk", "iiwa14", "--q", "100,0,0,0,0,0,0"],
        "--q: iiwa_joint_1 = 100 is outside its limits [-2.96706, 2.96706]",
    ),
    ("fk_nan", ["fk", "iiwa14", "--q", "0,nan,0,0,0,0,0"], "--q value 2 is 'nan'"),
    ("fk_count", ["fk", "iiwa14", "--q", "0,0"], "--q has 2 values, the robot has 7 joints"),
    ("fk_text", ["fk", "iiwa14", "--q", "0,0,0,zero,0,0,0"], "--q value 4 'zero' is not a number"),
    ("voxelize_1e300", ["voxelize", "iiwa14", "--q", "0,0,0,0,0,0,1e300"], "iiwa_joint_7 = 1e+300 is beyond ±1000"),
    ("voxelize_size_zero", ["voxelize", "iiwa14", "--q", "0,0,0,0,0,0,0", "--voxel-size", "0"], "--voxel-size"),
    ("continuous_huge", ["fk", "CONTINUOUS", "--q", "1e4"], "j = 10000 is beyond ±1000"),
]


@pytest.mark.parametrize("args, expected", [pytest.param(a, e, id=i) for i, a, e in Q_CASES])
def test_robot_refuses_bad_configuration(tmp_path, capfd, args, expected):
    urdf = tmp_path / "c.urdf"
    urdf.write_text(two_link_urdf(kind="continuous"))
    args = [*args[:1], str(urdf) if args[1] == "CONTINUOUS" else args[1], *args[2:]]
    out = tmp_path / "v.npz"
    if args[0] == "voxelize":
        args += ["--out", out]
    assert_refused(["robot", *args], capfd, inputs=[urdf], outputs=[out], mentions=[expected])


def test_continuous_joint_accepts_any_moderate_angle(tmp_path, capfd):
    urdf = tmp_path / "c.urdf"
    urdf.write_text(two_link_urdf(kind="continuous"))
    code, out, err = run_cli(["robot", "fk", urdf, "--q", "100", "--json"], capfd)
    assert code == 0 and not err.strip(), err
    assert "b" in json.loads(out)
