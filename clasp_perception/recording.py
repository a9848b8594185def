"""rerun logging of every stage, under stable entity paths; timeline ``frame_time`` (seconds).

Entity paths (world frame = robot base):

- ``world/camera``: the camera pose (Transform3D) and its pinhole model;
- ``world/camera/rgb``, ``world/camera/depth`` (metres), ``world/camera/segmentation`` (object id
  per pixel, with an annotation context naming each ``obj_<id>``);
- ``world/objects/obj_<id>/points``: the object's measured points of the frame (world frame);
- ``world/objects/obj_<id>/grid``: the object grid's pose ``T_world_grid``; under it
  ``known_occupied`` (boxes) and ``known_free`` (points at voxel centres), in the grid frame;
  ``swept_free`` (points at voxel centres: free space the robot swept so far) and ``chs_<index>``
  (boxes: the collision hypothesis set of contact event ``index``); ``particles/<stage>/p_<i>``
  (points at the voxel centres of particle i's shape, p > 0.5, ``before`` and ``after`` each
  update; grey once rejected) and ``mean_occupancy`` (points at voxel centres of the mean over
  accepted particles where it is ≥ 0.5, coloured by probability);
- ``world/objects/obj_<id>/mean_surface``: the p = 0.5 surface of the mean occupancy (world frame);
- ``world/groundtruth/<name>_<id>``: a simulated object's true mesh (static, world frame);
- ``world/robot/<link>``: each link's pose ``T_world_link`` over time; under it ``collision``, the
  link's collision geometry (static mesh, link frame);
- ``world/probes/candidates``: the probe paths an active-touch decision weighed (line strips of
  the probe point, world frame), coloured by score from blue (lowest) to red (highest), and
  ``world/probes/chosen``: the one executed (green, wider);
- ``world/calibration/views/<image>``: a hand-eye calibration view's camera under the solution
  (Transform3D and Pinhole: its frustum), under it ``image`` (the board image), ``detected`` (the
  corners found, green) and ``reprojected`` (the board's corners projected through the solution,
  red), on the sequence timeline ``view``; ``world/calibration/boards/<image>``: the board's pose
  in that view under the solution, with its chessboard corners (board frame);
  ``calibration/reprojection_rms_px``: each view's reprojection RMS (px) as a scalar, by ``view``.

The CLI and the library log through :class:`Recorder`; nothing else imports rerun.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import rerun as rr
import torch

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import current_umask
from clasp_perception.types import ObjectObservation, RGBDFrame, VoxelGrid

TIMELINE = "frame_time"
VIEW_TIMELINE = "view"
CAMERA = "world/camera"
OBJECTS = "world/objects"
GROUNDTRUTH = "world/groundtruth"
ROBOT = "world/robot"
PROBES = "world/probes"
CALIBRATION = "world/calibration"
REPROJECTION_RMS = "calibration/reprojection_rms_px"
DETECTED_COLOR = (40, 220, 60)
REPROJECTED_COLOR = (255, 60, 40)
CHS_COLOR = (255, 80, 40)
"""A CHS voxel where one force explains the joint torques best (torque weight 1)."""
CHS_FAINT_COLOR = (70, 30, 25)
"""A CHS voxel the torques disfavour (torque weight 0)."""

# Distinct colours for object ids (id 0 = nothing: transparent).
_PALETTE = np.array(
    [
        [230, 25, 75],
        [60, 180, 75],
        [255, 225, 25],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
        [250, 190, 212],
        [0, 128, 128],
        [170, 110, 40],
    ],
    dtype=np.uint8,
)


def object_color(object_id: int) -> tuple[int, int, int]:
    return tuple(int(c) for c in _PALETTE[(object_id - 1) % len(_PALETTE)])


def object_path(object_id: int) -> str:
    return f"{OBJECTS}/obj_{object_id}"


class Recorder:
    """A rerun recording written to a .rrd file and/or streamed to a spawned viewer.

    The file is written under a temporary name beside ``rrd`` and renamed into place by
    :meth:`close`; :meth:`discard` (or leaving a ``with`` block by an exception) removes it, so a
    failed command leaves no partial recording and an earlier one at ``rrd`` stays as it was.
    """

    def __init__(self, rrd: str | Path | None = None, spawn: bool = False, application_id: str = "clasp_perception"):
        self.stream = rr.RecordingStream(application_id)
        self.path = Path(rrd) if rrd is not None else None
        self._partial: Path | None = None
        if self.path is not None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                fd, partial = tempfile.mkstemp(prefix=f".{self.path.name}.tmp-", suffix=".rrd", dir=self.path.parent)
                os.close(fd)
                self._partial = Path(partial)
                self.stream.save(str(self._partial))
            except Exception as exc:
                self.discard()
                raise ClaspError(f"cannot write recording ({exc})", self.path) from None
        if spawn:
            self.stream.spawn(connect=True)
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._annotated: set[int] = set()
        self._robot_meshes: set[str] = set()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()

    def set_time(self, t: float) -> None:
        self.stream.set_time(TIMELINE, duration=float(t))

    def _log_camera(self, path: str, cam, T_world_camera: np.ndarray, **pinhole) -> None:
        """A camera at ``path``: its pose (4, 4) world frame and its pinhole (cam: CameraIntrinsics;
        ``pinhole``: further rr.Pinhole arguments)."""
        T = T_world_camera
        self.stream.log(path, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self.stream.log(
            path,
            rr.Pinhole(
                focal_length=[cam.fx, cam.fy],
                principal_point=[cam.cx, cam.cy],
                width=cam.width,
                height=cam.height,
                camera_xyz=rr.ViewCoordinates.RDF,
                **pinhole,
            ),
        )

    def log_frame(self, frame: RGBDFrame) -> None:
        """Camera pose, pinhole, RGB and depth of one frame, at its time."""
        self.set_time(frame.t)
        self._log_camera(CAMERA, frame.intrinsics, frame.T_world_camera)
        if frame.rgb is not None:
            self.stream.log(f"{CAMERA}/rgb", rr.Image(frame.rgb))
        self.stream.log(f"{CAMERA}/depth", rr.DepthImage(frame.depth, meter=1.0))

    def log_segmentation(self, labels: np.ndarray, object_points: dict[int, np.ndarray]) -> None:
        """Segmentation image (H, W) of object ids and each object's (M, 3) world points."""
        ids = sorted(set(object_points) | self._annotated)
        if set(ids) != self._annotated:
            self._annotated = set(ids)
            context = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0))]
            context += [rr.AnnotationInfo(id=i, label=f"obj_{i}", color=object_color(i)) for i in ids]
            self.stream.log(f"{CAMERA}/segmentation", rr.AnnotationContext(context), static=True)
        self.stream.log(f"{CAMERA}/segmentation", rr.SegmentationImage(labels.astype(np.uint16)))
        for oid, pts in object_points.items():
            self.stream.log(f"{object_path(oid)}/points", rr.Points3D(pts, colors=object_color(oid), radii=0.002))

    def log_frame_result(self, result) -> None:
        """A frame and what the front end made of it (a perception.pipeline.FrameResult)."""
        self.log_frame(result.frame)
        self.log_segmentation(result.segmentation.labels, result.object_points)

    def log_observation(self, obs: ObjectObservation) -> None:
        """Known-occupied voxels as boxes and known-free voxel centres as points, in the grid frame
        placed by T_world_grid."""
        base = f"{object_path(obs.object_id)}/grid"
        T = obs.T_world_grid
        self.stream.log(base, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        half = obs.voxel_size / 2
        self.stream.log(
            f"{base}/known_occupied",
            rr.Boxes3D(
                centers=_centres(obs.known_occupied),
                half_sizes=[half] * 3,
                colors=object_color(obs.object_id),
                fill_mode="solid",
            ),
        )
        self.stream.log(
            f"{base}/known_free", rr.Points3D(_centres(obs.known_free), radii=half / 3, colors=(120, 180, 255))
        )

    def log_groundtruth(self, objects) -> None:
        """Ground-truth meshes (static, world frame) of objects with ``label``, ``name`` and a
        world-frame Open3D ``mesh`` (e.g. simulation SceneObjects)."""
        for obj in objects:
            color = (*object_color(obj.label), 255)
            self.stream.log(f"{GROUNDTRUTH}/{obj.name}_{obj.label}", _mesh3d([obj.mesh], color), static=True)

    def log_robot(self, model, q: np.ndarray, t: np.ndarray) -> None:
        """Pose every link of ``model`` (a RobotModel) at configurations q (K, n) and times t (K,)
        s: one Transform3D column per link under ``world/robot/<link>``. The first call for a link
        also logs its collision meshes, static, in the link frame."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, model.n_joints)
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        if len(q) == 0:
            return
        poses = model.forward_kinematics(torch.from_numpy(q))
        times = [rr.TimeColumn(TIMELINE, duration=t)]
        for link in model.link_names:
            path = f"{ROBOT}/{link}"
            if link not in self._robot_meshes:
                self._robot_meshes.add(link)
                mesh = _link_mesh(model.collision[link])
                if mesh is not None:
                    self.stream.log(f"{path}/collision", mesh, static=True)
            T = poses[link].numpy()
            self.stream.send_columns(
                path, indexes=times, columns=rr.Transform3D.columns(translation=T[:, :3, 3], mat3x3=T[:, :3, :3])
            )

    def log_probes(self, paths: list[np.ndarray], scores: list[float], chosen: int) -> None:
        """Candidate probe paths (each (K, 3) world points of the probe) with their scores, and
        which one was chosen (index into paths), at the current time."""
        scores = np.asarray(scores, dtype=np.float64)
        span = float(scores.max() - scores.min()) if len(scores) else 0.0
        level = (scores - scores.min()) / span if span > 0 else np.ones(len(scores))
        colors = np.stack([255 * level, 60 + 0 * level, 255 * (1 - level)], axis=-1).astype(np.uint8)
        strips = [np.asarray(p, dtype=np.float32) for p in paths]
        self.stream.log(
            f"{PROBES}/candidates",
            rr.LineStrips3D(strips, colors=colors, radii=0.002, labels=[f"{s:.3f}" for s in scores]),
        )
        self.stream.log(f"{PROBES}/chosen", rr.LineStrips3D([strips[chosen]], colors=(40, 220, 60), radii=0.005))

    def log_calibration_view(
        self,
        view: int,
        name: str,
        image: np.ndarray,
        intrinsics,
        T_world_camera: np.ndarray,
        T_world_board: np.ndarray,
        board_corners: np.ndarray,
        detected: np.ndarray,
        reprojected: np.ndarray,
        rms_px: float,
    ) -> None:
        """View ``view`` (step of the ``view`` timeline) of a hand-eye calibration, image file
        ``name``: the camera's frustum at T_world_camera (4, 4) with intrinsics (a
        CameraIntrinsics), its image ((H, W) grey or (H, W, 3) uint8), the detected corners
        (M, 2) px and the same corners reprojected through the solution (M, 2) px, the board at
        T_world_board (4, 4) with its chessboard corners (K, 3) in the board frame (m), and the
        view's reprojection RMS (px)."""
        self.stream.set_time(VIEW_TIMELINE, sequence=view)
        part = rr.escape_entity_path_part(name)
        camera = f"{CALIBRATION}/views/{part}"
        self._log_camera(camera, intrinsics, T_world_camera, image_plane_distance=0.1)
        self.stream.log(f"{camera}/image", rr.Image(image))
        self.stream.log(f"{camera}/detected", rr.Points2D(detected, colors=DETECTED_COLOR, radii=2.0))
        self.stream.log(f"{camera}/reprojected", rr.Points2D(reprojected, colors=REPROJECTED_COLOR, radii=1.5))
        board = f"{CALIBRATION}/boards/{part}"
        T = T_world_board
        self.stream.log(board, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self.stream.log(board, rr.Points3D(board_corners, radii=0.002, colors=(230, 230, 230)))
        self.stream.log(REPROJECTION_RMS, rr.Scalars(float(rms_px)))

    def log_swept_free(self, object_id: int, grid, voxel_size: float, T_world_grid: np.ndarray) -> None:
        """Swept free space (X, Y, Z) bool (torch or numpy) on an object grid, as points at voxel
        centres (grid frame), at the current time."""
        base = self._grid(object_id, T_world_grid)
        centres = _centres(VoxelGrid(torch.as_tensor(grid), voxel_size, T_world_grid))
        self.stream.log(f"{base}/swept_free", rr.Points3D(centres, radii=voxel_size / 3, colors=(120, 255, 160)))

    def log_chs(
        self, object_id: int, index: int, chs, voxel_size: float, T_world_grid: np.ndarray, weight=None
    ) -> None:
        """Collision hypothesis set ``index`` (X, Y, Z) bool on an object grid, as boxes (grid
        frame), at the current time. weight: None, or (K,) in [0, 1] per CHS voxel in flattened
        index order, how well one force there explains the joint torques (clasp.scene.Scene.
        aim_weights); the boxes then shade from CHS_FAINT_COLOR (0) to CHS_COLOR (1)."""
        base = self._grid(object_id, T_world_grid)
        centres = _centres(VoxelGrid(torch.as_tensor(chs), voxel_size, T_world_grid))
        colors = CHS_COLOR if weight is None else chs_colors(weight)
        self.stream.log(
            f"{base}/chs_{index}",
            rr.Boxes3D(centers=centres, half_sizes=[voxel_size / 2] * 3, colors=colors, fill_mode="solid"),
        )

    def log_particle(self, object_id: int, stage: str, index: int, occupied: VoxelGrid, accepted: bool) -> None:
        """One particle's shape of an object (occupied (X, Y, Z) bool grid), ``stage`` "before" or
        "after" an update, at the current time; grey when the particle is rejected."""
        base = self._grid(object_id, occupied.T_world_grid)
        color = object_color(object_id) if accepted else (150, 150, 150)
        self.stream.log(
            f"{base}/particles/{stage}/p_{index}",
            rr.Points3D(_centres(occupied), radii=occupied.voxel_size / 3, colors=color),
        )

    def log_mean_occupancy(self, object_id: int, mean: VoxelGrid | None, surface=None) -> None:
        """The mean occupancy (X, Y, Z) float over accepted particles and its p = 0.5 surface (an
        Open3D mesh, world frame); cleared when no particle is accepted (mean None)."""
        path = object_path(object_id)
        if mean is None:
            self.stream.log(f"{path}/grid/mean_occupancy", rr.Clear(recursive=False))
            self.stream.log(f"{path}/mean_surface", rr.Clear(recursive=False))
            return
        base = self._grid(object_id, mean.T_world_grid)
        values = mean.values.float().cpu()
        idx = (values >= 0.5).nonzero().numpy()
        p = values[tuple(idx.T)].numpy()
        colors = np.stack([255 * p, 80 + 0 * p, 255 * (1 - p)], axis=-1).astype(np.uint8)
        centres = ((idx + 0.5) * mean.voxel_size).astype(np.float32)
        self.stream.log(f"{base}/mean_occupancy", rr.Points3D(centres, radii=mean.voxel_size / 3, colors=colors))
        if surface is not None:
            self.stream.log(f"{path}/mean_surface", _mesh3d([surface], (*object_color(object_id), 255)))
        else:
            self.stream.log(f"{path}/mean_surface", rr.Clear(recursive=False))

    def _grid(self, object_id: int, T_world_grid: np.ndarray) -> str:
        base = f"{object_path(object_id)}/grid"
        T = T_world_grid
        self.stream.log(base, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        return base

    def close(self) -> None:
        """Finish the recording: the .rrd file appears at its path, complete."""
        self.stream.flush()
        self.stream.disconnect()
        if self._partial is not None:
            os.chmod(self._partial, 0o666 & ~current_umask())  # mkstemp makes it private
            os.replace(self._partial, self.path)
            self._partial = None

    def discard(self) -> None:
        """Stop recording and remove the unfinished file; the path keeps what it held before."""
        self.stream.disconnect()
        if self._partial is not None:
            self._partial.unlink(missing_ok=True)
            self._partial = None


def chs_colors(weight) -> np.ndarray:
    """(K, 3) uint8 colours of K CHS voxels by their torque weight (K,) in [0, 1]: linear from
    CHS_FAINT_COLOR at 0 to CHS_COLOR at 1."""
    w = np.clip(np.asarray(weight, dtype=np.float64), 0.0, 1.0)[:, None]
    faint, full = np.asarray(CHS_FAINT_COLOR, dtype=np.float64), np.asarray(CHS_COLOR, dtype=np.float64)
    return np.round(faint + w * (full - faint)).astype(np.uint8)


def _centres(grid: VoxelGrid) -> np.ndarray:
    return grid.centers_grid(grid.occupied_indices()).astype(np.float32)


def _mesh3d(meshes, color) -> rr.Mesh3D:
    """One Mesh3D of several Open3D triangle meshes (their own frame)."""
    vertices, triangles, offset = [], [], 0
    for mesh in meshes:
        vertices.append(np.asarray(mesh.vertices))
        triangles.append(np.asarray(mesh.triangles) + offset)
        offset += len(mesh.vertices)
    return rr.Mesh3D(
        vertex_positions=np.concatenate(vertices).astype(np.float32),
        triangle_indices=np.concatenate(triangles).astype(np.uint32),
        albedo_factor=color,
    )


def _link_mesh(shapes) -> rr.Mesh3D | None:
    """One Mesh3D (link frame) of a link's collision shapes (CollisionShape.to_mesh applies each
    shape's T_link_shape); None for a link without shapes."""
    if not shapes:
        return None
    return _mesh3d([shape.to_mesh() for shape in shapes], (180, 180, 190, 255))
