"""``prs3 bench twin``: the digital twin's speed, a sweep's throughput, and the loop beside a sweep.

In ``rounds`` rounds, each:

1. twin speed (× real time) with one worker: twin jobs (a 1 Hz heave sine of 2 s, PD+G) sent
   one at a time to a local cluster with a worker per CPU (one worker busy); per run, the
   robot time over the run's wall time inside the worker;
2. twin speed with all workers: 2 jobs per worker sent at once; the aggregate (robot time of
   all the jobs over the batch's wall time) and per run;
3. sweep throughput: a grid sweep (6 candidates, the defaults and the best's rerun) on all
   workers, in runs per minute end to end (checks, scheduling, results);

then the real-time loop (SCHED_FIFO, pinned to the last CPU, the sim backend following heave
sines, as ``prs3 bench loop``) with this process pinned to the other CPUs and a twin engine
whose workers are pinned there too (:func:`server.twin.twin_cpus`): in each round an idle turn
and a turn while sweeps run back to back on the other CPUs, ``seconds / rounds`` each, their
order alternating. The loop's lateness comes from its own history records (every period):
jitter p50/p99/max, periods late by more than 2 ms, overruns; with the per-round p99s and
their median. On a 2-core machine the sweep beside the loop has one worker.

Figures are medians over the rounds' runs with the p99 (of the per-run wall time: the slow
tail) alongside; nothing here is a pass/fail assert.
"""

from __future__ import annotations

import math
import os
import threading
import time
from typing import Any

import numpy as np

from server.errors import ConfigError
from server.model import Robot

__all__ = ["report", "run"]

_TRAJECTORY_S = 2.0
"""Length of each benchmark twin job [s] (a 1 Hz heave sine, 2 cycles)."""


def _job(robot: Robot, label: str) -> Any:
    from server.control.trajectories import Sine
    from server.twin import TwinJob

    z = robot.params.geometry.home_heave
    sine = Sine((z, 0.0, 0.0), "heave", 0.01, 1.0, cycles=int(_TRAJECTORY_S), fade=0.5)
    return TwinJob.from_trajectory(robot, sine, controller="pd-g", label=label, trajectory="bench: heave sine 1 Hz",
                                   keep_records=False)


def _spec(robot: Robot) -> Any:
    from server.twin import SweepSpec

    return SweepSpec("pd-g", _job(robot, "sweep"), grid={"kp": [1.5e4, 3e4, 6e4], "kd": [1e3, 2e3]})


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def _twin_round(engine: Any, robot: Robot, k: int, out: dict[str, list[float]]) -> None:
    """One round of the twin figures on ``engine`` (every CPU)."""
    from server.twin import run_sweep

    for j in range(2):  # one worker busy: one job at a time
        r = engine.run(_job(robot, f"one-{k}-{j}"))
        out["one_speed"].append(r.speed)
        out["one_wall"].append(r.wall_s)
    jobs = [_job(robot, f"all-{k}-{j}") for j in range(2 * engine.workers)]
    t0 = time.perf_counter()
    results = engine.map(jobs)
    wall = time.perf_counter() - t0
    out["all_aggregate_speed"].append(sum(r.sim_s for r in results) / wall)
    out["all_speed"].extend(r.speed for r in results)
    out["all_wall"].extend(r.wall_s for r in results)
    sweep = run_sweep(engine, _spec(robot))
    out["sweep_runs_per_min"].append(60.0 * (len(sweep.rows) + 1) / sweep.wall_s)
    out["sweep_improvement"].append(sweep.improvement or math.nan)


def _sweeping(engine: Any, robot: Robot, stop: threading.Event, counts: list[int], errors: list[str]) -> None:
    from server.twin import run_sweep

    spec = _spec(robot)
    while not stop.is_set():
        try:
            result = run_sweep(engine, spec)
        except Exception as exc:  # reported, the turn goes on
            errors.append(f"{type(exc).__name__}: {exc}")
            return
        counts[0] += len(result.rows) + 1


