"""What every recorded log is read through (:class:`LogSource`) and :func:`open_log`, which picks
the reader of a log's format: a version-1 log, a TUM RGB-D folder or a ROS bag.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Protocol, runtime_checkable

from clasp_perception.errors import ClaspError
from clasp_perception.io.bag import BagOptions, BagReader, is_bag
from clasp_perception.io.log_v1 import LogMeta, LogReader
from clasp_perception.io.tum import TumReader
from clasp_perception.types import CameraIntrinsics, RGBDFrame


@runtime_checkable
class LogSource(Protocol):
    """A recorded log as the pipeline reads it (LogReader, TumReader, BagReader): its ``path``, the
    camera's ``intrinsics``, the frames in time order, their count, what the log holds (``meta``;
    None for a format without robot or masks, TUM) and its ground-truth objects (None without)."""

    @property
    def path(self) -> Path: ...

    @property
    def intrinsics(self) -> CameraIntrinsics: ...

    @property
    def meta(self) -> LogMeta | None: ...

    def frames(self) -> Iterator[RGBDFrame]: ...

    def __len__(self) -> int: ...

    def groundtruth(self) -> list[dict] | None: ...


def open_log(path: str | Path, bag: BagOptions | None = None) -> LogSource:
    """A BagReader for a ROS bag (see :func:`clasp_perception.io.bag.is_bag`) read with ``bag``
    (None = defaults), a LogReader for a folder with meta.json, a TumReader for a TUM RGB-D folder
    (rgb.txt and depth.txt, no meta.json); ClaspError otherwise, and for bag options given with a
    log that is no bag."""
    path = Path(path)
    if is_bag(path):
        return BagReader(path, bag)
    if bag is not None and bag.given():
        raise ClaspError(f"{', '.join(bag.given())}: for ROS bags only, and this is no bag", path)
    if not (path / "meta.json").exists() and (path / "rgb.txt").is_file() and (path / "depth.txt").is_file():
        return TumReader(path)
    return LogReader(path)
