"""Reading and writing recorded logs (format v1, TUM RGB-D) and atomic output helpers."""

from clasp_perception.io.log_v1 import LogMeta, LogReader, LogWriter, RobotMeta, open_log
from clasp_perception.io.tum import TumReader

__all__ = ["LogMeta", "LogReader", "LogWriter", "RobotMeta", "TumReader", "open_log"]
