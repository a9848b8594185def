"""Shared by the benchmarks: wall times of repeated calls after a warm-up."""

from __future__ import annotations

import time


def run_times(fn, repeats: int) -> list[float]:
    """Seconds of each of ``repeats`` calls of ``fn``, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times
