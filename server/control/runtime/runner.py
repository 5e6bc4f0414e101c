"""Offline closed-loop runs: the control path of the real-time loop, stepped as fast as it goes.

Each period does what the real-time loop does — ``hardware.read`` (encoders), the
:class:`~server.control.cycle.ControlCycle` (FK, velocity, control law, volts), the
:class:`~server.control.safety.supervisor.Supervisor` (``update`` with the law's saturation
flags, then ``gate``), ``hardware.write`` (DAC) — on any
:class:`~server.io.hardware.HardwareInterface`, without the wall-clock timing. Experiments and
identification use it with the simulated backend, so they measure the very code that drives
the robot, safety gate included: a run whose law breaks a limit stops with a
:class:`~server.errors.SafetyError` naming it (``on_violation="raise"``), or records it and
goes on (``"record"``, for experiments that break a limit by design, such as the paper's
set-point steps, which exceed the following-error and slider-speed limits).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from server.control.controller import Controller, JointReference
from server.control.cycle import ControlCycle
from server.control.link.options import LoopOptions
from server.control.safety.limits import Limits, Violation
from server.control.safety.supervisor import SafetyState, Supervisor
from server.control.trajectories.jog import pose_code_function
from server.errors import ConfigError, HardwareError, SafetyError
from server.io.hardware import HardwareInterface, Lifecycle, Status
from server.model.params import RobotParams
from server.model.robot import Robot

__all__ = ["OnViolation", "RunLog", "RunViolation", "run_closed_loop", "run_limits"]

Array = npt.NDArray[np.float64]
OnViolation = Literal["raise", "record"]


@dataclass(frozen=True, slots=True)
class RunViolation:
    """A limit the supervisor found broken during an offline run."""

    step: int
    """Index of the period."""
    t: float
    """Time of the period [s]."""
    violation: Violation

    @property
    def message(self) -> str:
        """The violation's message with its time."""
        return f"t = {self.t:.6g} s (period {self.step}): {self.violation.message}"


def run_limits(params: RobotParams, period: float) -> Limits:
    """The limits the real-time loop checks, for a run at ``period`` [s].

    As :class:`~server.control.runtime.loop.ControlLoop` builds them: the robot's limits with
    the hard stroke widened by the default ``stop_tolerance`` (a slider resting on its stop
    reads a little past it).
    """
    lim = Limits.from_params(params)
    tol = LoopOptions().stop_tolerance
    lo, hi = lim.hard_stroke
    return replace(lim, hard_stroke=(lo - tol, hi + tol), period=float(period))


def _running_supervisor(limits: Limits, t: float) -> Supervisor:
    sup = Supervisor(limits)
    sup.set_homed(True)
    sup.require(SafetyState.READY, t=t, reason="offline run: homed at the start pose")
    sup.require(SafetyState.RUNNING, t=t, reason="offline run")
    return sup


@dataclass(frozen=True)
class RunLog:
    """Every sample of a run, one row per control period (SI units).

    Attributes:
        t: (N,) [s]. reference, reference_velocity: q_d [m], q̇_d [m/s] (N, 3).
        sliders: measured s (N, 3) [m]. velocity: estimated ṡ (N, 3) [m/s].
        pose: measured (heave, roll, pitch) from FK (N, 3) [m, rad].
        forces: commanded slider forces (N, 3) [N]. volts: DAC command (N, 3) [V].
        saturated: (N, 3) bool. counts: raw encoder counts (N, 3).
        fk_iterations: (N,). compute_us: state estimation + law per period (N,) [µs].
        controller: the law's title. period: [s]. meta: run description.
        violations: the limits broken (``on_violation="record"``), each at the first period
            of an episode (a limit on a slider broken in consecutive periods counts once).
    """

    t: Array
    reference: Array
    reference_velocity: Array
    sliders: Array
    velocity: Array
    pose: Array
    forces: Array
    volts: Array
    saturated: npt.NDArray[np.bool_]
    counts: npt.NDArray[np.int64]
    fk_iterations: npt.NDArray[np.int64]
    compute_us: Array
    controller: str
    period: float
    meta: dict[str, Any] = field(default_factory=dict)
    violations: tuple[RunViolation, ...] = ()

    @property
    def error(self) -> Array:
        """e = q − q_d per sample (N, 3) [m]."""
        return self.sliders - self.reference

    def columns(self) -> dict[str, npt.NDArray[Any]]:
        """Flat named columns (for CSV/Parquet)."""
        out: dict[str, npt.NDArray[Any]] = {"t": self.t}
        for name, arr in (("q_ref", self.reference), ("qd_ref", self.reference_velocity), ("q", self.sliders),
                          ("qd", self.velocity), ("force", self.forces), ("volts", self.volts),
                          ("saturated", self.saturated.astype(np.int8)), ("counts", self.counts)):
            for i in range(3):
                out[f"{name}{i + 1}"] = arr[:, i]
        for i, axis in enumerate(("heave", "roll", "pitch")):
            out[axis] = self.pose[:, i]
        out["fk_iterations"] = self.fk_iterations
        out["compute_us"] = self.compute_us
        return out


