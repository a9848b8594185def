"""Live front end on a long stream: 10,000 frames through LiveEstimator.add_frame (frames only, no
robot), made by cycling the frames of a simulated log with advancing stamps (30 Hz).

Reports the live front end's frames/s (median over windows of 500 frames), its resident memory
(RSS) at frame 1,000 and at the last frame and the growth between them; beside it the batch front
end (perception.pipeline.perceive_frames, which keeps every frame's points) on the first
``--batch-frames`` of the same frames, and the bag read throughput (frames/s of BagReader.frames()
on a rosbag2 written with rosbags' Writer by tests/io/test_bag.py's ``bag_from_log`` from a log of
``--bag-frames`` of these frames).

    python benchmarks/live_stream.py [LOG] [--frames 10000] [--batch-frames 2000] [--bag-frames 100]
        [--device cpu|cuda]

Goals (issue 14): growth < 50 MB, >= 30 frames/s on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import statistics
import sys
import tempfile
import time
from itertools import cycle, islice
from pathlib import Path

from timing import check_device, device_argument

from clasp_perception.clasp.live import LiveConfig, LiveEstimator
from clasp_perception.io import LogWriter, open_log
from clasp_perception.io.bag import BagOptions, BagReader
from clasp_perception.perception.pipeline import perceive_frames
from clasp_perception.perception.segmentation import MaskSegmenter

REPO = Path(__file__).resolve().parents[1]
WINDOW = 500


def rss_mb() -> float:
    """Resident memory of this process (MB), from /proc/self/statm."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def stream(log: Path, n: int):
    """n frames cycling the log's frames, stamps 1/30 s apart (the images are shared, not copied)."""
    frames = list(open_log(log).frames())
    for k, frame in enumerate(islice(cycle(frames), n)):
        yield dataclasses.replace(frame, t=k / 30.0, index=k)


def bag_writer():
    """tests/io/test_bag.py's bag_from_log (a rosbag2 of a v1 log, written with rosbags)."""
    sys.path.insert(0, str(REPO / "tests"))
    spec = importlib.util.spec_from_file_location("test_bag", REPO / "tests" / "io" / "test_bag.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.bag_from_log


def bag_throughput(log: Path, n: int) -> float:
    reader = open_log(log)
    with tempfile.TemporaryDirectory() as tmp:
        cycled = Path(tmp) / "log"
        with LogWriter(cycled, reader.intrinsics, reader.T_world_camera, reader.meta.robot) as out:
            for frame in stream(log, n):
                out.add_frame(frame)
        bag = bag_writer()(cycled, Path(tmp) / "bag", joints=False)
        start = time.perf_counter()
        count = sum(1 for _ in BagReader(bag, BagOptions(mask_topic="/camera/mask")).frames())
        return count / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", default=REPO / "examples" / "shallow_box_log", type=Path)
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--batch-frames", type=int, default=2_000)
    parser.add_argument("--bag-frames", type=int, default=100)
    device_argument(parser)
    args = parser.parse_args()
    check_device(parser, args.device)

    config = LiveConfig()
    config.perception.device = args.device  # where the grids are carved
    live = LiveEstimator(None, MaskSegmenter(), config=config)
    rates, rss, window = [], {}, time.perf_counter()
    for frame in stream(args.log, args.frames):
        live.add_frame(frame)
        k = frame.index + 1
        if k % WINDOW == 0:
            now = time.perf_counter()
            rates.append(WINDOW / (now - window))
            window = now
        if k in (1_000, args.frames):
            rss[k] = rss_mb()
    live_rate = statistics.median(rates)

    start = time.perf_counter()
    perceive_frames(stream(args.log, args.batch_frames), MaskSegmenter(), dataclasses.replace(config.perception))
    batch_rate = args.batch_frames / (time.perf_counter() - start)
    bag_rate = bag_throughput(args.log, args.bag_frames)

    growth = rss[args.frames] - rss[1_000]
    points = sum(len(v.points_world) for v in live.perception.volumes.values())
    print(f"live front end: {live_rate:.1f} frames/s (median of {len(rates)} windows of {WINDOW}; "
          f"min {min(rates):.1f}, max {max(rates):.1f}); {points} points held")  # fmt: skip
    print(f"RSS: {rss[1_000]:.1f} MB at frame 1,000, {rss[args.frames]:.1f} MB at frame {args.frames:,}: "
          f"growth {growth:+.1f} MB (goal < 50)")  # fmt: skip
    print(f"batch front end (perceive_frames, {args.batch_frames} frames): {batch_rate:.1f} frames/s; "
          f"live / batch = {live_rate / batch_rate:.2f}")  # fmt: skip
    print(f"bag read (rosbag2 sqlite3, {args.bag_frames} frames): {bag_rate:.1f} frames/s")
    print(f"goal >= 30 frames/s: {'met' if live_rate >= 30 else 'not met'}")


if __name__ == "__main__":
    main()
