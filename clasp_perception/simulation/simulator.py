"""Simulated logs: a named scene rendered from the head camera, the robot probing it, written in
log format v1 exactly as a real robot would record it, plus ground truth.

The log holds one RGBD frame taken before the arm moves (t = 0; the static camera sees the scene
without the arm in view) and the joint states of every probing motion at the planner's rate,
with synthetic external torques. ``groundtruth/objects.json`` lists each object's mesh (object
frame, PLY), ``T_world_object``, name, class and the shape's dimensions.
"""

from __future__ import annotations

import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import open3d as o3d

from clasp_perception import checks
from clasp_perception.errors import ClaspError
from clasp_perception.io.log_v1 import LogWriter, RobotMeta
from clasp_perception.simulation.motions import ProbingConfig, motions_to_joint_samples, plan_probing_motions
from clasp_perception.simulation.noise import add_depth_noise
from clasp_perception.simulation.scenes import build_scene
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA, TabletopScene
from clasp_perception.types import JointSample, RGBDFrame, invert_transform

ROBOT = "iiwa14"
MIN_VISIBLE_PIXELS = 100
MAX_NOISE_SIGMA = 0.5
"""Depth noise (m) beyond which a simulated view holds no shape: half a metre along the rays."""


@dataclass
class SimulationConfig:
    """seed: scene jitter, shape dimensions, depth noise and motions. noise_sigma: m along the
    rays (A.1), None for noise-free depth. motions: probing motions to plan."""

    seed: int = 0
    noise_sigma: float | None = 0.02
    motions: int = 3
    probing: ProbingConfig = field(default_factory=ProbingConfig)

    def __post_init__(self):
        checks.seed(self.seed)
        if self.noise_sigma is not None:
            checks.non_negative(self.noise_sigma, "--noise-sigma (m)", maximum=MAX_NOISE_SIGMA)
        checks.count(self.motions, "--motions")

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
    visible = {obj.name: int(np.sum(frame.mask == obj.label)) for obj in scene.objects}
    hidden = [name for name, pixels in visible.items() if pixels < MIN_VISIBLE_PIXELS]
    if hidden:
        raise ClaspError(f"scene '{scene_name}': the camera sees no (or almost no) pixel of {', '.join(hidden)}")
    if noise_sigma:
        frame.depth = add_depth_noise(frame.depth, DEFAULT_CAMERA, np.random.default_rng([seed, 1]), noise_sigma)
    return scene, T_world_camera, frame, visible


def write_simulated_log(
    out: str | Path,
    scene: TabletopScene,
    T_world_camera: np.ndarray,
    frame: RGBDFrame,
    samples: list[JointSample],
    joints: list[str],
    inputs=(),
    force: bool = False,
) -> None:
    """Write a v1 log to ``out`` (atomically, io.atomic's rules with ``inputs`` and ``force``):
    the frame, the joint samples of ROBOT (positions in ``joints`` order; 2 N·m contact
    threshold) and the ground truth (each object's mesh in its object frame, PLY)."""
    robot = RobotMeta(urdf=ROBOT, joints=list(joints), contact_torque_threshold=2.0)
    with (
        LogWriter(out, DEFAULT_CAMERA, T_world_camera, robot=robot, inputs=inputs, force=force) as writer,
        tempfile.TemporaryDirectory() as tmp,
    ):
        writer.add_frame(frame)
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
    replaces a folder that is no previous output); returns a summary. mesh, scale: the user's
    mesh for the scene "mesh" (see :func:`build_scene`).

    rrd: a rerun recording of the frame, the ground-truth meshes and the robot's motions, written
    once the log is complete.
    """
    from clasp_perception.io.atomic import check_output
    from clasp_perception.robot.model import RobotModel

    check_output(out, folder=True, inputs=[mesh], force=force)
    if rrd is not None:
        check_output(rrd, folder=False, inputs=[mesh, out], option="--rrd", suffix=".rrd")

    config = config or SimulationConfig()
    scene, T_world_camera, frame, visible = head_camera_view(scene_name, config.seed, config.noise_sigma, mesh, scale)

    model = RobotModel.load(ROBOT)
    probing = ProbingConfig(**{**asdict(config.probing), "n_motions": config.motions, "seed": config.seed})
    motions = plan_probing_motions(model, [o.mesh for o in scene.objects], scene.table, T_world_camera[:3, 3], probing)
    samples = motions_to_joint_samples(motions)

    write_simulated_log(out, scene, T_world_camera, frame, samples, model.joint_names, inputs=[mesh], force=force)

    if rrd is not None:
        from clasp_perception.recording import Recorder

        with Recorder(rrd) as recorder:
            recorder.log_frame(frame)
            recorder.log_groundtruth(scene.objects)
            for motion in motions:
                recorder.log_robot(model, motion.q[::10], motion.t[::10])
    return {
        "scene": scene_name,
        "config": config.to_dict(),
        "visible_pixels": visible,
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
