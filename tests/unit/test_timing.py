"""Loop timing (server.control.runtime.timing): deadlines, re-sync after overruns, histograms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.runtime.timing import Histogram, PeriodicTimer, percentile_of


class FakeClock:
    """A clock the test advances; sleeping advances it too."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-7  # every reading costs a little time, as a real clock does
        return self.t


def test_timer_keeps_absolute_deadlines(monkeypatch):
    """Deadlines are t0 + k·T: wake-ups do not drift even when each cycle does work."""
    clock = FakeClock()
    monkeypatch.setattr("server.control.runtime.timing.time.sleep", lambda s: setattr(clock, "t", clock.t + s))
    timer = PeriodicTimer(1e-3, spin=2e-4, clock=clock)
    t0 = timer.start()
    for _ in range(100):
        clock.t += 3e-4  # the cycle's work
        w = timer.wait()
        assert 0.0 <= w.lateness < 1e-6 and not w.overrun
    assert w.now == pytest.approx(t0 + 0.1, abs=1e-6)
    assert timer.summary().overruns == 0


def test_overrun_resyncs_without_catch_up_burst(monkeypatch):
    """A 5 ms stall counts one overrun, re-syncs the deadline, and reports the true period."""
    clock = FakeClock()
    monkeypatch.setattr("server.control.runtime.timing.time.sleep", lambda s: setattr(clock, "t", clock.t + s))
    timer = PeriodicTimer(1e-3, clock=clock)
    timer.start()
    timer.wait()
    clock.t += 5e-3  # a stall
    w = timer.wait()
    assert w.overrun and w.dt == pytest.approx(5e-3, rel=0.05)
    nxt = timer.wait()
    assert not nxt.overrun and nxt.dt == pytest.approx(1e-3, rel=0.01)  # no zero-length catch-up cycle
    s = timer.summary()
    assert s.overruns == 1 and s.late_over_2ms == 1 and s.cycles == 3


def test_histogram_percentiles():
    """Percentiles of the 1 µs histogram match numpy's on the same data to one bin."""
    rng = np.random.default_rng(9)
    data = rng.exponential(40.0, 10000)
    h = Histogram(limit_us=1000)
    for v in data:
        h.add(float(v))
    for q in (50, 99):
        assert abs(h.percentile(q) - np.percentile(data, q)) <= 1.5
    assert h.max_us == pytest.approx(data.max())
    assert h.fraction_above(100.0) == pytest.approx((data >= 101).mean(), abs=0.01)
    assert math.isnan(Histogram().percentile(50))


def test_histogram_blocks_give_the_flat_histograms_answers():
    """The blocked percentile and count_above equal the flat cumulative-sum answers (every q, every
    threshold, block edges and the overflow bin included)."""
    rng = np.random.default_rng(3)
    h = Histogram(limit_us=1000)
    for v in np.concatenate([rng.exponential(150.0, 5000), [0.0, 127.0, 128.0, 255.5, 999.0, 1000.0, 5e4]]):
        h.add(float(v))
    for q in np.linspace(0.01, 100.0, 397):
        assert h.percentile(q) == percentile_of(h.counts, q), q
    for x in [*range(0, 1002, 7), 126, 127, 128, 255, 256, 999, 1000]:
        assert h.count_above(x) == int(h.counts[min(x + 1, 1001):].sum()), x
    assert h.blocks.sum() == h.counts.sum() == h.total


def test_real_timer_runs_short_periods():
    """The real clock path: 50 periods of 1 ms take about 50 ms and count every cycle."""
    timer = PeriodicTimer(1e-3)
    t0 = timer.start()
    for _ in range(50):
        w = timer.wait()
    assert w.now - t0 == pytest.approx(0.05, abs=0.02)
    assert timer.summary().cycles == 50


def test_bad_period_refused():
    """A non-positive period is refused with its unit."""
    with pytest.raises(ValueError, match=r"\[s\]"):
        PeriodicTimer(0.0)


class _FakeLibc:
    """mlockall that refuses MCL_ONFAULT (EINVAL, as a kernel older than 4.4 does) or accepts it."""

    def __init__(self, onfault_ok: bool) -> None:
        self.onfault_ok = onfault_ok
        self.calls: list[int] = []
        self.mallopt_calls: list[tuple[int, int]] = []

    def mallopt(self, param: int, value: int) -> int:
        self.mallopt_calls.append((param, value))
        return 1

    def mlockall(self, flags: int) -> int:
        self.calls.append(flags)
        if flags & 4 and not self.onfault_ok:
            return -1  # errno EINVAL (the test's get_errno)
        return 0


@pytest.mark.parametrize("onfault_ok", [True, False])
def test_memory_is_locked_on_fault_with_a_clean_fallback(monkeypatch, onfault_ok):
    """mlockall(CURRENT|FUTURE|ONFAULT) first (no populating every mapped library); where the
    kernel refuses ONFAULT, plain CURRENT|FUTURE, and the report says which."""
    from server.control.runtime import realtime

    libc = _FakeLibc(onfault_ok)
    monkeypatch.setattr(realtime.ctypes, "CDLL", lambda *a, **k: libc)
    monkeypatch.setattr(realtime.ctypes, "get_errno", lambda: 0 if onfault_ok else 22)
    monkeypatch.setattr(realtime.os, "sched_setscheduler", lambda *a: None)
    monkeypatch.setattr(realtime.os, "sched_setaffinity", lambda *a: None)
    report = realtime.configure_realtime(disable_gc=False)
    assert report.memory_locked
    assert libc.calls == ([1 | 2 | 4] if onfault_ok else [1 | 2 | 4, 1 | 2])
    note = next(n for n in report.notes if "mlockall" in n)
    assert ("MCL_ONFAULT)" in note) if onfault_ok else ("MCL_ONFAULT refused" in note)
    # fixed malloc thresholds (no dynamic raise): large freed blocks go back to the OS
    assert libc.mallopt_calls == [(-3, realtime.MMAP_THRESHOLD), (-1, 2 * realtime.MMAP_THRESHOLD)]
