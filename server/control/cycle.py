"""One control period's computation, shared by the real-time loop and offline experiments.

measured sliders -> forward kinematics (warm-started, paper eqs. 1–4) -> velocity estimate
-> control law -> forces and saturation flags -> volts. Timing, safety, I/O and commands
belong to the caller (the real-time loop or an experiment runner); this class only
computes, so both run the exact same control path.

The drive chain has one home: a law returns forces limited to the drive's range with its
saturation flags (:class:`~server.control.controller.LawOutput`); :meth:`ControlCycle.command`
turns them into volts with :func:`server.model.drive.forces_to_volts`, the only place where
forces become volts (hard-stop homing, :mod:`server.control.homing`, goes through it too);
the supervisor's saturation-time limit reads the law's flags; the hardware's clip is a guard.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.control.controller import Controller, JointReference, JointState, LawOutput
from server.control.velocity import VelocityEstimator
from server.model.drive import DriveScale, forces_to_volts
from server.model.kinematics import FKSolution
from server.model.robot import Robot

__all__ = ["ControlCycle", "ControlOutput", "CycleResult"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One period's command: the law's output and the volts made from it.

    Attributes:
        forces: slider forces the drive is asked for, after the law's output limit [N].
        volts: DAC command for those forces [V] (before DAC quantisation),
            :func:`server.model.drive.forces_to_volts` of ``forces``.
        saturated: joints whose demanded force was outside the drive's range (the law's flags).
        demanded: the law's force before the limit [N].
    """

    forces: Array
    volts: Array
    saturated: npt.NDArray[np.bool_]
    demanded: Array


@dataclass(frozen=True, slots=True)
class CycleResult:
    """What one period computed.

    Attributes:
        state: measured sliders, estimated velocity and the FK pose.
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
        self.drive = DriveScale.of(robot.params.drive)
        """The robot's drive scale (forces -> volts)."""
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
        """Pose and velocity of the measured sliders [m] (raises a KinematicsError if FK fails)."""
        self._fk = self.robot.forward_kinematics(sliders, self._fk, tol=self.fk_tol)
        velocity = self.velocity.update(self._fk.sliders, dt)
        return JointState(self._fk.sliders, velocity.copy(), self._fk), self._fk.iterations

    def step(self, t: float, dt: float, sliders: Array, reference: JointReference) -> CycleResult:
        """One period: estimate the state at time t [s], dt [s] after the last, and command."""
        t0 = time.perf_counter_ns()
        state, iterations = self.estimate(dt, sliders)
        t1 = time.perf_counter_ns()
        output = self.command(self.controller.step(t, dt, state, reference))
        t2 = time.perf_counter_ns()
        self._last = CycleResult(state, output, iterations, t1 - t0, t2 - t1)
        return self._last

    def command(self, law: LawOutput) -> ControlOutput:
        """The volts for a law's output: V = F / (2π/lead·K_t·K_amp) (:func:`forces_to_volts`).

        The one conversion of the drive chain; the law's saturation flags pass unchanged.
        """
        forces, saturated, demanded = law
        volts, _ = forces_to_volts(self.drive, forces)
        volts.setflags(write=False)
        return ControlOutput(forces, volts, saturated, demanded)

    def switch(self, controller: Controller, reference: JointReference, t: float = 0.0) -> None:
        """Hand control to another law between periods, bumplessly (its first output equals the
        last applied forces at the same state; see :meth:`Controller.handover`)."""
        controller.reset()
        if self._last is not None:
            controller.handover(self._last.output.forces, self._last.state, reference, t)
        self.controller = controller
