"""``prs3 bench abuse``: the control loop's period and e-stop under hostile or careless front ends.

One control process (sim backend, the robot's period, real-time settings as deployed) holds
the platform at home while each pattern below runs for ``seconds`` from threads of this
process (pinned off the loop's CPU, as a deployment pins its front end). Every pattern is
bounded in time and in count, and talks to the loop only through its Unix socket and its
shared memory:

========  ==========================================================================
quiet     nothing but the operator's heartbeat (the reference)
garbage   new connections sending random bytes and impossible length headers
pickle    framed ``pickle`` payloads with a ``__reduce__`` (code execution attempts)
big       4 MB frames
idle      1 000 idle connections held open (beyond the connection cap)
deaf      a front end sending status queries without ever reading an answer
flood     20 connections pipelining heartbeats as fast as they are allowed to
fields    well-framed commands of every type with hostile field values
gains     gain changes the stability bound refuses (each refusal names the largest safe value)
plans     5-minute trajectories sent through shared memory, one after the other
========  ==========================================================================

For each: the loop's p50/p99/max lateness (jitter) and the periods late by more than 2 ms,
from its own history records (every period counts), the longest measured period, faults
seen, and the e-stop latency in periods: at the end of the pattern, still under load, the
operator's client requests an e-stop and the records are counted until the first one in
estop. Then the loop is reset and brought back to ready for the next pattern. With
``rounds`` > 1 the patterns take turns (order rotating), so a VM's slow spells fall on all.
"""

from __future__ import annotations

import os
import pickle
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.errors import ConfigError
from server.model import Robot

__all__ = ["PATTERNS", "report", "run"]

PATTERNS: tuple[str, ...] = ("quiet", "garbage", "pickle", "big", "idle", "deaf", "flood", "fields", "gains", "plans")
"""The abuse patterns, in their first round's order."""


def _connect(path: str, timeout: float = 2.0) -> socket.socket | None:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            sock.connect(path)
            return sock
        except BlockingIOError:  # the listen backlog is full for a moment
            time.sleep(1e-3)
        except OSError:
            break
    sock.close()
    return None


def _send_quietly(sock: socket.socket, data: bytes) -> bool:
    try:
        sock.sendall(data)
        return True
    except OSError:
        return False


