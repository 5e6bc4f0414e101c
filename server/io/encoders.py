"""Incremental encoders: raw counter values -> slider positions [m].

A quadrature counter holds ``bits``-bit values that wrap around (the PCL-833 counts in
32 bits). Positions are relative to power-up, so each slider's position is

    s_i = sign_i · n_i / counts_per_metre + offset_i,

with n_i the counts accumulated since the first reading (unwrapped: each step is taken as
the shortest way round the counter's modulus) and offset_i set by homing.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError

__all__ = ["Encoders", "counts_from_positions", "unwrap_step"]


def unwrap_step(raw: int, last: int, bits: int) -> int:
    """Signed count change from ``last`` to ``raw`` on a wrapping ``bits``-bit counter.

    The step is taken as the shortest way round: any |step| < 2^(bits−1) is exact.
    """
    half = 1 << (bits - 1)
    return ((raw - last + half) & ((1 << bits) - 1)) - half


def counts_from_positions(positions: Sequence[float], zero: Sequence[float], counts_per_metre: float,
                          signs: Sequence[int], bits: int, start: Sequence[int] = (0, 0, 0)) -> list[int]:
    """Raw counter values a counter shows at ``positions`` [m] (the inverse chain, for simulators).

    Args:
        positions: slider heights now [m].
        zero: slider heights at power-up, where the counters read ``start`` [m].
        counts_per_metre: encoder resolution at the slider [count/m].
        signs: +1 or −1 per slider, sign of the counts for upward motion.
        bits: counter width [bit].
        start: raw counter values at power-up.
    """
    mask = (1 << bits) - 1
    return [(start[i] + round(signs[i] * (positions[i] - zero[i]) * counts_per_metre)) & mask
            for i in range(3)]


class Encoders:
    """Three incremental encoders: unwrapping, scaling and homing offsets.

    Args:
        counts_per_metre: resolution at the slider (drive.counts_per_metre) [count/m].
        bits: counter width (drive.encoder_counter_bits) [bit].
        signs: +1 or −1 per slider, sign of the counts for upward motion.
    """

    def __init__(self, counts_per_metre: float, *, bits: int = 32, signs: Sequence[int] = (1, 1, 1)) -> None:
        if not counts_per_metre > 0.0:
            raise ConfigError(f"counts_per_metre must be > 0 [count/m], got {counts_per_metre!r}")
        if any(s not in (-1, 1) for s in signs) or len(signs) != 3:
            raise ConfigError(f"signs must be three values of +1 or -1, got {list(signs)}")
        self._bits = int(bits)
        self._metres = [s / counts_per_metre for s in signs]  # metres per count, signed
        self._last = [0, 0, 0]
        self._total = [0, 0, 0]
        self._offsets = [0.0, 0.0, 0.0]
        self._positions = np.zeros(3)
        self._view = self._positions.view()
        self._view.setflags(write=False)
        self.max_step = 0
        """Largest |count change| of the last update, for the encoder sanity check [count]."""
        self.started = False
        """True once :meth:`start` has taken the first reading."""
        self.homed = False
        """True once :meth:`home_to` has set the offsets."""

    @property
    def positions(self) -> npt.NDArray[np.float64]:
        """Slider positions of the last update [m] (read-only view, updated in place)."""
        return self._view

    @property
    def counts(self) -> tuple[int, int, int]:
        """Counts accumulated since :meth:`start`, unwrapped [count]."""
        return self._total[0], self._total[1], self._total[2]

    @property
    def offsets(self) -> tuple[float, float, float]:
        """Homing offsets [m]."""
        return self._offsets[0], self._offsets[1], self._offsets[2]

    def start(self, raw: Sequence[int]) -> None:
        """Take the first raw reading: counts restart at 0 and the encoders need homing again.

        A reconfigured card may have reset its counters, so offsets from before are void.
        """
        for i in range(3):
            self._last[i] = int(raw[i])
            self._total[i] = 0
            self._offsets[i] = 0.0
        self.max_step = 0
        self.started = True
        self.homed = False
        self._refresh()

    def update(self, raw: Sequence[int]) -> None:
        """Take one raw reading per slider; :attr:`positions` and :attr:`max_step` follow."""
        bits, last, total = self._bits, self._last, self._total
        largest = 0
        for i in range(3):
            r = raw[i]
            step = unwrap_step(r, last[i], bits)
            last[i] = r
            total[i] += step
            if step > largest or -step > largest:
                largest = abs(step)
        self.max_step = largest
        self._refresh()

    def home_to(self, positions: npt.ArrayLike) -> None:
        """Set the offsets so that the current reading is ``positions`` [m]; marks homed."""
        target = np.asarray(positions, dtype=np.float64)
        for i in range(3):
            self._offsets[i] = float(target[i]) - self._total[i] * self._metres[i]
        self.homed = True
        self._refresh()

    def _refresh(self) -> None:
        p, t, m, o = self._positions, self._total, self._metres, self._offsets
        p[0] = t[0] * m[0] + o[0]
        p[1] = t[1] * m[1] + o[1]
        p[2] = t[2] * m[2] + o[2]
