"""The controller interface: what every control law, built in or external, implements.

A control law maps the measured joint state and the joint reference to slider forces,
``update(t, dt, state, reference) -> F`` [N], once per control period, with the *measured*
period ``dt``. The base class :class:`Controller` does what every law shares, so that a
law only writes :meth:`Controller.compute`:

* gains declared per class (:class:`~server.control.gains.GainSpec`), validated, and
  ramped when changed while running (bumpless, see :mod:`server.control.gains`);
* optional friction compensation (off by default, see :class:`Controller`);
* the output limit: forces clipped to what the drive can produce (DAC range and amplifier
  peak current, :func:`server.model.drive.force_limit`), with the saturation flags
  reported (:class:`LawOutput`, read by the supervisor's saturation-time limit) and fed
  back to integral terms (anti-windup);
* bumpless switching (:meth:`Controller.handover`).

Joint space q = (s1, s2, s3) [m]; e = q − q_d, ė = q̇ − q̇_d (the README's Conventions, "Controllers").
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from server.control.gains import GainCheck, GainSet, GainSpec
from server.errors import ControllerError
from server.model.drive import force_limit
from server.model.kinematics import FKSolution
from server.model.params import Drive, RobotParams

__all__ = [
    "Controller",
    "DynamicTermsLike",
    "FrictionCompensation",
    "JointReference",
    "JointState",
    "LawOutput",
    "ModelTerms",
]

Array = npt.NDArray[np.float64]
FrictionCompensation = Literal["none", "measured", "reference"]
_FRICTION_MODES: tuple[str, ...] = ("none", "measured", "reference")


class DynamicTermsLike(Protocol):
    """M, C, G and friction at one state (paper eq. 11: M·s̈ + C·ṡ + G + friction = F)."""

    @property
    def M(self) -> Array: ...  # (3, 3) mass matrix [kg]
    @property
    def C(self) -> Array: ...  # (3, 3) Coriolis matrix, C·ṡ the velocity-product forces [N·s/m]
    @property
    def G(self) -> Array: ...  # (3,) gravity forces [N]
    @property
    def friction(self) -> Array: ...  # (3,) friction forces at ṡ [N]


class ModelTerms(Protocol):
    """What control laws need of a dynamic model (nominal, identified, or a test fake).

    ``pose`` is the forward-kinematics solution the loop already computed for ``s`` (a
    model may use it to skip its own FK); ``None`` lets the model solve it.
    """

    def terms(self, sliders: Array, velocity: Array, *, pose: FKSolution | None = None) -> DynamicTermsLike: ...
    def gravity(self, sliders: Array, *, pose: FKSolution | None = None) -> Array: ...
    def friction(self, velocity: Array) -> Array: ...


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint state: slider heights q [m], velocity q̇ [m/s], and the FK pose of q if known."""

    position: Array
    velocity: Array
    pose: FKSolution | None = None


@dataclass(frozen=True, slots=True)
class JointReference:
    """Desired joint motion: q_d [m], q̇_d [m/s], q̈_d [m/s²] (zeros for a set point)."""

    position: Array
    velocity: Array
    acceleration: Array

    @classmethod
    def hold(cls, position: npt.ArrayLike) -> JointReference:
        """A set point: q_d = ``position`` [m], q̇_d = q̈_d = 0."""
        q = np.array(position, dtype=np.float64).reshape(3)
        zero = np.zeros(3)
        for a in (q, zero):
            a.setflags(write=False)
        return cls(q, zero, zero)


class LawOutput(NamedTuple):
    """What a law puts out in one period: forces and their saturation (no volts).

    Volts are made from ``forces`` once, by :meth:`server.control.cycle.ControlCycle.command`.

    Attributes:
        forces: slider forces the drive is asked for, after the output limit [N].
        saturated: joints whose demanded force was outside the drive's range (the flags the
            supervisor's ``saturation_time`` limit counts).
        demanded: the law's force before the limit [N].
    """

    forces: Array
    saturated: npt.NDArray[np.bool_]
    demanded: Array


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


_NONE_SATURATED = _ro(np.zeros(3, dtype=np.bool_))


