"""Benchmarks print figures (never timed asserts): their output shape is checked here."""

from __future__ import annotations

from server.bench import kinematics
from server.bench._stats import summarize


def test_stats_summary():
    """median/p99/max of known durations come out in microseconds."""
    s = summarize([1000 * k for k in range(1, 101)])
    assert s.median_us == 50.5 and s.max_us == 100.0 and 99 <= s.p99_us <= 100 and s.n == 100


def test_kinematics_benchmark_reports_every_figure(robot):
    """bench kinematics returns FK/IK medians and p99, batch throughput and FK iteration counts."""
    r = kinematics.run(robot, n=200, batch=2000)
    for key in ("fk_warm", "fk_cold", "ik_single"):
        assert r[key]["median_us"] > 0 and r[key]["p99_us"] >= r[key]["median_us"]
    assert r["ik_batch_poses_per_s"] > 0
    it = r["fk_iterations_sine_1khz"]
    assert it["samples"] == 10000 and 1 <= it["median"] <= it["max"] <= 5
    assert "FK, warm-started" in kinematics.report(r)


def test_control_benchmark_times_every_law(robot):
    """bench control times the full ControlCycle step of each of the nine laws, both model routes (median <= p99)."""
    from server.bench import control
    from server.control import BUILTIN_CONTROLLERS

    r = control.run(robot, n=200, seconds=1.0)
    assert [row["controller"] for row in r["laws"]] == [cls.name for cls in BUILTIN_CONTROLLERS] * 2
    assert {row["route"] for row in r["laws"]} == {"direct", "regressor"}
    for row in r["laws"]:
        assert 0 < row["median_us"] <= row["p99_us"] <= row["max_us"] and row["n"] == 200
    assert r["worst_median_us"] == max(row["median_us"] for row in r["laws"])
    text = control.report(r)
    assert "paden-panja" in text and "target" in text


def test_scripts_benchmark_times_a_period_of_each_reference_in_turns(robot):
    """bench scripts: a whole loop period for each motion-script reference, every round, and the
    observer's and the live washout's calls; the streamed and guarded periods do more than the
    hold (their sources run), so they cannot all be one number."""
    from server.bench import scripts

    r = scripts.run(robot, rounds=2, periods=300, calls=500)
    assert set(r["periods"]) == set(scripts.CONDITIONS)
    for c, st in r["periods"].items():
        assert st["n"] == 2 * r["periods_per_turn"] and 0 < st["median_us"] <= st["p99_us"], c
        assert len(r["round_medians_us"][c]) == 2
    assert set(r["calls"]) == {"MomentumObserver.update", "ClassicalWashout.step (live cue)"}
    text = scripts.report(r)
    assert all(c in text for c in scripts.CONDITIONS) and "vs the hold" in text


def test_supervision_benchmark_times_each_per_cycle_call(robot):
    """bench supervision times the interface, supervisor, workspace check, jog, shm and command drain."""
    from server.bench import supervision

    r = supervision.run(robot, n=300)
    labels = set(r["calls"])
    assert {"hardware read+set_command+write", "supervisor.update+gate", "shm publish",
            "commands drain (empty queue)", "status query answered by the loop"} <= labels
    for st in r["calls"].values():
        assert 0 < st["median_us"] <= st["p99_us"] <= st["max_us"]
    assert all(label in supervision.report(r) for label in labels)


def test_loop_benchmark_rounds_take_turns_and_report_every_figure(robot):
    """bench loop in 2 short rounds: the bare loop's every period, both loop phases, memory per
    process, a full recording; the report names the rounds."""
    from server.bench import loop

    r = loop.run(robot, seconds=2.0, rounds=2)
    assert r["rounds"] == 2 and r["bare_cycles"] == 2000 and len(r["memory_per_process"]) == 2
    for p in ("bare_", "quiet_", "busy_", ""):
        assert r[p + "jitter_p50_us"] <= r[p + "jitter_p99_us"] <= r[p + "jitter_max_us"]
    assert r["quiet_cycles"] >= 1900 and r["busy_cycles"] >= 1900
    assert r["recorded_samples"] >= 1900 and r["recorded_lost"] == 0 and r["snapshot_reads"] > 0
    assert r["numba_compiled_in_loop"] == 0 and r["rss_max_mb"] >= r["rss_start_mb"] > 0
    assert "2 rounds taking turns" in loop.report(r)


def test_abuse_benchmark_runs_every_pattern_and_the_estop_latches_under_each(robot):
    """bench abuse, half a second per pattern: every pattern ran (and sent something where it sends), the loop
    never faulted, no record was lost, and the e-stop latched within 3 periods under each."""
    from server.bench import abuse

    r = abuse.run(robot, seconds=0.5, rounds=1)
    assert set(r["patterns"]) == set(abuse.PATTERNS)
    for name, p in r["patterns"].items():
        assert p["cycles"] > 300, name
        assert p["fault_records"] == 0 and p["lost_records"] == 0, (name, p)
        assert 0 <= p["estop_latency_periods"] <= 3, (name, p)
        if name not in ("quiet", "plans"):
            assert p["sent"] > 0, (name, p)
    assert r["patterns"]["gains"]["refused"] == r["patterns"]["gains"]["sent"]  # kp = 1e8 is never accepted
    assert "e-stop" in abuse.report(r)
