"""Slider velocity from encoder positions: backward difference and a first-order low-pass.

Incremental encoders give positions only; the control laws need q̇. A backward difference
amplifies the encoder quantum (1 count / period: 1e-6 m / 1 ms = 1 mm/s on the default
robot), so it is smoothed by a first-order low-pass of corner ``cutoff``; the filter is
discretised exactly for the *measured* period, so a late cycle does not distort it.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError

__all__ = ["VelocityEstimator"]

Array = npt.NDArray[np.float64]


class VelocityEstimator:
    """ṡ estimate [m/s] from successive slider positions [m].

    Args:
        cutoff: low-pass corner [Hz]; ``None`` or ``inf`` gives the raw backward difference.
    """

    def __init__(self, cutoff: float | None = 50.0) -> None:
        if cutoff is not None and not (cutoff > 0.0):
            raise ConfigError(f"velocity cutoff must be > 0 Hz (or None), got {cutoff!r}")
        self.cutoff = math.inf if cutoff is None else float(cutoff)
        self._last: Array | None = None
        self._v = np.zeros(3)

    def reset(self, position: npt.ArrayLike, velocity: npt.ArrayLike = (0.0, 0.0, 0.0)) -> None:
        """Start from a known position [m] and velocity [m/s]."""
        self._last = np.array(position, dtype=np.float64)
        self._v = np.array(velocity, dtype=np.float64)

    def update(self, position: Array, dt: float) -> Array:
        """New estimate after a sample ``position`` [m] taken ``dt`` [s] after the last one."""
        if self._last is None or not dt > 0.0:
            self.reset(position, self._v if self._last is not None else (0.0, 0.0, 0.0))
            return self._v
        raw = (position - self._last) / dt
        self._last[:] = position
        if math.isinf(self.cutoff):
            self._v[:] = raw
        else:
            a = 1.0 - math.exp(-2.0 * math.pi * self.cutoff * dt)
            self._v += a * (raw - self._v)
        return self._v
