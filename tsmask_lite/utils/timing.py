"""Wall-clock timing for the notebooks and benchmarks: medians over repeats, after warm-up.

Timings are noisy and machine speed varies, so every number is a median of several runs; compare two
things only when they were measured in the same run.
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
    return _summary(times)


def _summary(times: list[float]) -> dict[str, float]:
    times = sorted(times)
    return {"median": statistics.median(times), "p10": times[int(0.1 * (len(times) - 1))],
            "p90": times[int(0.9 * (len(times) - 1))], "repeats": len(times)}


def interleaved_median_ms(fns: dict[str, Callable[[], object]], repeats: int = 20, warmup: int = 3,
                          threads: int | None = None) -> dict[str, dict[str, float]]:
    """``median_ms`` for several functions measured in turn: each of the ``repeats`` rounds runs every
    function once (the order rotating), so a change in the machine's load hits all of them alike and
    their ratios stay meaningful on a shared machine. Returns one ``median_ms``-style dict per name.
    """
    if repeats < 1 or warmup < 0:
        raise ValueError(f"repeats must be >= 1 and warmup >= 0, got {repeats} and {warmup}")
    names = list(fns)
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        for _ in range(warmup):
            for name in names:
                fns[name]()
        times: dict[str, list[float]] = {name: [] for name in names}
        for r in range(repeats):
            for name in names[r % len(names):] + names[:r % len(names)]:
                start = time.perf_counter()
                fns[name]()
                times[name].append((time.perf_counter() - start) * 1e3)
    finally:
        torch.set_num_threads(previous)
    return {name: _summary(values) for name, values in times.items()}


_REFERENCE_SMALL = torch.linspace(-1, 1, 64)
_REFERENCE_MATRIX = torch.linspace(-1, 1, 64 * 64).view(64, 64) / 64


def host_reference_work() -> float:
    """A fixed piece of work that stands for the host's speed, not the code's: 400 element-wise
    operations on 64 numbers, 20 products of 64 x 64 matrices and a 2,000-step Python loop, the mix of
    dispatch overhead and small compute that a batch-1 decoding pass is. Timed beside a benchmark, it
    tells whether two runs saw a machine of the same speed (machine speed varies from run to run)."""
    x, m = _REFERENCE_SMALL, _REFERENCE_MATRIX
    for _ in range(200):
        x = (x * 0.5).add_(0.25)
    for _ in range(20):
        m = m @ _REFERENCE_MATRIX
    total = sum(i * i for i in range(2000))
    return float(x[0]) + float(m[0, 0]) + total
