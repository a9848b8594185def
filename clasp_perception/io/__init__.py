"""Reading and writing recorded logs (format v1, TUM RGB-D, ROS bags) and atomic output helpers."""

from clasp_perception.io.log_v1 import LogMeta, LogReader, LogWriter, RobotMeta
from clasp_perception.io.source import LogSource, open_log
from clasp_perception.io.tum import TumReader

__all__ = ["LogMeta", "LogReader", "LogSource", "LogWriter", "RobotMeta", "TumReader", "open_log"]
