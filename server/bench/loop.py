"""``prs3 bench loop``: period jitter, overruns, compute time and memory of the control process.

In one run, each for ``seconds``:

1. a bare timer loop (:class:`PeriodicTimer`, no work) in its own process under the same
   real-time settings: what this machine gives any loop (VM stalls included);
2. the control process on the sim backend at the robot's period, following sine
   trajectories, with a quiet front end (heartbeat, a light history drain twice a second);
3. the same with a busy front end: snapshots read in a tight loop and the history recorded
   to a run file at full rate.

With ``rounds`` > 1 (``prs3 bench loop --rounds N``) the three take turns in N rounds,
their order rotating, so that a virtual machine's slow spells fall on all three alike
(one after the other, the bare loop's late count and the loop's differ by as much as the
hypervisor's steal time does from one ten-minute stretch to the next).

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

from server.control.runtime.realtime import resident_memory
from server.errors import ConfigError, SafetyError
from server.model import Robot
from server.runs import record

__all__ = ["report", "run"]


def _bare(seconds: float, period: float, out: Any) -> None:
    from server.control.runtime.realtime import configure_realtime
    from server.control.runtime.timing import PeriodicTimer

    report = configure_realtime()
    timer = PeriodicTimer(period)
    timer.start()
    n = int(seconds / period)
    late = np.empty(n)
    for k in range(n):
        late[k] = timer.wait().lateness
    out.put({"late": late, "overruns": timer.overruns, "realtime": list(report.notes)})


def _jitter(late: np.ndarray, prefix: str = "") -> dict[str, float]:
    us = np.maximum(late, 0.0) * 1e6
    if us.size == 0:
        return {}
    return {f"{prefix}jitter_p50_us": float(np.percentile(us, 50)),
            f"{prefix}jitter_p99_us": float(np.percentile(us, 99)),
            f"{prefix}jitter_max_us": float(us.max()), f"{prefix}late_over_2ms": int(np.sum(us > 2000.0)),
            f"{prefix}cycles": int(us.size)}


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


def _set_affinity(cpus: set[int]) -> None:
    """Every thread of this process onto ``cpus``."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except OSError:
            pass


def _pin_front_end(loop_pid: int) -> list[int]:
    """Pin every thread of this process to the CPUs other than the loop's; the CPUs used."""
    try:
        loop_cpus = os.sched_getaffinity(loop_pid)
        others = set(os.sched_getaffinity(0)) - set(loop_cpus)
        if not others:
            return sorted(os.sched_getaffinity(0))
        _set_affinity(others)
        return sorted(others)
    except (OSError, AttributeError):
        return []


class _Phase:
    """Drains the history (into a list of late/compute arrays) and keeps a trajectory running.

    Figures accumulate over the control processes it is attached to in turn (:meth:`attach`).
    """

    def __init__(self, client: Any, trajectory: Any, rss: list[float] | None = None) -> None:
        self.client, self.trajectory = client, trajectory
        self.late: list[np.ndarray] = []
        self.compute: list[np.ndarray] = []
        self.overrun_count = 0
        self._last_overruns: int | None = None
        self.faults: list[str] = []
        self.rss = rss if rss is not None else []

    def attach(self, client: Any, rss: list[float]) -> None:
        """Go on with another control process (its overrun counter starts afresh)."""
        self.client, self.rss, self._last_overruns = client, rss, None

    def take(self, records: np.ndarray) -> None:
        if len(records):
            self.late.append(records["late"].copy())
            self.compute.append(records["compute"].copy())
            counts = records["overruns"].astype(np.int64)
            first = int(counts[0]) if self._last_overruns is None else self._last_overruns
            self.overrun_count += int(counts[-1]) - first
            self._last_overruns = int(counts[-1])

    def keep_moving(self) -> None:
        from server.control.safety.supervisor import SafetyState

        c = self.client
        self.rss.append(resident_memory(c.state.owner_pid)["rss"])
        state = c.safety_state()
        if state is SafetyState.READY:
            c.run_trajectory(self.trajectory, "bench sine")
        elif state in (SafetyState.FAULT, SafetyState.ESTOP):
            self.faults.append(c.status().cause)
            self.faults.extend(_to_ready(c))

    def figures(self, prefix: str) -> dict[str, Any]:
        late = np.concatenate(self.late) if self.late else np.zeros(0)
        comp = np.concatenate(self.compute) * 1e6 if self.compute else np.zeros(0)
        out: dict[str, Any] = _jitter(late, prefix)
        if comp.size:
            out[f"{prefix}compute_p50_us"] = float(np.percentile(comp, 50))
            out[f"{prefix}compute_p99_us"] = float(np.percentile(comp, 99))
            out[f"{prefix}compute_max_us"] = float(comp.max())
        out[f"{prefix}overruns"] = self.overrun_count
        out[f"{prefix}faults"] = list(self.faults)
        return out


