"""Closed-chain dynamics of the 3-PRS in the actuated coordinates (paper §2.4, eqs. 11–18).

    M(s)·s̈ + C(s, ṡ)·ṡ + G(s) + friction(ṡ) = F          (eq. 11, F the slider forces [N])
    K(s, ṡ, s̈)·Φ = F                                         (eq. 12)

Bodies (the README's Conventions, "Dynamics"): three sliders (mass; the drive's reflected rotor inertia
J·(2π/lead)² acts on s̈ only, not on gravity), three rods (planar rotation about their
revolute axis, which translates with the slider), the platform (full rigid body) with an
optional payload merged into it, and viscous + Coulomb friction at each slider. Gravity is
``params.gravity`` along −z.

Standard parameters Φ (:data:`STANDARD_PARAMETER_NAMES`, 34 values):

* ``platform.m``; ``platform.mx, my, mz`` = m·c, the first moments in platform axes
  [kg·m]; ``platform.Ixx … Izz``: entries of the inertia tensor about the platform origin
  (centre of the spherical joints) in platform axes [kg·m²] (``Ixy`` is the tensor entry,
  −∫xy dm). The payload is merged in (:func:`standard_parameters`).
* per leg i: ``slider{i}.m``, ``rod{i}.m`` [kg]; ``rod{i}.mx`` and ``rod{i}.my``, the first
  moments along the rod direction d and along d' = ∂d/∂q (in the leg plane) from the
  revolute axis [kg·m]; ``rod{i}.Izz``, the inertia about the revolute axis [kg·m²].
* per drive i: ``drive{i}.Ja`` reflected inertia [kg], ``drive{i}.fv`` [N·s/m],
  ``drive{i}.fc`` [N].

Base parameters (:func:`base_parameters`): for the default geometry the regressor stacked
over random workspace states has rank 28 = 34 − 6. Per leg, (a) the slider and rod masses
only appear as their sum (both translate with s_i; the rod's rotation is carried by its
first moments and Izz), and (b) a point mass at the spherical joint can be booked to the
rod (m, mx = m·l, Izz = m·l²) or to the platform (m, m·a_i, m(|a_i|²I − a_i a_iᵀ)) with the
same forces, so one rod parameter folds into platform combinations. That leaves 28 base
parameters: 19 rigid-body link parameters (the count the paper reports for its PRS
model), 3 reflected drive inertias and 6 friction coefficients. The count is structural
(the same for any non-singular geometry and any parameter values); the leg symmetry of
the default robot adds no further dependency.

The identified model is a :class:`DynamicModel` built from base parameters; its M, C and G
come from the regressor exactly as in eqs. 13–18 (see ``_dynamics_terms``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from server.errors import ConvergenceError, DynamicsError, SingularityError
from server.model import _dynamics_kernels as dynamics_kernels
from server.model import _dynamics_terms as terms
from server.model.kinematics import FKSolution
from server.model.params import Geometry, RobotParams

__all__ = [
    "BaseParameters",
    "DEFAULT_GRAVITY",
    "DynamicModel",
    "DynamicTerms",
    "Energy",
    "STANDARD_PARAMETER_NAMES",
    "base_parameters",
    "regressor",
    "regressor_batch",
    "standard_parameters",
]

Array = npt.NDArray[np.float64]
Route = Literal["direct", "regressor"]

DEFAULT_GRAVITY = 9.81
"""Gravity used when only a :class:`Geometry` is given [m/s²]."""

STANDARD_PARAMETER_NAMES: tuple[str, ...] = (
    "platform.m", "platform.mx", "platform.my", "platform.mz", "platform.Ixx", "platform.Ixy",
    "platform.Ixz", "platform.Iyy", "platform.Iyz", "platform.Izz",
    *(f"{body}{i}.{p}" for i in (1, 2, 3)
      for body, p in (("slider", "m"), ("rod", "m"), ("rod", "mx"), ("rod", "my"), ("rod", "Izz"))),
    *(f"drive{i}.{p}" for i in (1, 2, 3) for p in ("Ja", "fv", "fc")),
)
"""Names of Φ's entries, in order (module docstring for their meaning and units)."""

