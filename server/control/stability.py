"""Which gains keep the sampled closed loop stable: the discrete loop of each law, per joint.

Linearised about rest, with the model's M(s) over the workspace, every built-in law reduces,
on each joint, to a force law on the sample at period k

    F_k = −P·x_k − D·v̂_k − I_k,        I_k = I_{k−1} + K_I·T·x_k,

x = e = q − q_d [m], v̂ the estimated rate [m/s], with P [N/m], D [N·s/m], K_I [N/(m·s)] taken
from the law's gains and, for the laws that multiply by the model (eqs. 20, 24), the joint's
mass m [kg]:

    PD+G, PD+G0, Paden–Panja      P = K_p           D = K_d
    PID                           P = K_p           D = K_d         K_I = K_i
    Slotine–Li                    P = K_d·Λ         D = K_d + m·Λ
    Sadegh–Horowitz               P = K_p + K_d·Λ   D = K_d + m·Λ
    inverse dynamics (3 laws)     P = m·K_p         D = m·K_d       K_I = m·K_i (integral law)

(the model's friction added at the measured velocity lowers D by the model's viscous b).
The rest of the path is modelled exactly as :class:`~server.control.cycle.ControlCycle` and
the loop run it: the plant m·ẍ = F − b·ẋ (viscous friction of the model) under a zero-order
hold of period T, the force computed from the sample at k applied over [k, k+1) (the loop
writes in the period it reads, :mod:`server.control.runtime.loop`; an optional compute
``delay`` holds the previous force for the first part of the period), and the velocity
estimator of :mod:`server.control.velocity`: v̂_k = v̂_{k−1} + α·((x_k − x_{k−1})/T − v̂_{k−1}),
α = 1 − exp(−2π·f_c·T). The state (x, ẋ, x_{k−1}, v̂_{k−1}, I_{k−1}[, F_{k−1}]) gives a 4 to 6
state matrix A per joint and mass.

Masses: M(s) is coupled, but with equal gains on the three joints the linearised loop
decouples along M's eigenvectors with the eigenvalues as masses, so checking every mass in
[min λ_min(M), max λ_max(M)] over a grid of workspace poses is exact there; the diagonal of
M lies in that range too. Per-joint different gains are checked joint by joint over the same
range (an approximation when M's coupling is strong). Neglected: Coulomb friction and stick
(they only dissipate), gravity's gradient for PD+G0 and PID (|∂G/∂s| <= 80 N/m on the default
robot, 0.5 % of the default K_p), the integral clamp, DAC quantisation.

Margin: a gain is *stable with margin* μ when every eigenvalue z of A lies in the disk of
radius 1 − μ centred at μ, i.e. when ρ((A − μ·I)/(1 − μ)) <= 1 (the shifted spectral radius
reported as ``margin_radius``). The disk touches the unit circle only at z = 1, so slow,
well-damped modes (small gains, a zero integral gain) pass, while the modes that leave
through z = −1 or at high frequency — what too large a K_p or K_d does to a sampled loop —
must keep |z| <= 1 − 2μ. The default μ = 0.1 keeps those modes decaying at least 20 % per
period at the boundary and puts every bound 13–26 % under the gain at which the loop starts
to oscillate (measured on the nine laws at 1 ms and 10 ms; integral gains 1–10 %, their
modes are slow): at the bound the loop still tolerates a compute delay of 8–12 % of the
period (``delay``, which the virtual robot does not have), a few % of mass error in the
identified model and the nonlinear parts neglected above. On the frictionless virtual robot
the computed μ = 0 boundary is where the loop goes unstable: 0.9× settles, 1.2× grows into
saturation (tests/unit/test_stability.py).

Cost, measured on the 2-core VM: :func:`stable` ~0.07 ms; an accepted ``set_gains`` ~0.08 ms;
a refused one ~0.8 ms (the bound searched for the gain changed; ~3 ms when two changed gains
are both over), on the thread that calls ``set_gains``; the mass range ~5 ms once per model
and workspace (cached).
"""

