"""Wall-clock timing for the notebooks and benchmarks: medians over repeats, after warm-up.

This machine is shared and noisy, so every number is a median of several runs; compare two things
only when they were measured in the same run.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch


def median_ms(fn: Callable[[], object], repeats: int = 20, warmup: int = 3, threads: int | None = None) -> dict[str, float]:
    """Run ``fn`` ``warmup`` times, then ``repeats`` times; the median, 10th and 90th percentile in ms.

    ``threads`` sets torch's thread count for the measurement and restores it afterwards.
    """
    if repeats < 1 or warmup < 0:
        raise ValueError(f"repeats must be >= 1 and warmup >= 0, got {repeats} and {warmup}")
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        for _ in range(warmup):
            fn()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            times.append((time.perf_counter() - start) * 1e3)
    finally:
        torch.set_num_threads(previous)
    times.sort()
    return {"median": statistics.median(times), "p10": times[int(0.1 * (len(times) - 1))],
            "p90": times[int(0.9 * (len(times) - 1))], "repeats": repeats}