STANDARD_PARAMETER_UNITS: tuple[str, ...] = (
    "kg", "kg*m", "kg*m", "kg*m", *("kg*m^2",) * 6,
    *(u for _ in range(3) for u in ("kg", "kg", "kg*m", "kg*m", "kg*m^2")),
    *(u for _ in range(3) for u in ("kg", "N*s/m", "N")),
)

_FK_TOL, _FK_MAX_ITER = 1e-12, 50
_ROUTES = {"direct": terms.ROUTE_DIRECT, "regressor": terms.ROUTE_REGRESSOR}


def _ro(a: np.ndarray) -> Array:
    a.setflags(write=False)
    return a


# -- parameters ---------------------------------------------------------------------------
def _about_origin(mass: float, com: npt.ArrayLike, inertia_com: npt.ArrayLike) -> tuple[float, Array, Array]:
    """(m, m·c, inertia about the origin) of a body given about its COM (parallel axes)."""
    c = np.asarray(com, dtype=float)
    i_c = np.asarray(inertia_com, dtype=float)
    return mass, mass * c, i_c + mass * (c @ c * np.eye(3) - np.outer(c, c))


def platform_parameters(mass: float, com: npt.ArrayLike, inertia: npt.ArrayLike) -> Array:
    """The 10 platform entries of Φ from mass [kg], COM [m] and inertia about the COM [kg·m²]."""
    m, mc, i_o = _about_origin(mass, com, inertia)
    return np.array([m, *mc, i_o[0, 0], i_o[0, 1], i_o[0, 2], i_o[1, 1], i_o[1, 2], i_o[2, 2]])


def standard_parameters(params: RobotParams) -> Array:
    """Φ of a robot file, the payload merged into the platform (read-only, 34 values)."""
    ine, drv = params.inertia, params.drive
    phi = platform_parameters(ine.platform_mass, ine.platform_com, ine.platform_inertia)
    if ine.payload_mass > 0.0:
        phi = phi + platform_parameters(ine.payload_mass, ine.payload_com, ine.payload_inertia)
    leg = [ine.slider_mass, ine.rod_mass, ine.rod_mass * ine.rod_com, 0.0,
           ine.rod_inertia + ine.rod_mass * ine.rod_com ** 2]
    drive = [drv.reflected_inertia, drv.viscous_friction, drv.coulomb_friction]
    return _ro(np.concatenate([phi, leg * 3, drive * 3]).astype(np.float64))


def _geo(geometry: Geometry, gravity: float) -> Array:
    return np.array([geometry.base_radius, geometry.platform_radius, geometry.rod_length,
                     gravity, _FK_TOL, _FK_MAX_ITER], dtype=np.float64)


def _split(params_or_geometry: RobotParams | Geometry, gravity: float | None) -> tuple[Geometry, float]:
    if isinstance(params_or_geometry, RobotParams):
        g = params_or_geometry.gravity if gravity is None else gravity
        return params_or_geometry.geometry, float(g)
    if isinstance(params_or_geometry, Geometry):
        return params_or_geometry, float(DEFAULT_GRAVITY if gravity is None else gravity)
    raise DynamicsError(f"expected RobotParams or Geometry, got {type(params_or_geometry).__name__}")


def _vec3(x: npt.ArrayLike, name: str, unit: str) -> Array:
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.shape != (3,):
        raise DynamicsError(f"{name} must be 3 values [{unit}], got shape {a.shape}")
    return a


def _raise(status: int, s: Array, what: str = "velocity/acceleration/force") -> None:
    if status == dynamics_kernels.FK_MAXITER:
        raise ConvergenceError(f"forward kinematics of sliders {s.tolist()} m did not converge; the "
                               f"slider set is likely outside the assembly region")
    if status in (dynamics_kernels.FK_SINGULAR, dynamics_kernels.KIN_SINGULAR):
        raise SingularityError(f"sliders {s.tolist()} m: singular configuration, the dynamics "
                               f"in slider coordinates are not defined there")
    if status == dynamics_kernels.FK_NONFINITE:
        raise DynamicsError(f"sliders must be finite [m], got {s.tolist()}")
    raise DynamicsError(f"{what} must be finite (m/s, m/s^2, N)")


