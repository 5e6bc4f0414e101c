"""The jog rate limiter between the operator's jog requests and the controller's reference.

:class:`JogLimiter`: a jog is a requested rate per task axis (heave [m/s], roll and pitch
  [rad/s]). Each cycle the reference rate moves towards it by at most ``max_accel``·dt, is
  clipped to ``max_speed``, and is integrated into the pose reference. It brakes (at
  ``max_accel``) when the pose at its stopping distance would leave the workspace, never
  steps outside it, and stops by itself if no jog request arrives for ``timeout`` (a
  dead-man: a front end that dies mid-jog does not leave the robot moving).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError
from server.model import workspace as ws
from server.model.params import RobotParams

__all__ = ["JogLimiter", "PoseCode", "pose_code_function"]

Array = npt.NDArray[np.float64]
PoseCode = Callable[[float, float, float], int]
_AXES = ("heave", "roll", "pitch")
_UNITS = ("m", "rad", "rad")


def pose_code_function(params: RobotParams) -> PoseCode:
    """A fast ``code(heave, roll, pitch)`` (0: reachable; see workspace.REASONS) for per-cycle use.

    Binds the compiled workspace check to preallocated buffers: no message formatting and
    no allocation per call (``check_pose`` formats a message every time).
    """
    limits = ws._limits(params)  # compiled kernel's limit vector, built once
    detail = np.empty(3)
    reach = ws._reach

    def code(heave: float, roll: float, pitch: float) -> int:
        return int(reach(heave, roll, pitch, limits, detail))

    return code


def _vector(value: npt.ArrayLike, name: str) -> tuple[float, float, float]:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,))
    if not np.all(np.isfinite(arr)) or not np.all(arr > 0.0):
        raise ConfigError(f"{name} must be 3 finite values > 0 (heave [m..], roll, pitch [rad..]), got {value!r}")
    return float(arr[0]), float(arr[1]), float(arr[2])


_MAX_SPEED = (0.02, math.radians(10), math.radians(10))
"""Default jog speed bound per axis (heave [m/s], roll [rad/s], pitch [rad/s])."""
_MAX_ACCEL = (0.2, math.radians(100), math.radians(100))
"""Default jog acceleration bound per axis [m/s², rad/s², rad/s²]."""


class JogLimiter:
    """Rate-limited jogging of the task-space pose reference.

    Args:
        params: the robot (workspace limits).
        max_speed: per axis (heave [m/s], roll [rad/s], pitch [rad/s]).
        max_accel: per axis [m/s², rad/s², rad/s²].
        timeout: without a new :meth:`command` for this long the jog stops [s].
        code: pose check (default :func:`pose_code_function`).
    """

    def __init__(self, params: RobotParams, *, max_speed: npt.ArrayLike = _MAX_SPEED,
                 max_accel: npt.ArrayLike = _MAX_ACCEL, timeout: float = 0.25, code: PoseCode | None = None) -> None:
        self.max_speed = _vector(max_speed, "max_speed")
        self.max_accel = _vector(max_accel, "max_accel")
        if not timeout > 0.0:
            raise ConfigError(f"timeout must be > 0 [s], got {timeout!r}")
        self.timeout = float(timeout)
        self._code = code or pose_code_function(params)
        self._pose = [0.0, 0.0, 0.0]
        self._rate = [0.0, 0.0, 0.0]
        self._target = [0.0, 0.0, 0.0]
        self._last_command = -math.inf
        self._out = np.zeros(3)
        self._out_rate = np.zeros(3)
        self.blocked = ""
        """Why the last step braked or stopped at the workspace boundary ("" if it did not)."""

    @property
    def pose(self) -> Array:
        """Pose reference (heave [m], roll [rad], pitch [rad]); updated in place."""
        return self._out

    @property
    def rate(self) -> Array:
        """Rate of the pose reference [m/s, rad/s, rad/s]; updated in place."""
        return self._out_rate

    def start(self, pose: npt.ArrayLike) -> None:
        """Begin jogging from ``pose`` at rest."""
        p = np.asarray(pose, dtype=np.float64)
        for i in range(3):
            self._pose[i], self._rate[i], self._target[i] = float(p[i]), 0.0, 0.0
        self._last_command = -math.inf
        self._publish()

    def command(self, rates: npt.ArrayLike, t: float) -> None:
        """Request jog rates (clipped to ``max_speed``; non-finite ones count as 0) at time ``t`` [s]."""
        r = np.asarray(rates, dtype=np.float64)
        for i in range(3):
            v, vmax = float(r[i]), self.max_speed[i]
            self._target[i] = 0.0 if not math.isfinite(v) else max(-vmax, min(vmax, v))
        self._last_command = t

    def step(self, t: float, dt: float) -> Array:
        """Advance the reference by the measured period ``dt`` [s]; returns :attr:`pose`."""
        stale = t - self._last_command > self.timeout
        rate, pose, amax = self._rate, self._pose, self.max_accel
        new = [0.0, 0.0, 0.0]
        for i in range(3):
            goal = 0.0 if stale else self._target[i]
            dv = amax[i] * dt
            new[i] = rate[i] + max(-dv, min(dv, goal - rate[i]))
        nxt = [pose[i] + new[i] * dt for i in range(3)]
        braking = [nxt[i] + new[i] * abs(new[i]) / (2.0 * amax[i]) for i in range(3)]
        self.blocked = ""
        code = self._code(*braking)
        if code != 0:
            self.blocked = f"braking: pose would leave the workspace ({ws.REASONS.get(code, code)})"
            for i in range(3):  # decelerate every axis at its limit
                dv = amax[i] * dt
                new[i] = rate[i] - max(-dv, min(dv, rate[i]))
            nxt = [pose[i] + new[i] * dt for i in range(3)]
        code = self._code(*nxt)
        if code != 0:
            self.blocked = f"stopped at the workspace boundary ({ws.REASONS.get(code, code)})"
            new, nxt = [0.0, 0.0, 0.0], list(pose)
        self._rate[:], self._pose[:] = new, nxt
        self._publish()
        return self._out

    def _publish(self) -> None:
        o, r = self._out, self._out_rate
        o[0], o[1], o[2] = self._pose
        r[0], r[1], r[2] = self._rate