def _loop_turns(robot: Robot, seconds: float, rounds: int, out: dict[str, Any]) -> dict[str, list[Any]]:
    """The loop's idle and sweep turns; returns the phases of each."""
    from server.bench.loop import _Phase, _pin_front_end, _set_affinity, _steal_ms, _steal_since, _to_ready, _watch
    from server.control.link.client import LoopClient
    from server.control.link.options import LoopOptions
    from server.control.trajectories import Sine
    from server.twin import TwinEngine

    each = seconds / rounds
    sine = Sine((robot.params.geometry.home_heave, 0.0, 0.0), "heave", 0.01, 0.5, cycles=5, fade=1.0)
    phases: dict[str, list[Any]] = {"idle": [], "sweep": []}
    steal = {"idle": 0.0, "sweep": 0.0}
    cpus = os.sched_getaffinity(0)
    client = LoopClient.start(LoopOptions(name=f"prs3_bt_{os.getpid()}", heartbeat_timeout=5.0), robot=robot)
    engine = None
    try:
        pid = client.state.owner_pid
        out["front_end_cpus"] = _pin_front_end(pid)
        out["loop_cpus"] = sorted(os.sched_getaffinity(pid))
        out["setup_faults"] = _to_ready(client, parked=True)
        loop_cpu = max(out["loop_cpus"])
        engine = TwinEngine(loop_cpu=loop_cpu)
        out["sweep_cpus"] = engine.cpus
        out["sweep_workers"] = engine.workers
        engine.warm()
        runs = [0]
        sweep_time = 0.0
        errors: list[str] = []
        for k in range(rounds):
            for kind in (("idle", "sweep") if k % 2 == 0 else ("sweep", "idle")):
                phase = _Phase(client, sine)
                steal0 = _steal_ms()
                if kind == "idle":
                    _watch(phase, each)
                else:
                    stop = threading.Event()
                    before = runs[0]
                    thread = threading.Thread(target=_sweeping, args=(engine, robot, stop, runs, errors),
                                              name="bench-twin-sweeps", daemon=True)
                    t0 = time.perf_counter()
                    thread.start()
                    _watch(phase, each)
                    stop.set()
                    thread.join()
                    sweep_time += time.perf_counter() - t0
                    out.setdefault("sweep_runs_by_turn", []).append(runs[0] - before)
                steal[kind] += _steal_since(steal0, loop_cpu)
                phases[kind].append(phase)
        out["beside_loop_runs"] = runs[0]
        out["beside_loop_runs_per_min"] = 60.0 * runs[0] / sweep_time if sweep_time > 0 else None
        out["sweep_errors"] = errors[:5]
        status = client.status()
        out["final_state"] = status.state.value
    finally:
        if engine is not None:
            engine.close()
        client.stop()
        _set_affinity(cpus)
    for kind, v in steal.items():
        out[f"{kind}_steal_ms"] = v if math.isfinite(v) else None
    return phases


def _loop_figures(phases: list[Any]) -> dict[str, Any]:
    from server.bench.loop import _Phase

    merged = _Phase(None, None)
    for p in phases:
        merged.late += p.late
        merged.compute += p.compute
        merged.overrun_count += p.overrun_count
        merged.faults += p.faults
    out: dict[str, Any] = dict(merged.figures(""))
    by_round = [p.figures("").get("jitter_p99_us") for p in phases]
    out["jitter_p99_us_by_round"] = by_round
    out["late_over_2ms_by_round"] = [p.figures("").get("late_over_2ms") for p in phases]
    p99s = [v for v in by_round if v is not None]
    out["jitter_p99_us_median"] = float(np.median(p99s)) if p99s else None
    return out


def run(robot: Robot, *, seconds: float = 20.0, rounds: int = 2) -> dict[str, Any]:
    """The twin's speed and throughput, then the loop idle and beside sweeps, in ``rounds`` rounds.

    Args:
        robot: the robot (its period, home pose).
        seconds: the loop's time in each condition (idle, beside sweeps) [s], split over the rounds.
        rounds: rounds of the twin figures and of the loop's two turns (order alternating).

    Raises:
        ConfigError: ``rounds`` or ``seconds / rounds`` out of bounds.
    """
    from server.twin import TwinEngine

    if not (isinstance(rounds, int) and 1 <= rounds <= 100):
        raise ConfigError(f"rounds must be a whole number in [1, 100], got {rounds!r}")
    if not (math.isfinite(seconds) and 0.5 <= seconds / rounds <= 3600.0):
        raise ConfigError(f"seconds / rounds = {seconds / rounds:g} [s] must be in [0.5, 3600] (each turn)")
    cpus = sorted(os.sched_getaffinity(0))
    out: dict[str, Any] = {"seconds": seconds, "rounds": rounds, "period_s": robot.params.control.period,
                           "trajectory_s": _TRAJECTORY_S, "cpus": cpus, "load_average_start": list(os.getloadavg())}
    twin: dict[str, list[float]] = {k: [] for k in ("one_speed", "one_wall", "all_speed", "all_wall",
                                                    "all_aggregate_speed", "sweep_runs_per_min", "sweep_improvement")}
    t0 = time.perf_counter()
    with TwinEngine(cpus=cpus) as engine:
        out["engine_start_s"] = time.perf_counter() - t0
        out["workers"] = engine.workers
        t1 = time.perf_counter()
        warm = engine.warm()
        out["worker_warm_s"] = time.perf_counter() - t1
        out["worker_warm_each_s"] = sorted(warm.values())
        for k in range(rounds):
            _twin_round(engine, robot, k, twin)
    for key in ("one_speed", "all_speed", "all_aggregate_speed", "sweep_runs_per_min"):
        out[f"{key}_median"] = _pct(twin[key], 50)
    for key in ("one_wall", "all_wall"):
        out[f"{key}_median_s"] = _pct(twin[key], 50)
        out[f"{key}_p99_s"] = _pct(twin[key], 99)
    out["sweep_improvement_median"] = _pct([v for v in twin["sweep_improvement"] if math.isfinite(v)], 50)
    out["twin_runs"] = {k: len(v) for k, v in twin.items() if k.endswith("speed") and k != "all_aggregate_speed"}
    out["by_round"] = {k: v for k, v in twin.items() if not k.endswith("wall")}
    phases = _loop_turns(robot, seconds, rounds, out)
    out["idle"] = _loop_figures(phases["idle"])
    out["sweep"] = _loop_figures(phases["sweep"])
    out["load_average_end"] = list(os.getloadavg())
    return out