# -- regressor ------------------------------------------------------------------------------
def regressor(geometry: RobotParams | Geometry, sliders: npt.ArrayLike, velocity: npt.ArrayLike,
              acceleration: npt.ArrayLike, *, pose: FKSolution | None = None,
              gravity: float | None = None) -> Array:
    """K(s, ṡ, s̈) with K·Φ = F (eq. 12), shape (3, 34), friction columns included.

    Args:
        geometry: the robot (RobotParams gives its gravity) or its Geometry.
        sliders, velocity, acceleration: slider heights s [m], velocity ṡ [m/s] and
            acceleration s̈ [m/s²].
        pose: FK solution at s (skips the Newton iteration).
        gravity: overrides the gravity [m/s²] (default: the robot's, or 9.81).
    """
    _, grav = _split(geometry, gravity)
    sv, sdv, sddv = (_vec3(sliders, "sliders", "m"), _vec3(velocity, "velocity", "m/s"),
                     _vec3(acceleration, "acceleration", "m/s^2"))
    out = regressor_batch(geometry, sv[None], sdv[None], sddv[None], gravity=grav,
                          guess=None if pose is None else pose.rod_angles)
    return out


def regressor_batch(geometry: RobotParams | Geometry, sliders: npt.ArrayLike, velocity: npt.ArrayLike,
                    acceleration: npt.ArrayLike, *, gravity: float | None = None,
                    guess: npt.ArrayLike | None = None) -> Array:
    """Stacked regressor of N states (3N, 34): rows 3k..3k+2 are K(s_k, ṡ_k, s̈_k).

    ``sliders``, ``velocity`` and ``acceleration`` are (N, 3) [m, m/s, m/s²].

    FK is warm-started from the previous row (from ``guess`` rod angles [rad] for the first),
    so a sampled trajectory costs about a microsecond per state.

    Raises:
        DynamicsError: shapes differ or are not (N, 3), or a value is not finite.
        ConvergenceError, SingularityError: a slider set cannot be assembled or is singular.
    """
    geo_obj, grav = _split(geometry, gravity)
    arrays = [np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=np.float64)))
              for x in (sliders, velocity, acceleration)]
    shape = arrays[0].shape
    if len(shape) != 2 or shape[1] != 3 or any(a.shape != shape for a in arrays):
        raise DynamicsError(f"sliders, velocity, acceleration must all have shape (N, 3) [m, m/s, m/s^2], got "
                            f"{[a.shape for a in arrays]}")
    n = shape[0]
    out = np.empty((3 * n, dynamics_kernels.NPAR))
    status = np.zeros(n, dtype=np.int64)
    geo = _geo(geo_obj, grav)
    if guess is not None:
        geo = np.append(geo, np.asarray(guess, dtype=np.float64))
    terms.regressor_batch(arrays[0], arrays[1], arrays[2], geo, out, status)
    bad = np.flatnonzero(status)
    if bad.size:
        k = int(bad[0])
        _raise(int(status[k]), arrays[0][k], f"state {k}: velocity/acceleration")
    return out


