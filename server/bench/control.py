"""``prs3 bench control``: cost of one full control step per law (median and p99, never asserted).

One step is :meth:`server.control.cycle.ControlCycle.step`, the very code the real-time loop
runs each period: forward kinematics warm-started from the previous period (paper eqs. 1–4),
the velocity estimate, the model terms M, C, G, the control law (Tables 2–4), the output
limit and the volts. The model is timed in both of its forms: the nominal model (Newton–Euler
with the standard parameters, ``route="direct"``) and the form an identified model takes
(base parameters through the regressor, eqs. 13–18, ``route="regressor"``), which is what
the experiments run with. The states are taken along a multi-axis sine
sampled at 1 kHz, measured sliders a little off the reference (as a tracking error would put
them), so the FK warm start, the model and the law see a moving robot. I/O is not included
(the paper's < 4 ms includes its card access).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from server.bench._stats import Stats, time_calls
from server.control.controller import JointReference
from server.control.cycle import ControlCycle
from server.control.registry import BUILTIN_CONTROLLERS
from server.control.trajectories import MultiSine, SineComponent, plan
from server.model import Robot
from server.model.dynamics import DynamicModel, base_parameters, standard_parameters

__all__ = ["TARGET_MEDIAN_US", "report", "run"]

TARGET_MEDIAN_US = 50.0
"""Target cost of one control step, median [µs] (issue 4)."""


def _states(robot: Robot, seconds: float, period: float) -> tuple[np.ndarray, list[JointReference]]:
    """Measured sliders (N, 3) [m] and the joint references along a heave/roll/pitch multi-sine."""
    home = (robot.geometry.home_heave, 0.0, 0.0)
    sines = (SineComponent("heave", 0.03, 0.5), SineComponent("roll", math.radians(8.0), 0.3),
             SineComponent("pitch", math.radians(6.0), 0.7, 0.5))
    traj = plan(robot, MultiSine(home, sines, seconds, fade=min(1.0, seconds / 4)), period=period)
    rng = np.random.default_rng(0)
    # A tracking error of a few tenths of a millimetre, quantised like 1 µm encoder counts.
    sliders = np.round((traj.position + rng.normal(0.0, 2e-4, traj.position.shape)) * 1e6) / 1e6
    return sliders, [traj.at(k) for k in range(len(traj))]


def _model(robot: Robot, route: str) -> DynamicModel:
    if route == "direct":
        return robot.dynamics
    base = base_parameters(robot.params)
    return DynamicModel.from_base(robot.params, base, base.from_standard(standard_parameters(robot.params)))


def run(robot: Robot, *, n: int = 20000, seconds: float = 10.0,
        routes: tuple[str, ...] = ("direct", "regressor")) -> dict[str, Any]:
    """Time ``n`` control steps of each built-in law, per model route [µs].

    Args:
        robot: the robot (its nominal parameters; the regressor route gets them as base
            parameters, as an identified model would).
        n: timed steps per law (after a warm-up).
        seconds: length of the sine the states come from [s] (at 1 ms).
        routes: model forms to time (``"direct"``, ``"regressor"``).
    """
    period = 1e-3
    sliders, refs = _states(robot, seconds, period)
    m = len(refs)
    laws: list[dict[str, Any]] = []
    for route in routes:
        model = _model(robot, route)
        for cls in BUILTIN_CONTROLLERS:
            cycle = ControlCycle(robot, cls(model, robot.params))
            cycle.reset(sliders[0])

            def step(k: int, cycle: ControlCycle = cycle) -> None:
                j = k % m
                if j == 0:
                    cycle.reset(sliders[0])  # wrap around without a jump for the FK warm start
                cycle.step(k * period, period, sliders[j], refs[j])

            stats = time_calls(step, n, warmup=500)
            laws.append({"controller": cls.name, "title": cls.title, "route": route, **stats.as_dict()})
    medians = [row["median_us"] for row in laws]
    return {"laws": laws, "target_median_us": TARGET_MEDIAN_US, "worst_median_us": max(medians),
            "meets_target": max(medians) <= TARGET_MEDIAN_US, "states": m, "period_s": period,
            "step": "ControlCycle.step: warm FK, velocity estimate, M/C/G, law, limit, volts"}


def report(r: dict[str, Any]) -> str:
    """The figures as text, one line per law."""
    lines = [f"One full control step ({r['step']}), {r['states']} states along a heave/roll/pitch sine;",
             "model terms by Newton-Euler [N-E] (nominal) or by the base-parameter regressor [regr] (identified):"]
    for row in r["laws"]:
        stats = Stats(row["median_us"], row["p99_us"], row["max_us"], row["mean_us"], row["n"])
        route = {"direct": "N-E", "regressor": "regr"}.get(row.get("route", "direct"), row.get("route"))
        lines.append(stats.line(f"{row['controller']} [{route}]"))
    verdict = "meets" if r["meets_target"] else "MISSES"
    lines.append(f"worst median {r['worst_median_us']:.2f} us: {verdict} the target of "
                 f"{r['target_median_us']:g} us median")
    return "\n".join(lines)
