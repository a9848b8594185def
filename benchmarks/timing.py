"""Shared by the benchmarks: wall times of repeated calls after a warm-up."""

from __future__ import annotations

import time

import torch


def run_times(fn, repeats: int, device: str = "cpu") -> list[float]:
    """Seconds of each of ``repeats`` calls of ``fn``, after one warm-up call; on a CUDA
    ``device`` each call is timed up to the end of the work it queued."""
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else (lambda: None)
    fn()
    times = []
    for _ in range(repeats):
        sync()
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return times


def device_argument(parser) -> None:
    """--device cpu|cuda, refused when CUDA is asked for and there is none."""
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))


def check_device(parser, device: str) -> None:
    if device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available here")