# -- base parameters ------------------------------------------------------------------------
@dataclass(frozen=True)
class BaseParameters:
    """Base (identifiable) parameters: the independent combinations of Φ.

    ``independent`` are the indices into Φ of the columns kept, in the order the greedy
    rank-revealing pass chose them (standard order); every other column of K is an exact
    combination of them, K[:, dependent] = K[:, independent]·β. Hence

        φ_b = T·Φ,  T = [I | β] (columns reordered),   K·Φ = K_b·φ_b,  K_b = K[:, independent].

    Attributes:
        names: the standard name heading each base parameter.
        descriptions: each combination spelled out, e.g. ``"slider1.m + rod1.m"``.
        independent, dependent: indices into :data:`STANDARD_PARAMETER_NAMES`.
        beta: (count, len(dependent)) coefficients of the dependent columns.
        transform: T, (count, 34).
        singular_values: of the column-normalised stacked regressor (all 34).
        condition: cond of the column-normalised base regressor on the sample.
        geometry: the geometry the combinations were computed for.
    """

    names: tuple[str, ...]
    descriptions: tuple[str, ...]
    independent: tuple[int, ...]
    dependent: tuple[int, ...]
    beta: Array
    transform: Array
    singular_values: Array
    condition: float
    geometry: Geometry

    @property
    def count(self) -> int:
        """Number of base parameters."""
        return len(self.independent)

    def from_standard(self, phi: npt.ArrayLike) -> Array:
        """φ_b = T·Φ from a standard vector (34)."""
        p = np.asarray(phi, dtype=np.float64)
        if p.shape != (dynamics_kernels.NPAR,):
            raise DynamicsError(f"standard parameters must be {dynamics_kernels.NPAR} values, got shape {p.shape}")
        return self.transform @ p

    def to_standard(self, phi_base: npt.ArrayLike) -> Array:
        """A standard vector with the same forces: φ_b at the independent entries, 0 elsewhere."""
        b = np.asarray(phi_base, dtype=np.float64)
        if b.shape != (self.count,):
            raise DynamicsError(f"base parameters must be {self.count} values, got shape {b.shape}")
        phi = np.zeros(dynamics_kernels.NPAR)
        phi[list(self.independent)] = b
        return phi

    def base_regressor(self, k: npt.ArrayLike) -> Array:
        """K_b = K[:, independent] of a (…, 34) regressor."""
        return np.asarray(k)[..., list(self.independent)]

    def table(self) -> str:
        """One line per base parameter: index, name, combination."""
        return "\n".join(f"{i + 1:3d}  {n:<14} {d}" for i, (n, d) in
                         enumerate(zip(self.names, self.descriptions, strict=True)))


def _sample_states(params_or_geometry: RobotParams | Geometry, n: int, rng: np.random.Generator
                   ) -> Array:
    from server.model.kinematics import inverse_kinematics_batch
    from server.model.workspace import reach_codes

    if isinstance(params_or_geometry, RobotParams):
        w = params_or_geometry.workspace
        lo = np.array([w.heave_range[0], w.roll_range[0], w.pitch_range[0]])
        hi = np.array([w.heave_range[1], w.roll_range[1], w.pitch_range[1]])
        geometry = params_or_geometry.geometry
    else:
        geometry = params_or_geometry
        lo = np.array([geometry.home_heave - 0.05, -0.25, -0.25])
        hi = np.array([geometry.home_heave + 0.05, 0.25, 0.25])
    chosen: list[Array] = []
    for _ in range(20):
        poses = rng.uniform(lo, hi, size=(4 * n, 3))
        if isinstance(params_or_geometry, RobotParams):
            poses = poses[reach_codes(params_or_geometry, poses) == 0]
        ik = inverse_kinematics_batch(geometry, poses)
        chosen.append(np.asarray(ik.sliders)[ik.assembled])
        if sum(len(c) for c in chosen) >= n:
            break
    s = np.concatenate(chosen)[:n]
    if len(s) < n:
        raise DynamicsError(f"found only {len(s)} reachable states of {n} requested for the base "
                            f"parameters: the workspace is (nearly) empty")
    return s


