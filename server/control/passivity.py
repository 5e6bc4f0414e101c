"""Passivity-based control laws (paper §4.1): three set-point laws and three tracking laws.

Point-to-point (eq. 19, Table 2), τ = −K_p·e − K_d·v − u with v = q̇:
    PD+G   u = −G(q)         (Takegaki–Arimoto)
    PD+G0  u = −G(q_d)       (gravity at the set point only)
    PID    u = K_i·∫e dt     (no model; the integral replaces the gravity term)

Tracking (eq. 20, Table 3), τ = M(q)·a + C(q, q̇)·v1 + G(q) − K_p·e − K_d·v2:
    Paden–Panja      a = q̈_d, v1 = q̇_d, v2 = ė
    Slotine–Li       a = q̈_r, v1 = q̇_r, v2 = ė + Λe, no K_p·e term
    Sadegh–Horowitz  a = q̈_r, v1 = q̇_r, v2 = ė + Λe
with the reference velocity q̇_r = q̇_d − Λe, q̈_r = q̈_d − Λė.

e = q − q_d, ė = q̇ − q̇_d, per joint (slider heights [m]). The default gains suit the
default robot (about 15 kg at each slider, mostly the reflected rotor inertia): a
closed-loop natural frequency near 30 rad/s, well damped at both 1 ms and 10 ms periods.
"""

from __future__ import annotations

import numpy as np

from server.control.controller import Array, Controller, JointReference, JointState
from server.control.gains import GainSpec
from server.control.integrator import Integrator

__all__ = ["PDG", "PDG0", "PID", "PadenPanja", "SadeghHorowitz", "SlotineLi"]

KP = GainSpec("kp", "N/m", 1.5e4, upper=1e8, symbol="K_p", description="position gain on e = q - q_d")
KD = GainSpec("kd", "N*s/m", 1.0e3, upper=1e6, symbol="K_d", description="velocity gain")
KI = GainSpec("ki", "N/(m*s)", 1.0e5, upper=1e10, positive=False, symbol="K_i",
              description="integral gain on the integral of e")
I_LIMIT = GainSpec("i_limit", "N", 1.0e3, upper=1e6, symbol="|K_i int e|max",
                   description="anti-windup clamp of the integral term")
LAMBDA = GainSpec("lambda", "1/s", 15.0, upper=1e4, symbol="Lambda",
                  description="sliding-surface gain: q_r' = q_d' - Lambda e")

_P2P = "passivity, point-to-point"
_TRACK = "passivity, tracking"


class PDG(Controller):
    """PD with gravity compensation: τ = −K_p·e − K_d·q̇ + G(q) (eq. 19, Table 2)."""

    name = "pd-g"
    title = "PD+G"
    family = _P2P
    equation = "eq. 19, Table 2"
    gain_specs = (KP, KD)

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        k = self.k
        gravity = self.model.gravity(state.position, pose=state.pose)  # type: ignore[union-attr]
        return gravity - k["kp"] * (state.position - reference.position) - k["kd"] * state.velocity


class PDG0(Controller):
    """PD with gravity at the set point: τ = −K_p·e − K_d·q̇ + G(q_d) (eq. 19, Table 2).

    G(q_d) is cached while q_d stays the same (a set point), so a regulation step costs
    no model call; a moving q_d recomputes it every period.
    """

    name = "pd-g0"
    title = "PD+G0"
    family = _P2P
    equation = "eq. 19, Table 2"
    gain_specs = (KP, KD)

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._g0_key: tuple[float, float, float] | None = None
        self._g0 = np.zeros(3)

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        desired = reference.position  # q_d
        key = (float(desired[0]), float(desired[1]), float(desired[2]))
        if key != self._g0_key:
            self._g0 = np.array(self.model.gravity(np.array(desired, dtype=np.float64)))  # type: ignore[union-attr]
            self._g0_key = key
        k = self.k
        return self._g0 - k["kp"] * (state.position - desired) - k["kd"] * state.velocity

    def _reset_state(self) -> None:
        self._g0_key = None


class PID(Controller):
    """PID: τ = −K_p·e − K_d·q̇ − K_i·∫e dt (eq. 19, Table 2); needs no model.

    The integral term is clamped to ``i_limit`` and does not integrate further into a
    saturated output (anti-windup, :mod:`server.control.integrator`).
    """

    name = "pid"
    title = "PID"
    family = _P2P
    equation = "eq. 19, Table 2"
    gain_specs = (KP, KD, KI, I_LIMIT)
    needs_model = False

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.integrator = Integrator()

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        k = self.k
        e = state.position - reference.position
        integral = self.integrator.step(k["ki"], e, dt, k["i_limit"], self.saturated_last)
        return -k["kp"] * e - k["kd"] * state.velocity - integral

    def _absorb(self, delta: Array, state: JointState, reference: JointReference) -> Array:
        # τ = ... − I: the output rises by δ when I falls by δ.
        return -self.integrator.set(self.integrator.value - delta, self.k["i_limit"])

    def _reset_state(self) -> None:
        self.integrator.reset()


class PadenPanja(Controller):
    """Paden–Panja: τ = M·q̈_d + C·q̇_d + G − K_p·e − K_d·ė (eq. 20, Table 3)."""

    name = "paden-panja"
    title = "Paden-Panja"
    family = _TRACK
    equation = "eq. 20, Table 3"
    gain_specs = (KP, KD)
    tracking = True

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        k = self.k
        q, qdot = state.position, state.velocity
        m = self.model.terms(q, qdot, pose=state.pose)  # type: ignore[union-attr]
        e = q - reference.position
        edot = qdot - reference.velocity
        return (m.M @ reference.acceleration + m.C @ reference.velocity + m.G
                - k["kp"] * e - k["kd"] * edot)


class SlotineLi(Controller):
    """Slotine–Li: τ = M·q̈_r + C·q̇_r + G − K_d·(ė + Λe) (eq. 20, Table 3).

    q̇_r = q̇_d − Λe and q̈_r = q̈_d − Λė; the position feedback enters through Λ only
    (K_d·Λ acts as the stiffness).
    """

    name = "slotine-li"
    title = "Slotine-Li"
    family = _TRACK
    equation = "eq. 20, Table 3"
    gain_specs = (KD, LAMBDA)
    tracking = True

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        k = self.k
        q, qdot = state.position, state.velocity
        m = self.model.terms(q, qdot, pose=state.pose)  # type: ignore[union-attr]
        lam = k["lambda"]
        e = q - reference.position
        edot = qdot - reference.velocity
        return (m.M @ (reference.acceleration - lam * edot) + m.C @ (reference.velocity - lam * e)
                + m.G - k["kd"] * (edot + lam * e))


class SadeghHorowitz(Controller):
    """Sadegh–Horowitz: τ = M·q̈_r + C·q̇_r + G − K_p·e − K_d·(ė + Λe) (eq. 20, Table 3)."""

    name = "sadegh-horowitz"
    title = "Sadegh-Horowitz"
    family = _TRACK
    equation = "eq. 20, Table 3"
    gain_specs = (KP, KD, LAMBDA)
    tracking = True

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        k = self.k
        q, qdot = state.position, state.velocity
        m = self.model.terms(q, qdot, pose=state.pose)  # type: ignore[union-attr]
        lam = k["lambda"]
        e = q - reference.position
        edot = qdot - reference.velocity
        return (m.M @ (reference.acceleration - lam * edot) + m.C @ (reference.velocity - lam * e)
                + m.G - k["kp"] * e - k["kd"] * (edot + lam * e))
