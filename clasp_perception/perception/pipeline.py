"""The perception front end as one object: frames in, per-object observations out."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.files import located
from clasp_perception.perception.segmentation import Segmentation, Segmenter
from clasp_perception.perception.voxelize import GridConfig, ObjectVolume, carve_limits, place_object_grid
from clasp_perception.types import ObjectObservation, RGBDFrame, check_camera_pose


@dataclass
class PerceptionConfig:
    """Settings of the front end; saved beside every result.

    grid: object grid placement and carving. min_object_points: objects seen with fewer valid
    pixels in their first frame get no grid. device: where grids are carved (cpu or cuda).
    point_spacing: metres; per object keep at most one measured point (the first) per cube of this
    side, so that ``points_world`` stays bounded on streams of any length (None: every point of
    every frame, growing with the frames).
    """

    grid: GridConfig = field(default_factory=GridConfig)
    min_object_points: int = 50
    device: str = "cpu"
    point_spacing: float | None = None

    def __post_init__(self):
        if self.point_spacing is not None and not self.point_spacing > 0:
            raise ClaspError(f"point_spacing must be a positive number of metres, got {self.point_spacing}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class FrameResult:
    """What one frame contributed: its segmentation and the (M, 3) world points of each object."""

    frame: RGBDFrame
    segmentation: Segmentation
    object_points: dict[int, np.ndarray]


class Perception:
    """Streams frames of a static scene into per-object known-occupied / known-free grids.

    Call :meth:`add_frame` per frame, then :meth:`observations` for the fused grids.
    """

    def __init__(self, segmenter: Segmenter, config: PerceptionConfig | None = None):
        self.segmenter = segmenter
        self.config = config or PerceptionConfig()
        self.volumes: dict[int, ObjectVolume] = {}

    def add_frame(self, frame: RGBDFrame) -> FrameResult:
        """Segment one frame and fuse its objects; ClaspError naming the frame if its camera lies
        too far out (types.check_camera_pose) or its rays through an object grid are not finite."""
        check_camera_pose(frame.T_world_camera, f"frame {frame.index}: T_world_camera")
        segmentation = self.segmenter.segment(frame)
        labels = segmentation.labels
        pts_world, pixels = frame.points_world(labels > 0)
        object_of_pixel = labels[pixels[:, 0], pixels[:, 1]]
        object_points = {oid: np.compress(object_of_pixel == oid, pts_world, axis=0) for oid in segmentation.object_ids}

        limits = carve_limits(frame.depth, self.config.grid.carve_margin).to(self.config.device)
        for oid, pts in object_points.items():
            volume = self.volumes.get(oid)
            if volume is None:
                if len(pts) < self.config.min_object_points:
                    continue
                T_world_grid = place_object_grid(
                    pts, frame.camera_position, self.config.grid, segmentation.support_height
                )
                volume = self.volumes[oid] = ObjectVolume(oid, T_world_grid, self.config.grid, self.config.device)
            try:
                volume.integrate(limits, frame.intrinsics, frame.T_world_camera, pts)
            except ClaspError as exc:
                raise ClaspError(f"frame {frame.index}: {exc}", exc.path, exc.line) from None
            if self.config.point_spacing is not None:
                volume.points = [thin_points(volume.points_world, self.config.point_spacing)]
        return FrameResult(frame, segmentation, object_points)

    def observation(self, object_id: int) -> ObjectObservation:
        """The fused grids of one object seen so far."""
        vol = self.volumes[object_id]
        return ObjectObservation(object_id, vol.known_occupied, vol.known_free, vol.points_world)

    def observations(self) -> list[ObjectObservation]:
        """The fused grids of every object seen so far, by id."""
        return [self.observation(oid) for oid in sorted(self.volumes)]


def thin_points(points: np.ndarray, spacing: float) -> np.ndarray:
    """The first of the points (M, 3) in each cube of side ``spacing`` (m) of the frame they are
    given in, in their order: (K, 3), K ≤ M."""
    cells = np.floor(points / spacing).astype(np.int64)
    _, first = np.unique(cells @ np.array([1 << 42, 1 << 21, 1], np.int64), return_index=True)
    return points[np.sort(first)]


def perceive_frames(frames, segmenter: Segmenter, config: PerceptionConfig | None = None) -> list[ObjectObservation]:
    """Run the front end over an iterable of frames; ClaspError if no object was found."""
    perception = Perception(segmenter, config)
    for frame in frames:
        perception.add_frame(frame)
    observations = perception.observations()
    if not observations:
        raise ClaspError("no objects found in the scene")
    return observations


def perceive_log(
    reader,
    segmenter: str | None = None,
    on_frame=None,
    progress=lambda frames: frames,
    config: PerceptionConfig | None = None,
):
    """Observations of a log's frames with ``config`` (None: the front end's defaults) and the
    named segmenter (None: the log's default), and that name. on_frame(result) sees each
    FrameResult (e.g. to record it); progress wraps the frame iteration. ClaspError naming the
    log if no object is found or a frame is refused."""
    from clasp_perception import registry
    from clasp_perception.perception.segmentation import default_segmenter_name

    name = segmenter or default_segmenter_name(reader)
    perception = Perception(registry.load("segmenters", name)(), config)
    for frame in progress(reader.frames()):
        with located(reader.path):
            result = perception.add_frame(frame)
        if on_frame is not None:
            on_frame(result)
    observations = perception.observations()
    if not observations:
        raise ClaspError(f"no objects found in the frames (segmenter '{name}')", reader.path)
    return observations, name


__all__ = ["FrameResult", "Perception", "PerceptionConfig", "perceive_frames", "perceive_log", "thin_points"]
