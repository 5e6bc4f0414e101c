"""A small exact rigid-body model and plant for the control-law tests (not the robot's model).

M constant and symmetric positive definite (coupled), C(s, ṡ) = skew(c·s)·... a gyroscopic
matrix (skew-symmetric, so Ṁ − 2C is skew and the passivity property holds), G(s) affine
in s, viscous friction. The test plant integrates M·s̈ + C·ṡ + G + friction = F with
zero-order-hold forces and a semi-implicit Euler step, several sub-steps per period.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MASS = np.array([[15.0, 1.0, 0.5], [1.0, 14.0, 0.8], [0.5, 0.8, 16.0]])
GRAVITY0 = np.array([35.0, 38.0, 33.0])
GRAVITY_SLOPE = np.array([[200.0, 30.0, 0.0], [30.0, 150.0, 20.0], [0.0, 20.0, 180.0]])
S0 = np.array([0.16, 0.16, 0.16])
GYRO = 40.0
VISCOUS = 40.0


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@dataclass(frozen=True)
class Terms:
    M: np.ndarray
    C: np.ndarray
    G: np.ndarray
    friction: np.ndarray


class FakeModel:
    """Known M, C, G, friction; ``scale`` multiplies M and G (a model-mismatch knob)."""

    def __init__(self, *, mass_scale: float = 1.0, gravity_scale: float = 1.0, viscous: float = VISCOUS) -> None:
        self.M = MASS * mass_scale
        self.gravity_scale = gravity_scale
        self.viscous = viscous

    def mass_matrix(self, s, *, pose=None):
        return self.M

    def coriolis_matrix(self, s, sd, *, pose=None):
        return skew(GYRO * (np.asarray(s) - S0 + 0.1))

    def gravity(self, s, *, pose=None):
        return self.gravity_scale * (GRAVITY0 + GRAVITY_SLOPE @ (np.asarray(s) - S0))

    def friction(self, sd):
        return self.viscous * np.asarray(sd)

    def terms(self, s, sd, *, pose=None) -> Terms:
        return Terms(self.M, self.coriolis_matrix(s, sd), self.gravity(s), self.friction(sd))

    def forward_dynamics(self, s, sd, F, *, pose=None, friction=True):
        rhs = np.asarray(F) - self.coriolis_matrix(s, sd) @ sd - self.gravity(s)
        if friction:
            rhs = rhs - self.friction(sd)
        return np.linalg.solve(self.M, rhs)


def simulate(controller, reference_at, *, s0, duration: float, period: float = 0.001,
             substeps: int = 4, plant: FakeModel | None = None, on_tick=None):
    """Closed loop of ``controller`` on the plant; returns (t, s, sd, forces, refs) arrays.

    ``reference_at(t)`` gives the JointReference; ``on_tick(k, t)`` may change gains or
    switch controllers (return a controller to switch to, or None).
    """
    from server.control import JointState

    plant = plant or FakeModel()
    s, sd = np.array(s0, dtype=float), np.zeros(3)
    n = round(duration / period)
    ts, ss, sds, fs, qs = np.empty(n), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    h = period / substeps
    for k in range(n):
        t = k * period
        ref = reference_at(t)
        if on_tick is not None:
            new = on_tick(k, t, controller, JointState(s.copy(), sd.copy()), ref)
            if new is not None:
                controller = new
        F = controller.update(t, period, JointState(s.copy(), sd.copy()), ref)
        ts[k], ss[k], sds[k], fs[k], qs[k] = t, s, sd, F, ref.position
        for _ in range(substeps):
            sd = sd + h * plant.forward_dynamics(s, sd, F)
            s = s + h * sd
    return ts, ss, sds, fs, qs