def ready_at_home(client: Any, *, parked: bool = False) -> None:
    """From whatever state to ready at the home pose: reset (a category-1 stop brakes first),
    home if the homing was lost, enable, slider move to home.

    Args:
        parked: the platform is known to rest on its lower stops (a loop just started on the
            virtual robot): home at that known pose. Otherwise a lost homing is redone at the
            hard stops, since holding brakes keep a stopped platform wherever it stopped.
    """
    from server.control.safety.supervisor import SafetyState

    deadline = time.monotonic() + 20.0
    while client.safety_state() in (SafetyState.FAULT, SafetyState.ESTOP):
        if client.reset().accepted:
            break
        if time.monotonic() > deadline:
            raise SafetyError(f"the loop could not be reset: {client.status().cause}")
        time.sleep(0.1)
    if client.safety_state() is SafetyState.IDLE:
        if not client.status().homed:
            if parked:
                client.home()
            else:
                client.home("hard_stop")
                client.wait_state("idle", 60)
        client.enable()
    if client.safety_state() is SafetyState.RUNNING:
        client.stop_motion()
    client.move_sliders(client.robot.home.sliders, duration=0.5, max_speed=0.1)
    client.wait_state("ready", 20)


def _to_ready(client: Any, attempts: int = 3, *, parked: bool = False) -> list[str]:
    """:func:`ready_at_home`, retried when a limit trips on the way (a long VM stall mid-move).
    The causes of those trips."""
    causes: list[str] = []
    for k in range(attempts):
        try:
            ready_at_home(client, parked=parked and k == 0)
            return causes
        except (TimeoutError, SafetyError):
            causes.append(client.status().cause)
    raise SafetyError(f"the loop did not reach ready at home: {', '.join(causes)}")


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
            client.snapshot_record()
            reads[0] += 1

    thread = threading.Thread(target=hammer, daemon=True)
    # no status polling: the busy phase's load stays what it was (gains do not change here)
    with record(client, path, {"benchmark": "loop"}, poll_interval=0.001, status_interval=None) as rec:
        thread.start()
        _watch(phase, seconds)
        stop.set()
        thread.join()
    return {"snapshot_reads": reads[0], "recorded_samples": rec.samples, "recorded_lost": rec.lost,
            "recorded_gaps": rec.gaps}


def _bare_round(seconds: float, period: float) -> tuple[dict[str, Any], np.ndarray, float]:
    """The bare timer loop in its own process for ``seconds``: (its figures, late [s], steal [ms])."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    bare = ctx.Process(target=_bare, args=(seconds, period, q))
    rt_cpu = max(os.sched_getaffinity(0))  # where configure_realtime pins (the last CPU)
    steal0 = _steal_ms()
    bare.start()
    got = q.get()
    steal = _steal_since(steal0, rt_cpu)
    bare.join()
    return got, got.pop("late"), steal


def _loop_round(robot: Robot, seconds: float, order: tuple[str, str], quiet: _Phase, busy: _Phase,
                tmp: Path, k: int, out: dict[str, Any]) -> dict[str, float]:
    """One control process: set up, then the quiet and busy phases for ``seconds`` each in
    ``order``; the phases' figures accumulate in ``quiet`` / ``busy``. Returns this process's
    memory figures [MB] and the steal time per phase [ms]."""
    from server.control.link.client import LoopClient
    from server.control.link.options import LoopOptions

    cpus = os.sched_getaffinity(0)
    client = LoopClient.start(LoopOptions(name=f"prs3_bench_{os.getpid()}_{k}", heartbeat_timeout=5.0), robot=robot)
    try:
        pid = client.state.owner_pid
        out["front_end_cpus"] = _pin_front_end(pid)
        out["loop_cpus"] = sorted(os.sched_getaffinity(pid))
        out.setdefault("setup_faults", []).extend(_to_ready(client, parked=True))
        loop_cpu = max(out["loop_cpus"])
        rss = [resident_memory(pid)["rss"]]
        mem: dict[str, float] = {"rss_start_mb": rss[0]}
        for phase_name in order:
            phase = quiet if phase_name == "quiet" else busy
            phase.attach(client, rss)
            steal0 = _steal_ms()
            if phase_name == "quiet":
                _watch(phase, seconds)
            else:
                for key, v in _busy(phase, seconds, tmp / f"bench_{k}.parquet").items():
                    out[key] = out.get(key, 0) + v
            mem[f"{phase_name}_steal_ms"] = _steal_since(steal0, loop_cpu)
        mem["rss_end_mb"] = resident_memory(pid)["rss"]
        mem["rss_max_mb"] = max([*rss, mem["rss_end_mb"]])
        status = client.status()
        out["numba_compiled_in_loop"] = out.get("numba_compiled_in_loop", 0) + status.numba.compiled
        out["stages_us"] = {key: v for key, v in status.timing.flat().items() if key.split("_")[0] not in
                            ("jitter", "late", "cycles", "overruns")}
        out["final_state"] = status.state.value
    finally:
        client.stop()
        _set_affinity(cpus)  # the next bare loop must be free to take the loop's CPU
    return mem


_ROUND_ORDERS: tuple[tuple[bool, tuple[str, str]], ...] = (
    (True, ("quiet", "busy")), (False, ("quiet", "busy")), (False, ("busy", "quiet")))
"""Round k % 3: (bare loop first?, the loop phases in order). The bare loop needs the loop's
CPU to itself, so it runs before or after the round's control process."""


