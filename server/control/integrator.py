"""The integral term of a control law, with anti-windup and bumpless behaviour.

The state is the integral *term* I = ∫ K_i·e dt (per joint, in the law's output units),
not ∫ e dt. Changing K_i therefore changes only the slope of I, never its value, so the
output stays continuous (the rescaling ∫e -> K_i,old/K_i,new·∫e done implicitly).

Anti-windup, two mechanisms:
    * clamp: |I_j| <= limit_j at every step;
    * conditional integration: a joint whose output saturated in the previous period does
      not integrate in the direction that would push it further into saturation.

Laws subtract the term (τ = ... − I), so a joint saturated high (+1) stops integrating
K_i·e < 0 and a joint saturated low (−1) stops integrating K_i·e > 0.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["Integrator"]

Array = npt.NDArray[np.float64]


class Integrator:
    """Per-joint integral term I = ∫ K_i·e dt with clamp and conditional integration."""

    __slots__ = ("_rate", "value")

    def __init__(self) -> None:
        self.value: Array = np.zeros(3)
        self._rate: Array = np.zeros(3)

    def step(self, ki: Array, e: Array, dt: float, limit: Array, saturation: Array | None) -> Array:
        """Advance by one period and return the term (a view of the state).

        Args:
            ki: integral gain per joint [law units / (m·s)].
            e: position error q − q_d [m].
            dt: measured period [s].
            limit: clamp of |I| per joint [law units].
            saturation: +1 / −1 where the output saturated high / low last period, else 0;
                ``None`` when no joint saturated (the common case, skipped cheaply).
        """
        rate = np.multiply(ki, e, out=self._rate)
        if saturation is not None:
            # Windup: saturated high (+1) while the term would grow the output (rate < 0).
            rate[saturation * rate < 0.0] = 0.0
        value = self.value
        value += rate * dt
        np.minimum(np.maximum(value, -limit, out=value), limit, out=value)
        return value

    def set(self, value: npt.ArrayLike, limit: Array) -> Array:
        """Set the term (clamped to ``limit``); returns the part of ``value`` that did not fit."""
        want = np.asarray(value, dtype=np.float64)
        np.clip(want, -limit, limit, out=self.value)
        return want - self.value

    def reset(self) -> None:
        self.value[:] = 0.0