def _num(v: Any, fmt: str = ".1f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def report(r: dict[str, Any]) -> str:
    """The twin's figures, then the loop's timing idle and beside sweeps, side by side."""
    idle, sweep = r["idle"], r["sweep"]
    each = r["seconds"] / r["rounds"]
    lines = [f"digital twin on CPUs {r['cpus']} ({r['workers']} workers, Dask local cluster started in "
             f"{r['engine_start_s']:.1f} s, workers warm in {r['worker_warm_s']:.1f} s); jobs: PD+G on a "
             f"{r['trajectory_s']:g} s heave sine at {1.0 / r['period_s']:g} Hz; {r['rounds']} round(s); load average "
             f"{r['load_average_start'][0]:.2f} -> {r['load_average_end'][0]:.2f}",
             f"twin speed, 1 worker:    median {_num(r['one_speed_median'])}x real time per run "
             f"(run wall median {_num(r['one_wall_median_s'], '.3f')} s, p99 {_num(r['one_wall_p99_s'], '.3f')} s; "
             f"{r['twin_runs']['one_speed']} runs)",
             f"twin speed, {r['workers']} workers:   aggregate median {_num(r['all_aggregate_speed_median'])}x real "
             f"time, per run median {_num(r['all_speed_median'])}x (run wall median "
             f"{_num(r['all_wall_median_s'], '.3f')} s, p99 {_num(r['all_wall_p99_s'], '.3f')} s; "
             f"{r['twin_runs']['all_speed']} runs)",
             f"sweep throughput ({r['workers']} workers, 6-candidate grid + defaults + best rerun): median "
             f"{_num(r['sweep_runs_per_min_median'], '.0f')} runs/min; by round "
             + ", ".join(_num(v, ".0f") for v in r["by_round"]["sweep_runs_per_min"]),
             f"real-time loop on CPU {r.get('loop_cpus')}, this process on {r.get('front_end_cpus')}, sweep workers "
             f"({r.get('sweep_workers')}) on {r.get('sweep_cpus')}; {each:g} s per turn, order alternating; sweeps "
             f"beside the loop: {r.get('beside_loop_runs')} runs "
             f"({_num(r.get('beside_loop_runs_per_min'), '.0f')}/min)",
             f"{'':38s} {'idle':>12s} {'beside sweeps':>14s}"]
    rows = [("loop jitter p99 [us], median of rounds", "jitter_p99_us_median", ".1f"),
            ("loop jitter p99 [us], all periods", "jitter_p99_us", ".1f"),
            ("loop jitter p50 [us]", "jitter_p50_us", ".1f"), ("loop jitter max [us]", "jitter_max_us", ".1f"),
            ("periods late > 2 ms", "late_over_2ms", "d"), ("periods measured", "cycles", "d"),
            ("overruns", "overruns", "d")]
    for label, key, fmt in rows:
        lines.append(f"{label:38s} {_num(idle.get(key), fmt):>12s} {_num(sweep.get(key), fmt):>14s}")
    lines.append(f"{'steal on the loop CPU [ms]':38s} {_num(r.get('idle_steal_ms'), '.0f'):>12s} "
                 f"{_num(r.get('sweep_steal_ms'), '.0f'):>14s}")
    lines.append("p99 by round [us]: idle " + ", ".join(_num(v) for v in idle["jitter_p99_us_by_round"]) +
                 "; beside sweeps " + ", ".join(_num(v) for v in sweep["jitter_p99_us_by_round"]))
    faults = idle.get("faults", []) + sweep.get("faults", [])
    lines.append("faults during the turns: " + (", ".join(faults) if faults else "none") +
                 f"; sweep errors: {', '.join(r.get('sweep_errors') or []) or 'none'}; final state "
                 f"{r.get('final_state')}")
    return "\n".join(lines)