def base_parameters(params_or_geometry: RobotParams | Geometry, *, n_states: int = 300,
                    seed: int = 0, tol: float = 1e-9) -> BaseParameters:
    """Base parameters from the regressor stacked over random workspace states.

    Columns are normalised, the rank is read from the SVD (σ_i > tol·σ_max), then a greedy
    Gram–Schmidt pass in the standard order keeps a column when it adds a direction, so
    each base parameter is headed by the first standard parameter of its group; β follows
    by least squares and is exact to rounding.

    Args:
        params_or_geometry: robot (states within its workspace) or geometry (±0.05 m heave,
            ±0.25 rad about home).
        n_states: states in the stack (random ṡ ~ 0.3 m/s, s̈ ~ 3 m/s²).
        seed: RNG seed.
        tol: relative singular-value threshold of the rank.

    Raises:
        DynamicsError: too few reachable states, or a rank the greedy pass cannot match
            (the sample does not excite the model; raise n_states).
    """
    if n_states < 12:
        raise DynamicsError(f"n_states must be >= 12 (the regressor has {dynamics_kernels.NPAR} columns), "
                            f"got {n_states}")
    rng = np.random.default_rng(seed)
    s = _sample_states(params_or_geometry, n_states, rng)
    sd = rng.normal(0.0, 0.3, size=s.shape)
    sdd = rng.normal(0.0, 3.0, size=s.shape)
    w = regressor_batch(params_or_geometry, s, sd, sdd)
    norms = np.linalg.norm(w, axis=0)
    wn = w / np.where(norms > 0.0, norms, 1.0)
    sv = np.linalg.svd(wn, compute_uv=False)
    rank = int(np.sum(sv > tol * sv[0]))
    basis: list[Array] = []
    independent: list[int] = []
    for j in range(dynamics_kernels.NPAR):
        if norms[j] == 0.0:
            continue
        r = wn[:, j].copy()
        for _ in range(2):  # re-orthogonalise once for accuracy
            for b in basis:
                r -= (b @ r) * b
        if np.linalg.norm(r) > math.sqrt(tol):
            basis.append(r / np.linalg.norm(r))
            independent.append(j)
    if len(independent) != rank:
        raise DynamicsError(f"base parameters: greedy selection found {len(independent)} columns but "
                            f"the stacked regressor has rank {rank}; increase n_states")
    dependent = [j for j in range(dynamics_kernels.NPAR) if j not in independent]
    beta = np.linalg.lstsq(w[:, independent], w[:, dependent], rcond=None)[0]
    beta[np.abs(beta) < 1e-9 * max(1.0, np.abs(beta).max(initial=0.0))] = 0.0
    transform = np.zeros((rank, dynamics_kernels.NPAR))
    transform[np.arange(rank), independent] = 1.0
    transform[:, dependent] = beta
    names = tuple(STANDARD_PARAMETER_NAMES[j] for j in independent)
    descriptions = tuple(_describe(transform[i], independent[i]) for i in range(rank))
    cond = float(np.linalg.cond(wn[:, independent]))
    geometry = params_or_geometry.geometry if isinstance(params_or_geometry, RobotParams) else params_or_geometry
    return BaseParameters(names, descriptions, tuple(independent), tuple(dependent), _ro(beta),
                          _ro(transform), _ro(sv), cond, geometry)


def _describe(row: Array, head: int) -> str:
    text = STANDARD_PARAMETER_NAMES[head]
    for j, c in enumerate(row):
        if j == head or c == 0.0:
            continue
        sign = "-" if c < 0 else "+"
        mag = abs(c)
        coef = "" if math.isclose(mag, 1.0, rel_tol=1e-9) else f"{mag:.6g}*"
        text += f" {sign} {coef}{STANDARD_PARAMETER_NAMES[j]}"
    return text


# -- the model ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class DynamicTerms:
    """Every term of eq. 11 at one state (read-only arrays).

    Attributes:
        M: mass matrix (3, 3) [kg].
        C: Christoffel Coriolis matrix (3, 3) [kg/s]; C·ṡ = coriolis, Ṁ − 2C skew.
        G: gravity forces (3,) [N].
        friction: viscous + Coulomb friction at ṡ (3,) [N].
        coriolis: C·ṡ (3,) [N].
    """

    M: Array
    C: Array
    G: Array
    friction: Array
    coriolis: Array


@dataclass(frozen=True, slots=True)
class Energy:
    """Mechanical energy: kinetic ½ṡᵀMṡ and gravitational potential (z = 0 reference) [J]."""

    kinetic: float
    potential: float

    @property
    def total(self) -> float:
        return self.kinetic + self.potential


