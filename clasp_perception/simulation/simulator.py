"""Simulated logs: a named scene rendered from the head camera or a wrist camera, the robot probing
it, written in log format v1 exactly as a real robot would record it, plus ground truth.

The log holds the joint states of every probing motion at the planner's rate, with synthetic
external torques, and RGBD frames from one of two cameras (SimulationConfig.camera):

- "head": one frame taken before the arm moves (t = 0; the static camera sees the scene without
  the arm in view), its pose in meta.json;
- "wrist": an eye-in-hand camera on the gripper (WRIST_LINK at T_GRIPPER_CAMERA: 4.5 cm off the
  palm's side, looking along the fingers tilted 15° outwards), WRIST_FRAMES frames
  WRIST_FRAME_PERIOD s apart at joint-sample stamps from the start of motion 0, as the arm leaves
  home with the objects in view. The robot's links are rendered too (they hide what lies behind
  them) and masked out of each frame as a real pipeline masks the arm by rendering its model
  (TabletopScene.render). The frames' poses are not in the log: calibration.json (eye_in_hand,
  T_gripper_camera, gripper_link) lets the reader place them by forward kinematics, as it would a
  real wrist camera's; meta.json holds the first frame's pose.

The probing targets are chosen hidden from the head camera either way, so that the two logs of
a scene and seed hold the same motions. ``groundtruth/objects.json`` lists each object's mesh
(object frame, PLY), ``T_world_object``, name, class and the shape's dimensions.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import open3d as o3d

from clasp_perception import checks
from clasp_perception.errors import ClaspError
from clasp_perception.io.calibration import CALIBRATION_FILE, calibration_record
from clasp_perception.io.log_v1 import LogWriter, RobotMeta
from clasp_perception.simulation.motions import ProbingConfig, motions_to_joint_samples, plan_probing_motions
from clasp_perception.simulation.noise import add_depth_noise
from clasp_perception.simulation.scenes import SCENES, build_scene
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA, TabletopScene
from clasp_perception.types import JointSample, RGBDFrame, invert_transform, make_transform

ROBOT = "iiwa14"
MIN_VISIBLE_PIXELS = 100
MAX_NOISE_SIGMA = 0.5
"""Depth noise (m) beyond which a simulated view holds no shape: half a metre along the rays."""
CAMERAS = ("head", "wrist")
WRIST_LINK = "gripper_palm"
_TILT = math.radians(15.0)
T_GRIPPER_CAMERA = make_transform(
    np.array([[0.0, math.cos(_TILT), -math.sin(_TILT)], [-1.0, 0.0, 0.0], [0.0, math.sin(_TILT), math.cos(_TILT)]]),
    [-0.045, 0.0, 0.03],
)
"""The wrist camera in WRIST_LINK's frame: outside the palm (its -x side, which faces forwards at
home), optical axis along the fingers (+z) tilted 15° away from them, image up towards -x."""
WRIST_FRAMES = 3
WRIST_FRAME_PERIOD = 0.1
"""Seconds between the wrist camera's frames."""


@dataclass
class SimulationConfig:
    """seed: scene jitter, shape dimensions, depth noise and motions. noise_sigma: m along the
    rays (A.1), None for noise-free depth. motions: probing motions to plan. camera: "head" (the
    fixed head camera) or "wrist" (the eye-in-hand camera, module docstring)."""

    seed: int = 0
    noise_sigma: float | None = 0.02
    motions: int = 3
    probing: ProbingConfig = field(default_factory=ProbingConfig)
    camera: str = "head"

    def __post_init__(self):
        checks.seed(self.seed)
        if self.noise_sigma is not None:
            checks.non_negative(self.noise_sigma, "--noise-sigma (m)", maximum=MAX_NOISE_SIGMA)
        checks.count(self.motions, "--motions")
        if self.camera not in CAMERAS:
            raise ClaspError(f"--camera must be one of {', '.join(CAMERAS)}, got {self.camera!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def head_camera_view(
    scene_name: str, seed: int, noise_sigma: float | None, mesh: str | None = None, scale=(1.0, 1.0, 1.0)
) -> tuple[TabletopScene, np.ndarray, RGBDFrame, dict[str, int]]:
    """The named scene (:func:`build_scene`), its camera pose T_world_camera (4, 4), the head
    camera's frame at t = 0 (depth noise of noise_sigma m along the rays, None: none) and the
    pixels each object shows. ClaspError when an object shows fewer than MIN_VISIBLE_PIXELS."""
    scene, T_world_camera = build_scene(scene_name, seed, mesh, scale)
    frame = scene.render(DEFAULT_CAMERA, T_world_camera, t=0.0)
    visible = _visible_pixels(scene_name, scene, [frame])
    if noise_sigma:
        frame.depth = add_depth_noise(frame.depth, DEFAULT_CAMERA, np.random.default_rng([seed, 1]), noise_sigma)
    return scene, T_world_camera, frame, visible


