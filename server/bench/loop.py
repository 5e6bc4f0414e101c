"""``prs3 bench loop``: period jitter, overruns, compute time and memory of the control process.

In one run, each for ``seconds``:

1. a bare timer loop (:class:`PeriodicTimer`, no work) in its own process under the same
   real-time settings: what this machine gives any loop (VM stalls included);
2. the control process on the sim backend at the robot's period, following sine
   trajectories, with a quiet front end (heartbeat, a light history drain once a second);
3. the same with a busy front end: snapshots read in a tight loop and the history recorded
   to a run file at full rate.

Jitter and compute come from the loop's own history records (``late``, ``compute``), so
every period counts; the per-stage breakdown is the loop's cumulative histogram. The
control process's resident memory is read from /proc at the start, every half second
(its maximum) and at the end.

The front end (this process: its recorder, snapshot reader and heartbeat threads) is pinned
to the CPUs the loop is not pinned to, as a deployment would do: the loop owns its CPU.
Each phase also reports the hypervisor's steal time on the loop's CPU (/proc/stat): on a
virtual machine the periods late by milliseconds come with it, and it varies from one
phase to the next, so compare late counts with it in view (and run the benchmark twice).
A fault during a phase (a safety limit tripping) is counted with its cause and recovered
from (reset, home, enable), so that the rest of the phase still measures a working loop.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from server.model import Robot

__all__ = ["report", "run"]


def _bare(seconds: float, period: float, out: Any) -> None:
    from server.control.realtime import configure_realtime
    from server.control.timing import PeriodicTimer

    report = configure_realtime()
    timer = PeriodicTimer(period)
    timer.start()
    n = int(seconds / period)
    late = np.empty(n)
    for k in range(n):
        late[k] = timer.wait().lateness
    out.put({**_jitter(late), "overruns": timer.overruns, "realtime": list(report.notes)})


def _jitter(late: np.ndarray, prefix: str = "") -> dict[str, float]:
    us = np.maximum(late, 0.0) * 1e6
    if us.size == 0:
        return {}
    return {f"{prefix}jitter_p50_us": float(np.percentile(us, 50)), f"{prefix}jitter_p99_us": float(np.percentile(us, 99)),
            f"{prefix}jitter_max_us": float(us.max()), f"{prefix}late_over_2ms": int(np.sum(us > 2000.0)),
            f"{prefix}cycles": int(us.size)}


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


def _steal_ms() -> dict[int, float]:
    """Time the hypervisor took each CPU away so far (/proc/stat "steal") [ms]; {} off Linux."""
    try:
        hz = os.sysconf("SC_CLK_TCK")
        out = {}
        for line in Path("/proc/stat").read_text().splitlines():
            f = line.split()
            if f[0].startswith("cpu") and f[0] != "cpu" and len(f) > 8:
                out[int(f[0][3:])] = int(f[8]) * 1000.0 / hz
        return out
    except (OSError, ValueError, IndexError):
        return {}


def _steal_since(before: dict[int, float], cpu: int) -> float:
    after = _steal_ms()
    return after.get(cpu, math.nan) - before.get(cpu, math.nan)


def _pin_front_end(loop_pid: int) -> list[int]:
    """Pin every thread of this process to the CPUs other than the loop's; the CPUs used."""
    try:
        loop_cpus = os.sched_getaffinity(loop_pid)
        others = set(os.sched_getaffinity(0)) - set(loop_cpus)
        if not others:
            return sorted(os.sched_getaffinity(0))
        for tid in os.listdir("/proc/self/task"):
            try:
                os.sched_setaffinity(int(tid), others)
            except OSError:
                pass
        return sorted(others)
    except (OSError, AttributeError):
        return []


