"""``prs3 bench sim``: virtual-robot speed at 1 kHz, dynamics per-call costs, MuJoCo alongside.

The virtual robot follows a multi-axis slider sine about home (inverse-dynamics feedforward
plus a PD on the encoders, computed in Python) with the full drive chain (DAC, amplifier,
stick–slip friction, end stops, encoders read every period); MuJoCo steps the same robot
(soft loop closure, no drive model) at 1 ms under the same law, in the same run. Only the
simulators are timed (step + read_encoders; mj_step), not the control law. The two engines
run in alternating rounds (3 by default) and each is reported by its median round.

The virtual robot runs twice in each round: the robot file's plant (ideal unless its [sim]
says otherwise) and the same robot with every plant effect on (``[sim] preset =
"prototype"``: current loop, back-EMF, two-mass transmission with backlash, Stribeck
friction, cogging, hidden payload, noise), both timed beside MuJoCo.
"""

from __future__ import annotations

import gc
import math
import time
from typing import Any

import numpy as np

from server.bench._stats import Stats, summarize, time_calls
from server.model import Robot
from server.model.params import RobotParams
from server.model.simulator import VirtualRobot

__all__ = ["feedforward", "report", "run"]


_AMP = np.array([0.012, 0.010, 0.008])
_W = 2.0 * math.pi * np.array([0.5, 0.8, 1.1])
_PH = np.array([0.0, 1.0, 2.0])


def _reference(robot: Robot, n: int, dt: float) -> np.ndarray:
    t = np.arange(n) * dt
    return np.asarray(robot.home.sliders) + _AMP * np.sin(np.outer(t, _W) + _PH)


