"""The perception front end from Python, as a perception stack would call it: one call per frame.

    python examples/perceive_api.py [LOG] [--rrd FILE]

Reads LOG (default: the bundled examples/multi_object_log), fuses every frame into per-object grids,
prints what each object's grids hold and, with --rrd, writes a rerun recording.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import Perception, PerceptionConfig
from clasp_perception.perception.segmentation import MaskSegmenter, TablePlaneClusterSegmenter, default_segmenter_name
from clasp_perception.perception.voxelize import GridConfig
from clasp_perception.recording import Recorder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", default=Path(__file__).parent / "multi_object_log")
    parser.add_argument("--rrd", default=None)
    args = parser.parse_args()

    log = open_log(args.log)
    segmenter = MaskSegmenter() if default_segmenter_name(log) == "masks" else TablePlaneClusterSegmenter()
    perception = Perception(segmenter, PerceptionConfig(grid=GridConfig(resolution=64, voxel_size=0.007)))
    recorder = Recorder(args.rrd) if args.rrd else None
    for frame in log.frames():  # in a live stack: each new RGBDFrame from the camera driver
        result = perception.add_frame(frame)
        if recorder:
            recorder.log_frame_result(result)
        print(f"t={frame.t:.2f}s: objects {result.segmentation.object_ids}")
    for obs in perception.observations():
        if recorder:
            recorder.log_observation(obs)
        occupied = int(obs.known_occupied.values.sum())
        free = int(obs.known_free.values.sum())
        n = obs.known_free.values.numel()
        print(
            f"obj_{obs.object_id}: {occupied} known-occupied, {free} known-free, {n - occupied - free} unknown voxels; "
            f"grid origin (world) {obs.T_world_grid[:3, 3].round(3).tolist()}"
        )
    if recorder:
        recorder.close()


if __name__ == "__main__":
    main()