class Controller(abc.ABC):
    """Base of every control law (built-in or external).

    A subclass sets the class attributes and implements :meth:`compute`, reading its gains
    from ``self.k`` (name -> 3-vector in effect this period) and the model from
    ``self.model``; it may override :meth:`_absorb` (bumpless switch into an integrator) and
    :meth:`_reset_state`.

    Class attributes:
        name: registry key (lower case, hyphens), e.g. ``"pd-g"``.
        title: display name, e.g. ``"PD+G"``.
        family: e.g. ``"passivity, point-to-point"``.
        equation: where the law comes from, e.g. ``"eq. 19, Table 2"``.
        gain_specs: the declared gains.
        needs_model: the law uses the dynamic model (then ``model`` may not be ``None``).
        tracking: the law uses q̇_d and q̈_d (a trajectory law), not only q_d.

    Args:
        model: dynamic model implementing :class:`ModelTerms` (identified or nominal).
        drive: the drive parameters (or the whole :class:`RobotParams`), for the force limit.
        gains: initial gains by name (scalars or 3-vectors); missing ones take defaults.
        friction_compensation: add the model's friction forces to the output, evaluated at
            the measured velocity (``"measured"``) or the reference velocity (``"reference"``).
            Off (``"none"``) by default: the paper's laws (eqs. 19, 20, 24) are rigid-body
            laws, Coulomb compensation at the measured velocity chatters around zero speed with an
            encoder-differenced velocity, and integral action already handles the static
            part. ``"reference"`` is the usual choice for tracking laws.
        gain_ramp: default duration of the linear ramp of a live gain change [s].
        transfer_time: duration over which the output offset left by a controller switch
            fades linearly to zero [s] (see :meth:`handover`).
        gain_check: refuses gain sets on top of the declared bounds, at construction and in
            every :meth:`set_gains` (:func:`~server.control.registry.create_controller`
            installs the closed-loop stability bound, :mod:`server.control.stability`).
    """

    name: ClassVar[str] = ""
    title: ClassVar[str] = ""
    family: ClassVar[str] = "external"
    equation: ClassVar[str] = ""
    gain_specs: ClassVar[tuple[GainSpec, ...]] = ()
    needs_model: ClassVar[bool] = True
    tracking: ClassVar[bool] = False

    def __init__(self, model: ModelTerms | None, drive: Drive | RobotParams,
                 gains: Mapping[str, Any] | None = None, *,
                 friction_compensation: FrictionCompensation = "none",
                 gain_ramp: float = 0.1, transfer_time: float = 0.2,
                 gain_check: GainCheck | None = None) -> None:
        label = self.title or self.name or type(self).__name__
        if isinstance(drive, RobotParams):
            drive = drive.drive
        if not isinstance(drive, Drive):
            raise ControllerError(f"{label}: drive must be a Drive or RobotParams, got {type(drive).__name__}")
        if model is None and (self.needs_model or friction_compensation != "none"):
            raise ControllerError(f"{label} needs a dynamic model (got None)")
        if friction_compensation not in _FRICTION_MODES:
            raise ControllerError(f"{label}: friction_compensation must be one of "
                                  f"{', '.join(_FRICTION_MODES)}, got {friction_compensation!r}")
        if not (math.isfinite(transfer_time) and transfer_time > 0.0):
            raise ControllerError(f"{label}: transfer_time [s] must be finite and > 0, got {transfer_time!r}")
        self.model = model
        self.drive = drive
        self.friction_compensation: FrictionCompensation = friction_compensation
        self.transfer_time = float(transfer_time)
        self._gains = GainSet(self.gain_specs, gains, owner=label, ramp_time=gain_ramp, check=gain_check)
        self.k: dict[str, Array] = self._gains.current
        """Gains in effect this period by name (3-vectors, ramped in place; laws read, never write)."""
        self._flo, self._fhi = force_limit(drive)
        self._saturation = np.zeros(3)
        self.saturated_last: Array | None = None
        """+1/−1/0 per joint if some joint saturated last period, else ``None`` (the cheap
        test integral terms use for conditional integration)."""
        self._offset = np.zeros(3)
        self._offset_left = 0.0
        self._raw: Array | None = None
        self._forces: Array | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(gains={ {k: v.tolist() for k, v in self.gains.items()} })"

    # -- the law ---------------------------------------------------------------------------
    @abc.abstractmethod
    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        """The law's slider forces before the output limit [N].

        Called once per period by :meth:`update`, and once with ``dt = 0`` by
        :meth:`handover`: with ``dt = 0`` a law must not advance any internal state.

        Args:
            t: time [s]. dt: measured period [s].
            state: measured q [m], q̇ [m/s] (and the FK pose).
            reference: q_d [m], q̇_d [m/s], q̈_d [m/s²].
        """

    def update(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        """Slider forces for this period [N], limited to the drive's range (real-time safe).

        Args:
            t: time [s].
            dt: measured period since the last call [s].
            state: measured joint state.
            reference: joint reference.
        """
        self._gains.advance(dt)
        raw = self.compute(t, dt, state, reference)
        if self.friction_compensation != "none":
            velocity = state.velocity if self.friction_compensation == "measured" else reference.velocity
            raw = raw + self.model.friction(velocity)  # type: ignore[union-attr]
        if self._offset_left > 0.0:
            raw = raw + self._offset * (self._offset_left / self.transfer_time)
            self._offset_left = max(0.0, self._offset_left - dt)
        # Plain floats: on 3 elements this is ~3x cheaper than np.clip plus masks.
        lo, hi = self._flo, self._fhi
        a, b, c = raw.tolist()
        if lo <= a <= hi and lo <= b <= hi and lo <= c <= hi:
            forces = raw.copy()
            if self.saturated_last is not None:
                self._saturation[:] = 0.0
                self.saturated_last = None
        else:  # NaN lands here too, and passes through unclipped for the safety layer to catch
            self._saturation[:] = ((a > hi) - (a < lo), (b > hi) - (b < lo), (c > hi) - (c < lo))
            self.saturated_last = self._saturation
            forces = np.array((min(max(a, lo), hi), min(max(b, lo), hi), min(max(c, lo), hi)))
        forces.setflags(write=False)
        self._raw, self._forces = raw, forces
        return forces

    def step(self, t: float, dt: float, state: JointState, reference: JointReference) -> LawOutput:
        """:meth:`update`, returning the forces with their saturation flags."""
        forces = self.update(t, dt, state, reference)
        saturated = _NONE_SATURATED if self.saturated_last is None else _ro(self._saturation != 0.0)
        return LawOutput(forces, saturated, _ro(np.array(self._raw)))

    @property
    def last_output(self) -> LawOutput | None:
        """The output of the last :meth:`update` (``None`` before the first)."""
        if self._forces is None:
            return None
        saturated = _NONE_SATURATED if self.saturated_last is None else _ro(self._saturation != 0.0)
        return LawOutput(self._forces, saturated, _ro(np.array(self._raw)))

    @property
    def saturation(self) -> Array:
        """+1 / −1 per joint where the last output saturated high / low, else 0 (read-only)."""
        return _ro(self._saturation.copy())

    # -- gains -----------------------------------------------------------------------------
    @property
    def gains(self) -> Mapping[str, Array]:
        """The gains asked for (targets of any ramp in progress), by name."""
        return self._gains.target

    @property
    def gains_now(self) -> dict[str, Array]:
        """The gains in effect this period (differ from :attr:`gains` during a ramp)."""
        return {k: _ro(v.copy()) for k, v in self.k.items()}

    def check_gains(self, gains: Mapping[str, Any]) -> None:
        """Raise :class:`~server.errors.InvalidGain` if :meth:`set_gains` would refuse ``gains``."""
        self._gains.check_values(gains)

    def set_gains(self, gains: Mapping[str, Any], *, ramp: float | None = None, explain: bool = True) -> None:
        """Change gains while running, bumplessly (validated; on error nothing changes).

        Args:
            gains: new values by name (scalars or 3-vectors).
            ramp: ramp duration [s]; ``None``: the controller's ``gain_ramp``; 0: at once.
            explain: a refusal names the largest safe value (a search of ~1 ms); False for the
                loop's thread once :meth:`check_gains` judged the change off it.
        """
        self._gains.set(gains, ramp=ramp, explain=explain)

    # -- switching -------------------------------------------------------------------------
    def handover(self, forces: npt.ArrayLike, state: JointState, reference: JointReference,
                 t: float = 0.0) -> Array:
        """Take over bumplessly from a controller whose last applied forces were ``forces``.

        Call between periods, before this controller's first :meth:`update`. The mismatch
        δ = forces − (this law's output now) goes into the integral term where the law has
        one (:meth:`_absorb`); what is left is added to the output and faded out linearly
        over ``transfer_time``. The first output then equals ``forces`` (at the same state),
        and later outputs differ from the law's own by at most |δ|·dt/transfer_time more
        per period.

        Returns:
            The residual δ that is faded out [N].
        """
        raw = self.compute(t, 0.0, state, reference)
        if self.friction_compensation != "none":
            velocity = state.velocity if self.friction_compensation == "measured" else reference.velocity
            raw = raw + self.model.friction(velocity)  # type: ignore[union-attr]
        delta = np.asarray(forces, dtype=np.float64) - raw
        rest = self._absorb(delta, state, reference)
        self._offset[:] = rest
        self._offset_left = self.transfer_time if np.any(rest != 0.0) else 0.0
        return _ro(np.array(rest))

    def _absorb(self, delta: Array, state: JointState, reference: JointReference) -> Array:
        """Put as much of an output mismatch δ [N] into internal state; return the rest."""
        return delta

    def reset(self) -> None:
        """Forget internal state (integrators, switch offset, saturation); keep the gains."""
        self._saturation[:] = 0.0
        self.saturated_last = None
        self._offset[:] = 0.0
        self._offset_left = 0.0
        self._raw = self._forces = None
        self._reset_state()

    def _reset_state(self) -> None:  # noqa: B027 - an optional hook: stateless laws keep the no-op
        """Subclasses with internal state clear it here."""

    # -- description -----------------------------------------------------------------------
    @classmethod
    def describe(cls) -> dict[str, Any]:
        """Plain description for the CLI and the console (name, family, gains...)."""
        return {"name": cls.name, "title": cls.title or cls.name, "family": cls.family,
                "equation": cls.equation, "tracking": cls.tracking, "needs_model": cls.needs_model,
                "summary": (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else "",
                "gains": [s.as_dict() for s in cls.gain_specs]}