def wrist_camera_views(
    scene_name: str, scene: TabletopScene, model, samples: list[JointSample], seed: int, noise_sigma: float | None
) -> tuple[list[RGBDFrame], dict[str, int]]:
    """The wrist camera's WRIST_FRAMES frames (module docstring) during the joint samples of
    ``model`` (a RobotModel; positions in its joint order), each at the first sample at or after
    k · WRIST_FRAME_PERIOD s, its T_world_camera the true pose there, and the most pixels any
    frame shows of each object. ClaspError when an object shows fewer than MIN_VISIBLE_PIXELS in
    every frame."""
    from clasp_perception.robot.camera import MountedCamera

    camera = MountedCamera(model, WRIST_LINK, T_GRIPPER_CAMERA)
    stamps = np.array([s.t for s in samples])
    frames = []
    for k in range(WRIST_FRAMES):
        i = min(int(np.searchsorted(stamps, stamps[0] + k * WRIST_FRAME_PERIOD - 1e-9)), len(samples) - 1)
        q = samples[i].positions
        robot = robot_meshes(model, q)
        frames.append(scene.render(DEFAULT_CAMERA, camera.pose(q), t=float(stamps[i]), index=k, robot=robot))
    visible = _visible_pixels(scene_name, scene, frames)
    for k, frame in enumerate(frames):
        if noise_sigma:
            rng = np.random.default_rng([seed, 1, k])
            frame.depth = add_depth_noise(frame.depth, DEFAULT_CAMERA, rng, noise_sigma)
    return frames, visible


def robot_meshes(model, q: np.ndarray) -> list[o3d.geometry.TriangleMesh]:
    """World-frame meshes of every collision shape of ``model`` (a RobotModel) at q (n,)."""
    poses = model.forward_kinematics(np.asarray(q, dtype=np.float64))
    return [s.to_mesh().transform(poses[link][0].numpy()) for link, shapes in model.collision.items() for s in shapes]


def _visible_pixels(scene_name: str, scene: TabletopScene, frames: list[RGBDFrame]) -> dict[str, int]:
    """The most pixels any of the (noise-free) frames shows of each object; ClaspError when an
    object shows fewer than MIN_VISIBLE_PIXELS in every one."""
    visible = {obj.name: max(int(np.sum(f.mask == obj.label)) for f in frames) for obj in scene.objects}
    hidden = [name for name, pixels in visible.items() if pixels < MIN_VISIBLE_PIXELS]
    if hidden:
        raise ClaspError(f"scene '{scene_name}': the camera sees no (or almost no) pixel of {', '.join(hidden)}")
    return visible


def wrist_calibration() -> dict:
    """The calibration.json record of the wrist camera: eye_in_hand, WRIST_LINK, T_GRIPPER_CAMERA
    and the camera's intrinsics (a simulated mount, exact: no board, no residuals)."""
    return calibration_record(
        {
            "mode": "eye_in_hand",
            "gripper_link": WRIST_LINK,
            "T_gripper_camera": T_GRIPPER_CAMERA.tolist(),
            "intrinsics": DEFAULT_CAMERA.to_dict(),
        }
    )