from __future__ import annotations

import functools
import math
import weakref
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.controller import Controller
from server.control.gains import GainSpec
from server.control.inverse_dynamics import (
    InverseDynamics,
    InverseDynamicsIntegral,
    InverseDynamicsTracking,
)
from server.control.passivity import (
    PDG,
    PDG0,
    PID,
    PadenPanja,
    SadeghHorowitz,
    SlotineLi,
)
from server.errors import ControllerError, InvalidGain
from server.model.dynamics import DynamicModel
from server.model.params import RobotParams
from server.model.workspace import check_pose

__all__ = [
    "DEFAULT_MARGIN",
    "JointPlant",
    "StabilityGuard",
    "Verdict",
    "guard",
    "joint_plant",
    "largest_safe",
    "stable",
    "supported",
]

Array = npt.NDArray[np.float64]
DEFAULT_MARGIN = 0.1
"""μ of the stability disk |z − μ| <= 1 − μ (see the module docstring)."""

_MASSES = 5  # masses checked, log-spaced over the workspace's range
_REL_TOL = 1e-3  # relative precision of :func:`largest_safe`
# (P, D, K_I) of a law from its gains on one joint and the masses [kg]; see the table above.
_Structure = Callable[[Mapping[str, float], Array], tuple[Array, Array, Array]]


def _pd(k: Mapping[str, float], m: Array) -> tuple[Array, Array, Array]:
    one = np.ones_like(m)
    return k["kp"] * one, k["kd"] * one, 0.0 * one


def _pid(k: Mapping[str, float], m: Array) -> tuple[Array, Array, Array]:
    one = np.ones_like(m)
    return k["kp"] * one, k["kd"] * one, k["ki"] * one


def _slotine_li(k: Mapping[str, float], m: Array) -> tuple[Array, Array, Array]:
    lam = k["lambda"]
    return k["kd"] * lam * np.ones_like(m), k["kd"] + m * lam, 0.0 * m


def _sadegh_horowitz(k: Mapping[str, float], m: Array) -> tuple[Array, Array, Array]:
    lam = k["lambda"]
    return (k["kp"] + k["kd"] * lam) * np.ones_like(m), k["kd"] + m * lam, 0.0 * m


def _inverse_dynamics(k: Mapping[str, float], m: Array) -> tuple[Array, Array, Array]:
    return m * k["kp"], m * k["kd"], m * k.get("ki", 0.0)


_STRUCTURES: dict[type[Controller], _Structure] = {
    PDG: _pd, PDG0: _pd, PadenPanja: _pd, PID: _pid, SlotineLi: _slotine_li,
    SadeghHorowitz: _sadegh_horowitz, InverseDynamics: _inverse_dynamics,
    InverseDynamicsTracking: _inverse_dynamics, InverseDynamicsIntegral: _inverse_dynamics,
}


def supported(law: type[Controller] | Controller) -> bool:
    """Whether the closed loop of ``law`` is modelled here (the nine built-in laws; plug-ins are not)."""
    cls = law if isinstance(law, type) else type(law)
    return cls in _STRUCTURES


@dataclass(frozen=True)
class JointPlant:
    """What the discrete loop needs of the robot, per joint.

    Attributes:
        mass_range: smallest and largest effective mass over the workspace [kg]
            (extreme eigenvalues of the model's M(s) over a pose grid).
        viscous: the model's viscous friction at each slider [N·s/m] (0 if it has none).
        poses: workspace poses the range was taken over.
    """

    mass_range: tuple[float, float]
    viscous: float
    poses: int

    @functools.cached_property
    def masses(self) -> Array:
        """The masses checked [kg]: log-spaced over :attr:`mass_range`, both ends included."""
        lo, hi = self.mass_range
        m = np.geomspace(lo, hi, _MASSES) if hi > lo else np.array([lo])
        m.setflags(write=False)
        return m


