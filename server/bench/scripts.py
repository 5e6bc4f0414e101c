"""What the motion scripts cost the loop: one whole period (read, estimate, reference, law, safety,
write, publish) per reference, and the per-call costs of the cueing and the force estimate.

``prs3 bench scripts [--rounds N] [--json]`` runs the loop's :class:`ControlLoop` in this process
on the virtual robot, on a fake clock (no sleeping: the figure is the period's computation, what
the real-time loop spends of its 1 ms), in five conditions that take turns in every round (this
VM stalls now and then; a stall then lands in one turn, not in one condition):

- ``planned hold``: READY, holding a planned pose (the baseline);
- ``planned sine``: a planned heave-and-pitch sine played back (what every trajectory costs);
- ``streamed (100 Hz)``: a streamed reference fed a sample every 10 periods, each checked and
  smoothed (the live telemetry cue), the sample's handling included in its period;
- ``force-guarded hold``: the momentum observer and the force guard running each period;
- ``assist``: the active-assisted exercise (observer, admittance, IK, workspace check).

Per call (outside the loop): :class:`~server.control.observer.MomentumObserver` ``update`` and
:class:`~server.scripts.washout.ClassicalWashout` ``step`` (the live cue's step, in the console).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from server.bench._stats import Stats, summarize, time_calls
from server.errors import ConfigError, Prs3Error
from server.model.robot import Robot

__all__ = ["CONDITIONS", "report", "run"]

CONDITIONS: tuple[str, ...] = ("planned hold", "planned sine", "streamed (100 Hz)", "force-guarded hold", "assist")
_TURN = 2000
"""Periods timed per condition and round."""


def _ready_loop(robot: Robot) -> Any:
    from server.control.link import commands
    from server.control.link.options import LoopOptions
    from server.control.runtime.loop import ControlLoop
    from server.control.safety.supervisor import SafetyState
    from server.control.trajectories.sources import SliderGoal
    from server.io.homing import parked_sliders
    from server.io.sim import SimHardware

    p = robot.params
    hw = SimHardware(p, seed=3, start=parked_sliders(p))
    loop = ControlLoop(robot, hw, LoopOptions(heartbeat_timeout=math.inf))
    loop.start()
    loop.warm_up()
    loop.run_for(30)
    h = robot.home.sliders
    home = (float(h[0]), float(h[1]), float(h[2]))
    for c in (commands.Home(method="known_pose", confirmed=True), commands.Enable(),
              commands.RunTrajectory(trajectory=SliderGoal(home, 0.5, 0.1, 0.5))):
        reply = loop.submit(c)
        if not reply.accepted:
            raise Prs3Error(f"bench scripts: {c.kind} refused: {getattr(reply, 'reason', reply)}")
    loop.run_for(3000)
    if loop.supervisor.state is not SafetyState.READY:
        raise Prs3Error(f"bench scripts: the loop is {loop.supervisor.state.value}, not ready")
    return loop


def _start(loop: Any, robot: Robot, condition: str, n: int) -> None:
    """Put the READY loop into ``condition`` at the home pose, for at least ``n`` + 200 periods."""
    from server.control.link import commands
    from server.control.trajectories import Hold, MultiSine, SineComponent

    neutral = (float(robot.params.geometry.home_heave), 0.0, 0.0)
    duration = (n + 1000) * loop.period  # planned whole (every sample checked): no longer than the turn
    if condition == "planned hold":
        c: commands.Command = commands.RunTrajectory(trajectory=Hold(neutral, duration))
    elif condition == "planned sine":
        c = commands.RunTrajectory(trajectory=MultiSine(np.array(neutral), [
            SineComponent("heave", 0.005, 0.5, 0.0), SineComponent("pitch", math.radians(2.0), 0.3, 0.0)],
            duration, fade=min(0.5, duration / 4.0)))
    elif condition == "streamed (100 Hz)":
        c = commands.StartStream(neutral=neutral, timeout_s=5.0, fade_s=1.0)
    elif condition == "force-guarded hold":
        c = commands.RunTrajectory(trajectory=Hold(neutral, duration), force_limit_n=1e4)
    else:
        c = commands.StartAssist(centre=neutral, roll_range_rad=(-0.1, 0.1), pitch_range_rad=(-0.1, 0.1),
                                 force_limit_n=1e4)
    reply = loop.submit(c)
    if not reply.accepted:
        raise Prs3Error(f"bench scripts: {condition}: refused: {getattr(reply, 'reason', reply)}")


def _end(loop: Any, robot: Robot) -> None:
    """Stop the condition and move the sliders back home (the next one starts there)."""
    from server.control.link import commands
    from server.control.safety.supervisor import SafetyState
    from server.control.trajectories.sources import SliderGoal

    h = robot.home.sliders
    home = (float(h[0]), float(h[1]), float(h[2]))

    def settle() -> None:
        for _ in range(5000):
            if loop.supervisor.state is SafetyState.READY:
                return
            loop.run_for(1)
        raise Prs3Error(f"bench scripts: the loop did not come back to ready ({loop.supervisor.state.value})")

    if loop.supervisor.state is SafetyState.RUNNING:
        loop.submit(commands.Stop())
    settle()
    reply = loop.submit(commands.RunTrajectory(trajectory=SliderGoal(home, 0.5, 0.1, 0.5)))
    if not reply.accepted:
        raise Prs3Error(f"bench scripts: the move home was refused: {getattr(reply, 'reason', reply)}")
    loop.run_for(1)
    settle()


def _turn(loop: Any, robot: Robot, condition: str, n: int) -> np.ndarray:
    """n periods of ``condition`` on the fake clock; their durations [ns]."""
    import gc
    import time

    from server.control.link import commands

    _start(loop, robot, condition, n)
    loop.run_for(200)  # past the start of the motion
    T = loop.period
    streamed = condition.startswith("streamed")
    heave = float(robot.params.geometry.home_heave)
    out = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(n):
            t0 = clock()
            if streamed and k % 10 == 0:
                s = loop.t
                loop.submit(commands.StreamPose(t=s, pose=(heave + 0.004 * math.sin(2.0 * s), 0.0,
                                                           math.radians(2.0) * math.sin(1.3 * s))))
            loop.t += T
            loop.step(loop.t, T)
            out[k] = clock() - t0
    finally:
        if enabled:
            gc.enable()
    _end(loop, robot)
    return out


def _per_call(robot: Robot, n: int) -> dict[str, Stats]:
    from server.control.observer import MomentumObserver
    from server.scripts.telemetry import TelemetrySample
    from server.scripts.washout import DEFAULT_PROFILE, ClassicalWashout

    out: dict[str, Stats] = {}
    s = np.array(robot.home.sliders, dtype=float)
    observer = MomentumObserver(robot.dynamics, robot.params.control.period)
    v = np.array([0.01, -0.02, 0.005])
    f = np.array([30.0, 40.0, 35.0])
    out["MomentumObserver.update"] = time_calls(lambda k: observer.update(s + 1e-6 * (k % 7), v, f), n)
    washout = ClassicalWashout(DEFAULT_PROFILE, robot, 0.01)
    samples = [TelemetrySample.of(0.01 * k, (-2.0 * math.sin(0.01 * k), 1.0 * math.cos(0.013 * k), 0.3),
                                  (0.01, -0.02)) for k in range(1000)]
    out["ClassicalWashout.step (live cue)"] = time_calls(lambda k: washout.step(samples[k % 1000]), n // 5)
    return out


def run(robot: Robot | None = None, *, rounds: int = 3, periods: int = _TURN, calls: int = 20_000) -> dict[str, Any]:
    """``prs3 bench scripts``: per-period statistics by condition (all rounds pooled, and each
    round's median), per-call statistics, the rounds. ``periods`` per condition and round,
    ``calls`` per call timed (fewer: a quick check, not a figure)."""
    from server.model import load_robot

    robot = robot or load_robot()
    rounds = int(rounds)
    if not 1 <= rounds <= 50:
        raise ConfigError(f"rounds = {rounds} must be an integer in [1, 50]")
    loop = _ready_loop(robot)
    pooled: dict[str, list[np.ndarray]] = {c: [] for c in CONDITIONS}
    medians: dict[str, list[float]] = {c: [] for c in CONDITIONS}
    for r in range(rounds):
        order = CONDITIONS[r % len(CONDITIONS):] + CONDITIONS[:r % len(CONDITIONS)]
        for condition in order:
            d = _turn(loop, robot, condition, int(periods))
            pooled[condition].append(d)
            medians[condition].append(float(np.median(d)) / 1e3)
    stats = {c: summarize(np.concatenate(pooled[c])).as_dict() for c in CONDITIONS}
    per_call = {k: st.as_dict() for k, st in _per_call(robot, int(calls)).items()}
    loop.shutdown()
    return {"periods": stats, "round_medians_us": medians, "calls": per_call, "rounds": rounds,
            "periods_per_turn": int(periods)}


def report(r: dict[str, Any]) -> str:
    """One line per condition (a whole loop period, on the virtual robot), then per call."""
    lines = [f"one loop period on the virtual robot (fake clock), {r['rounds']} round(s) of "
             f"{r['periods_per_turn']} periods per condition, conditions taking turns:"]
    base = r["periods"]["planned hold"]["median_us"]
    for c, st in r["periods"].items():
        rounds = ", ".join(f"{m:.0f}" for m in r["round_medians_us"][c])
        extra = "" if c == "planned hold" else f"   (+{st['median_us'] - base:.0f} us median vs the hold)"
        lines.append(Stats(**st).line(c) + f"   rounds' medians {rounds} us{extra}")
    lines.append("per call:")
    lines += [Stats(**st).line(label) for label, st in r["calls"].items()]
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(run()))
