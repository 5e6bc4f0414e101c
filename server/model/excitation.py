"""Excitation trajectories for dynamic identification: finite Fourier series.

Each task coordinate j (heave, roll, pitch) follows the series of Swevers et al. (1997)

    x_j(t) = x0_j + Σ_k a_jk/(k·ω_f)·sin(k·ω_f·t) − b_jk/(k·ω_f)·cos(k·ω_f·t),  k = 1..N,

periodic in T = 2π/ω_f so that periods can be averaged. The first harmonic's coefficients are
fixed by the others so the path starts at home at rest (ẋ(0) = 0, ẍ(0) = 0). The free
coefficients are optimised for the condition number of the stacked base regressor while every
sample stays in the workspace and under the slider speed limit. Working in task space makes the
workspace check exact (the IK is closed-form); joint-space references follow through the exact
kinematics (:func:`server.model.kinematics.joint_samples`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize

from server.errors import KinematicsError, Prs3Error
from server.model.kinematics import JointSamples, joint_samples
from server.model.params import RobotParams
from server.model.workspace import reach_codes

__all__ = ["ExcitationError", "FourierExcitation", "column_scaled_condition", "optimise_excitation"]

Array = npt.NDArray[np.float64]


class ExcitationError(Prs3Error, ValueError):
    """No excitation satisfies the workspace and speed limits."""


@dataclass(frozen=True)
class FourierExcitation:
    """A periodic task-space excitation (see the module docstring).

    Attributes:
        base_frequency: ω_f/2π [Hz].
        home: (heave [m], roll [rad], pitch [rad]) at t = 0.
        a, b: (3, N) coefficients of the rate series [m/s, rad/s], first column derived.
    """

    base_frequency: float
    home: tuple[float, float, float]
    a: Array
    b: Array

    @property
    def period(self) -> float:
        """One period T [s]."""
        return 1.0 / self.base_frequency

    @classmethod
    def from_free(cls, base_frequency: float, home: tuple[float, float, float],
                  free: npt.ArrayLike, harmonics: int) -> FourierExcitation:
        """Build from the free coefficients (3·(N−1)·2 values, harmonics 2..N)."""
        f = np.asarray(free, dtype=np.float64).reshape(2, 3, harmonics - 1)
        k = np.arange(2, harmonics + 1)
        a = np.concatenate([-f[0].sum(axis=1, keepdims=True), f[0]], axis=1)       # Σ a_k = 0
        b = np.concatenate([-(f[1] * k).sum(axis=1, keepdims=True), f[1]], axis=1)  # Σ k·b_k = 0
        return cls(float(base_frequency), (float(home[0]), float(home[1]), float(home[2])), a, b)

    def sample(self, t: npt.ArrayLike) -> tuple[Array, Array, Array]:
        """(poses, rates, accels), each (len(t), 3), at times t [s]."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        w = 2.0 * math.pi * self.base_frequency
        n = self.a.shape[1]
        k = np.arange(1, n + 1)
        ph = np.outer(t, k * w)                      # (T, N)
        s, c = np.sin(ph), np.cos(ph)
        kw = k * w
        x0 = np.asarray(self.home) + (self.b / kw).sum(axis=1)
        pos = x0 + s @ (self.a / kw).T - c @ (self.b / kw).T
        vel = c @ self.a.T + s @ self.b.T
        acc = -s @ (self.a * kw).T + c @ (self.b * kw).T
        return pos, vel, acc

    def joint_samples(self, params: RobotParams, t: npt.ArrayLike) -> JointSamples:
        """Exact slider references s, ṡ, s̈ at times t [s]."""
        return joint_samples(params.geometry, *self.sample(t))