class _Phase:
    """Drains the history (into a list of late/compute arrays) and keeps a trajectory running."""

    def __init__(self, client: Any, trajectory: Any, rss: list[float] | None = None) -> None:
        self.client, self.trajectory = client, trajectory
        self.late: list[np.ndarray] = []
        self.compute: list[np.ndarray] = []
        self.overruns = [None, None]
        self.faults: list[str] = []
        self.rss = rss if rss is not None else []

    def take(self, records: np.ndarray) -> None:
        if len(records):
            self.late.append(records["late"].copy())
            self.compute.append(records["compute"].copy())
            if self.overruns[0] is None:
                self.overruns[0] = int(records["overruns"][0])
            self.overruns[1] = int(records["overruns"][-1])

    def keep_moving(self) -> None:
        from server.control.safety import SafetyState

        c = self.client
        self.rss.append(_rss_mb(c.state.owner_pid))
        state = c.safety_state()
        if state is SafetyState.READY:
            c.run_trajectory(self.trajectory, "bench sine")
        elif state in (SafetyState.FAULT, SafetyState.ESTOP):
            self.faults.append(str(c.status()["cause"]))
            self.faults.extend(_to_ready(c))

    def figures(self, prefix: str) -> dict[str, float]:
        late = np.concatenate(self.late) if self.late else np.zeros(0)
        comp = np.concatenate(self.compute) * 1e6 if self.compute else np.zeros(0)
        out = _jitter(late, prefix)
        if comp.size:
            out[f"{prefix}compute_p50_us"] = float(np.percentile(comp, 50))
            out[f"{prefix}compute_p99_us"] = float(np.percentile(comp, 99))
            out[f"{prefix}compute_max_us"] = float(comp.max())
        out[f"{prefix}overruns"] = (self.overruns[1] or 0) - (self.overruns[0] or 0)
        out[f"{prefix}faults"] = list(self.faults)
        return out


def _to_ready(client: Any, attempts: int = 3) -> list[str]:
    """Reset if latched, home at the parked pose, enable, slider move to home; retried when a
    limit trips on the way (a long VM stall mid-move). The causes of those trips."""
    from server.control.safety import SafetyState

    causes: list[str] = []
    for _ in range(attempts):
        if client.safety_state() in (SafetyState.FAULT, SafetyState.ESTOP):
            time.sleep(1.5)  # 0 V: the platform sinks onto its stops, where homing expects it
            client.reset()
        client.home()
        client.enable()
        client.move_sliders(client.robot.home.sliders, duration=0.5, max_speed=0.1)
        try:
            client.wait_state("ready", 20)
            return causes
        except TimeoutError:
            causes.append(str(client.status()["cause"]))
    raise RuntimeError(f"the loop did not reach ready at home: {', '.join(causes)}")


def _watch(phase: _Phase, seconds: float) -> None:
    """Drain the history into the phase's statistics and keep the platform moving."""
    reader = phase.client.reader("latest")
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.5)
        phase.take(reader.drain())
        phase.keep_moving()
    phase.take(reader.drain())


def _quiet(phase: _Phase, seconds: float) -> None:
    _watch(phase, seconds)


def _busy(phase: _Phase, seconds: float, path: Path) -> dict[str, int]:
    client = phase.client
    stop = threading.Event()
    reads = [0]

    def hammer() -> None:
        while not stop.is_set():
            client.snapshot()
            reads[0] += 1

    thread = threading.Thread(target=hammer, daemon=True)
    with client.record(path, {"benchmark": "loop"}, poll_interval=0.001) as rec:
        thread.start()
        _watch(phase, seconds)
        stop.set()
        thread.join()
    return {"snapshot_reads": reads[0], "recorded_samples": rec.samples, "recorded_lost": rec.lost,
            "recorded_gaps": rec.gaps}


def run(robot: Robot, *, seconds: float = 60.0) -> dict[str, Any]:
    """Bare timer loop, then the control process with a quiet and a busy front end."""
    from server.control.client import LoopClient
    from server.control.loop import LoopOptions
    from server.control.trajectories import Sine

    period = robot.params.control.period
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    bare = ctx.Process(target=_bare, args=(seconds, period, q))
    steal0 = _steal_ms()
    bare.start()
    bare_out = q.get()
    rt_cpu = max(os.sched_getaffinity(0))  # where configure_realtime pins (the last CPU)
    bare_steal = _steal_since(steal0, rt_cpu)
    bare.join()
    out: dict[str, Any] = {"seconds": seconds, "period_s": period, "load_average_start": list(os.getloadavg())}
    out.update({f"bare_{k}": v for k, v in bare_out.items() if k != "realtime"})
    out["bare_steal_ms"] = bare_steal
    out["realtime"] = bare_out["realtime"]
    client = LoopClient.start(LoopOptions(name=f"prs3_bench_{os.getpid()}", heartbeat_timeout=5.0), robot=robot)
    try:
        pid = client.state.owner_pid
        out["front_end_cpus"] = _pin_front_end(pid)
        out["loop_cpus"] = sorted(os.sched_getaffinity(pid))
        out["setup_faults"] = _to_ready(client)
        sine = Sine((robot.params.geometry.home_heave, 0.0, 0.0), "heave", 0.01, 0.5, cycles=5, fade=1.0)
        out["rss_start_mb"] = _rss_mb(pid)
        rss = [out["rss_start_mb"]]
        quiet = _Phase(client, sine, rss)
        loop_cpu = max(out["loop_cpus"])
        steal0 = _steal_ms()
        _quiet(quiet, seconds)
        out["quiet_steal_ms"] = _steal_since(steal0, loop_cpu)
        with tempfile.TemporaryDirectory() as tmp:
            busy = _Phase(client, sine, rss)
            steal0 = _steal_ms()
            out.update(_busy(busy, seconds, Path(tmp) / "bench.parquet"))
            out["busy_steal_ms"] = _steal_since(steal0, loop_cpu)
        out["rss_end_mb"] = _rss_mb(pid)
        out["rss_max_mb"] = max(rss + [out["rss_end_mb"]])
        out["rss_growth_mb"] = out["rss_end_mb"] - out["rss_start_mb"]
        out["rss_ok"] = bool(out["rss_growth_mb"] < 5.0 and out["rss_max_mb"] < 200.0)
        out.update(quiet.figures("quiet_"))
        out.update(busy.figures("busy_"))
        both = _Phase(client, sine)
        both.late, both.compute = quiet.late + busy.late, quiet.compute + busy.compute
        both.overruns = [quiet.overruns[0], busy.overruns[1]]
        both.faults = quiet.faults + busy.faults
        out.update(both.figures(""))
        status = client.status()
        out["numba_compiled_in_loop"] = status["startup"].get("numba_compiled")
        out["stages_us"] = {k: v for k, v in status["timing"].items() if k.split("_")[0] not in
                            ("jitter", "late", "cycles", "overruns")}
        out["final_state"] = status["state"]
    finally:
        client.stop()
    out["load_average_end"] = list(os.getloadavg())
    return out


