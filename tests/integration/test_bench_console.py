"""``prs3 bench console`` as a process: the shape and plausibility of its figures (never its speed).

Starts a console with a real-time control loop and a browser: run under ``flock /tmp/prs3-rt.lock``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from typing import Any

import pytest

from server.bench import console

_MAIN = "import sys; from server.cli import main; sys.exit(main(sys.argv[1:]))"


def _bench(*argv: str, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _MAIN, "bench", "console", *argv], capture_output=True, text=True,
                          timeout=timeout)


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@pytest.fixture(scope="module")
def short_run() -> dict[str, Any]:
    """One short run: 1 s per turn, one round, two viewers, as JSON."""
    done = _bench("--seconds", "1", "--rounds", "1", "--viewers", "2", "--json")
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


def test_loop_figures_cover_both_conditions(short_run):
    """Both the idle and the loaded turn report finite jitter, every period of about a second, and late counts."""
    period = short_run["period_s"]
    for kind in ("idle", "loaded"):
        loop = short_run[kind]
        assert 0.5 / period <= loop["cycles"] <= 5.0 / period
        assert 0.0 <= loop["jitter_p50_us"] <= loop["jitter_p99_us"] <= loop["jitter_max_us"]
        assert loop["jitter_p99_us_median"] == loop["jitter_p99_us_by_round"][0]
        assert 0 <= loop["late_over_2ms"] <= loop["cycles"] and loop["overruns"] >= 0
        assert len(loop["late_over_2ms_by_round"]) == 1


def test_stream_viewers_receive_sample_frames(short_run):
    """Every python viewer connected and received sample frames with a finite, non-negative latency."""
    v = short_run["stream_viewers"]
    assert v["connected"] == 2 and v["frames"] > 0 and not v["errors"]
    assert 0.0 < v["frame_hz_min"] <= v["frame_hz_median"] <= 2.0 * short_run["stream_rate_hz"]
    assert 0.0 <= v["latency_p50_ms"] <= v["latency_p95_ms"] <= v["latency_max_ms"] < 60_000.0


def test_browser_figures_are_measured_or_said_not_to_be(short_run):
    """The browser saw sample frames (latency and frame rates finite), or the output says why it was not measured."""
    b = short_run["browser"]
    if not b["measured"]:
        assert "not measured" in b["note"]
        assert short_run["targets"]["latency_p95"]["pass"] is None
        return
    assert b["samples"] > 0 and _finite(b["sample_hz"]) and b["sample_hz"] > 0
    assert _finite(b["raf_hz"]) and b["raf_hz"] > 0
    assert -1.0 <= b["latency_p50_ms"] <= b["latency_p95_ms"] <= b["latency_max_ms"] < 60_000.0
    assert b["by_round"][0]["streams"] >= 1


def test_targets_name_each_verdict(short_run):
    """Each target carries its bound and a pass or fail word (None only where the browser was not measured)."""
    t = short_run["targets"]
    assert set(t) == {"latency_p95", "fps", "loop_p99", "late_periods"}
    assert isinstance(t["late_periods"]["pass"], bool) and isinstance(t["loop_p99"]["pass"], bool)
    for verdict in t.values():
        assert verdict["target"] and verdict["pass"] in (True, False, None)


def test_report_prints_the_table_and_the_targets(short_run):
    """The text report names both conditions, the browser's latency line or why it is missing, and the targets."""
    text = console.report(short_run)
    assert "idle (0 viewers)" in text and "loaded (2 + browser)" in text and "targets (measured here):" in text
    assert ("loop sample -> page WebSocket" in text) or ("not measured" in text)
    assert ("pass" in text) or ("FAIL" in text)


@pytest.mark.parametrize(("argv", "message"), [
    (["--viewers", "0"], "--viewers = 0 must be an integer in [1, 100]"),
    (["--seconds", "1", "--rounds", "4"], "--seconds / --rounds = 0.25 [s] must be >= 0.5"),
])
def test_bad_options_are_refused_before_anything_starts(argv, message):
    """A bad --viewers or a too-short turn is a one-line error, exit code 2, before a console starts."""
    done = _bench(*argv, timeout=60.0)
    assert done.returncode == 2 and message in done.stderr


def test_viewers_option_belongs_to_the_console_benchmark():
    """--viewers on another benchmark is refused, naming the console benchmark."""
    done = subprocess.run([sys.executable, "-c", _MAIN, "bench", "kinematics", "--viewers", "3"], capture_output=True,
                          text=True, timeout=60.0)
    assert done.returncode == 2 and "--viewers applies to the console benchmark" in done.stderr


def test_without_playwright_the_browser_is_said_not_to_be_measured(monkeypatch, short_run):
    """With playwright not importable no browser starts, the note names the package, and the report says so."""
    monkeypatch.setitem(sys.modules, "playwright", None)
    monkeypatch.setitem(sys.modules, "playwright.sync_api", None)
    browser, why = console._open_browser()
    assert browser is None and "'playwright' is not installed" in why
    r = dict(short_run, browser={**console._browser_figures([]), "note": why})
    r["targets"] = console._verdicts(r)
    assert r["targets"]["latency_p95"]["pass"] is None and r["targets"]["fps"]["pass"] is None
    text = console.report(r)
    assert "'playwright' is not installed" in text and "not measured" in text
