"""The plan check: whether sampled references may be played, before they reach a law.

:func:`check_plan_samples` is the one check of a planned joint trajectory (slider positions,
velocities and accelerations on the loop's grid): finite, inside the soft stroke, within the
slider speed and acceleration bounds, and *consistent* — each velocity sample agrees with the
central difference of the positions around it, each acceleration sample with that of the
velocities, so that a hand-made plan whose derivatives contradict its positions (a law's
feed-forward fighting its feedback) is refused before it runs. It is a pure function of the
slice it is given, so a long plan can be checked in chunks (from another thread, between
periods): consecutive chunks must overlap by two samples (the central difference of sample k
needs k−1 and k+1), and ``offset`` makes the reported indices and times those of the whole
plan. :func:`check_plan_grid` checks the grid period against the loop's.

Consistency tolerance, per sample and slider: |x_k − (y_{k+1} − y_{k−1})/(2T)| ≤
abs + :data:`RELATIVE_TOLERANCE`·max(|x_k|, |difference|), with abs = :data:`VELOCITY_TOLERANCE`
for (x, y) = (q̇, q) and :data:`ACCELERATION_TOLERANCE` for (q̈, q̇). The central difference
differs from the derivative by T²/6·(third derivative) and, on a coarse grid, by a factor
sinc(ωT) for a component at ω. Measured on real plans (quintic point-to-point moves down to
1 mm in 0.05 s and 3 cm in 0.1 s, the experiments' multi-sines and the 0.77–2 Hz sweep sines,
5 Hz sines), the largest amount by which the mismatch exceeds the relative part is
1.5e-7 m/s and 1.2e-4 m/s² at 1 ms, 1.5e-4 m/s and 0.014 m/s² at 10 ms (the largest raw
mismatches: 3.6e-5 m/s and 5e-3 m/s² at 1 ms, 2.7e-3 m/s and 0.10 m/s² at 10 ms, for a
3 cm / 0.2 s quintic): the absolute parts, 1e-3 m/s and 0.1 m/s², leave a margin of about 7
at 10 ms. Refused for sure: a velocity ×2 (mismatch |d| > 1e-3 + 0.5·|d| once |d| > 2 mm/s),
an acceleration with its sign flipped (once |q̈| > 0.06 m/s²), a position jump of more than
3e-6 m at 1 ms (3e-5 m at 10 ms).

The task-level sibling, :func:`check_task_samples`, checks sampled *poses* (workspace, task
rates), and :func:`check_target` one target pose. Each returns "" when fine, else one line
naming the sample, its time, the slider or axis, the value and the bound.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from server.control.safety.limits import Limits
from server.errors import ConfigError
from server.model import workspace as ws
from server.model.params import RobotParams

__all__ = [
    "ACCELERATION_TOLERANCE",
    "RELATIVE_TOLERANCE",
    "VELOCITY_TOLERANCE",
    "check_plan_grid",
    "check_plan_samples",
    "check_target",
    "check_task_samples",
]

Array = npt.NDArray[np.float64]

VELOCITY_TOLERANCE = 1e-3
"""Absolute part of the velocity/position consistency tolerance [m/s]."""
ACCELERATION_TOLERANCE = 0.1
"""Absolute part of the acceleration/velocity consistency tolerance [m/s²]."""
RELATIVE_TOLERANCE = 0.25
"""Relative part of both consistency tolerances [-] (of the larger of sample and difference)."""

_AXES = ("heave", "roll", "pitch")
_UNITS = ("m", "rad", "rad")
_GRID_TOLERANCE = 1e-12
_TASK_SPEED = (0.5, math.radians(120.0), math.radians(120.0))  # heave [m/s], roll, pitch [rad/s]
_TASK_ACCEL = (10.0, math.radians(2000.0), math.radians(2000.0))  # [m/s², rad/s², rad/s²]


def check_plan_grid(plan_period: float, loop_period: float) -> str:
    """"" if a plan sampled every ``plan_period`` [s] may play on a loop of ``loop_period`` [s]."""
    if not (math.isfinite(plan_period) and plan_period > 0.0):
        return f"trajectory grid period must be a finite number > 0 s, got {plan_period!r}"
    if abs(plan_period - loop_period) > _GRID_TOLERANCE:
        return f"trajectory planned at period {plan_period:g} s; the loop runs at {loop_period:g} s"
    return ""


def check_plan_samples(position: npt.ArrayLike, velocity: npt.ArrayLike, acceleration: npt.ArrayLike, *,
                       period: float, limits: Limits, offset: int = 0) -> str:
    """Whether a slice of a joint plan may be played ("" when fine, else the first reason).

    Checks, in this order: shapes, finite numbers, the soft stroke, the slider speed bound,
    the slider acceleration bound (:attr:`Limits.max_slider_accel`), then the consistency of
    velocity with position and of acceleration with velocity (see the module docstring; at
    samples 1..N−2 of the slice). Pure function of its arguments: no state, safe on any
    thread.

    Args:
        position: q_d (N, 3) [m]. velocity: q̇_d (N, 3) [m/s]. acceleration: q̈_d (N, 3) [m/s²].
        period: the grid step T the samples are on [s] (sample k at t = k·T).
        limits: the loop's limits (soft stroke, speed and acceleration bounds).
        offset: index of the slice's first sample in the whole plan (reported indices and
            times are the plan's).

    Returns:
        "" or one line naming the first bad sample, its time, the slider, the value and the bound.
    """
    if not (math.isfinite(period) and period > 0.0):
        return f"trajectory grid period must be a finite number > 0 s, got {period!r}"
    position, velocity, acceleration = (np.asarray(a, dtype=np.float64) for a in (position, velocity, acceleration))
    shape = position.shape
    if position.ndim != 2 or shape[1:] != (3,) or velocity.shape != shape or acceleration.shape != shape \
            or not shape[0]:
        return (f"trajectory needs position, velocity and acceleration of shape (N, 3) with N >= 1, "
                f"got {position.shape}, {velocity.shape}, {acceleration.shape}")
    for name, unit, a in (("position", "m", position), ("velocity", "m/s", velocity),
                          ("acceleration", "m/s^2", acceleration)):
        bad = ~np.isfinite(a)
        if bad.any():
            k, i = np.argwhere(bad)[0]
            return (f"trajectory has non-finite slider references: {name} {a[k, i]} {unit} at "
                    f"{_where(k, i, period, offset)}")
    lo, hi = limits.soft_stroke
    outside = (position < lo) | (position > hi)
    if outside.any():
        k, i = np.argwhere(outside)[0]
        return (f"trajectory leaves the soft stroke [{lo:g}, {hi:g}] m: position {position[k, i]:.6g} m at "
                f"{_where(k, i, period, offset)} "
                f"(slider references {position.min():.4g}..{position.max():.4g} m)")
    why = _bounded(velocity, limits.max_slider_speed, "speed", "m/s", period, offset)
    if why:
        return why
    why = _bounded(acceleration, limits.max_slider_accel, "acceleration", "m/s^2", period, offset)
    if why:
        return why
    if position.shape[0] < 3:
        return ""
    why = _consistent(velocity, position, period, offset, "velocity", "position", "m/s", VELOCITY_TOLERANCE)
    return why or _consistent(acceleration, velocity, period, offset, "acceleration", "velocity", "m/s^2",
                              ACCELERATION_TOLERANCE)


def _where(k: int, i: int, period: float, offset: int) -> str:
    n = int(k) + offset
    return f"sample {n} (t = {n * period:.6g} s), slider {int(i) + 1}"


def _bounded(values: Array, bound: float, what: str, unit: str, period: float, offset: int) -> str:
    over = np.abs(values) > bound
    if not over.any():
        return ""
    k, i = np.argwhere(over)[0]
    return (f"trajectory slider {what} {values[k, i]:.6g} {unit} at {_where(k, i, period, offset)} "
            f"exceeds {bound:.6g} {unit}")


def _consistent(x: Array, y: Array, period: float, offset: int, name: str, of: str, unit: str,
                absolute: float) -> str:
    diff = (y[2:] - y[:-2]) / (2.0 * period)
    inner = x[1:-1]
    tol = absolute + RELATIVE_TOLERANCE * np.maximum(np.abs(inner), np.abs(diff))
    bad = ~(np.abs(inner - diff) <= tol)
    if not bad.any():
        return ""
    k, i = np.argwhere(bad)[0]
    return (f"trajectory {name} contradicts its {of}: {name} {inner[k, i]:.6g} {unit} at "
            f"{_where(k + 1, i, period, offset)}, central difference of the {of} {diff[k, i]:.6g} {unit} "
            f"(mismatch {abs(inner[k, i] - diff[k, i]):.3g} {unit} beyond the tolerance {tol[k, i]:.3g} {unit})")


def _vector(value: npt.ArrayLike, name: str) -> Array:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,))
    if not np.all(np.isfinite(arr)) or not np.all(arr > 0.0):
        raise ConfigError(f"{name} must be 3 finite values > 0 (heave [m..], roll, pitch [rad..]), got {value!r}")
    return np.array(arr)


def check_target(params: RobotParams, pose: npt.ArrayLike) -> str:
    """"" if a target pose (heave [m], roll [rad], pitch [rad]) is inside the workspace, else why."""
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    if p.shape != (3,):
        return f"target must be (heave [m], roll [rad], pitch [rad]), got shape {p.shape}"
    r = ws.check_pose(params, float(p[0]), float(p[1]), float(p[2]))
    return "" if r.reachable else f"target outside the workspace: {r.message}"


def check_task_samples(params: RobotParams, times: npt.ArrayLike, poses: npt.ArrayLike, *,
                       max_speed: npt.ArrayLike = _TASK_SPEED, max_accel: npt.ArrayLike = _TASK_ACCEL,
                       offset: int = 0) -> str:
    """Whether sampled poses are finite, inside the workspace and within task rate limits.

    Args:
        params: the robot (workspace).
        times: strictly increasing sample times (N,) [s].
        poses: (N, 3) poses (heave [m], roll [rad], pitch [rad]).
        max_speed: task-space rate limits (heave [m/s], roll, pitch [rad/s]).
        max_accel: task-space acceleration limits [m/s², rad/s², rad/s²].
        offset: index of the first sample in the whole trajectory (for the messages).

    Raises:
        ConfigError: a rate limit that is not 3 finite values > 0.
    """
    speed, accel = _vector(max_speed, "max_speed"), _vector(max_accel, "max_accel")
    t = np.asarray(times, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64)
    if t.ndim != 1 or p.shape != (t.size, 3) or t.size == 0:
        return f"need times (N,) and poses (N, 3), got {t.shape} and {p.shape}"
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        return "trajectory has non-finite times or poses"
    if t.size > 1 and not np.all(np.diff(t) > 0.0):
        return "sample times must increase strictly [s]"
    bad = np.flatnonzero(ws.reach_codes(params, p))
    if bad.size:
        k = int(bad[0])
        r = ws.check_pose(params, *p[k])
        return f"sample {k + offset} at t = {t[k]:.6g} s leaves the workspace: {r.message}"
    if t.size > 1:
        rate = np.diff(p, axis=0) / np.diff(t)[:, None]
        why = _task_bounded(rate, speed, t[1:], "speed", "/s")
        if why or t.size < 3:
            return why
        accel_samples = np.diff(rate, axis=0) / (0.5 * (t[2:] - t[:-2]))[:, None]
        return _task_bounded(accel_samples, accel, t[1:-1], "acceleration", "/s^2")
    return ""


def _task_bounded(values: Array, bound: Array, times: Array, what: str, suffix: str) -> str:
    over = np.abs(values) > bound * (1.0 + 1e-9)
    if not over.any():
        return ""
    k, axis = np.argwhere(over)[0]
    return (f"{_AXES[axis]} {what} {values[k, axis]:.6g} {_UNITS[axis]}{suffix} at "
            f"t = {times[k]:.6g} s exceeds {bound[axis]:.6g} {_UNITS[axis]}{suffix}")
