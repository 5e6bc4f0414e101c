"""Period timing of the real-time loop: absolute deadlines, sleep-then-spin, statistics.

The loop wakes at absolute deadlines t0 + k·T. It sleeps until ``spin`` before the deadline
(the OS may wake it late by tens of µs) and busy-waits the rest. After an overrun (woken more
than one period late) the deadline is re-synchronised to now + T: no burst of catch-up
cycles, and the controller is handed the true measured period.

Statistics are kept in fixed histograms (1 µs bins), so recording a period costs O(1) with
no allocation; percentiles are read off the cumulative counts by whoever publishes them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError

__all__ = ["Histogram", "PeriodicTimer", "STAGES", "TimingStats", "TimingSummary", "Wakeup", "percentile_of"]


class Histogram:
    """Counts of durations in 1 µs bins up to ``limit_us``; larger ones land in the last bin.

    The bins are also counted in blocks of :attr:`BLOCK` µs, so that a percentile costs a
    cumulative sum over the blocks and one over a block's bins (a few µs), not one over every
    bin: the loop answers a status query between two periods.

    Args:
        limit_us: top of the binned range [µs].
    """

    BLOCK = 128

    def __init__(self, limit_us: int = 20000) -> None:
        self.counts = np.zeros(limit_us + 1, dtype=np.int64)
        self.blocks = np.zeros(limit_us // self.BLOCK + 1, dtype=np.int64)
        self.max_us = 0.0
        self.total = 0

    def add(self, value_us: float) -> None:
        """Record one duration [µs] (negative values count as 0)."""
        v = value_us if value_us > 0.0 else 0.0
        i = int(v)
        last = self.counts.shape[0] - 1
        if i > last:
            i = last
        self.counts[i] += 1
        self.blocks[i // self.BLOCK] += 1
        self.total += 1
        if v > self.max_us:
            self.max_us = v

    def percentile(self, q: float) -> float:
        """The q-th percentile [µs] (bin upper edge), NaN when empty."""
        return self.percentiles(q)[0]

    def percentiles(self, *qs: float) -> tuple[float, ...]:
        """Several percentiles [µs] at once (one cumulative sum over the blocks), NaN when empty."""
        if self.total == 0:
            return tuple(math.nan for _ in qs)
        cum = np.cumsum(self.blocks)
        out = []
        for q in qs:
            rank = max(1, math.ceil(q / 100.0 * self.total))
            k = int(np.searchsorted(cum, rank))
            before = int(cum[k - 1]) if k else 0
            start = k * self.BLOCK
            fine = np.cumsum(self.counts[start:start + self.BLOCK])
            out.append(float(start + int(np.searchsorted(fine, rank - before)) + 1))
        return tuple(out)

    def count_above(self, value_us: float) -> int:
        """How many recorded durations lie above ``value_us`` (whole µs)."""
        i = min(int(value_us) + 1, self.counts.shape[0])
        k = -(-i // self.BLOCK)  # first whole block at or above bin i
        return int(self.counts[i:k * self.BLOCK].sum() + self.blocks[k:].sum())

    def fraction_above(self, value_us: float) -> float:
        """Share of recorded durations above ``value_us``."""
        if self.total == 0:
            return math.nan
        return self.count_above(value_us) / self.total

    def reset(self) -> None:
        self.counts[:] = 0
        self.blocks[:] = 0
        self.max_us = 0.0
        self.total = 0


def percentile_of(counts: npt.NDArray[np.int64], q: float) -> float:
    """q-th percentile [µs] of a 1 µs histogram (upper edge of the bin that reaches it)."""
    n = int(counts.sum())
    if n == 0:
        return math.nan
    cum = np.cumsum(counts)
    return float(np.searchsorted(cum, math.ceil(q / 100.0 * n)) + 1)


@dataclass(frozen=True, slots=True)
class Wakeup:
    """One wake-up of :meth:`PeriodicTimer.wait`.

    Attributes:
        now: wake-up time on the monotonic clock [s].
        dt: measured period since the previous wake-up [s] (pass it to the controller).
        lateness: now − deadline [s] (the jitter).
        overrun: woken more than one period late; the deadline was re-synchronised.
    """

    now: float
    dt: float
    lateness: float
    overrun: bool


@dataclass(frozen=True, slots=True)
class TimingSummary:
    """Period jitter statistics [µs] and counts."""

    cycles: int
    overruns: int
    jitter_p50_us: float
    jitter_p99_us: float
    jitter_max_us: float
    late_over_2ms: int


class PeriodicTimer:
    """Wakes at absolute deadlines every ``period`` [s].

    Args:
        period: T [s].
        spin: how long before each deadline to stop sleeping and busy-wait [s].
        clock: a monotonic clock in seconds (``time.perf_counter`` by default).
    """

    def __init__(self, period: float, *, spin: float = 2e-4, clock=time.perf_counter) -> None:
        if not (math.isfinite(period) and period > 0.0):
            raise ConfigError(f"period must be finite and > 0 [s], got {period!r}")
        self.period = float(period)
        self.spin = float(spin)
        self._clock = clock
        self._deadline = math.nan
        self._last = math.nan
        self.overruns = 0
        self.cycles = 0
        self.jitter = Histogram()

    def start(self) -> float:
        """Arm the timer: the first deadline is one period from now. Returns now [s]."""
        now = self._clock()
        self._deadline = now + self.period
        self._last = now
        self.overruns = 0
        self.cycles = 0
        self.jitter.reset()
        return now

    def wait(self) -> Wakeup:
        """Sleep, then spin, until the next deadline; re-sync after an overrun."""
        clock = self._clock
        deadline = self._deadline
        remaining = deadline - clock() - self.spin
        if remaining > 0.0:
            time.sleep(remaining)
        now = clock()
        while now < deadline:
            now = clock()
        late = now - deadline
        overrun = late > self.period
        if overrun:
            self.overruns += 1
            self._deadline = now + self.period
        else:
            self._deadline = deadline + self.period
        dt = now - self._last
        self._last = now
        self.cycles += 1
        self.jitter.add(late * 1e6)
        return Wakeup(now, dt, late, overrun)

    def summary(self) -> TimingSummary:
        """Jitter percentiles and counts so far."""
        j = self.jitter
        late2 = j.count_above(2000.0)
        return TimingSummary(self.cycles, self.overruns, j.percentile(50), j.percentile(99), j.max_us, late2)


STAGES = ("read", "estimate", "control", "safety", "write", "publish", "commands", "total")
"""Stages whose compute time the control loop measures [µs]."""


class TimingStats:
    """Histograms of period jitter and per-stage compute time, and their summary."""

    def __init__(self) -> None:
        self.jitter = Histogram()
        self.stages = {s: Histogram() for s in STAGES}
        self.overruns = 0
        self.cycles = 0

    def summary(self) -> dict[str, float]:
        """jitter_p50/p99/max_us, late_over_2ms, overruns, cycles and <stage>_p50/p99/max_us."""
        j = self.jitter
        j50, j99 = j.percentiles(50, 99)
        out = {"cycles": float(self.cycles), "overruns": float(self.overruns),
               "jitter_p50_us": j50, "jitter_p99_us": j99, "jitter_max_us": j.max_us,
               "late_over_2ms": float(j.count_above(2000.0))}
        for name, h in self.stages.items():
            out[f"{name}_p50_us"], out[f"{name}_p99_us"] = h.percentiles(50, 99)
            out[f"{name}_max_us"] = h.max_us
        return out