# The mass range costs ~125 model evaluations; one per (model, workspace) is enough.
_PLANTS: weakref.WeakKeyDictionary[Any, dict[Any, JointPlant]] = weakref.WeakKeyDictionary()
_NOMINAL: dict[Any, DynamicModel] = {}


def _params_key(params: RobotParams) -> tuple[Any, ...]:
    return (repr(params.geometry), repr(params.inertia), repr(params.drive), repr(params.workspace))


def _model_mass(model: Any, s: Array) -> Array:
    if hasattr(model, "mass_matrix"):
        return np.asarray(model.mass_matrix(s), dtype=np.float64)
    return np.asarray(model.terms(s, np.zeros(3)).M, dtype=np.float64)


def _viscous(model: Any) -> float:
    try:  # friction(ṡ) = b·ṡ + f_c·sign(ṡ): the difference between two positive velocities is b
        f1, f2 = np.asarray(model.friction(np.ones(3))), np.asarray(model.friction(2.0 * np.ones(3)))
    except (AttributeError, TypeError, ValueError):
        return 0.0
    b = f2 - f1
    return float(max(np.min(b), 0.0)) if np.all(np.isfinite(b)) else 0.0


def joint_plant(params: RobotParams, model: Any = None, *, grid: int = 5) -> JointPlant:
    """The mass range and viscous friction of ``model`` over the workspace of ``params`` (cached).

    Args:
        params: the robot file (geometry, workspace ranges).
        model: the laws' dynamic model (:class:`~server.control.controller.ModelTerms`, with
            ``mass_matrix`` or ``terms``); ``None``: the nominal model of ``params``.
        grid: poses per workspace axis (heave, roll, pitch); unreachable ones are skipped.
    """
    if model is None:
        key = _params_key(params)
        model = _NOMINAL.get(key) or _NOMINAL.setdefault(key, DynamicModel.from_params(params))
    cache = _PLANTS.setdefault(model, {})
    key = (_params_key(params), grid)
    if key not in cache:
        cache[key] = _measure(params, model, grid)
    return cache[key]


def _measure(params: RobotParams, model: Any, grid: int) -> JointPlant:
    from server.model import kinematics as kin

    w = params.workspace
    lo, hi, n = math.inf, 0.0, 0
    for h in np.linspace(*w.heave_range, grid):
        for r in np.linspace(*w.roll_range, grid):
            for p in np.linspace(*w.pitch_range, grid):
                if not check_pose(params, h, r, p).reachable:
                    continue
                s = np.asarray(kin.inverse_kinematics(params.geometry, h, r, p).sliders)
                eig = np.linalg.eigvalsh(0.5 * (_model_mass(model, s) + _model_mass(model, s).T))
                lo, hi, n = min(lo, float(eig[0])), max(hi, float(eig[-1])), n + 1
    if n == 0 or not (math.isfinite(lo) and lo > 0.0):
        s = np.asarray(kin.inverse_kinematics(params.geometry, params.geometry.home_heave, 0.0, 0.0).sliders)
        eig = np.linalg.eigvalsh(_model_mass(model, s))
        lo, hi, n = float(eig[0]), float(eig[-1]), 1
    if not (lo > 0.0 and math.isfinite(hi)):
        raise ControllerError(f"the dynamic model's mass matrix is not positive definite "
                              f"(eigenvalues {lo:g} .. {hi:g} kg): no stability bound can be computed")
    return JointPlant((lo, hi), _viscous(model), n)


@dataclass(frozen=True)
class Verdict:
    """Whether a law's gains give a stable sampled loop with margin.

    Attributes:
        stable: every joint, every mass: ``margin_radius <= 1``.
        spectral_radius: largest |z| of the closed-loop matrices [1 per period].
        margin_radius: largest |z − μ|/(1 − μ) (<= 1: stable with margin μ).
        joint: the joint (1..3) with the largest ``margin_radius``. mass: its mass [kg].
        period: T [s]. margin: μ.
    """

    stable: bool
    spectral_radius: float
    margin_radius: float
    joint: int
    mass: float
    period: float
    margin: float


