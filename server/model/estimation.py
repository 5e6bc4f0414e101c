"""Least-squares estimation of base parameters from measured data (identification core).

Pure numerics, independent of where the data came from: zero-phase filtering of encoder
positions and of the forces (the same filter on both, so no phase is introduced between them),
derivatives by central differences, row selection, and weighted least squares with the
standard deviation of every estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.signal import butter, sosfiltfilt

from server.errors import DynamicsError, Prs3Error

__all__ = ["Estimate", "IllConditionedError", "filtered_states", "relevant_parameters", "weighted_least_squares"]

Array = npt.NDArray[np.float64]


class IllConditionedError(Prs3Error, ValueError):
    """The stacked regressor is too ill-conditioned for a trustworthy estimate."""


@dataclass(frozen=True)
class Estimate:
    """Result of :func:`weighted_least_squares`.

    Attributes:
        values: estimated base parameters Φ_b.
        std: their standard deviations σ(Φ_b) (same units).
        joint_sigma: residual standard deviation of each joint's force equation [N].
        condition: condition number of the weighted, column-scaled regressor.
        rows: equations used.
    """

    values: Array
    std: Array
    joint_sigma: Array
    condition: float
    rows: int

    @property
    def relative_std(self) -> Array:
        """σ/|Φ| per parameter (inf where the estimate is 0)."""
        with np.errstate(divide="ignore"):
            return self.std / np.abs(self.values)


def filtered_states(t: Array, positions: Array, forces: Array, *, cutoff: float,
                    order: int = 4) -> tuple[Array, Array, Array, Array]:
    """Zero-phase low-pass positions and forces, then ṡ and s̈ by central differences.

    Args:
        t: sample times, uniform [s].
        positions: (N, 3) slider positions [m] (e.g. encoder counts / counts per metre).
        forces: (N, 3) slider forces [N] (commanded volts through the drive model).
        cutoff: low-pass corner [Hz]; put it several times above the excitation's top harmonic.
        order: Butterworth order (applied forwards and backwards: twice the attenuation).

    Returns:
        s, ṡ, s̈, F, each (N, 3) [m, m/s, m/s², N].
    """
    dt = float(np.median(np.diff(t)))
    nyquist = 0.5 / dt
    if not 0.0 < cutoff < nyquist:
        raise DynamicsError(f"cutoff must be in (0, {nyquist:g}) Hz for a {dt:g} s sample period, got {cutoff!r}")
    sos = butter(order, cutoff / nyquist, output="sos")
    s = sosfiltfilt(sos, positions, axis=0)
    f = sosfiltfilt(sos, forces, axis=0)
    sd = np.gradient(s, dt, axis=0)
    sdd = np.gradient(sd, dt, axis=0)
    return s, sd, sdd, f


def weighted_least_squares(k: Array, f: Array, joint: npt.NDArray[np.int_], *,
                           max_condition: float = 1e4) -> Estimate:
    """Solve K·Φ_b = F by weighted least squares, weights 1/σ_joint from a first OLS pass.

    Args:
        k: (M, P) stacked base regressor rows.
        f: (M,) measured forces of those rows [N].
        joint: (M,) joint index (0, 1, 2) of each row, to weight each joint's equation.
        max_condition: refuse when the column-scaled condition number is above it.

    Raises:
        IllConditionedError: the data cannot separate the parameters (says the number).
    """
    if k.shape[0] != f.shape[0] or k.shape[0] != joint.shape[0]:
        raise DynamicsError(f"k, f and joint must have the same rows: {k.shape[0]}, {f.shape[0]}, {joint.shape[0]}")
    m, p = k.shape
    if m < 3 * p:
        raise IllConditionedError(f"{m} equations for {p} parameters: too few (need at least {3 * p})")
    norms = np.linalg.norm(k, axis=0)
    if np.any(norms == 0.0):
        raise IllConditionedError(f"the data do not excite base parameter(s) {np.flatnonzero(norms == 0).tolist()}")
    phi, *_ = np.linalg.lstsq(k, f, rcond=None)
    res = f - k @ phi
    sigma = np.array([math.sqrt(np.mean(res[joint == j] ** 2)) if np.any(joint == j) else 1.0 for j in range(3)])
    sigma = np.maximum(sigma, 1e-12)
    w = 1.0 / sigma[joint]
    kw, fw = k * w[:, None], f * w
    sv = np.linalg.svd(kw / np.linalg.norm(kw, axis=0), compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not cond <= max_condition:
        raise IllConditionedError(f"the identification regressor is ill-conditioned: column-scaled condition "
                                  f"number {cond:.3g} > bound {max_condition:g}; use a richer excitation")
    phi, *_ = np.linalg.lstsq(kw, fw, rcond=None)
    resw = fw - kw @ phi
    # Unit-variance weighted residuals; the covariance of Φ is s²·(KwᵀKw)⁻¹.
    s2 = float(resw @ resw) / (m - p)
    cov = s2 * np.linalg.inv(kw.T @ kw)
    res = f - k @ phi
    sig = np.array([math.sqrt(np.mean(res[joint == j] ** 2)) if np.any(joint == j) else 0.0 for j in range(3)])
    return Estimate(phi, np.sqrt(np.diag(cov)), sig, cond, m)


def relevant_parameters(k: Array, f: Array, joint: npt.NDArray[np.int_], *,
                        prior: npt.ArrayLike | None = None, tolerance: float = 0.01,
                        max_condition: float = 1e4) -> tuple[tuple[int, ...], Array, Estimate]:
    """Identify only the parameters the data can tell apart (relevant parameters).

    As in the paper's identification methodology (Díaz-Rodríguez et al. 2010, "in terms of
    relevant parameters"): repeatedly set aside the parameter with the largest relative
    standard deviation σ/|Φ| as long as the residual RMS grows by less than ``tolerance``
    (relative) over the full fit, each set-aside parameter counting as 0 — so the choice
    depends on the data alone, never on the prior. Then a parameter set aside takes its
    ``prior`` value (the nominal model's; 0 without a prior) and the others are fitted to
    F − K_aside·Φ_prior.
    Such parameters carry a negligible share of the force, but near-collinear with others
    (a rod's first moment, whose gravity term nearly equals its slider's) they would
    otherwise trade off against them and spoil both.

    Returns:
        The fitted column indices (ascending), the full parameter vector (fitted values and
        priors), and the estimate over the fitted columns.
    """
    p = k.shape[1]
    phi0 = np.zeros(p) if prior is None else np.asarray(prior, dtype=np.float64)
    keep = list(range(p))

    def fit(cols: list[int], base: Array) -> tuple[Estimate, float]:
        aside = [j for j in range(p) if j not in cols]
        target = f - k[:, aside] @ base[aside]
        est = weighted_least_squares(k[:, cols], target, joint, max_condition=math.inf)
        return est, math.sqrt(float(np.mean((target - k[:, cols] @ est.values) ** 2)))

    zero = np.zeros(p)
    est, full = fit(keep, zero)
    while len(keep) > 1:
        worst = int(np.argmax(est.relative_std))
        trial = keep[:worst] + keep[worst + 1:]
        cand, rms = fit(trial, zero)
        if rms > full * (1.0 + tolerance):
            break
        keep, est = trial, cand
    est, _ = fit(keep, phi0)
    if not est.condition <= max_condition:
        raise IllConditionedError(f"the identification regressor is ill-conditioned even over its relevant "
                                  f"parameters: condition number {est.condition:.3g} > bound {max_condition:g}")
    phi = phi0.copy()
    phi[keep] = est.values
    return tuple(keep), phi, est