def feedforward(robot: Robot, seconds: float, rate: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """(slider forces [N], volts [V]) of a slider-space sine about home, inverse dynamics + friction."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    amp, w, ph = _AMP, _W, _PH
    s = _reference(robot, t.size, 1.0 / rate)
    sd = amp * w * np.cos(np.outer(t, w) + ph)
    sdd = -amp * w ** 2 * np.sin(np.outer(t, w) + ph)
    model = robot.dynamics
    forces = np.array([model.inverse_dynamics(a, b, c) for a, b, c in zip(s, sd, sdd, strict=True)])
    return forces, forces / robot.params.drive.force_per_volt


def _ours(robot: Robot, forces: np.ndarray, dt: float, params: RobotParams | None = None) -> tuple[float, Stats]:
    """Closed loop (feedforward + PD on the encoders); only step + read_encoders are timed.

    params: the plant's parameters (default: the robot's).
    """
    drv = robot.params.drive
    sim = VirtualRobot(robot.params if params is None else params)
    s0 = np.asarray(robot.home.sliders)
    ref = _reference(robot, len(forces), dt)
    half, mod = 1 << (drv.encoder_counter_bits - 1), 1 << drv.encoder_counter_bits
    raw0 = sim.read_encoders()
    prev = s0.copy()
    clock = time.perf_counter_ns
    durations = np.empty(len(forces), dtype=np.int64)
    enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(len(forces)):
            raw = sim.read_encoders()
            s = s0 + (((raw - raw0 + half) % mod) - half) / drv.counts_per_metre
            volts = (forces[k] + 4000.0 * (ref[k] - s) - 150.0 * (s - prev) / dt) / drv.force_per_volt
            prev = s
            t0 = clock()
            sim.step(volts, dt)
            sim.read_encoders()
            durations[k] = clock() - t0
    finally:
        if enabled:
            gc.enable()
    stats = summarize(durations[10:])
    return dt / (float(durations[10:].mean()) * 1e-9), stats


def _mujoco(robot: Robot, forces: np.ndarray, dt: float) -> dict[str, Any] | None:
    """The same robot in MuJoCo at dt, same feedforward + PD on its slider joints; mj_step timed."""
    try:
        import mujoco
    except ImportError:
        return None
    from server.model.mjcf import MujocoRobot

    mj = MujocoRobot.build(robot.params, timestep=dt)
    mj.set_state(robot.home.sliders)
    m, d = mj.model, mj.data
    dofs = mj.slider_dofs
    qadr = np.array([m.joint(f"s{i + 1}").qposadr[0] for i in range(3)])
    ref = _reference(robot, len(forces), dt)
    clock = time.perf_counter_ns
    durations = np.empty(len(forces), dtype=np.int64)
    for k in range(len(forces)):
        d.ctrl[:3] = forces[k] + 4000.0 * (ref[k] - d.qpos[qadr]) - 150.0 * d.qvel[dofs]
        t0 = clock()
        mujoco.mj_step(m, d)
        durations[k] = clock() - t0
    closure = mj.closure_error()
    mj.set_state(robot.home.sliders)
    fwd = time_calls(lambda k: mujoco.mj_forward(m, d), 20000)
    return {"sim_seconds_per_wall_second": dt / (float(durations[10:].mean()) * 1e-9),
            "mj_step": summarize(durations[10:]).as_dict(), "mj_forward": fwd.as_dict(),
            "closure_error_m": closure, "version": mujoco.__version__}


def _median_round(results: list[Any], rate: Any) -> Any:
    """The round with the median rate (the lower middle one for an even count)."""
    return sorted(results, key=rate)[(len(results) - 1) // 2]


def run(robot: Robot, *, seconds: float = 10.0, n: int = 20000, rounds: int = 3) -> dict[str, Any]:
    """Both simulators over ``rounds`` alternating rounds, each reported by its median round.

    Alternating the engines and taking each one's median round means a burst of load from
    other processes on the machine slows one round of each, not one engine's whole run.
    """
    dt = robot.params.control.period
    forces, _volts = feedforward(robot, seconds, 1.0 / dt)
    prototype = robot.params.replace(sim={"preset": "prototype"})
    ours: list[tuple[float, Stats]] = []
    effects: list[tuple[float, Stats]] = []
    theirs: list[dict[str, Any]] = []
    for _ in range(max(1, rounds)):
        ours.append(_ours(robot, forces, dt))
        effects.append(_ours(robot, forces, dt, prototype))
        mj_round = _mujoco(robot, forces, dt)
        if mj_round is not None:
            theirs.append(mj_round)
    rate, per_step = _median_round(ours, lambda r: r[0])
    fx_rate, fx_step = _median_round(effects, lambda r: r[0])
    model = robot.dynamics
    rng = np.random.default_rng(0)
    s0 = np.asarray(robot.home.sliders)
    states = s0 + rng.uniform(-0.01, 0.01, (256, 3))
    sds = rng.normal(0.0, 0.2, (256, 3))
    sdds = rng.normal(0.0, 2.0, (256, 3))
    fk = robot.forward_kinematics(s0)
    calls = {
        "inverse_dynamics": lambda k: model.inverse_dynamics(states[k % 256], sds[k % 256], sdds[k % 256]),
        "inverse_dynamics_with_pose": lambda k: model.inverse_dynamics(s0, sds[k % 256], sdds[k % 256], pose=fk),
        "forward_dynamics": lambda k: model.forward_dynamics(states[k % 256], sds[k % 256], sdds[k % 256]),
        "mass_matrix": lambda k: model.mass_matrix(states[k % 256]),
        "coriolis_matrix": lambda k: model.coriolis_matrix(states[k % 256], sds[k % 256]),
        "gravity": lambda k: model.gravity(states[k % 256]),
        "terms": lambda k: model.terms(states[k % 256], sds[k % 256]),
    }
    out: dict[str, Any] = {
        "control_rate_hz": 1.0 / dt, "seconds": seconds, "rounds": len(ours),
        "sim_seconds_per_wall_second": rate, "sim_step_with_encoders": per_step.as_dict(),
        "effects": {"preset": "prototype", "sim_seconds_per_wall_second": fx_rate,
                    "sim_step_with_encoders": fx_step.as_dict()},
        "calls": {name: time_calls(fn, n).as_dict() for name, fn in calls.items()},
    }
    if theirs:
        mj = _median_round(theirs, lambda r: r["sim_seconds_per_wall_second"])
        out["mujoco"] = mj
        out["ratio_ours_to_mujoco"] = rate / mj["sim_seconds_per_wall_second"]
        out["effects"]["ratio_to_mujoco"] = fx_rate / mj["sim_seconds_per_wall_second"]
    return out


def report(r: dict[str, Any]) -> str:
    lines = [
        f"virtual robot at {r['control_rate_hz']:g} Hz (full drive chain, encoders read): "
        f"{r['sim_seconds_per_wall_second']:8.1f} x real time over {r['seconds']:g} s "
        f"(median of {r.get('rounds', 1)} rounds alternating with MuJoCo's)",
        Stats(**r["sim_step_with_encoders"]).line("  step + read_encoders (per period)"),
    ]
    fx = r.get("effects")
    if fx is not None:
        lines.append(f"virtual robot, every plant effect on ([sim] preset = {fx['preset']!r}): "
                     f"{fx['sim_seconds_per_wall_second']:8.1f} x real time (same rounds)")
        lines.append(Stats(**fx["sim_step_with_encoders"]).line("  step + read_encoders (per period)"))
    for name, st in r["calls"].items():
        lines.append(Stats(**st).line(f"{name} (per call)"))
    if "mujoco" in r:
        mj = r["mujoco"]
        lines.append(f"MuJoCo {mj['version']} mj_step at 1 ms (soft closure, no drive): "
                     f"{mj['sim_seconds_per_wall_second']:8.1f} x real time, final closure error "
                     f"{mj['closure_error_m']:.2e} m")
        lines.append(Stats(**mj["mj_step"]).line("  mj_step (per period)"))
        lines.append(Stats(**mj["mj_forward"]).line("  mj_forward (per call)"))
        lines.append(f"ratio virtual robot / MuJoCo: {r['ratio_ours_to_mujoco']:.2f}")
        if fx is not None and "ratio_to_mujoco" in fx:
            lines.append(f"ratio virtual robot with every effect / MuJoCo: {fx['ratio_to_mujoco']:.2f}")
    else:
        lines.append("MuJoCo not installed: no comparison")
    return "\n".join(lines)