def write_simulated_log(
    out: str | Path,
    scene: TabletopScene,
    T_world_camera: np.ndarray,
    frame: RGBDFrame | list[RGBDFrame],
    samples: list[JointSample],
    joints: list[str],
    inputs=(),
    force: bool = False,
    calibration: dict | None = None,
) -> None:
    """Write a v1 log to ``out`` (atomically, io.atomic's rules with ``inputs`` and ``force``):
    the frame (or the frames, in time order), the joint samples of ROBOT (positions in ``joints``
    order; 2 N·m contact threshold), the calibration.json record ``calibration`` where given, and
    the ground truth (each object's mesh in its object frame, PLY). T_world_camera: meta.json's."""
    robot = RobotMeta(urdf=ROBOT, joints=list(joints), contact_torque_threshold=2.0)
    with (
        LogWriter(out, DEFAULT_CAMERA, T_world_camera, robot=robot, inputs=inputs, force=force) as writer,
        tempfile.TemporaryDirectory() as tmp,
    ):
        for each in [frame] if isinstance(frame, RGBDFrame) else frame:
            writer.add_frame(each)
        if calibration is not None:
            writer.add_file(CALIBRATION_FILE, (json.dumps(calibration, indent=2) + "\n").encode())
        for sample in samples:
            writer.add_joint_sample(sample)
        objects, files = [], {}
        for obj in scene.objects:
            name = f"{obj.name}_{obj.label}.ply"
            local = o3d.geometry.TriangleMesh(obj.mesh).transform(invert_transform(obj.T_world_object))
            o3d.io.write_triangle_mesh(str(Path(tmp) / name), local, write_ascii=False, compressed=False)
            files[name] = Path(tmp) / name
            objects.append(
                {
                    "id": obj.label,
                    "name": obj.name,
                    "class": obj.object_class,
                    "mesh": name,
                    "T_world_object": obj.T_world_object.tolist(),
                }
            )
        writer.add_groundtruth(objects, files)


def simulate(
    scene_name: str,
    out: str | Path,
    config: SimulationConfig | None = None,
    rrd: str | Path | None = None,
    mesh: str | None = None,
    scale=(1.0, 1.0, 1.0),
    force: bool = False,
) -> dict:
    """Write the log of ``scene_name`` to ``out`` (atomically, under io.atomic's rules: ``force``
    replaces a folder that is no previous output); returns a summary (with each frame's stamp and
    true T_world_camera). mesh, scale: the user's mesh for the scene "mesh" (see
    :func:`build_scene`).

    rrd: a rerun recording of the frames, the ground-truth meshes and the robot's motions, written
    once the log is complete.
    """
    from clasp_perception.io.atomic import check_output
    from clasp_perception.robot.model import RobotModel

    check_output(out, folder=True, inputs=[mesh], force=force)
    if rrd is not None:
        check_output(rrd, folder=False, inputs=[mesh, out], option="--rrd", suffix=".rrd")

    config = config or SimulationConfig()
    wrist = config.camera == "wrist"
    if wrist:
        scene, T_head = build_scene(scene_name, config.seed, mesh, scale)
    else:
        scene, T_head, frame, visible = head_camera_view(scene_name, config.seed, config.noise_sigma, mesh, scale)

    model = RobotModel.load(ROBOT)
    handles = SCENES[scene_name].probe_handles if scene_name in SCENES else False
    probing = ProbingConfig(
        **{**asdict(config.probing), "n_motions": config.motions, "seed": config.seed, "target_handles": handles}
    )
    meshes, handle_points = [o.mesh for o in scene.objects], [o.handle_points for o in scene.objects]
    motions = plan_probing_motions(model, meshes, scene.table, T_head[:3, 3], probing, handles=handle_points)
    samples = motions_to_joint_samples(motions)

    if wrist:
        frames, visible = wrist_camera_views(scene_name, scene, model, samples, config.seed, config.noise_sigma)
    else:
        frames = [frame]
    write_simulated_log(
        out,
        scene,
        frames[0].T_world_camera,
        frames,
        samples,
        model.joint_names,
        inputs=[mesh],
        force=force,
        calibration=wrist_calibration() if wrist else None,
    )

    if rrd is not None:
        from clasp_perception.recording import Recorder

        with Recorder(rrd) as recorder:
            for frame in frames:
                recorder.log_frame(frame)
            recorder.log_groundtruth(scene.objects)
            for motion in motions:
                recorder.log_robot(model, motion.q[::10], motion.t[::10])
    return {
        "scene": scene_name,
        "config": config.to_dict(),
        "visible_pixels": visible,
        "frames": [{"t": f.t, "T_world_camera": f.T_world_camera.tolist()} for f in frames],
        "motions": [
            {
                "kind": m.kind,
                "samples": len(m.t),
                "contact_link": m.contact_link,
                "contact_point": None if m.contact_point is None else np.round(m.contact_point, 4).tolist(),
                "contact_object": None if m.contact_object is None else scene.objects[m.contact_object].label,
            }
            for m in motions
        ],
    }