class _Abuser:
    """Runs one pattern until ``stop`` is set; counts what it sent."""

    def __init__(self, client: Any, path: str, stop: threading.Event) -> None:
        self.client, self.path, self.stop = client, path, stop
        self.sent = 0
        self.refused = 0
        self._rng = np.random.default_rng(0)
        self._held: list[socket.socket] = []

    # each pattern ------------------------------------------------------------------------------
    def quiet(self) -> None:
        self.stop.wait()

    def garbage(self) -> None:
        while not self.stop.is_set():
            sock = _connect(self.path)
            if sock is None:
                continue
            junk = self._rng.bytes(int(self._rng.integers(1, 512)))
            header = struct.pack("<I", int(self._rng.choice([0, 1, 1 << 31, 0xFFFFFFFF])))
            self.sent += _send_quietly(sock, (header + junk) if self.sent % 2 else junk)
            sock.close()
            time.sleep(2e-3)

    def pickle(self) -> None:
        class Evil:
            def __reduce__(self) -> tuple[Callable[..., Any], tuple[str]]:
                return (os.system, ("true",))

        blob = pickle.dumps(Evil())
        frame = struct.pack("<I", len(blob)) + blob
        while not self.stop.is_set():
            sock = _connect(self.path)
            if sock is None:
                continue
            self.sent += _send_quietly(sock, frame)
            sock.close()
            time.sleep(5e-3)

    def big(self) -> None:
        payload = struct.pack("<I", 4 << 20) + bytes(4 << 20)
        while not self.stop.is_set() and self.sent < 200:
            sock = _connect(self.path)
            if sock is None:
                continue
            self.sent += 1  # the loop reads the header, refuses the length and hangs up mid-send
            self.refused += not _send_quietly(sock, payload)
            sock.close()
            time.sleep(0.02)

    def idle(self) -> None:
        for _ in range(1000):
            if self.stop.is_set():
                break
            sock = _connect(self.path, timeout=0.5)
            if sock is not None:
                self._held.append(sock)
                self.sent += 1
        self.stop.wait()
        for sock in self._held:
            sock.close()

    def deaf(self) -> None:
        from server.control.link import commands
        from server.control.link.wire import COMMAND_CODEC

        sock = _connect(self.path)
        if sock is None:
            return
        sock.settimeout(0.05)
        frame = COMMAND_CODEC.encode(commands.StatusQuery(id=1))
        while not self.stop.is_set():
            try:
                sock.sendall(frame)
                self.sent += 1
            except (TimeoutError, BlockingIOError):
                time.sleep(1e-3)
            except OSError:  # dropped by the loop: connect again and go on not reading
                sock.close()
                self.refused += 1
                sock = _connect(self.path) or sock
                sock.settimeout(0.05)
        sock.close()

    def flood(self) -> None:
        from server.control.link import commands
        from server.control.link.wire import COMMAND_CODEC

        burst = b"".join(COMMAND_CODEC.encode(commands.Heartbeat(t=0.0, id=i + 1)) for i in range(40))
        socks = [s for s in (_connect(self.path) for _ in range(20)) if s is not None]
        for s in socks:
            s.settimeout(0.0)
        while not self.stop.is_set():
            for s in socks:
                try:
                    s.sendall(burst)
                    self.sent += 40
                    s.recv(1 << 16)
                except (BlockingIOError, InterruptedError):
                    pass
                except OSError:
                    self.refused += 1
            time.sleep(1e-3)
        for s in socks:
            s.close()

    def fields(self) -> None:
        from server.control.link import commands
        from server.control.link.wire import COMMAND_CODEC

        valid = [commands.SelectController(name="pd-g"), commands.Jog(rates=(0.0, 0.0, 0.0)),
                 commands.Heartbeat(t=0.0), commands.Home(method="hard_stop"), commands.SetGains.of({"kp": 1e4})]
        frames = [COMMAND_CODEC.encode(c) for c in valid]
        sock = _connect(self.path)
        while not self.stop.is_set() and sock is not None:
            base = bytearray(frames[self.sent % len(frames)])
            for _ in range(int(self._rng.integers(1, 4))):  # flip bytes past the length header
                k = int(self._rng.integers(4, len(base)))
                base[k] = int(self._rng.integers(0, 256))
            if not _send_quietly(sock, bytes(base)):
                self.refused += 1
                sock.close()
                sock = _connect(self.path)
                continue
            self.sent += 1
            try:
                sock.settimeout(0.0)
                sock.recv(1 << 16)
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                pass
            time.sleep(5e-4)
        if sock is not None:
            sock.close()

    def gains(self) -> None:
        from server.control.link.client import LoopClient

        with LoopClient.attach(self.client.name, role="operator", heartbeat_interval=None,
                               robot=self.client.robot) as other:
            while not self.stop.is_set():
                reply = other.set_gains({"kp": 1e8})
                self.sent += 1
                self.refused += not reply.accepted

    def prepare(self, name: str) -> None:
        """Work a pattern needs before its window opens (planning a 5-minute trajectory: seconds)."""
        if name == "plans" and _PLANS.get("joint") is None:
            from server.control.trajectories import MultiSine, SineComponent, plan

            robot = self.client.robot
            z = robot.params.geometry.home_heave
            _PLANS["joint"] = plan(robot, MultiSine((z, 0.0, 0.0), [SineComponent("heave", 0.005, 0.3)],
                                                    duration=300.0, fade=1.0), period=self.client.period)

    def plans(self) -> None:
        from server.control.link import commands
        from server.control.link.channel import CommandClient
        from server.control.link.plan_shm import write_plan

        joint = _PLANS["joint"]

        link = CommandClient(self.client.name, timeout=30.0)
        try:
            while not self.stop.is_set():
                with write_plan(joint) as segment:
                    # the loop copies and checks every sample on its plans thread, then plays it from home
                    reply = link.request(commands.RunTrajectory(plan=segment.name, description="bench abuse",
                                                                id=self.sent + 1))
                self.sent += 1
                if reply.accepted:
                    self.client.stop_motion()
                    self.client.wait_state("ready", 5)
        finally:
            link.close()


_PLANS: dict[str, Any] = {}
"""The 5-minute plan of the ``plans`` pattern, planned once per process."""


def _figures(records: np.ndarray, period: float) -> dict[str, float]:
    from server.control.safety.supervisor import SafetyState

    late = np.maximum(records["late"], 0.0) * 1e6
    measured = records["period"][1:] if len(records) > 1 else records["period"]
    latched = {SafetyState.FAULT.code, SafetyState.ESTOP.code}
    return {"cycles": len(records), "jitter_p50_us": float(np.percentile(late, 50)),
            "jitter_p99_us": float(np.percentile(late, 99)), "jitter_max_us": float(late.max()),
            "late_over_2ms": int(np.sum(late > 2000.0)), "longest_period_ms": float(measured.max() * 1e3),
            "fault_records": int(np.isin(records["state"], list(latched)).sum()),
            "lost_records": 0}


