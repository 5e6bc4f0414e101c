"""Interaction-force estimate without a force sensor: a generalized-momentum observer.

The robot has no force sensor; its identified model gives one. With the slider dynamics
(paper eq. 11, the README's Conventions "Dynamics") and an external force τ_ext on the sliders,

    M(s)·s̈ + C(s, ṡ)·ṡ + G(s) + friction(ṡ) = F + τ_ext,

the generalized momentum p = M(s)·ṡ obeys ṗ = F + τ_ext + β, β = Cᵀ(s, ṡ)·ṡ − G(s) − friction(ṡ)
(because Ṁ = C + Cᵀ). The observer of De Luca & Mattone (2003, "Actuator failure detection
and isolation using generalized momenta", ICRA)

    r(t) = K·(p(t) − ∫₀ᵗ (F + β + r) dτ − p(0))

has ṙ = K·(τ_ext − r): each residual follows the external force through a first-order lag
of time constant 1/K, with no acceleration measured. :class:`MomentumObserver` runs it once
per control period T, the first-order lag stepped exactly (its input held over the period):

    r_k = γ·r_{k−1} + (1 − γ)·[(p_k − p_{k−1})/T − ½(β_k + β_{k−1}) − F_{k−1}],   γ = e^{−K·T}

(the integral form with the forward-Euler integral has 1 − K·T in place of γ; the two agree
to O((K·T)²)). F_{k−1} is the force commanded in the previous period: it acted over the
interval whose momentum change the new measurement shows.

What the estimate contains besides the interaction force: every model error (a payload the
model does not know shows as a constant force; :meth:`MomentumObserver.tare` removes one,
such as the weight of a foot resting on the plate), the DAC's quantisation of F, the lag of
the velocity filter in fast transients, and — at rest — the static friction: a stuck slider
holds any force up to its breakaway force without moving, which no model can tell from an
external push. Within ``coulomb_band_mps`` of rest the Coulomb term is ramped linearly
instead of switched by sign(ṡ), so velocity noise around zero does not chatter the estimate
by ±f_c.

:class:`ForceGuard` latches when the estimated resistance reaches a threshold;
:class:`Admittance` turns the estimate into a bounded reference offset (active-assisted
exercise: the patient leads within the range).

Cost: with a :class:`DynamicModel` :meth:`MomentumObserver.update` is one machine-code call
(FK warm start, M, C, G, friction and the residual): a median of 4.5 µs (99th percentile 5-6 µs)
on the shared 2-core VM when it is quiet, 5-9 µs (p99 ~11 µs) under load — under 1 % of a 1 kHz
period (``tests/unit/test_observer.py`` prints the figures). Any other model (the
:class:`~server.control.controller.ModelTerms` protocol) goes through its ``terms()`` and numpy:
~20 µs median. Building the observer loads the compiled kernel (~20 ms from numba's cache):
do it before the loop starts.

Accuracy on the virtual robot (default robot, PD+G or Paden–Panja): within 1.6 N while the
sliders move; at rest up to the static friction (15 N per slider by default), so a force
threshold must sit above the breakaway force to avoid trips on a still platform.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from numba import njit

from server.control.controller import ModelTerms
from server.errors import ConfigError, ConvergenceError, DynamicsError, SingularityError
from server.model import _dynamics_kernels as dynamics_kernels
from server.model import _dynamics_terms as terms
from server.model.dynamics import DynamicModel
from server.model.kinematics import FKSolution, forward_kinematics, velocity_jacobians

__all__ = ["Admittance", "DEFAULT_GAIN", "ForceGuard", "MomentumObserver", "resistance"]

Array = npt.NDArray[np.float64]

DEFAULT_GAIN = 50.0
"""Observer gain K [1/s]: a 20 ms time constant, fast against a patient's push (~0.2-0.5 s),
slow against the encoder and DAC noise it filters."""

_ROUTES = {"direct": terms.ROUTE_DIRECT, "regressor": terms.ROUTE_REGRESSOR}
_FK_TOL, _FK_MAX_ITER = 1e-12, 50

# Layout of the observer's state vector (one float64 array the kernel reads and writes).
_P, _B, _F, _R, _READY, _GAMMA, _INV_T, _BAND = 0, 3, 6, 9, 12, 13, 14, 15
_NSTATE = 16


def _positive(value: Any, name: str, unit: str, *, upper: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0.0 < value <= upper:
        bound = f"in (0, {upper:g}]" if math.isfinite(upper) else "> 0"
        raise ConfigError(f"{name} = {value!r} [{unit}] must be a finite number {bound}")
    return float(value)


def _vec3(x: npt.ArrayLike, name: str, unit: str) -> Array:
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.shape != (3,):
        raise DynamicsError(f"{name} must be 3 values [{unit}], got shape {a.shape}")
    return a


@njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def _residual(s: np.ndarray, q: np.ndarray, sd: np.ndarray, force: np.ndarray, geo: np.ndarray,
              phi: np.ndarray, route: int, kin: np.ndarray, vel: np.ndarray, acc: np.ndarray,
              kbuf: np.ndarray, tout: np.ndarray, state: np.ndarray, out: np.ndarray) -> int:
    """One observer period: model terms at (s, ṡ), then r_k (module docstring) into ``out``."""
    if not (math.isfinite(force[0]) and math.isfinite(force[1]) and math.isfinite(force[2])):
        return terms.BAD_INPUT
    status = terms.terms(s, q, sd, geo, phi, route, kin, vel, acc, kbuf, tout)
    if status != 0:
        return status
    band = state[_BAND]
    beta = acc[0]  # scratch row, free after terms()
    p = acc[1]
    for i in range(3):
        mv = 0.0
        ctv = 0.0
        for j in range(3):
            mv += tout[i, terms.T_M + j] * sd[j]
            ctv += tout[j, terms.T_C + i] * sd[j]
        p[i] = mv
        fv = phi[dynamics_kernels.DRV0 + 3 * i + 1]
        fc = phi[dynamics_kernels.DRV0 + 3 * i + 2]
        v = sd[i]
        if v > band:
            sign = 1.0
        elif v < -band:
            sign = -1.0
        else:
            sign = v / band if band > 0.0 else 0.0
        beta[i] = ctv - tout[i, terms.T_G] - (fv * v + fc * sign)
    if state[_READY] == 0.0:
        for i in range(3):
            state[_R + i] = 0.0
        state[_READY] = 1.0
    else:
        gamma, inv_t = state[_GAMMA], state[_INV_T]
        for i in range(3):
            x = (p[i] - state[_P + i]) * inv_t - 0.5 * (beta[i] + state[_B + i]) - state[_F + i]
            state[_R + i] = gamma * state[_R + i] + (1.0 - gamma) * x
    for i in range(3):
        state[_P + i] = p[i]
        state[_B + i] = beta[i]
        state[_F + i] = force[i]
        out[i] = state[_R + i]
    return 0


def _entry_point(kernel: Any, *args: Any) -> Callable[..., int]:
    """The machine-code entry of ``kernel`` for these argument types (skips numba's per-call
    type dispatch, ~1 µs for 14 arguments); callers must pass exactly these types."""
    sig = tuple(numba.typeof(a) for a in args)
    kernel.compile(sig)
    return kernel.get_overload(sig)


def resistance(external: npt.ArrayLike) -> float:
    """The scalar the force guard compares with a threshold: max_i |τ_ext,i| [N].

    The largest external force on any one slider. Chosen over a platform wrench norm because
    it needs no lever arm (a push anywhere on the plate loads at least one slider), it is in
    newtons whatever the geometry, and it is what each drive actually has to resist.
    """
    a = np.asarray(external, dtype=np.float64)
    return float(np.max(np.abs(a)))


class MomentumObserver:
    """External slider forces from the commanded forces and the identified dynamics.

    Call :meth:`update` once per control period with the measured state and the forces the
    law commanded in that period (module docstring for the discrete law). The first call
    (and the first after :meth:`reset`) only takes the initial momentum p(0) and returns 0.

    Args:
        model: the dynamic model the laws use (identified or nominal). A
            :class:`~server.model.dynamics.DynamicModel` runs compiled; any other
            :class:`~server.control.controller.ModelTerms` through its ``terms()``.
        period: control period T [s].
        gain_per_s: observer gain K [1/s]: the residual's time constant is 1/K
            (0 < K ≤ 1/(2T)).
        coulomb_band_mps: speed below which the Coulomb friction ramps linearly to 0 instead
            of switching sign [m/s] (0: sign(ṡ) as in the model).

    Raises:
        ConfigError: a period, gain or band out of bounds (named, with the unit).
    """

    def __init__(self, model: DynamicModel | ModelTerms, period: float, gain_per_s: float = DEFAULT_GAIN, *,
                 coulomb_band_mps: float = 0.002) -> None:
        self.period = _positive(period, "period", "s", upper=1.0)
        self.gain_per_s = _positive(gain_per_s, "gain_per_s", "1/s", upper=0.5 / self.period)
        band = coulomb_band_mps
        if isinstance(band, bool) or not isinstance(band, (int, float)) or not (math.isfinite(band) and band >= 0):
            raise ConfigError(f"coulomb_band_mps = {band!r} [m/s] must be a finite number >= 0")
        self.coulomb_band_mps = float(band)
        self.model = model
        self._state = np.zeros(_NSTATE)
        self._state[_GAMMA] = math.exp(-self.gain_per_s * self.period)
        self._state[_INV_T] = 1.0 / self.period
        self._state[_BAND] = self.coulomb_band_mps
        self._out = np.zeros(3)
        self._offset = np.zeros(3)
        self._estimate = np.zeros(3)
        self._kernel: Callable[..., int] | None = None
        if isinstance(model, DynamicModel):
            self._compile(model)
        else:
            # The protocol gives friction(ṡ) = fv·ṡ + fc·sign(ṡ) only: read fc and fv off it.
            self._fc = np.array(model.friction(np.full(3, 1e-300)), dtype=np.float64)
            self._fv = np.array(model.friction(np.ones(3)), dtype=np.float64) - self._fc

    def _compile(self, model: DynamicModel) -> None:
        g = model.geometry
        self._geo = np.array([g.base_radius, g.platform_radius, g.rod_length, model.gravity_acceleration,
                              _FK_TOL, _FK_MAX_ITER], dtype=np.float64)
        self._phi = np.ascontiguousarray(model.parameters, dtype=np.float64)
        self._route = int(_ROUTES[model.route])
        self._kin = np.zeros((dynamics_kernels.NK, 6))
        dynamics_kernels.init_kin(self._kin)
        self._vel = np.zeros((dynamics_kernels.NV, 3))
        self._acc = np.zeros((4, 3))
        self._kbuf = np.zeros((3, dynamics_kernels.NPAR + 30))
        self._tout = np.zeros((3, terms.NT))
        self._q = np.full(3, terms.COLD_Q)
        self._s, self._sd, self._f = np.zeros(3), np.zeros(3), np.zeros(3)
        self._kernel = _entry_point(_residual, self._s, self._q, self._sd, self._f, self._geo, self._phi,
                                    self._route, self._kin, self._vel, self._acc, self._kbuf, self._tout,
                                    self._state, self._out)

    def __repr__(self) -> str:
        return f"MomentumObserver(gain_per_s={self.gain_per_s:g}, period={self.period:g})"

    @property
    def time_constant(self) -> float:
        """1/K [s]: the residual reaches 1 − 1/e of a step in the external force after it."""
        return 1.0 / self.gain_per_s

    @property
    def estimate(self) -> Array:
        """The latest external slider forces, tare removed (3,) [N] (read-only copy)."""
        out = self._estimate.copy()
        out.setflags(write=False)
        return out

    def reset(self) -> None:
        """Forget the state: the next :meth:`update` takes p(0) again (the tare stays)."""
        self._state[_READY] = 0.0
        self._state[_R:_R + 3] = 0.0
        self._estimate[:] = 0.0

    def tare(self) -> None:
        """Take the present residual as zero from now on (a foot resting on the plate, a
        payload the model does not know); :meth:`clear_tare` undoes it."""
        self._offset = self._state[_R:_R + 3].copy()
        self._estimate[:] = 0.0

    def clear_tare(self) -> None:
        """Report the raw residual again."""
        self._offset = np.zeros(3)

    def update(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, forces: npt.ArrayLike, *,
               pose: FKSolution | None = None) -> Array:
        """One period: the external slider forces τ_ext (3,) [N], positive along +s (up).

        Args:
            sliders: measured slider heights s [m].
            velocity: estimated slider velocity ṡ [m/s] (the loop's filtered estimate).
            forces: slider forces F the law commanded this period [N] (they act until the
                next call, which accounts for them).
            pose: the loop's FK solution at ``sliders`` (warm start; optional).

        Raises:
            DynamicsError: a non-finite input; ConvergenceError, SingularityError: a slider set
                the model cannot assemble.
        """
        if self._kernel is not None:
            s, sd, f = self._s, self._sd, self._f
            s[:] = sliders
            sd[:] = velocity
            f[:] = forces
            if pose is not None:
                self._q[:] = pose.rod_angles
            st = self._kernel(s, self._q, sd, f, self._geo, self._phi, self._route, self._kin, self._vel,
                              self._acc, self._kbuf, self._tout, self._state, self._out)
            if st:
                self._fail(st, s)
        else:
            self._update_generic(_vec3(sliders, "sliders", "m"), _vec3(velocity, "velocity", "m/s"),
                                 _vec3(forces, "forces", "N"), pose)
        np.subtract(self._out, self._offset, out=self._estimate)
        return self.estimate

    def _fail(self, status: int, s: Array) -> None:
        if status == terms.BAD_INPUT:
            raise DynamicsError(f"velocity [m/s] and forces [N] must be finite, got {self._sd.tolist()} and "
                                f"{self._f.tolist()}")
        if status == dynamics_kernels.FK_MAXITER:
            raise ConvergenceError(f"forward kinematics of sliders {s.tolist()} m did not converge; the slider "
                                   "set is likely outside the assembly region")
        if status in (dynamics_kernels.FK_SINGULAR, dynamics_kernels.KIN_SINGULAR):
            raise SingularityError(f"sliders {s.tolist()} m: singular configuration, the dynamics in slider "
                                   "coordinates are not defined there")
        raise DynamicsError(f"sliders must be finite [m], got {s.tolist()}")

    def _update_generic(self, s: Array, sd: Array, f: Array, pose: FKSolution | None) -> None:
        t = self.model.terms(s, sd, pose=pose)
        band = self.coulomb_band_mps
        ramp = np.clip(sd / band, -1.0, 1.0) if band > 0.0 else np.sign(sd)
        fric = self._fv * sd + self._fc * ramp
        p = np.asarray(t.M) @ sd
        beta = np.asarray(t.C).T @ sd - np.asarray(t.G) - fric
        st = self._state
        if st[_READY] == 0.0:
            st[_R:_R + 3] = 0.0
            st[_READY] = 1.0
        else:
            gamma = st[_GAMMA]
            x = (p - st[_P:_P + 3]) * st[_INV_T] - 0.5 * (beta + st[_B:_B + 3]) - st[_F:_F + 3]
            st[_R:_R + 3] = gamma * st[_R:_R + 3] + (1.0 - gamma) * x
        st[_P:_P + 3], st[_B:_B + 3], st[_F:_F + 3] = p, beta, f
        self._out[:] = st[_R:_R + 3]

    def platform_wrench(self, sliders: npt.ArrayLike, external: npt.ArrayLike | None = None, *,
                        pose: FKSolution | None = None) -> Array:
        """The external load as a platform wrench w = J⁻ᵀ·τ_ext: heave force [N], roll and
        pitch moments [N·m].

        ``(ż, γ̇, β̇) = J·ṡ`` (server.model.kinematics), so τ_extᵀ·ṡ = wᵀ·(ż, γ̇, β̇): w holds
        the generalized forces conjugate to the heave, roll and pitch rates (near level,
        the moments about the platform's x and y axes). A positive pitch moment pushes the
        front down (plantarflexion on the ankle platform).

        Args:
            sliders: slider heights s [m] of the state the estimate belongs to.
            external: external slider forces [N] (default: the latest :attr:`estimate`).
            pose: FK solution at ``sliders`` (default: solved here).
        """
        tau = self._estimate if external is None else _vec3(external, "external", "N")
        fk = pose if pose is not None else forward_kinematics(self._geometry(), _vec3(sliders, "sliders", "m"))
        _, jinv, _ = velocity_jacobians(self._geometry(), fk.pose6, fk.sliders)
        w = jinv.T @ tau
        w.setflags(write=False)
        return w

    def _geometry(self) -> Any:
        geometry = getattr(self.model, "geometry", None)
        if geometry is None:
            raise ConfigError("platform_wrench needs a model with a geometry (a DynamicModel)")
        return geometry

    def resistance(self, external: npt.ArrayLike | None = None) -> float:
        """max_i |τ_ext,i| [N] of ``external`` (default: the latest estimate); see :func:`resistance`."""
        return resistance(self._estimate if external is None else external)


class ForceGuard:
    """Latches when the estimated resistance reaches ``threshold_n`` [N], until :meth:`reset`.

    Args:
        threshold_n: resistance that trips the guard [N] (> 0); ``value >= threshold`` trips.

    Raises:
        ConfigError: a threshold that is not a finite number > 0.
    """

    def __init__(self, threshold_n: float) -> None:
        self.threshold_n = _positive(threshold_n, "threshold_n", "N")
        self._latched = False
        self.tripped_t: float | None = None
        """Time of the trip [s] (None: not tripped)."""
        self.tripped_value_n: float | None = None
        """Resistance at the trip [N]."""
        self.peak_n = 0.0
        """Largest resistance seen since the last reset [N]."""

    def __repr__(self) -> str:
        return f"ForceGuard(threshold_n={self.threshold_n:g}, latched={self._latched})"

    @property
    def latched(self) -> bool:
        """Whether the guard has tripped (and stays so until :meth:`reset`)."""
        return self._latched

    def check(self, value_n: float, t: float = math.nan) -> bool:
        """Feed one resistance value [N] at time ``t`` [s]; True while latched.

        A non-finite value trips the guard too (an estimate that cannot be trusted).
        """
        v = float(value_n)
        if math.isfinite(v):
            self.peak_n = max(self.peak_n, v)
        if not self._latched and (not math.isfinite(v) or v >= self.threshold_n):
            self._latched = True
            self.tripped_t = float(t)
            self.tripped_value_n = v
        return self._latched

    @property
    def cause(self) -> str:
        """Why the guard latched, in words ("" when it has not)."""
        if not self._latched:
            return ""
        return (f"force limit: estimated resistance {self.tripped_value_n:.4g} N >= threshold "
                f"{self.threshold_n:g} N at t = {self.tripped_t:.6g} s")

    def reset(self) -> None:
        """Clear the latch and the peak."""
        self._latched = False
        self.tripped_t = self.tripped_value_n = None
        self.peak_n = 0.0


class Admittance:
    """A virtual mass–damper driven by the estimated force: a bounded reference offset.

        m·ẍ + b·ẋ = f − dead(f),   x ∈ [lower_m, upper_m] per axis

    For active-assisted exercise: the patient's push (the observer's estimate, per slider)
    moves the reference; a steady push f gives the speed f/b, reached with the time constant
    m/b. Forces within ``deadband_n`` do nothing (the estimate's noise and static friction).
    Discretised with the damping implicit, so it is stable for any period. At a bound the
    offset stops there and the velocity into the bound is dropped. Per-axis (sliders, or any
    three coordinates the caller chooses; the units are those of slider space).

    Args:
        mass_kg: virtual mass m [kg] (> 0).
        damping_ns_per_m: virtual damping b [N·s/m] (> 0).
        period: step T [s].
        lower_m, upper_m: bounds of the offset per axis [m] (scalar or 3 values; lower ≤ 0 ≤ upper).
        deadband_n: force below which nothing moves [N] (≥ 0).
        max_speed_mps: speed limit of the offset [m/s].

    Raises:
        ConfigError: a value out of bounds (named, with the unit).
    """

    def __init__(self, mass_kg: float, damping_ns_per_m: float, *, period: float,
                 lower_m: npt.ArrayLike = -0.01, upper_m: npt.ArrayLike = 0.01, deadband_n: float = 0.0,
                 max_speed_mps: float = math.inf) -> None:
        self.mass_kg = _positive(mass_kg, "mass_kg", "kg")
        self.damping_ns_per_m = _positive(damping_ns_per_m, "damping_ns_per_m", "N*s/m")
        self.period = _positive(period, "period", "s", upper=1.0)
        lo = np.broadcast_to(np.asarray(lower_m, dtype=np.float64), (3,)).copy()
        hi = np.broadcast_to(np.asarray(upper_m, dtype=np.float64), (3,)).copy()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo > 0.0) or np.any(hi < 0.0):
            raise ConfigError(f"admittance bounds lower_m = {lo.tolist()} and upper_m = {hi.tolist()} [m] must be "
                              "finite with lower_m <= 0 <= upper_m")
        self.lower_m, self.upper_m = lo, hi
        if isinstance(deadband_n, bool) or not (math.isfinite(deadband_n) and deadband_n >= 0.0):
            raise ConfigError(f"deadband_n = {deadband_n!r} [N] must be a finite number >= 0")
        self.deadband_n = float(deadband_n)
        if not max_speed_mps > 0.0:
            raise ConfigError(f"max_speed_mps = {max_speed_mps!r} [m/s] must be > 0")
        self.max_speed_mps = float(max_speed_mps)
        self._x = np.zeros(3)
        self._v = np.zeros(3)

    @property
    def offset(self) -> Array:
        """The present offset (3,) [m] (read-only copy)."""
        out = self._x.copy()
        out.setflags(write=False)
        return out

    @property
    def velocity(self) -> Array:
        """The offset's rate (3,) [m/s] (read-only copy)."""
        out = self._v.copy()
        out.setflags(write=False)
        return out

    def reset(self) -> None:
        """Back to zero offset, at rest."""
        self._x[:] = 0.0
        self._v[:] = 0.0

    def step(self, force: npt.ArrayLike) -> Array:
        """Advance one period under ``force`` (3,) [N]; the new offset (3,) [m]."""
        f = _vec3(force, "force", "N")
        if not np.all(np.isfinite(f)):
            raise DynamicsError(f"admittance force must be finite [N], got {f.tolist()}")
        drive = np.sign(f) * np.maximum(np.abs(f) - self.deadband_n, 0.0)
        T, m, b = self.period, self.mass_kg, self.damping_ns_per_m
        v = (self._v + T / m * drive) / (1.0 + T * b / m)
        np.clip(v, -self.max_speed_mps, self.max_speed_mps, out=v)
        x = self._x + T * v
        low, high = x < self.lower_m, x > self.upper_m
        x = np.clip(x, self.lower_m, self.upper_m)
        v[(low & (v < 0.0)) | (high & (v > 0.0))] = 0.0
        self._x, self._v = x, v
        return self.offset