def _zoh(m: Array, b: float, h: float) -> tuple[Array, Array, Array]:
    """Exact hold over h [s] of m·ẍ = F − b·ẋ: x' = x + φ·v + γ₁·F, v' = (1 − b·φ/m)·v + φ/m·F."""
    r = b * h / m
    if b == 0.0:
        return np.full_like(m, h), h * h / (2.0 * m), np.ones_like(m)
    phi = -(m / b) * np.expm1(-r)
    g1 = np.where(r < 1e-4, h * h / (2.0 * m) * (1.0 - r / 3.0 + r * r / 12.0), (h - phi) / b)
    return phi, g1, np.exp(-r)


@functools.lru_cache(maxsize=64)
def _template(plant: JointPlant, T: float, alpha: float, delay: float, integral: bool
              ) -> tuple[Array, Array, Array, Array, Array, Array]:
    """The parts of the closed-loop matrices that do not depend on the gains (cached).

    A = A0 + g·fᵀ per mass, with A0 the plant's hold, the estimator and the integrator, g the
    column the force enters by, and the force row f = P·fp + D·fd + K_I·fi + fc over the
    state (x, ẋ, x_{k−1}, v̂_{k−1}[, I_{k−1}][, F_{k−1}]).
    """
    m, b = plant.masses, plant.viscous
    n = m.shape[0]
    hold = delay > 0.0
    N = 4 + integral + hold
    iI, iF = 4, 4 + integral
    A0 = np.zeros((n, N, N))
    g = np.zeros((n, N))
    if hold:  # F_{k−1} over [0, delay), then F_k over [delay, T)
        pa, ga, aa = _zoh(m, b, delay)
        pb, gb, ab = _zoh(m, b, T - delay)
        A0[:, 0, 0], A0[:, 0, 1], A0[:, 0, iF] = 1.0, pa + pb * aa, ga + pb * pa / m
        A0[:, 1, 1], A0[:, 1, iF] = ab * aa, ab * pa / m
        g[:, 0], g[:, 1], g[:, iF] = gb, pb / m, 1.0
    else:
        phi, g1, a = _zoh(m, b, T)
        A0[:, 0, 0], A0[:, 0, 1], A0[:, 1, 1] = 1.0, phi, a
        g[:, 0], g[:, 1] = g1, phi / m
    A0[:, 2, 0] = 1.0
    A0[:, 3, 0], A0[:, 3, 2], A0[:, 3, 3] = alpha / T, -alpha / T, 1.0 - alpha
    fp, fd, fi, fc = np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N)
    fp[0] = -1.0
    fd[0], fd[2], fd[3] = -alpha / T, alpha / T, -(1.0 - alpha)
    if integral:
        fi[0], fc[iI] = -T, -1.0
        A0[:, iI, iI] = 1.0
        # I_k = I_{k−1} + K_I·T·x_k: the row is K_I·T·e0 + e_I, added per gain below.
    for a in (A0, g, fp, fd, fi, fc):
        a.setflags(write=False)
    return A0, g, fp, fd, fi, fc


def _matrices(P: Array, D: Array, KI: Array, plant: JointPlant, T: float, alpha: float,
              delay: float) -> Array:
    """Closed-loop matrices (n, N, N), one per mass of ``plant``."""
    integral = bool(np.any(KI != 0.0))
    A0, g, fp, fd, fi, fc = _template(plant, T, alpha, delay, integral)
    f = P[:, None] * fp + D[:, None] * fd + KI[:, None] * fi + fc
    A = A0 + g[:, :, None] * f[:, None, :]
    if integral:
        A[:, 4, 0] = KI * T
    return A


def _alpha(period: float, cutoff: float | None) -> float:
    if cutoff is None or math.isinf(cutoff):
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff * period)


