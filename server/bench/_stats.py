"""Timing statistics for the benchmarks (never used as asserts in tests)."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Stats", "summarize", "time_calls"]


@dataclass(frozen=True)
class Stats:
    """Per-call durations [µs]: median, p99, max, mean over ``n`` calls."""

    median_us: float
    p99_us: float
    max_us: float
    mean_us: float
    n: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def line(self, label: str) -> str:
        return (f"{label:<34} median {self.median_us:8.2f} us   p99 {self.p99_us:8.2f} us   "
                f"max {self.max_us:9.2f} us   (n={self.n})")


def summarize(durations_ns: np.ndarray) -> Stats:
    d = np.asarray(durations_ns, dtype=np.float64) / 1e3
    return Stats(float(np.median(d)), float(np.percentile(d, 99)), float(d.max()), float(d.mean()), int(d.size))


def time_calls(fn: Callable[[int], object], n: int, *, warmup: int = 100) -> Stats:
    """Time ``fn(k)`` for k in range(n), one perf_counter_ns pair per call."""
    for k in range(warmup):
        fn(k)
    out = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    enabled = gc.isenabled()
    gc.disable()  # a collection inside a timed call measures the collector, not the code
    try:
        for k in range(n):
            t0 = clock()
            fn(k)
            out[k] = clock() - t0
    finally:
        if enabled:
            gc.enable()
    return summarize(out)