def run_closed_loop(robot: Robot, hardware: HardwareInterface, controller: Controller,
                    reference: Callable[[int, float], JointReference], steps: int, *,
                    period: float | None = None, start: npt.ArrayLike | None = None,
                    velocity_cutoff: float | None = 50.0,
                    on_step: Callable[[int, float], None] | None = None,
                    meta: dict[str, Any] | None = None, limits: Limits | None = None,
                    on_violation: OnViolation = "raise") -> RunLog:
    """Run ``steps`` control periods under the loop's supervisor and log them.

    Every period: read, reference, :meth:`ControlCycle.step`, ``Supervisor.update`` (with the
    law's saturation flags, the encoders' count step, the reference and the pose's workspace
    code, exactly as the loop passes them), ``Supervisor.gate``, write.

    Args:
        robot: the robot model used by the control path.
        hardware: an I/O backend (configured here, homed at ``start``, activated).
        controller: the law in charge.
        reference: (k, t) -> the joint reference of period k at time t [s].
        steps: number of periods.
        period: control period T [s] (default: the robot's).
        start: slider heights at power-up [m] used as the homing pose (operator-confirmed
            known pose); default: the first reference position.
        velocity_cutoff: velocity filter corner [Hz].
        on_step: called before each period with (k, t) (e.g. to change a payload).
        meta: description stored in the log.
        limits: the supervisor's bounds (default :func:`run_limits`, the loop's).
        on_violation: ``"raise"``: the period that breaks a limit writes the gate's 0 V, the
            amplifiers go off and :class:`SafetyError` names the limit, value, bound, slider
            and time. ``"record"``: the violation goes into :attr:`RunLog.violations`, the
            law's volts are written ungated and a fresh supervisor takes over from the next
            period (as if the operator reset at once), so the run's figures are those of
            the law alone.

    Raises:
        HardwareError: a read or write failed (offline this is a fault to look at).
        SafetyError: a limit broke (``on_violation="raise"``).
    """
    if on_violation not in ("raise", "record"):
        raise ConfigError(f"on_violation must be 'raise' or 'record', got {on_violation!r}")
    T = robot.params.control.period if period is None else float(period)
    home = np.asarray(reference(0, 0.0).position if start is None else start, dtype=np.float64)
    lim = run_limits(robot.params, T) if limits is None else limits
    code = pose_code_function(robot.params)
    if hardware.state is Lifecycle.UNCONFIGURED:
        hardware.configure()
    hardware.home_to(home)
    cycle = ControlCycle(robot, controller, velocity_cutoff=velocity_cutoff)
    cycle.reset(home)
    sup = _running_supervisor(lim, 0.0)
    hardware.activate()
    n = int(steps)
    cols = {k: np.empty((n, 3)) for k in ("ref", "refv", "s", "velocity", "pose", "f", "v")}
    sat = np.zeros((n, 3), dtype=np.bool_)
    counts = np.zeros((n, 3), dtype=np.int64)
    iters = np.zeros(n, dtype=np.int64)
    cost = np.zeros(n)
    recorded: list[RunViolation] = []
    previous: Violation | None = None
    try:
        for k in range(n):
            t = k * T
            if on_step is not None:
                on_step(k, t)
            if hardware.read(t, T) is not Status.OK:
                raise HardwareError(f"read failed at t = {t:.6g} s: {hardware.last_error}")
            ref = reference(k, t)
            sliders = np.array(hardware.positions)
            res = cycle.step(t, T, sliders, ref)
            p = res.state.pose
            volts = res.output.volts
            violation = sup.update(t, T, sliders, res.state.velocity, volts,
                                   saturated=res.output.saturated, count_step=hardware.max_count_step,
                                   reference=ref.position,
                                   pose_code=code(p.heave, p.roll, p.pitch) if p is not None else None)
            if violation is not None and on_violation == "record":
                if previous is None or (previous.limit, previous.axis) != (violation.limit, violation.axis):
                    recorded.append(RunViolation(k, t, violation))
                sup = _running_supervisor(lim, t)
            else:
                volts = sup.gate(volts)
            previous = violation
            hardware.set_command(volts)
            if hardware.write(t, T) is Status.ERROR:
                raise HardwareError(f"write failed at t = {t:.6g} s: {hardware.last_error}")
            if violation is not None and on_violation == "raise":
                raise SafetyError(f"offline run of {controller.title or controller.name} stopped: "
                                  f"{RunViolation(k, t, violation).message}", reason=violation.limit)
            cols["ref"][k], cols["refv"][k] = ref.position, ref.velocity
            cols["s"][k], cols["velocity"][k] = res.state.position, res.state.velocity
            cols["pose"][k] = (p.heave, p.roll, p.pitch) if p is not None else np.nan
            cols["f"][k], cols["v"][k] = res.output.forces, res.output.volts
            sat[k] = res.output.saturated
            counts[k] = hardware.raw_counts
            iters[k] = res.fk_iterations
            cost[k] = (res.estimate_ns + res.control_ns) / 1e3
    finally:
        if hardware.state is Lifecycle.ACTIVE:
            hardware.deactivate()
    return RunLog(np.arange(n, dtype=np.float64) * T, cols["ref"], cols["refv"], cols["s"], cols["velocity"],
                  cols["pose"], cols["f"], cols["v"], sat, counts, iters, cost,
                  controller.title or controller.name, T, dict(meta or {}), tuple(recorded))