def report(r: dict[str, Any]) -> str:
    def line(label: str, p: str) -> str:
        return (f"{label:<26} jitter p50 {r[p + 'jitter_p50_us']:7.1f} us  p99 {r[p + 'jitter_p99_us']:7.1f} us  "
                f"max {r[p + 'jitter_max_us']:8.1f} us  late>2ms {r[p + 'late_over_2ms']:5d} "
                f"of {r[p + 'cycles']} ({100.0 * r[p + 'late_over_2ms'] / max(r[p + 'cycles'], 1):.3f}%)")

    def steal(p: str) -> str:
        v = r.get(p + "steal_ms", math.nan)
        return f"  steal {v:.0f} ms" if math.isfinite(v) else ""

    lines = [f"control loop at {1.0 / r['period_s']:g} Hz, {r['seconds']:g} s per phase; "
             f"load average {r['load_average_start'][0]:.2f} -> {r['load_average_end'][0]:.2f}",
             "real-time settings: " + "; ".join(r["realtime"]) +
             f"; loop on CPU {r.get('loop_cpus')}, front end on CPU {r.get('front_end_cpus')}",
             line("bare timer loop", "bare_") + f"  overruns {r['bare_overruns']}" + steal("bare_"),
             line("loop, quiet front end", "quiet_") + f"  overruns {r['quiet_overruns']}" + steal("quiet_"),
             line("loop, busy front end", "busy_") + f"  overruns {r['busy_overruns']}" + steal("busy_"),
             line("loop, both phases", "") + f"  overruns {r['overruns']}",
             f"compute per cycle (read..publish): p50 {r['compute_p50_us']:.1f} us  p99 {r['compute_p99_us']:.1f} us  "
             f"max {r['compute_max_us']:.1f} us   (steal: time the hypervisor took the loop's CPU away "
             f"during the phase)",
             "per stage p50/p99 [us]: " + ", ".join(
                 f"{s} {r['stages_us'][s + '_p50_us']:g}/{r['stages_us'][s + '_p99_us']:g}"
                 for s in ("read", "estimate", "control", "safety", "write", "publish", "commands", "total")),
             f"busy front end: {r['snapshot_reads']} snapshot reads, {r['recorded_samples']} samples recorded, "
             f"{r['recorded_lost']} lost, {r['recorded_gaps']} gaps",
             "faults during the phases: " + (", ".join(r["faults"]) if r["faults"] else "none") +
             f" (quiet {len(r['quiet_faults'])}, busy {len(r['busy_faults'])}; each reset and re-homed); "
             f"during set-up: {', '.join(r['setup_faults']) or 'none'}",
             f"control process RSS: {r['rss_start_mb']:.1f} MB at start, {r['rss_end_mb']:.1f} MB at end "
             f"(growth {r['rss_growth_mb']:+.2f} MB), max {r['rss_max_mb']:.1f} MB; target growth < 5 MB and "
             f"< 200 MB: {'met' if r['rss_ok'] else 'NOT met'}; kernels compiled in the loop: "
             f"{r['numba_compiled_in_loop']}; final state {r['final_state']}"]
    return "\n".join(lines)
