"""The washout's building blocks: discretised linear filters, smooth saturation, false-cue guard, spike filter.

Linear filters are continuous transfer functions discretised exactly for an input that is
linear between samples (first-order hold, "foh": the state-space form of
``scipy.signal.cont2discrete(..., method="foh")``). The offline cue interpolates the
telemetry linearly onto its grid, so on that grid the discrete filter *is* the continuous
one: no discretisation error, and ``scipy.signal.lsim`` (which also interpolates linearly)
gives the same samples. The streaming step and the offline cue run the same recursion.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import linalg, signal

__all__ = ["FalseCueGuard", "FilterBank", "SpikeFilter", "foh", "soft_saturate", "soft_saturate_array"]

Array = npt.NDArray[np.float64]


def foh(num: Sequence[float], den: Sequence[float], period: float) -> tuple[Array, Array, Array, Array, Array]:
    """(Φ, Bd, C, Dd, Γ1) of the foh discretisation of num/den (SISO) at ``period`` [s].

    With u linear between samples, x_{k+1} = Φx_k + Γ0·u_k + Γ1·(u_{k+1} − u_k); in the state
    ξ = x − Γ1·u this is ξ_{k+1} = Φξ_k + (Γ0 − Γ1 + ΦΓ1)·u_k, y_k = Cξ_k + (D + CΓ1)·u_k.
    """
    a, b, c, d = signal.tf2ss(np.asarray(num, float), np.asarray(den, float))
    n = a.shape[0]
    em = np.zeros((n + 2, n + 2))
    em[:n, :n] = a * period
    em[:n, n:n + 1] = b * period
    em[n, n + 1] = 1.0
    ms = linalg.expm(em)
    phi, g0, g1 = ms[:n, :n], ms[:n, n:n + 1], ms[:n, n + 1:n + 2]
    return phi, g0 - g1 + phi @ g1, c, d + c @ g1, g1


class FilterBank:
    """Independent SISO filters stepped together: y_i = H_i(s)·u_i, one block-diagonal recursion.

    Args:
        filters: (numerator, denominator) coefficient lists of each H_i, highest power first.
        period: sample period [s].

    The state starts at rest (x = 0: the input was 0 before the first sample).
    """

    def __init__(self, filters: Sequence[tuple[Sequence[float], Sequence[float]]], period: float) -> None:
        parts = [foh(num, den, period) for num, den in filters]
        sizes = [p[0].shape[0] for p in parts]
        n, m = sum(sizes), len(parts)
        self.phi = np.zeros((n, n))
        self.bd = np.zeros((n, m))
        self.c = np.zeros((m, n))
        self.dd = np.zeros((m, m))
        self.g1 = np.zeros((n, m))
        i = 0
        for j, (phi, bd, c, dd, g1) in enumerate(parts):
            k = sizes[j]
            self.phi[i:i + k, i:i + k] = phi
            self.bd[i:i + k, j] = bd[:, 0]
            self.c[j, i:i + k] = c[0]
            self.dd[j, j] = dd[0, 0]
            self.g1[i:i + k, j] = g1[:, 0]
            i += k
        self.state: Array | None = None

    def reset(self) -> None:
        """Back to rest."""
        self.state = None

    def step(self, u: Array) -> Array:
        """Outputs (m,) for the inputs (m,) of this sample; advances one period."""
        if self.state is None:
            self.state = -self.g1 @ u  # x = 0 at the first sample
        y = self.c @ self.state + self.dd @ u
        self.state = self.phi @ self.state + self.bd @ u
        return np.asarray(y, dtype=np.float64)


def soft_saturate(x: float, low: float, high: float, knee: float) -> float:
    """Smooth saturation of ``x`` into [low, high], low ≤ 0 ≤ high.

    Linear (y = x) for knee·low ≤ x ≤ knee·high; beyond, y = x_k + (L − x_k)·tanh((x − x_k)/(L − x_k))
    with x_k = knee·L, L the limit on that side: value, slope (1 at the knee) and curvature (0)
    are continuous and the slope stays in (0, 1]: the limit is approached, never clipped
    (|y| < |L|; in floating point y rounds to L only for x far beyond it). A side with L = 0
    gives 0.
    """
    lim = high if x >= 0.0 else low
    if lim == 0.0:
        return 0.0
    xk = knee * lim
    if abs(x) <= abs(xk):
        return x
    span = lim - xk
    return xk + span * math.tanh((x - xk) / span)


def soft_saturate_array(x: npt.ArrayLike, low: float, high: float, knee: float) -> Array:
    """:func:`soft_saturate` of every element of ``x``."""
    a = np.asarray(x, dtype=np.float64)
    lim = np.where(a >= 0.0, high, low)
    xk = knee * lim
    span = lim - xk
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(span != 0.0, xk + span * np.tanh((a - xk) / np.where(span != 0.0, span, 1.0)), 0.0)
    return np.asarray(np.where(np.abs(a) <= np.abs(xk), a, out), dtype=np.float64)


class FalseCueGuard:
    """Keeps a washed-out channel from crossing neutral against its stimulus (a false cue).

    While the stimulus u holds a sign (|u| > ``threshold``), the channel's output y on the
    other side of neutral is limited smoothly to ``tolerance``: y ↦ −σ·tol·tanh(|y|/tol) for
    σ·y < 0 (σ the stimulus sign); on the cue's own side y passes unchanged. The guard's
    strength on each side ramps between 0 and 1 in ``release_s`` [s] as the stimulus takes or
    loses its sign, so it engages and lets go without a jump (and, fully engaged, holds the
    tolerance exactly). It acts on the output only (the filter states are untouched).
    """

    def __init__(self, threshold: float, tolerance: float, release_s: float, period: float) -> None:
        self.threshold = float(threshold)
        self.tolerance = float(tolerance)
        self._ramp = period / release_s
        self.reset()

    def reset(self) -> None:
        self._up = 0.0  # strength while the stimulus is positive (limits y < 0)
        self._down = 0.0

    def step(self, u: float, y: float) -> float:
        """The guarded output for stimulus ``u`` and channel output ``y``."""
        r = self._ramp
        self._up = min(1.0, self._up + r) if u > self.threshold else max(0.0, self._up - r)
        self._down = min(1.0, self._down + r) if u < -self.threshold else max(0.0, self._down - r)
        tol = self.tolerance
        if y < 0.0 and self._up > 0.0:
            return y + self._up * (-tol * math.tanh(-y / tol) - y)
        if y > 0.0 and self._down > 0.0:
            return y + self._down * (tol * math.tanh(y / tol) - y)
        return y


class SpikeFilter:
    """Rejects crash and respawn spikes in the telemetry; a rejected sample is replaced by the last good one.

    A sample is a spike if any acceleration component exceeds ``accel_limit`` [m/s²], any rate
    ``rate_limit`` [rad/s], or an acceleration component differs from the last good sample's by
    more than ``jerk_limit``·(time since it) [m/s³ · s] (a jump no vehicle makes). Before the
    first good sample the last good one is the vehicle at rest (zeros).
    """

    def __init__(self, accel_limit: float, jerk_limit: float, rate_limit: float, period: float) -> None:
        self.accel_limit = float(accel_limit)
        self.jerk_limit = float(jerk_limit)
        self.rate_limit = float(rate_limit)
        self.period = float(period)
        self.reset()

    def reset(self) -> None:
        self._accel = np.zeros(3)
        self._rate = np.zeros(2)
        self._since = 1
        self.rejected = 0
        """Samples rejected since the reset."""

    def step(self, accel: Array, rate: Array) -> tuple[Array, Array, bool]:
        """(accel, rate, rejected) for one sample."""
        allowed = self.jerk_limit * self._since * self.period
        if (float(np.max(np.abs(accel))) > self.accel_limit or float(np.max(np.abs(rate))) > self.rate_limit
                or float(np.max(np.abs(accel - self._accel))) > allowed):
            self._since += 1
            self.rejected += 1
            return self._accel, self._rate, True
        self._accel, self._rate, self._since = accel, rate, 1
        return accel, rate, False
