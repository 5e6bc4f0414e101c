"""One control period's computation, shared by the real-time loop and offline experiments.

measured sliders -> forward kinematics (warm-started, paper eqs. 1–4) -> velocity estimate
-> control law -> forces and volts. Timing, safety, I/O and commands belong to the caller
(the real-time loop or an experiment runner); this class only computes, so both run the
exact same control path.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.control.controller import ControlOutput, Controller, JointReference, JointState
from server.control.velocity import VelocityEstimator
from server.model.kinematics import FKSolution
from server.model.robot import Robot

__all__ = ["ControlCycle", "CycleResult"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CycleResult:
    """What one period computed.

    Attributes:
        state: measured sliders, estimated rates and the FK pose.
        output: forces [N], volts [V] and saturation of the command.
        fk_iterations: Newton updates FK needed this period.
        estimate_ns, control_ns: compute time of state estimation and of the law [ns].
    """

    state: JointState
    output: ControlOutput
    fk_iterations: int
    estimate_ns: int
    control_ns: int


class ControlCycle:
    """State estimation plus a control law for one robot.

    Args:
        robot: the robot (its kinematics give the pose of the measured sliders).
        controller: the law in charge (see :mod:`server.control.controller`).
        velocity_cutoff: corner of the velocity low-pass [Hz] (:class:`VelocityEstimator`).
        fk_tol: FK stop tolerance ε (eq. 4) [m].
    """

    def __init__(self, robot: Robot, controller: Controller, *, velocity_cutoff: float | None = 50.0,
                 fk_tol: float = 1e-11) -> None:
        self.robot = robot
        self.controller = controller
        self.velocity = VelocityEstimator(velocity_cutoff)
        self.fk_tol = fk_tol
        self._fk: FKSolution | None = None
        self._last: CycleResult | None = None

    @property
    def last(self) -> CycleResult | None:
        """The previous period's result (``None`` before the first)."""
        return self._last

    def reset(self, sliders: npt.ArrayLike) -> None:
        """Start at rest at known slider heights [m] (after homing)."""
        self._fk = self.robot.forward_kinematics(sliders, self._fk, tol=self.fk_tol)
        self.velocity.reset(np.asarray(sliders, dtype=np.float64))
        self.controller.reset()
        self._last = None

    def estimate(self, dt: float, sliders: Array) -> tuple[JointState, int]:
        """Pose and rates of the measured sliders [m] (raises a KinematicsError if FK fails)."""
        self._fk = self.robot.forward_kinematics(sliders, self._fk, tol=self.fk_tol)
        rates = self.velocity.update(self._fk.sliders, dt)
        return JointState(self._fk.sliders, rates.copy(), self._fk), self._fk.iterations

    def step(self, t: float, dt: float, sliders: Array, reference: JointReference) -> CycleResult:
        """One period: estimate the state at time t [s], dt [s] after the last, and command."""
        t0 = time.perf_counter_ns()
        state, iterations = self.estimate(dt, sliders)
        t1 = time.perf_counter_ns()
        output = self.controller.step(t, dt, state, reference)
        t2 = time.perf_counter_ns()
        self._last = CycleResult(state, output, iterations, t1 - t0, t2 - t1)
        return self._last

    def switch(self, controller: Controller, reference: JointReference, t: float = 0.0) -> None:
        """Hand control to another law between periods, bumplessly (its first output equals the
        last applied forces at the same state; see :meth:`Controller.handover`)."""
        controller.reset()
        if self._last is not None:
            controller.handover(self._last.output.forces, self._last.state, reference, t)
        self.controller = controller
