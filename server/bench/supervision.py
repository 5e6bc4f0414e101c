"""Per-cycle costs of the loop's plumbing: hardware interface, safety, shared state, commands.

``prs3 bench supervision`` prints median/p99 per call on this machine (``--json`` too). The
hardware figure is the interface's own overhead (a backend whose primitives do nothing);
a real card adds its driver calls.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from server.bench._stats import Stats, time_calls
from server.control.link.commands import CommandChannel
from server.control.link.shm import RECORD_DTYPE, SharedState
from server.control.safety.limits import Limits
from server.control.safety.supervisor import SafetyState, Supervisor
from server.control.trajectories.jog import JogLimiter, pose_code_function
from server.io.hardware import HardwareInterface
from server.model.params import RobotParams, load_params
from server.model.robot import Robot

__all__ = ["measure", "report", "run"]

_RECORDS = np.zeros(1000, RECORD_DTYPE)


class _NullBackend(HardwareInterface):
    """Primitives that do nothing: what remains is the interface's own cost."""

    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def _read_counts(self, raw: list[int]) -> None:
        raw[0] = raw[1] = raw[2] = 1000

    def _write_volts(self, volts: Any) -> None:
        pass

    def _set_amplifiers(self, enabled: bool) -> None:
        pass


def run(robot: Robot | None = None, *, n: int = 100_000) -> dict[str, Any]:
    """``prs3 bench supervision``: {"calls": {label: Stats as a dict}, "n": n}."""
    stats = measure(robot.params if robot is not None else None, n=n)
    return {"calls": {label: st.as_dict() for label, st in stats.items()}, "n": n}


def report(r: dict[str, Any]) -> str:
    """One line per call: median, p99, max [µs]."""
    return "\n".join(Stats(**st).line(label) for label, st in r["calls"].items())


def measure(params: RobotParams | None = None, *, n: int = 100_000) -> dict[str, Stats]:
    """Time each per-cycle call ``n`` times; returns the statistics by label."""
    p = params or load_params()
    out: dict[str, Stats] = {}
    hw = _NullBackend(p)
    hw.configure()
    hw.activate()
    volts = np.array([1.0, -2.0, 0.5])

    def io_cycle(k: int) -> None:
        hw.read(k * 1e-3, 1e-3)
        hw.set_command(volts)
        hw.write(k * 1e-3, 1e-3)

    out["hardware read+set_command+write"] = time_calls(io_cycle, n)
    sup = Supervisor(Limits.from_params(p))
    sup.set_homed(True)
    sup.require(SafetyState.READY)
    sup.require(SafetyState.RUNNING)
    s = np.array([0.19, 0.19, 0.19])
    sd = np.array([0.01, -0.02, 0.0])
    ref = s + 0.001
    saturated = np.zeros(3, dtype=np.bool_)

    def supervise(k: int) -> None:
        sup.update(k * 1e-3, 1e-3, s, sd, volts, saturated=saturated, count_step=12, reference=ref, pose_code=0)
        sup.gate(volts)

    out["supervisor.update+gate"] = time_calls(supervise, n)
    code = pose_code_function(p)
    out["pose_code (workspace)"] = time_calls(lambda k: code(0.45, 0.01, -0.02), n)
    jog = JogLimiter(p)
    jog.start([p.geometry.home_heave, 0.0, 0.0])
    jog.command([0.005, 0.02, 0.0], 0.0)
    out["JogLimiter.step"] = time_calls(lambda k: jog.step(k * 1e-7, 1e-3), n)
    name = f"prs3_bench_{os.getpid()}"
    with SharedState.create(name, replace=True) as st, SharedState.attach(name) as front:
        def publish(k: int) -> None:
            st.publish(t=k * 1e-3, period=1e-3, compute=1e-4, late=1e-5, slider_ref=ref, pose_ref=s, sliders=s,
                       slider_velocity=sd, pose=s, forces=volts, volts=volts, overruns=0, controller=1, state=3)

        out["shm publish"] = time_calls(publish, n)
        out["shm snapshot (reader)"] = time_calls(lambda k: front.snapshot(), n)
        reader = front.reader("oldest")
        out["ring drain of 1000 records"] = time_calls(lambda k: (st.publish_many(_RECORDS), reader.drain()), 2000)
    channel = CommandChannel()
    try:
        out["commands drain (empty queue)"] = time_calls(lambda k: channel.drain(lambda c: None), n)
    finally:
        channel.close()
    out["status query answered by the loop"] = _status_answer(p, max(200, n // 100))
    return out


def _status_answer(p: RobotParams, n: int) -> Stats:
    """What a front end's status() costs the loop between two periods: the typed status (timing
    summary, memory, numba counts) and its JSON, after 10 s of cycles on the virtual robot."""
    from server.control.link.options import LoopOptions
    from server.control.runtime.loop import ControlLoop
    from server.io.homing import parked_sliders
    from server.io.sim import SimHardware

    robot = Robot(p)
    loop = ControlLoop(robot, SimHardware(p, seed=0, start=parked_sliders(p)), LoopOptions())
    loop.start()
    loop.warm_up()
    loop.run_for(10_000)
    return time_calls(lambda k: loop.status().to_json(), n)


if __name__ == "__main__":
    print(report(run()))