def _resolve(law: type[Controller] | Controller, gains: Mapping[str, Any] | None
             ) -> tuple[type[Controller], dict[str, Array], bool]:
    """The class, the full gains as 3-vectors and whether the law adds friction at the measured velocity."""
    cls = law if isinstance(law, type) else type(law)
    if cls not in _STRUCTURES:
        raise ControllerError(f"no stability model for controller '{cls.name or cls.__name__}' "
                              f"(modelled: {', '.join(sorted(c.name for c in _STRUCTURES))})")
    base: Mapping[str, Any] = law.gains if isinstance(law, Controller) else {}
    specs = {s.name: s for s in cls.gain_specs}
    full = {n: s.validate(base.get(n, s.default), owner=cls.title) for n, s in specs.items()}
    for name, value in (gains or {}).items():
        if name not in specs:
            raise InvalidGain(f"{cls.title} has no gain '{name}' (valid: {', '.join(sorted(specs))})")
        full[name] = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,))
    measured = isinstance(law, Controller) and law.friction_compensation == "measured"
    return cls, full, measured


def _joint_radii(cls: type[Controller], k: Mapping[str, float], plant: JointPlant, T: float,
                 alpha: float, delay: float, margin: float, measured: bool) -> tuple[float, float, int]:
    """(margin radius, spectral radius, index of the worst mass) of one joint's gains."""
    m = plant.masses
    P, D, KI = _STRUCTURES[cls](k, m)
    if measured:
        D = D - plant.viscous
    z = np.linalg.eigvals(_matrices(P, D, KI, plant, T, alpha, delay))
    shifted = np.abs(z - margin).max(axis=1) / (1.0 - margin)
    worst = int(np.argmax(shifted))
    return float(shifted[worst]), float(np.abs(z).max()), worst


def stable(law: type[Controller] | Controller, gains: Mapping[str, Any] | None, period: float,
           plant: JointPlant, *, margin: float = DEFAULT_MARGIN, cutoff: float | None = 50.0,
           delay: float = 0.0, friction_compensation: str | None = None) -> Verdict:
    """Stability with margin of a law's sampled closed loop at rest, every joint and mass.

    Args:
        law: a built-in controller class or instance (an instance's gains and friction mode
            are the starting point).
        gains: gains by name (scalars or 3-vectors) over the law's (or the class defaults).
        period: control period T [s].
        plant: mass range and friction (:func:`joint_plant`).
        margin: μ of the disk |z − μ| <= 1 − μ.
        cutoff: velocity low-pass corner [Hz] (``None``: raw difference), as the cycle's.
        delay: time from the sample to the new force [s], 0 <= delay < T (0: the sim).
        friction_compensation: override of the law's friction mode (``"measured"`` lowers D).

    Raises:
        ControllerError: a law that is not modelled here (see :func:`supported`).
    """
    cls, full, measured = _resolve(law, gains)
    if friction_compensation is not None:
        measured = friction_compensation == "measured"
    T = float(period)
    if not (math.isfinite(T) and T > 0.0 and 0.0 <= delay < T):
        raise ControllerError(f"period [s] must be > 0 and 0 <= delay < period, got {period!r}, {delay!r}")
    alpha = _alpha(T, cutoff)
    best = (-math.inf, 0.0, 0, 0)
    seen: dict[tuple[float, ...], tuple[float, float, int]] = {}
    for j in range(3):
        k = {n: float(v[j]) for n, v in full.items()}
        key = tuple(k.values())
        if key not in seen:
            seen[key] = _joint_radii(cls, k, plant, T, alpha, delay, margin, measured)
        shifted, rho, worst = seen[key]
        if shifted > best[0]:
            best = (shifted, rho, j, worst)
    rho_all = max(r for _, r, _ in seen.values())
    shifted, _, j, worst = best
    ok = bool(shifted <= 1.0 + 1e-12)
    return Verdict(ok, rho_all, shifted, j + 1, float(plant.masses[worst]), T, margin)