def column_scaled_condition(k: Array) -> float:
    """Condition number of a regressor after scaling each column to unit norm.

    Raw condition numbers depend on the parameters' units (kg against kg·m²); scaling the
    columns removes that and measures how well the trajectory separates the parameters.
    """
    norms = np.linalg.norm(k, axis=0)
    if np.any(norms == 0.0):
        return math.inf
    sv = np.linalg.svd(k / norms, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf


def optimise_excitation(params: RobotParams, base_regressor: Callable[[Array, Array, Array, Array], Array], *,
                        harmonics: int = 5, base_frequency: float = 0.2, samples: int = 400,
                        margin: float = 0.85, speed_fraction: float = 0.8, seed: int = 0,
                        candidates: int = 200, restarts: int = 2, max_evaluations: int = 800
                        ) -> tuple[FourierExcitation, float]:
    """Optimise the free Fourier coefficients for the base regressor's condition number.

    Args:
        params: robot parameters (workspace, stroke and speed limits).
        base_regressor: (S, SD, SDD, pose6) -> stacked base regressor (3N, P_b).
        harmonics: N, harmonics per coordinate.
        base_frequency: ω_f/2π [Hz].
        samples: samples per period used by the optimiser.
        margin: share of each task range the path may use.
        speed_fraction: share of the motor's top speed the sliders may reach.
        seed: seeds the random candidates.
        candidates: random coefficient sets screened.
        restarts: best candidates refined by the local search (Powell).
        max_evaluations: objective evaluations per refinement.

    Returns:
        The excitation and its column-scaled condition number.
    """
    w = params.workspace
    home = (params.geometry.home_heave, 0.0, 0.0)
    lo = np.array([w.heave_range[0], w.roll_range[0], w.pitch_range[0]])
    hi = np.array([w.heave_range[1], w.roll_range[1], w.pitch_range[1]])
    centre, half = (lo + hi) / 2, margin * (hi - lo) / 2
    vmax = speed_fraction * params.drive.max_speed * params.drive.screw_lead / (2 * math.pi)
    t = np.linspace(0.0, 1.0 / base_frequency, samples, endpoint=False)
    nfree = 2 * 3 * (harmonics - 1)

    def evaluate(x: Array) -> tuple[float, float]:
        exc = FourierExcitation.from_free(base_frequency, home, x, harmonics)
        pos, vel, acc = exc.sample(t)
        over = np.maximum(np.abs(pos - centre) - half, 0.0) / (hi - lo)
        js = joint_samples(params.geometry, pos, vel, acc)
        if not js.valid.all():
            return math.inf, math.inf
        speed = np.maximum(np.abs(js.velocity) - vmax, 0.0) / vmax
        penalty = float((over ** 2).sum() + (speed ** 2).sum())
        if penalty > 0.0 or np.any(reach_codes(params, pos) != 0):
            # Outside the allowed region: only the distance to it counts, so the search
            # walks back in, and no regressor is built at poses the robot must not take.
            return math.inf, max(penalty, 1e-12)
        try:
            k = base_regressor(np.asarray(js.sliders), np.asarray(js.velocity),
                               np.asarray(js.acceleration), np.asarray(js.pose6))
        except KinematicsError:
            return math.inf, math.inf
        return column_scaled_condition(k), 0.0

    def objective(x: Array) -> float:
        cond, penalty = evaluate(x)
        if math.isfinite(cond):
            return math.log(cond)
        return 50.0 + 1e4 * penalty if math.isfinite(penalty) else 1e6

    rng = np.random.default_rng(seed)
    wf = 2 * math.pi * base_frequency
    # Rate amplitudes that keep a harmonic's position excursion within about a quarter range.
    scale = np.tile(np.repeat(half * wf / (2 * harmonics), harmonics - 1), 2)
    # A random screen of candidates, then a bounded local refinement of the best few: the
    # objective is cheap (~1 ms) but a full local search from every start costs minutes.
    screened: list[tuple[float, Array]] = []
    for _ in range(candidates):
        x0 = rng.normal(0.0, 1.0, nfree) * scale
        screened.append((objective(x0), x0))
    screened.sort(key=lambda item: item[0])
    best: tuple[float, Array] | None = None
    for _, x0 in screened[:restarts]:
        res = minimize(objective, x0, method="Powell",
                       options={"maxfev": max_evaluations, "xtol": 1e-3, "ftol": 1e-3})
        for x in (res.x, x0):
            cond, penalty = evaluate(x)
            if penalty == 0.0 and math.isfinite(cond) and (best is None or cond < best[0]):
                best = (cond, x)
    if best is None:
        raise ExcitationError("no feasible excitation found: widen the workspace ranges, lower the "
                              "harmonics or the base frequency")
    return FourierExcitation.from_free(base_frequency, home, best[1], harmonics), best[0]