def _pattern(client: Any, name: str, seconds: float, *, first: bool = False) -> dict[str, Any]:
    """Run one pattern for ``seconds``, then an e-stop under it; the figures (``first``: the loop was
    just started, the platform rests parked)."""
    from server.bench.loop import ready_at_home
    from server.control.link.channel import socket_path
    from server.control.safety.supervisor import SafetyState

    ready_at_home(client, parked=first)
    stop = threading.Event()
    abuser = _Abuser(client, str(socket_path(client.name)), stop)
    abuser.prepare(name)
    thread = threading.Thread(target=getattr(abuser, name), name=f"prs3-abuse-{name}", daemon=True)
    reader = client.reader("latest")
    thread.start()
    chunks = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:  # drain as it goes: the ring holds ~30 s
        time.sleep(min(0.5, max(0.0, end - time.monotonic())))
        chunks.append(reader.drain())
    asked = client.state.written
    client.estop(f"bench abuse: {name}")
    try:
        client.wait_state("estop", 2.0)
    except TimeoutError:
        pass
    stop.set()
    thread.join(10.0)
    after = client.state.reader(asked).drain()
    hits = np.flatnonzero(after["state"] == SafetyState.ESTOP.code)
    figures = _figures(np.concatenate(chunks), client.period)
    figures["lost_records"] = int(reader.lost)
    figures["estop_latency_periods"] = int(hits[0]) if hits.size else -1
    figures["sent"], figures["refused"] = abuser.sent, abuser.refused
    return figures


def run(robot: Robot, *, seconds: float = 5.0, rounds: int = 1) -> dict[str, Any]:
    """Every pattern for ``seconds`` [s] per round, in ``rounds`` rounds (order rotating).

    Raises:
        ConfigError: ``seconds`` or ``rounds`` out of bounds.
    """
    from server.bench.loop import _pin_front_end, _set_affinity
    from server.control.link.client import LoopClient
    from server.control.link.options import LoopOptions

    if not (isinstance(rounds, int) and 1 <= rounds <= 20):
        raise ConfigError(f"rounds must be a whole number in [1, 20], got {rounds!r}")
    if not (0.5 <= seconds <= 120.0):
        raise ConfigError(f"seconds per pattern must be in [0.5, 120] [s], got {seconds!r}")
    cpus = os.sched_getaffinity(0)
    client = LoopClient.start(LoopOptions(name=f"prs3_abuse_{os.getpid()}", heartbeat_timeout=5.0), robot=robot)
    per: dict[str, list[dict[str, Any]]] = {p: [] for p in PATTERNS}
    try:
        front = _pin_front_end(client.state.owner_pid)
        for k in range(rounds):
            order = PATTERNS[k % len(PATTERNS):] + PATTERNS[:k % len(PATTERNS)]
            for name in order:
                per[name].append(_pattern(client, name, seconds, first=k == 0 and name == order[0]))
        status = client.status()
    finally:
        client.stop()
        _set_affinity(cpus)
    out: dict[str, Any] = {"seconds_per_pattern": seconds, "rounds": rounds, "period": status.period,
                           "front_end_cpus": front, "patterns": {}}
    for name, results in per.items():
        merged: dict[str, Any] = {}
        for key in results[0]:
            values = [r[key] for r in results]
            merged[key] = max(values) if key in ("jitter_max_us", "longest_period_ms", "estop_latency_periods") \
                else float(np.median(values)) if key.startswith("jitter") else sum(values)
        merged["estop_latency_by_round"] = [r["estop_latency_periods"] for r in results]
        out["patterns"][name] = merged
    quiet = out["patterns"]["quiet"]
    out["worst_p99_over_quiet_us"] = max(p["jitter_p99_us"] for p in out["patterns"].values()) - quiet["jitter_p99_us"]
    out["worst_estop_latency_periods"] = max(p["estop_latency_periods"] for p in out["patterns"].values())
    return out


def report(r: dict[str, Any]) -> str:
    """A table: one line a pattern."""
    lines = [f"loop under abuse: {r['rounds']} round(s) x {r['seconds_per_pattern']:g} s per pattern, period "
             f"{r['period'] * 1e3:g} ms, front end on CPUs {r['front_end_cpus']}",
             f"{'pattern':9s} {'sent':>8s} {'refused':>8s} {'p50 us':>8s} {'p99 us':>8s} {'max us':>9s} "
             f"{'>2ms':>5s} {'T max ms':>9s} {'faults':>7s} {'lost':>5s} {'e-stop [periods]':>17s}"]
    for name, p in r["patterns"].items():
        lines.append(f"{name:9s} {p['sent']:8d} {p['refused']:8d} {p['jitter_p50_us']:8.1f} {p['jitter_p99_us']:8.1f} "
                     f"{p['jitter_max_us']:9.1f} {p['late_over_2ms']:5d} {p['longest_period_ms']:9.2f} "
                     f"{p['fault_records']:7d} {p['lost_records']:5d} "
                     f"{','.join(str(x) for x in p['estop_latency_by_round']):>17s}")
    lines.append(f"worst p99 over quiet: {r['worst_p99_over_quiet_us']:+.1f} us; worst e-stop latency: "
                 f"{r['worst_estop_latency_periods']} period(s)")
    return "\n".join(lines)