def largest_safe(law: type[Controller] | Controller, gain_name: str, gains: Mapping[str, Any] | None,
                 period: float, plant: JointPlant, *, joint: int | None = None,
                 margin: float = DEFAULT_MARGIN, cutoff: float | None = 50.0, delay: float = 0.0,
                 friction_compensation: str | None = None) -> float:
    """The largest value of one gain that keeps the loop stable with margin, the others fixed.

    Monotone search from the gain's value in ``gains`` (or the law's): steps of ×4 while
    stable (÷4 while not), then bisection in log scale to 0.1 %. The search stops at the
    gain's declared upper bound, returned when the loop is stable there.

    Args:
        law, gains, period, plant, margin, cutoff, delay, friction_compensation: as :func:`stable`.
        gain_name: the gain to vary (e.g. ``"kp"``).
        joint: 1..3: that joint's bound; ``None``: the smallest over the three joints.

    Returns:
        The bound [the gain's unit]; the declared upper bound (``inf`` if none) when the gain
        does not limit stability (``i_limit``); 0.0 when no positive value is stable.
    """
    cls, full, measured = _resolve(law, gains)
    if friction_compensation is not None:
        measured = friction_compensation == "measured"
    spec = {s.name: s for s in cls.gain_specs}.get(gain_name)
    if spec is None:
        raise InvalidGain(f"{cls.title} has no gain '{gain_name}' (valid: {', '.join(s.name for s in cls.gain_specs)})")
    T = float(period)
    alpha = _alpha(T, cutoff)
    joints = range(3) if joint is None else (int(joint) - 1,)
    found: dict[tuple[float, ...], float] = {}
    for j in joints:
        k = {n: float(v[j]) for n, v in full.items()}
        key = tuple(k.values())
        if key in found:
            continue

        def ok(value: float, k: dict[str, float] = k) -> bool:
            k[gain_name] = value
            return _joint_radii(cls, k, plant, T, alpha, delay, margin, measured)[0] <= 1.0 + 1e-12

        found[key] = _search(ok, k[gain_name], spec.upper)
    return min(found.values())


def _search(ok: Callable[[float], bool], start: float, upper: float) -> float:
    """Largest x in (0, upper] with ok(x), searching monotonically from ``start``."""
    x = start if start > 0.0 else min(1.0, upper)
    if ok(x):
        good = x
        while True:
            if good >= upper or good > 1e12 * max(start, 1.0):
                return upper  # no stability limit below the declared bound (e.g. i_limit)
            trial = min(good * 4.0, upper)
            if not ok(trial):
                bad = trial
                break
            good = trial
    else:
        bad = x
        while True:
            good = bad / 4.0
            if good < start * 1e-12 or good < 1e-300:
                return 0.0
            if ok(good):
                break
            bad = good
    while bad / good > 1.0 + _REL_TOL:
        mid = math.sqrt(good * bad)
        good, bad = (mid, bad) if ok(mid) else (good, mid)
    return good


