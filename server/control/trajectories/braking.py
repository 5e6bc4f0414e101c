"""The braking reference of a category-1 stop: each slider to rest at a fixed deceleration.

From the measured heights s₀ [m] and velocity v₀ [m/s] when the stop begins, slider i follows

    s_i(τ) = s₀ + v₀·τ − ½·sgn(v₀)·a·τ²,  ṡ_i = v₀ − sgn(v₀)·a·τ,  s̈_i = −sgn(v₀)·a

for τ < |v₀|/a, then holds the rest point s₀ + v₀·|v₀|/(2a) (IEC 60204-1 category 1: a
controlled stop with the drives powered). Each slider stops in its own time; the slowest
sets :attr:`BrakingSource.stop_time`. Slider space, no kinematics: it works at any pose the
encoders can still measure, and its deceleration bounds the stopping distance
v²/2a the soft-stroke margin must cover (:meth:`Limits.from_params`).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from server.control.controller import JointReference
from server.errors import TrajectoryError

__all__ = ["BrakingSource"]

_NAN3 = (math.nan, math.nan, math.nan)


class BrakingSource:
    """Reference source (:class:`~server.control.trajectories.sources.ReferenceSource`) of a
    category-1 stop.

    Args:
        sliders: measured slider heights at the start [m].
        velocity: estimated slider velocity ṡ at the start [m/s] (non-finite counts as 0).
        deceleration: braking deceleration a [m/s²] (``safety.braking_deceleration``).
        t0: time of the start [s].

    Raises:
        TrajectoryError: a deceleration that is not finite and positive, or non-finite heights.
    """

    name = "braking"

    def __init__(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, deceleration: float, t0: float) -> None:
        a = float(deceleration)
        if not (math.isfinite(a) and a > 0.0):
            raise TrajectoryError(f"braking deceleration must be finite and > 0 [m/s^2], got {deceleration!r}")
        s0 = np.array(sliders, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(s0)):
            raise TrajectoryError(f"braking needs finite slider heights [m], got {s0.tolist()}")
        v0 = np.nan_to_num(np.array(velocity, dtype=np.float64).reshape(3), nan=0.0, posinf=0.0, neginf=0.0)
        self._s0, self._v0, self._t0 = s0, v0, float(t0)
        self._dir = np.sign(v0)
        self._stop = np.abs(v0) / a  # [s] per slider
        self._a = a
        self.rest = s0 + v0 * np.abs(v0) / (2.0 * a)
        """Where each slider comes to rest [m]."""
        self.stop_time = float(self._stop.max())
        """When the last slider is at rest, from t0 [s]."""
        self._position, self._velocity, self._acceleration = np.zeros(3), np.zeros(3), np.zeros(3)
        self._ref = JointReference(self._position, self._velocity, self._acceleration)
        self._done = False

    def step(self, t: float, dt: float) -> JointReference:
        """The reference at ``t`` [s] (arrays updated in place, no allocation)."""
        tau = t - self._t0
        position, velocity, acceleration = self._position, self._velocity, self._acceleration
        a = self._a
        for i in range(3):
            ts = self._stop[i]
            if tau < ts:
                d = self._dir[i]
                tt = max(tau, 0.0)
                position[i] = self._s0[i] + self._v0[i] * tt - 0.5 * d * a * tt * tt
                velocity[i] = self._v0[i] - d * a * tt
                acceleration[i] = -d * a
            else:
                position[i], velocity[i], acceleration[i] = self.rest[i], 0.0, 0.0
        self._done = tau >= self.stop_time
        return self._ref

    @property
    def done(self) -> bool:
        """Every slider's reference is at rest."""
        return self._done

    @property
    def pose(self) -> tuple[float, float, float]:
        """No task-space reference (NaN)."""
        return _NAN3
