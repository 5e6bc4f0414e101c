"""Gains of the experiments, chosen per control period from one closed-loop bandwidth.

Every law is tuned to the same target so that the comparison is between laws, not between
tunings: a closed-loop natural frequency ω and damping ζ per joint, with the joint's
effective mass m (the diagonal of the model's M at home, about 15 kg, mostly the reflected
rotor inertia):

* passivity laws (Tables 2–3, forces): K_p = m·ω², K_d = 2ζ·m·ω; PID K_i = m·ω³/8;
  Slotine–Li K_d = m·ω, Λ = ω (stiffness K_d·Λ = m·ω²); Sadegh–Horowitz K_d = m·ω,
  Λ = ω/2, K_p = m·ω²/2 (stiffness K_p + K_d·Λ = m·ω²);
* inverse dynamics (Table 4, accelerations): K_p = ω², K_d = 2ζ·ω, K_i = ω³/8.

ω is limited by the period: with a zero-order hold and a one-period-late velocity the loop
keeps a good phase margin up to about ω·T ≈ 0.3, so ω = 30 rad/s at the paper's 10 ms and
ω = 120 rad/s at 1 ms (ω·T = 0.12, where encoder quantisation in the differenced velocity,
not the hold, limits K_d). Periods in between interpolate ω·T.

Friction: the model-based tracking laws add the model's friction at the *reference* rates
(``friction_compensation="reference"``, a feedforward of the planned motion, as they already
feed forward M·q̈_d): Coulomb compensation at measured rates would chatter about zero speed.
The point-to-point laws (PD+G, PID; inverse dynamics point-to-point) know only the set
point, whose rate is zero, so they get none: the paper's laws as printed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.control.controller import FrictionCompensation
from server.control.registry import BUILTIN_CONTROLLERS
from server.model.dynamics import DynamicModel
from server.model.robot import Robot

__all__ = ["Bandwidth", "GainChoice", "bandwidth", "choose_gains"]

_TRACKING = {cls.name for cls in BUILTIN_CONTROLLERS if cls.tracking}


@dataclass(frozen=True)
class Bandwidth:
    """Closed-loop target: natural frequency ``omega`` [rad/s], damping ``zeta``, mass ``mass`` [kg] per joint."""

    omega: float
    zeta: float
    mass: tuple[float, float, float]


@dataclass(frozen=True)
class GainChoice:
    """One law's gains for an experiment.

    Attributes:
        controller: registry name.
        gains: gains by name (3-vectors, per joint).
        friction_compensation: the controller's friction mode.
        note: how they were chosen, in words.
    """

    controller: str
    gains: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    friction_compensation: FrictionCompensation = "none"
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"controller": self.controller, "gains": {k: list(v) for k, v in self.gains.items()},
                "friction_compensation": self.friction_compensation, "note": self.note}


def bandwidth(robot: Robot, model: DynamicModel, period: float, *, zeta: float = 0.9) -> Bandwidth:
    """The closed-loop target for a control period [s] (see the module docstring).

    ω·T runs from 0.12 at 1 ms to 0.30 at 10 ms (log-linear in T, clamped outside).
    """
    x = min(max((math.log10(period) + 3.0), 0.0), 1.0)  # 0 at 1 ms, 1 at 10 ms
    omega = (0.12 + x * (0.30 - 0.12)) / period
    mass = np.diag(model.mass_matrix(np.array(robot.home.sliders)))
    return Bandwidth(float(omega), zeta, (float(mass[0]), float(mass[1]), float(mass[2])))


def _v(x: np.ndarray | float) -> tuple[float, float, float]:
    a = np.broadcast_to(np.asarray(x, dtype=float), (3,))
    return (float(a[0]), float(a[1]), float(a[2]))


def choose_gains(name: str, bw: Bandwidth) -> GainChoice:
    """Gains of a built-in law for a bandwidth (unknown laws: their defaults, no friction mode)."""
    w, z = bw.omega, bw.zeta
    m = np.array(bw.mass)
    g: dict[str, tuple[float, float, float]]
    if name in ("pd-g", "pd-g0", "paden-panja"):
        g = {"kp": _v(m * w**2), "kd": _v(2 * z * m * w)}
    elif name == "pid":
        g = {"kp": _v(m * w**2), "kd": _v(2 * z * m * w), "ki": _v(m * w**3 / 8), "i_limit": _v(300.0)}
    elif name == "slotine-li":
        g = {"kd": _v(m * w), "lambda": _v(w)}
    elif name == "sadegh-horowitz":
        g = {"kp": _v(m * w**2 / 2), "kd": _v(m * w), "lambda": _v(w / 2)}
    elif name in ("inverse-dynamics", "inverse-dynamics-tracking"):
        g = {"kp": _v(w**2), "kd": _v(2 * z * w)}
    elif name == "inverse-dynamics-integral":
        g = {"kp": _v(w**2), "kd": _v(2 * z * w), "ki": _v(w**3 / 8), "i_limit": _v(20.0)}
    else:
        return GainChoice(name, {}, "none", "the law's declared defaults")
    friction: FrictionCompensation = "reference" if name in _TRACKING else "none"
    note = f"omega = {w:.4g} rad/s, zeta = {z:g}, m = {m.mean():.4g} kg"
    if friction == "reference":
        note += "; model friction at the reference rates"
    return GainChoice(name, g, friction, note)
