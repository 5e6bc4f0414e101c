"""Instability detector: a growing oscillation of the loop, seen long before a stroke limit.

A sampled loop with too much gain oscillates with an amplitude that grows every cycle of the
oscillation — at the Nyquist frequency (command sign flipping every period, too much K_d) or
at tens of Hz (too much K_p) — until the command saturates; then the saturated command keeps
flipping sign. Both show within a few oscillation cycles, while the platform has moved
micrometres to a few millimetres, so the supervisor can fault before the soft stroke. Two
rules, per slider:

* **growing oscillation**: on the command [V] and on the following error q_d − q [m], each
  high-passed (first order, ``highpass`` Hz) to remove the feed-forward and the set point,
  the peaks of successive half-cycles (between sign changes) grow ``growing`` times in a
  row, by at least ``ratio`` overall, each half-cycle shorter than ``max_half_cycle``, and
  the last peak exceeds the channel's floor (``command_floor``, ``error_floor``): a
  noise-driven or a well-damped signal does not grow monotonically for that long. Given the
  reference q_d (high-passed the same way; its peaks over the same half-cycles), a stable loop
  driven by a reference whose oscillation grows (a rough road's washout, a sine's fade-in)
  follows it with a bounded error, |e| <= |S(jω)|·|q_d| with a sensitivity peak |S| below 2 in
  a robust loop: the error's peak must then also reach ``ratio`` times the reference's largest
  peak over those half-cycles, and a command's growth must outrun the reference's own growth
  (floored at ``error_floor``) by ``ratio``. Without this, a 6 Hz road cue tripped PD+G;
* **saturation flipping**: the command reaches ``saturation_fraction`` of the drive's range
  with alternating signs, each within ``max_half_cycle`` of the last, while the following
  error's peak grows from one half-cycle to the next (by ``ratio`` at once or twice in a
  row), or ``flips`` times whatever the error (a braking manoeuvre saturates once each way
  with a shrinking error). A bang-bang oscillation accelerates the platform at the drive's
  full force, so this rule trips within two or three half-cycles (7 ms for K_p = 1e8 on the
  default robot at 1 kHz, before the slider-speed limit at 15 ms).

:meth:`InstabilityDetector.update` is plain float arithmetic on lists (~2 µs on the 2-core
VM), with no allocation unless it trips.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from server.errors import ConfigError

__all__ = ["InstabilityDetector"]

_CMD, _ERR = 0, 3  # channel offsets: commands of sliders 0..2, then their following errors


class InstabilityDetector:
    """Growing-oscillation and saturation-flipping detector on the loop's command and error.

    Args:
        volt_limits: the drive's command range [V] (low, high).
        highpass: corner of the high-pass each channel is seen through [Hz].
        command_floor: smallest command oscillation peak that trips [V].
        error_floor: smallest following-error oscillation peak that trips [m].
        growing: consecutive growing half-cycle peaks that trip.
        ratio: growth of the peak over those half-cycles that trips [-].
        max_half_cycle: longest half-cycle of an oscillation counted (slower ones are motion,
            left to the following-error limit) [s].
        saturation_fraction: |command| at or above this fraction of the range is saturated.
        flips: saturated commands of alternating sign that trip.

    Raises:
        ConfigError: an option out of its range (named).
    """

    def __init__(self, volt_limits: tuple[float, float], *, highpass: float = 5.0,
                 command_floor: float = 0.2, error_floor: float = 3e-4, growing: int = 4,
                 ratio: float = 2.0, max_half_cycle: float = 0.1, saturation_fraction: float = 0.98,
                 flips: int = 6) -> None:
        lo, hi = float(volt_limits[0]), float(volt_limits[1])
        for name, value in (("highpass", highpass), ("command_floor", command_floor), ("error_floor", error_floor),
                            ("ratio", ratio), ("max_half_cycle", max_half_cycle),
                            ("saturation_fraction", saturation_fraction)):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"instability detector: {name} must be finite and > 0, got {value!r}")
        if not (lo < 0.0 < hi) or growing < 1 or flips < 2:
            raise ConfigError(f"instability detector: volt_limits must straddle 0 V, growing >= 1, flips >= 2; "
                             f"got {volt_limits!r}, {growing!r}, {flips!r}")
        self.highpass, self.growing, self.ratio = float(highpass), int(growing), float(ratio)
        self.max_half_cycle, self.flips = float(max_half_cycle), int(flips)
        self._floors = [command_floor] * 3 + [error_floor] * 3
        self._sat_lo, self._sat_hi = saturation_fraction * lo, saturation_fraction * hi
        self._dt = -1.0
        self._a = 0.0
        self.axis = -1
        """Slider (0..2) of the last trip, -1 before one."""
        self.amplitude = 0.0
        """The last trip's oscillation peak [V or m] (saturation flips: the flip count)."""
        self.bound = 0.0
        """The bound it passed: the floor [V or m], or the flip count."""
        self.unit = ""
        self.reset()

    def reset(self) -> None:
        """Forget the signals' history (call when the output stops or restarts)."""
        self._lp = [0.0] * 6
        self._sign = [0] * 6
        self._peak = [0.0] * 6
        self._prev = [0.0] * 6
        self._base = [0.0] * 6
        self._count = [0] * 6
        self._half = [0.0] * 6
        self._fresh = True
        self._sat_sign = [0] * 3
        self._sat_age = [math.inf] * 3
        self._flips = [0] * 3
        self._grown = [0] * 3
        self._e_peak = [0.0] * 3
        self._e_prev = [0.0] * 3
        self._r_lp = [0.0] * 3
        self._r_hp = [0.0] * 3  # this period's high-passed reference of each slider [m]
        self._r_peak = [0.0] * 6  # the reference's peak over each channel's present half-cycle [m]
        self._r_base = [0.0] * 6  # ... and over the half-cycle its growth is counted from [m]
        self._r_win = [0.0] * 6  # ... and its largest over the half-cycles counted [m]
        self._with_ref = False

    def update(self, dt: float, volts: Sequence[float], errors: Sequence[float] | None = None,
               references: Sequence[float] | None = None) -> str | None:
        """Feed one period; the reason of a trip, or None.

        Args:
            dt: measured period [s].
            volts: the command of each slider this period [V].
            errors: following error q_d − q of each slider [m] (None: only the command is watched).
            references: the reference q_d of each slider [m] (None: a growth is judged alone, not
                against the reference's).
        """
        if dt != self._dt:
            self._dt = dt
            self._a = 1.0 - math.exp(-2.0 * math.pi * self.highpass * dt) if dt > 0.0 else 0.0
        if self._fresh:  # start the high-passes at the first sample: no step into them
            self._fresh = False
            for i in range(3):
                self._lp[_CMD + i] = volts[i]
                if errors is not None:
                    self._lp[_ERR + i] = errors[i]
                if references is not None:
                    self._r_lp[i] = references[i]
            return None
        self._with_ref = references is not None
        if references is not None:
            a, r_lp, r_hp = self._a, self._r_lp, self._r_hp
            for i in range(3):
                r_lp[i] += a * (references[i] - r_lp[i])
                r_hp[i] = abs(references[i] - r_lp[i])
        for i in range(3):
            v = volts[i]
            e = errors[i] if errors is not None else None
            reason = self._saturation(i, v, e, dt)
            if reason is None:
                reason = self._channel(_CMD + i, v, dt)
            if reason is None and e is not None:
                reason = self._channel(_ERR + i, e, dt)
            if reason is not None:
                return reason
        return None

    def _saturation(self, i: int, v: float, e: float | None, dt: float) -> str | None:
        sign = 1 if v >= self._sat_hi else -1 if v <= self._sat_lo else 0
        age = self._sat_age[i] = self._sat_age[i] + dt
        if e is not None and abs(e) > self._e_peak[i]:
            self._e_peak[i] = abs(e)
        if sign == 0:
            if age > self.max_half_cycle:
                self._flips[i] = self._grown[i] = 0
            return None
        last = self._sat_sign[i]
        self._sat_sign[i], self._sat_age[i] = sign, 0.0
        if sign == last and age <= self.max_half_cycle:
            return None
        if sign == last or age > self.max_half_cycle:  # a new episode of saturation
            self._flips[i], self._grown[i], self._e_prev[i], self._e_peak[i] = 1, 0, 0.0, 0.0
            return None
        # A flip closes a half-cycle of the saturated oscillation: did the error grow over it?
        self._flips[i] += 1
        peak, prev = self._e_peak[i], self._e_prev[i]
        if e is not None and prev > 0.0 and peak > prev and peak >= self._floors[_ERR + i]:
            self._grown[i] += 1
            if peak >= self.ratio * prev or self._grown[i] >= 2:
                return self._trip(i, peak, self._floors[_ERR + i], "m",
                                  f"command saturated with alternating sign while the following error's "
                                  f"half-cycle peak grew {peak / prev:.3g}x to {peak:.4g} m")
        elif prev > 0.0:
            self._grown[i] = 0
        self._e_prev[i], self._e_peak[i] = peak, 0.0
        if self._flips[i] >= self.flips:
            return self._trip(i, float(self._flips[i]), float(self.flips), "",
                              f"command saturated with alternating sign {self._flips[i]} times, "
                              f"each within {self.max_half_cycle:g} s")
        return None

    def _channel(self, c: int, x: float, dt: float) -> str | None:
        lp = self._lp[c] + self._a * (x - self._lp[c])
        self._lp[c] = lp
        y = x - lp
        r = self._r_hp[c % 3] if self._with_ref else 0.0
        sign = 1 if y > 0.0 else -1 if y < 0.0 else self._sign[c]
        if sign == self._sign[c] or self._sign[c] == 0:
            self._sign[c] = sign
            self._peak[c] = max(self._peak[c], abs(y))
            self._r_peak[c] = max(self._r_peak[c], r)
            self._half[c] += dt
            if self._half[c] > self.max_half_cycle:
                self._count[c] = 0
            return None
        # A sign change closes the half-cycle whose peak is self._peak[c].
        peak, prev, r_peak = self._peak[c], self._prev[c], self._r_peak[c]
        if self._half[c] <= self.max_half_cycle and prev > 0.0 and peak > prev:
            self._count[c] += 1
            self._r_win[c] = max(self._r_win[c], r_peak)
        else:
            self._count[c] = 0
            self._base[c], self._r_base[c], self._r_win[c] = peak, r_peak, r_peak
        self._prev[c] = peak
        self._sign[c], self._peak[c], self._half[c], self._r_peak[c] = sign, abs(y), dt, r
        if self._count[c] >= self.growing and peak >= self._floors[c] and peak >= self.ratio * self._base[c]:
            error = c >= _ERR
            if error:
                if peak < self.ratio * self._r_win[c]:
                    return None  # within what the reference drives a robust loop to: not unstable
            else:
                floor = self._floors[_ERR]
                driven = max(r_peak, floor) / max(self._r_base[c], floor)  # the reference's own growth [-]
                if peak < self.ratio * driven * self._base[c]:
                    return None  # it grows with the reference: a driven, stable response
            return self._trip(c - _ERR if error else c, peak, self._floors[c], "m" if error else "V",
                              f"{'following error' if error else 'command'} oscillation grew "
                              f"{peak / self._base[c]:.3g}x over {self._count[c]} half-cycles to {peak:.4g} "
                              f"{'m' if error else 'V'}")
        return None

    def _trip(self, axis: int, value: float, bound: float, unit: str, reason: str) -> str:
        self.axis, self.amplitude, self.bound, self.unit = axis, value, bound, unit
        return reason
