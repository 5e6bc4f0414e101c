"""Inverse-dynamics (computed-torque) control laws (paper §4.2, eq. 24, Table 4).

τ = M(q)·v + C(q, q̇)·q̇ + G(q), which turns the robot into three double integrators
q̈ = v when the model is exact (eqs. 21-23), with
    point-to-point          v = −K_d·q̇ − K_p·e
    tracking                v = q̈_d − K_d·ė − K_p·e
    tracking with integral  v = q̈_d − K_d·ė − K_p·e − K_i·∫e dt
(the paper prints q̇ in the tracking rows of Table 4; the tracking laws need ė, see
the README's Conventions). Gains here act on accelerations: K_p [1/s²], K_d [1/s], K_i [1/s³]; the
defaults place both closed-loop poles near −30 rad/s (K_p = ω², K_d = 2ω).
"""

from __future__ import annotations

import numpy as np

from server.control.controller import Array, Controller, JointReference, JointState
from server.control.gains import GainSpec
from server.control.integrator import Integrator

__all__ = ["InverseDynamics", "InverseDynamicsIntegral", "InverseDynamicsTracking"]

KP = GainSpec("kp", "1/s^2", 900.0, upper=1e7, symbol="K_p", description="position gain (acceleration per metre)")
KD = GainSpec("kd", "1/s", 60.0, upper=1e4, symbol="K_d", description="velocity gain (acceleration per m/s)")
KI = GainSpec("ki", "1/s^3", 6000.0, upper=1e9, positive=False, symbol="K_i",
              description="integral gain (acceleration per m*s)")
I_LIMIT = GainSpec("i_limit", "m/s^2", 50.0, upper=1e4, symbol="|K_i int e|max",
                   description="anti-windup clamp of the integral term")

_FAMILY = "inverse dynamics"


class InverseDynamics(Controller):
    """Inverse dynamics, point-to-point: τ = M·(−K_d·q̇ − K_p·e) + C·q̇ + G (eq. 24, Table 4)."""

    name = "inverse-dynamics"
    title = "Inverse dynamics"
    family = _FAMILY + ", point-to-point"
    equation = "eq. 24, Table 4"
    gain_specs = (KP, KD)

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        k = self.k
        q, qdot = state.position, state.velocity
        m = self.model.terms(q, qdot, pose=state.pose)  # type: ignore[union-attr]
        v = -k["kd"] * qdot - k["kp"] * (q - reference.position)
        return m.M @ v + m.C @ qdot + m.G


class InverseDynamicsTracking(Controller):
    """Inverse dynamics, tracking: τ = M·(q̈_d − K_d·ė − K_p·e) + C·q̇ + G (eq. 24, Table 4)."""

    name = "inverse-dynamics-tracking"
    title = "Inverse dynamics (tracking)"
    family = _FAMILY + ", tracking"
    equation = "eq. 24, Table 4"
    gain_specs = (KP, KD)
    tracking = True

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        k = self.k
        q, qdot = state.position, state.velocity
        m = self.model.terms(q, qdot, pose=state.pose)  # type: ignore[union-attr]
        v = reference.acceleration - k["kd"] * (qdot - reference.velocity) - k["kp"] * (q - reference.position)
        return m.M @ v + m.C @ qdot + m.G


class InverseDynamicsIntegral(Controller):
    """Inverse dynamics with integral action: v = q̈_d − K_d·ė − K_p·e − K_i·∫e (eq. 24, Table 4).

    The integral term is in acceleration units, clamped to ``i_limit``; conditional
    integration uses the sign of each joint's force saturation (M is positive definite and
    diagonally dominant on this robot, so a joint's term pushes mainly its own force).
    """

    name = "inverse-dynamics-integral"
    title = "Inverse dynamics (tracking, integral)"
    family = _FAMILY + ", tracking"
    equation = "eq. 24, Table 4"
    gain_specs = (KP, KD, KI, I_LIMIT)
    tracking = True

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.integrator = Integrator()

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference) -> Array:
        k = self.k
        q, qdot = state.position, state.velocity
        m = self.model.terms(q, qdot, pose=state.pose)  # type: ignore[union-attr]
        e = q - reference.position
        integral = self.integrator.step(k["ki"], e, dt, k["i_limit"], self.saturated_last)
        v = reference.acceleration - k["kd"] * (qdot - reference.velocity) - k["kp"] * e - integral
        return m.M @ v + m.C @ qdot + m.G

    def _absorb(self, delta: Array, state: JointState, reference: JointReference) -> Array:
        # τ = M·(v0 − I) + ...: the output rises by δ when I falls by M⁻¹·δ.
        mass = self.model.terms(state.position, state.velocity, pose=state.pose).M  # type: ignore[union-attr]
        leftover = self.integrator.set(self.integrator.value - np.linalg.solve(mass, delta),
                                       self.k["i_limit"])
        return -(mass @ leftover)

    def _reset_state(self) -> None:
        self.integrator.reset()