class DynamicModel:
    """M, C, G, friction and the inverse / forward dynamics of one parameter set.

    Build it with :meth:`from_params` (nominal, the robot file's values) or
    :meth:`from_base` (identified base parameters, regressor route of eqs. 13–18). Each
    method solves FK itself, warm-started from the previous call, unless ``pose`` (an
    :class:`FKSolution` at ``s``) is given. The model keeps small work buffers: use one
    model per thread.

    Args:
        geometry: robot dimensions.
        phi: standard parameter vector Φ (34 values, :data:`STANDARD_PARAMETER_NAMES`).
        gravity: [m/s²] along −z.
        route: ``"direct"`` (Newton–Euler with Φ) or ``"regressor"`` (eqs. 13–18 from K).
        base: the base parameters the model was identified in, if any.
    """

    def __init__(self, geometry: Geometry, phi: npt.ArrayLike, *, gravity: float = DEFAULT_GRAVITY,
                 route: Route = "direct", base: BaseParameters | None = None) -> None:
        p = np.array(phi, dtype=np.float64)
        if p.shape != (dynamics_kernels.NPAR,):
            raise DynamicsError(f"phi must have {dynamics_kernels.NPAR} standard parameters, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            bad = STANDARD_PARAMETER_NAMES[int(np.flatnonzero(~np.isfinite(p))[0])]
            raise DynamicsError(f"parameter '{bad}' must be finite")
        if route not in _ROUTES:
            raise DynamicsError(f"route must be one of {sorted(_ROUTES)}, got {route!r}")
        if not (math.isfinite(gravity) and gravity >= 0.0):
            raise DynamicsError(f"gravity must be finite and >= 0 [m/s^2], got {gravity!r}")
        self.geometry = geometry
        self.route: Route = route
        self.base = base
        self._phi = _ro(p)
        self._g = float(gravity)
        self._geo = _geo(geometry, self._g)
        self._route = _ROUTES[route]
        self._kin = np.zeros((dynamics_kernels.NK, 6))
        dynamics_kernels.init_kin(self._kin)
        self._vel = np.zeros((dynamics_kernels.NV, 3))
        self._acc = np.zeros((4, 3))
        self._kbuf = np.zeros((3, dynamics_kernels.NPAR + 30))
        self._mm = np.zeros((3, 4))
        self._q = np.full(3, terms.COLD_Q)

    @classmethod
    def from_params(cls, params: RobotParams, *, route: Route = "direct") -> DynamicModel:
        """The nominal model of a robot file (payload merged into the platform)."""
        return cls(params.geometry, standard_parameters(params), gravity=params.gravity, route=route)

    @classmethod
    def from_base(cls, params_or_geometry: RobotParams | Geometry, base: BaseParameters,
                  phi_base: npt.ArrayLike, *, gravity: float | None = None) -> DynamicModel:
        """An identified model: base parameters φ_b, M, C, G from the regressor (eqs. 13–18)."""
        geometry, grav = _split(params_or_geometry, gravity)
        if base.geometry != geometry:
            raise DynamicsError("base parameters were computed for another geometry "
                                f"({base.geometry}) than the model's ({geometry})")
        return cls(geometry, base.to_standard(phi_base), gravity=grav, route="regressor", base=base)

    def __repr__(self) -> str:
        return f"DynamicModel(route={self.route!r}, gravity={self._g:g})"

    @property
    def parameters(self) -> Array:
        """Φ (standard order; for an identified model zeros at the dependent entries)."""
        return self._phi

    @property
    def gravity_acceleration(self) -> float:
        """g [m/s²]."""
        return self._g

    def _guess(self, pose: FKSolution | None) -> None:
        if pose is not None:
            self._q[:] = pose.rod_angles

    # -- terms of eq. 11 ------------------------------------------------------------------
    def terms(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, *,
              pose: FKSolution | None = None) -> DynamicTerms:
        """M, C, G, friction and C·ṡ in one compiled call (for controllers)."""
        sv, sdv = _vec3(sliders, "sliders", "m"), _vec3(velocity, "velocity", "m/s")
        self._guess(pose)
        out = np.empty((3, terms.NT))
        st = terms.terms(sv, self._q, sdv, self._geo, self._phi, self._route, self._kin, self._vel,
                         self._acc, self._kbuf, out)
        if st:
            _raise(st, sv, "velocity")
        out.setflags(write=False)
        return DynamicTerms(out[:, terms.T_M:terms.T_M + 3], out[:, terms.T_C:terms.T_C + 3], out[:, terms.T_G],
                            out[:, terms.T_F], out[:, terms.T_CV])

    def mass_matrix(self, sliders: npt.ArrayLike, *, pose: FKSolution | None = None) -> Array:
        """M(s) [kg] (eqs. 14–17), symmetric positive definite."""
        sv = _vec3(sliders, "sliders", "m")
        self._guess(pose)
        out = np.empty((3, 3))
        st = terms.mass(sv, self._q, self._geo, self._phi, self._route, self._kin, self._vel,
                        self._acc, self._kbuf, out)
        if st:
            _raise(st, sv)
        return _ro(out)

    def coriolis_matrix(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, *,
                        pose: FKSolution | None = None) -> Array:
        """C(s, ṡ) [kg/s], Christoffel form: C·ṡ = velocity-product forces, Ṁ − 2C skew."""
        return self.terms(sliders, velocity, pose=pose).C

    def coriolis(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, *,
                 pose: FKSolution | None = None) -> Array:
        """Velocity-product forces C(s, ṡ)·ṡ [N] (eq. 18)."""
        sv, sdv = _vec3(sliders, "sliders", "m"), _vec3(velocity, "velocity", "m/s")
        return self._inverse(sv, sdv, np.zeros(3), pose, False, 0.0)

    def gravity(self, sliders: npt.ArrayLike, *, pose: FKSolution | None = None) -> Array:
        """G(s) [N] (eq. 13): slider forces that hold the robot at rest."""
        sv = _vec3(sliders, "sliders", "m")
        return self._inverse(sv, np.zeros(3), np.zeros(3), pose, False, self._g)

    def friction(self, velocity: npt.ArrayLike) -> Array:
        """Viscous + Coulomb friction fv·ṡ + fc·sign(ṡ) at each slider [N]."""
        sdv = _vec3(velocity, "velocity", "m/s")
        out = np.empty(3)
        terms.friction_force(self._phi, sdv, out)
        return _ro(out)

    # -- inverse and forward dynamics -----------------------------------------------------
    def _inverse(self, s: Array, sd: Array, sdd: Array, pose: FKSolution | None, friction: bool,
                 grav: float) -> Array:
        self._guess(pose)
        out = np.empty(3)
        geo = self._geo
        if grav != self._g:
            geo = geo.copy()
            geo[3] = grav
        st = terms.inverse(s, self._q, sd, sdd, geo, self._phi, self._route, friction, self._kin,
                           self._vel, self._acc, self._kbuf, out)
        if st:
            _raise(st, s, "velocity and acceleration")
        return _ro(out)

    def inverse_dynamics(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, acceleration: npt.ArrayLike,
                         *, pose: FKSolution | None = None, friction: bool = True) -> Array:
        """F = M(s)·s̈ + C(s, ṡ)·ṡ + G(s) (+ friction) [N] (eq. 11).

        Args:
            sliders, velocity, acceleration: slider heights s [m], velocity ṡ [m/s] and
                acceleration s̈ [m/s²].
            pose: FK solution at s (skips the Newton iteration).
            friction: include fv·ṡ + fc·sign(ṡ).
        """
        sv, sdv, sddv = (_vec3(sliders, "sliders", "m"), _vec3(velocity, "velocity", "m/s"),
                         _vec3(acceleration, "acceleration", "m/s^2"))
        return self._inverse(sv, sdv, sddv, pose, friction, self._g)

    def forward_dynamics(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, forces: npt.ArrayLike, *,
                         pose: FKSolution | None = None, friction: bool = True) -> Array:
        """s̈ = M⁻¹·(F − C·ṡ − G − friction) [m/s²] for slider forces F [N].

        Friction uses sign(ṡ) (0 at rest); sticking is the simulator's business.
        """
        sv, sdv, fv = (_vec3(sliders, "sliders", "m"), _vec3(velocity, "velocity", "m/s"),
                       _vec3(forces, "forces", "N"))
        self._guess(pose)
        out = np.empty(3)
        st = terms.forward(sv, self._q, sdv, fv, self._geo, self._phi, self._route, friction,
                           self._kin, self._vel, self._acc, self._kbuf, self._mm, out)
        if st:
            _raise(st, sv, "velocity and forces")
        return _ro(out)

    def energy(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, *,
               pose: FKSolution | None = None) -> Energy:
        """Kinetic (½ṡᵀMṡ, reflected rotor inertia included) and potential energy [J].

        For an identified model the potential is defined up to a constant.
        """
        sv, sdv = _vec3(sliders, "sliders", "m"), _vec3(velocity, "velocity", "m/s")
        self._guess(pose)
        out = np.empty(2)
        st = terms.energy(sv, self._q, sdv, self._geo, self._phi, self._kin, self._vel, self._acc,
                          self._mm, out)
        if st:
            _raise(st, sv, "velocity")
        return Energy(float(out[0]), float(out[1]))
