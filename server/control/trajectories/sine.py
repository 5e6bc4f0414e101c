"""Sines and multi-sines on heave, roll and pitch about a centre pose.

x(t) = c + w(t)·Σ_k A_k·sin(2π f_k t + φ_k)·e_axis(k), with w an optional fade envelope
(quintic rise over ``fade`` seconds at the start, fall at the end; w = 1 without a fade) so
that the reference can start and end at rest. Rates and accelerations are exact:
ẋ = ẇ·S + w·Ṡ, ẍ = ẅ·S + 2ẇ·Ṡ + w·S̈.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from server.control.trajectories.profiles import blend
from server.control.trajectories.task import AXES, Array, TaskTrajectory, as_pose, positive_duration
from server.errors import TrajectoryError

__all__ = ["Axis", "MultiSine", "Sine", "SineComponent"]

Axis = Literal["heave", "roll", "pitch"]


@dataclass(frozen=True)
class SineComponent:
    """One sine: ``amplitude`` [m for heave, rad for roll/pitch], ``frequency`` [Hz], ``phase`` [rad]."""

    axis: Axis
    amplitude: float
    frequency: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        if self.axis not in AXES:
            raise TrajectoryError(f"sine axis must be one of {', '.join(AXES)}, got {self.axis!r}")
        for name, value, unit in (("amplitude", self.amplitude, "m or rad"), ("frequency", self.frequency, "Hz"),
                                  ("phase", self.phase, "rad")):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise TrajectoryError(f"sine {name} [{unit}] must be a finite number, got {value!r}")
        if self.frequency <= 0.0:
            raise TrajectoryError(f"sine frequency [Hz] must be > 0, got {self.frequency!r}")


class MultiSine(TaskTrajectory):
    """A sum of sines about ``center`` for ``duration`` [s], optionally faded in and out.

    Args:
        center: pose the sines oscillate about (heave [m], roll [rad], pitch [rad]).
        components: the sines (several may share an axis).
        duration: length [s].
        fade: rise and fall time of the envelope [s] (0: none; at most duration/2).
    """

    def __init__(self, center: npt.ArrayLike, components: Iterable[SineComponent], duration: float, *,
                 fade: float = 0.0) -> None:
        self.center = as_pose(center, "sine centre pose")
        self.components = tuple(components)
        if not self.components or not all(isinstance(c, SineComponent) for c in self.components):
            raise TrajectoryError("a multi-sine needs one or more SineComponent")
        self._duration = positive_duration(duration)
        if not (math.isfinite(fade) and 0.0 <= fade <= self._duration / 2.0):
            raise TrajectoryError(f"fade [s] must be in [0, duration/2 = {self._duration / 2:g}], got {fade!r}")
        self.fade = float(fade)
        self._axis = np.array([AXES.index(c.axis) for c in self.components])
        self._amp = np.array([c.amplitude for c in self.components])
        self._omega = np.array([2.0 * math.pi * c.frequency for c in self.components])
        self._phase = np.array([c.phase for c in self.components])

    def __repr__(self) -> str:
        return f"MultiSine({self.center.tolist()}, {self.components}, {self._duration:g}, fade={self.fade:g})"

    @property
    def duration(self) -> float:
        return self._duration

    def _envelope(self, t: Array) -> tuple[Array, Array, Array]:
        n = t.shape[0]
        if self.fade == 0.0:
            return np.ones(n), np.zeros(n), np.zeros(n)
        f = self.fade
        up, dup, ddup = blend(t / f)
        down, ddown, dddown = blend((self._duration - t) / f)
        rising = t < f
        w = np.where(rising, up, down)
        dw = np.where(rising, dup / f, -ddown / f)
        ddw = np.where(rising, ddup / f**2, dddown / f**2)
        return w, dw, ddw

    def _evaluate(self, t: Array) -> tuple[Array, Array, Array]:
        arg = np.outer(t, self._omega) + self._phase
        sin, cos = np.sin(arg) * self._amp, np.cos(arg) * self._amp
        # the pose offset, its rates and accels before the envelope w (task space, not sliders)
        wave = np.zeros((t.shape[0], 3))
        rates, accels = np.zeros_like(wave), np.zeros_like(wave)
        for k, axis in enumerate(self._axis):
            wave[:, axis] += sin[:, k]
            rates[:, axis] += self._omega[k] * cos[:, k]
            accels[:, axis] -= self._omega[k] ** 2 * sin[:, k]
        w, dw, ddw = (x[:, None] for x in self._envelope(t))
        return (self.center + w * wave, dw * wave + w * rates, ddw * wave + 2.0 * dw * rates + w * accels)


class Sine(MultiSine):
    """One sine on one axis about ``center`` (heave sweeps of the paper's Fig. 10).

    Args:
        center: pose it oscillates about.
        axis: ``"heave"``, ``"roll"`` or ``"pitch"``.
        amplitude: [m] for heave, [rad] for roll and pitch.
        frequency: [Hz].
        duration: length [s]; or give ``cycles`` (duration = cycles / frequency).
        phase: [rad] (0: starts at the centre, moving up).
        fade: rise and fall time of the envelope [s].
    """

    def __init__(self, center: npt.ArrayLike, axis: Axis, amplitude: float, frequency: float,
                 duration: float | None = None, *, cycles: float | None = None, phase: float = 0.0,
                 fade: float = 0.0) -> None:
        component = SineComponent(axis, amplitude, frequency, phase)
        if (duration is None) == (cycles is None):
            raise TrajectoryError("give exactly one of duration [s] and cycles")
        if duration is None:
            duration = positive_duration(cycles, "cycles") / frequency
        super().__init__(center, (component,), duration, fade=fade)