def run(robot: Robot, *, seconds: float = 60.0, rounds: int = 1) -> dict[str, Any]:
    """The bare timer loop, and the control process with a quiet and a busy front end.

    Args:
        seconds: time in each of the three conditions [s] (each split over the rounds).
        rounds: 1: the bare loop, then one control process through the quiet and the busy
            phase (the memory figures then cover one process over 2 x ``seconds``, the busy
            half recorded). More: the three conditions take turns, ``seconds / rounds``
            each, their order rotating from round to round, so that the machine's slow
            spells (a VM's steal time) fall on all three alike; a new control process each
            round (the bare loop needs the loop's CPU to itself), memory figures per process.
    """
    if not (isinstance(rounds, int) and rounds >= 1):
        raise ConfigError(f"rounds must be a whole number >= 1, got {rounds!r}")
    from server.control.trajectories import Sine

    period = robot.params.control.period
    each = seconds / rounds
    sine = Sine((robot.params.geometry.home_heave, 0.0, 0.0), "heave", 0.01, 0.5, cycles=5, fade=1.0)
    out: dict[str, Any] = {"seconds": seconds, "rounds": rounds, "period_s": period,
                           "load_average_start": list(os.getloadavg())}
    quiet, busy = _Phase(None, sine), _Phase(None, sine)
    bare_late: list[np.ndarray] = []
    bare_overruns = 0
    steal = {"bare": 0.0, "quiet": 0.0, "busy": 0.0}
    memory: list[dict[str, float]] = []

    def bare_round() -> None:
        nonlocal bare_overruns
        got, late, st = _bare_round(each, period)
        bare_late.append(late)
        bare_overruns += got["overruns"]
        steal["bare"] += st
        out["realtime"] = got["realtime"]

    with tempfile.TemporaryDirectory() as tmp:
        for k in range(rounds):
            bare_first, loop_order = _ROUND_ORDERS[k % 3] if rounds > 1 else _ROUND_ORDERS[0]
            if bare_first:
                bare_round()
            mem = _loop_round(robot, each, loop_order, quiet, busy, Path(tmp), k, out)
            memory.append(mem)
            steal["quiet"] += mem.pop("quiet_steal_ms")
            steal["busy"] += mem.pop("busy_steal_ms")
            if not bare_first:
                bare_round()
    out.update(_jitter(np.concatenate(bare_late), "bare_"))
    out["bare_overruns"] = bare_overruns
    for name, v in steal.items():
        out[f"{name}_steal_ms"] = v
    out["memory_per_process"] = memory
    out["rss_start_mb"] = memory[0]["rss_start_mb"]
    out["rss_end_mb"] = memory[-1]["rss_end_mb"]
    out["rss_max_mb"] = max(m["rss_max_mb"] for m in memory)
    out["rss_growth_mb"] = max(m["rss_end_mb"] - m["rss_start_mb"] for m in memory)
    out["rss_ok"] = bool(out["rss_growth_mb"] < 5.0 and out["rss_max_mb"] < 200.0)
    out.update(quiet.figures("quiet_"))
    out.update(busy.figures("busy_"))
    both = _Phase(None, sine)
    both.late, both.compute = quiet.late + busy.late, quiet.compute + busy.compute
    both.faults = quiet.faults + busy.faults
    out.update(both.figures(""))
    out["overruns"] = out["quiet_overruns"] + out["busy_overruns"]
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

    rounds = r.get("rounds", 1)
    taking = (f" in {rounds} rounds taking turns ({r['seconds'] / rounds:g} s each, order rotating)"
              if rounds > 1 else "")
    lines = [f"control loop at {1.0 / r['period_s']:g} Hz, {r['seconds']:g} s per condition{taking}; "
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
             f"(growth {r['rss_growth_mb']:+.2f} MB{', the largest of any round' if rounds > 1 else ''}), "
             f"max {r['rss_max_mb']:.1f} MB; target growth < 5 MB and "
             f"< 200 MB: {'met' if r['rss_ok'] else 'NOT met'}; kernels compiled in the loop: "
             f"{r['numba_compiled_in_loop']}; final state {r['final_state']}"]
    return "\n".join(lines)