class StabilityGuard:
    """The gain check of one controller: refuses gains outside the stable region at a period.

    Installed by :func:`~server.control.registry.create_controller` (as the controller's
    gain check), called with the complete gains after a change and before it takes effect.

    Args:
        cls: the law's class (a modelled one, see :func:`supported`).
        period: the loop's period T [s].
        plant: mass range and friction (:func:`joint_plant`).
        friction_compensation: the controller's friction mode.
        margin, cutoff: as :func:`stable`.
    """

    def __init__(self, cls: type[Controller], period: float, plant: JointPlant, *,
                 friction_compensation: str = "none", margin: float = DEFAULT_MARGIN,
                 cutoff: float | None = 50.0) -> None:
        self.cls, self.period, self.plant = cls, float(period), plant
        self.friction_compensation = friction_compensation
        self.margin, self.cutoff = margin, cutoff

    def __call__(self, gains: Mapping[str, Array], changed: Collection[str] = ()) -> None:
        """Raise :class:`InvalidGain` naming gain, unit, joint and the largest stable value.

        Args:
            gains: every gain of the law (3-vectors).
            changed: the gains being set; the bound is searched for these first (a refusal
                costs ~0.8 ms per gain searched, an accepted change one :func:`stable`, ~0.07 ms).
        """
        opts: dict[str, Any] = {"margin": self.margin, "cutoff": self.cutoff,
                                "friction_compensation": self.friction_compensation}
        verdict = stable(self.cls, gains, self.period, self.plant, **opts)
        if verdict.stable:
            return
        j = verdict.joint
        names = [s.name for s in self.cls.gain_specs]
        first = [n for n in names if n in changed] or names
        over = self._over(gains, first, j, opts) or self._over(gains, [n for n in names if n not in first], j, opts)
        detail = f"(spectral radius {verdict.spectral_radius:.4f} at {verdict.mass:.3g} kg, margin {self.margin:g})"
        why = f"makes the sampled closed loop unstable {detail}"
        if not over:  # only lowering several together helps: each one's bound with the defaults
            alone = ", ".join(f"'{n}' <= {largest_safe(self.cls, n, None, self.period, self.plant, **opts):.4g}"
                              for n in first)
            raise InvalidGain(f"{self.cls.title} gains {', '.join(first)} at joint {j} together make the sampled "
                              f"closed loop unstable {detail} at period {self.period:g} s and no one of them "
                              "lowered alone restores stability; largest stable values with the law's defaults: "
                              f"{alone}")
        _, spec, value, bound = over
        given = "" if spec.name in changed or not changed else f" with the new {', '.join(changed)}"
        raise InvalidGain(f"{self.cls.title} gain '{spec.name}' [{spec.unit}] = {value:g} at joint {j}{given} "
                          f"{why}: largest stable value {bound:.4g} at period {self.period:g} s")

    def quick(self, gains: Mapping[str, Array]) -> None:
        """The check in bounded time (one :func:`stable`, ~0.07 ms): raise :class:`InvalidGain`
        naming the spectral radius, without searching for the largest stable value."""
        verdict = stable(self.cls, gains, self.period, self.plant, margin=self.margin, cutoff=self.cutoff,
                         friction_compensation=self.friction_compensation)
        if not verdict.stable:
            raise InvalidGain(f"{self.cls.title} gains {dict((k, np.asarray(v).tolist()) for k, v in gains.items())} "
                              f"make the sampled closed loop unstable (spectral radius {verdict.spectral_radius:.4f} "
                              f"at joint {verdict.joint}, {verdict.mass:.3g} kg, margin {self.margin:g}) at period "
                              f"{self.period:g} s: the gains in effect changed since the change was checked; "
                              "send it again for the largest stable value")

    def _over(self, gains: Mapping[str, Array], names: list[str], joint: int, opts: dict[str, Any]
              ) -> tuple[float, GainSpec, float, float] | None:
        """(bound/value, spec, value, bound) of the gain among ``names`` furthest over its bound."""
        specs = {s.name: s for s in self.cls.gain_specs}
        worst = None
        for name in names:
            value = float(np.broadcast_to(gains[name], (3,))[joint - 1])
            if value <= 0.0:
                continue
            bound = largest_safe(self.cls, name, gains, self.period, self.plant, joint=joint, **opts)
            if 0.0 < bound < value and (worst is None or bound / value < worst[0]):
                worst = (bound / value, specs[name], value, bound)
        return worst


def guard(cls: type[Controller], params: RobotParams, model: Any = None, period: float | None = None, *,
          friction_compensation: str = "none", margin: float = DEFAULT_MARGIN) -> StabilityGuard | None:
    """The stability check of a law on a robot (``None`` for a law not modelled here).

    Args:
        cls: the controller class.
        params: the robot file (workspace for the mass range; its period by default).
        model: the law's dynamic model (``None``: the robot file's nominal model).
        period: the loop's period T [s]; default ``params.control.period``.
        friction_compensation, margin: as :class:`StabilityGuard`.
    """
    if cls not in _STRUCTURES:
        return None
    T = params.control.period if period is None else float(period)
    if not (math.isfinite(T) and T > 0.0):
        raise ControllerError(f"control period must be finite and > 0 [s], got {period!r}")
    return StabilityGuard(cls, T, joint_plant(params, model), friction_compensation=friction_compensation,
                          margin=margin)
