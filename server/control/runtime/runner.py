"""Offline closed-loop runs: the control path of the real-time loop, stepped as fast as it goes.

Each period does what the real-time loop does — ``hardware.read`` (encoders), the
:class:`~server.control.cycle.ControlCycle` (FK, velocity, control law, volts),
``hardware.write`` (DAC) — on any :class:`~server.io.hardware.HardwareInterface`, without the
wall-clock timing. Experiments and identification use it with the simulated backend, so they
measure the very code that drives the robot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.controller import Controller, JointReference
from server.control.cycle import ControlCycle
from server.errors import HardwareError
from server.io.hardware import HardwareInterface, Lifecycle, Status
from server.model.robot import Robot

__all__ = ["RunLog", "run_closed_loop"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RunLog:
    """Every sample of a run, one row per control period (SI units).

    Attributes:
        t: (N,) [s]. reference, reference_velocity: q_d [m], q̇_d [m/s] (N, 3).
        sliders: measured s (N, 3) [m]. rates: estimated ṡ (N, 3) [m/s].
        pose: measured (heave, roll, pitch) from FK (N, 3) [m, rad].
        forces: commanded slider forces (N, 3) [N]. volts: DAC command (N, 3) [V].
        saturated: (N, 3) bool. counts: raw encoder counts (N, 3).
        fk_iterations: (N,). compute_us: state estimation + law per period (N,) [µs].
        controller: the law's title. period: [s]. meta: run description.
    """

    t: Array
    reference: Array
    reference_velocity: Array
    sliders: Array
    rates: Array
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

    @property
    def error(self) -> Array:
        """e = q − q_d per sample (N, 3) [m]."""
        return self.sliders - self.reference

    def columns(self) -> dict[str, Array]:
        """Flat named columns (for CSV/Parquet)."""
        out: dict[str, Array] = {"t": self.t}
        for name, arr in (("q_ref", self.reference), ("qd_ref", self.reference_velocity), ("q", self.sliders),
                          ("qd", self.rates), ("force", self.forces), ("volts", self.volts),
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
                    meta: dict[str, Any] | None = None) -> RunLog:
    """Run ``steps`` control periods and log them.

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

    Raises:
        HardwareError: a read or write failed (offline this is a fault to look at).
    """
    T = robot.params.control.period if period is None else float(period)
    home = np.asarray(reference(0, 0.0).position if start is None else start, dtype=np.float64)
    if hardware.state is Lifecycle.UNCONFIGURED:
        hardware.configure()
    hardware.home_to(home)
    cycle = ControlCycle(robot, controller, velocity_cutoff=velocity_cutoff)
    cycle.reset(home)
    hardware.activate()
    n = int(steps)
    cols = {k: np.empty((n, 3)) for k in ("ref", "refv", "s", "sd", "pose", "f", "v")}
    sat = np.zeros((n, 3), dtype=np.bool_)
    counts = np.zeros((n, 3), dtype=np.int64)
    iters = np.zeros(n, dtype=np.int64)
    cost = np.zeros(n)
    try:
        for k in range(n):
            t = k * T
            if on_step is not None:
                on_step(k, t)
            if hardware.read(t, T) is not Status.OK:
                raise HardwareError(f"read failed at t = {t:.6g} s: {hardware.last_error}")
            ref = reference(k, t)
            res = cycle.step(t, T, np.array(hardware.positions), ref)
            hardware.set_command(res.output.volts)
            if hardware.write(t, T) is Status.ERROR:
                raise HardwareError(f"write failed at t = {t:.6g} s: {hardware.last_error}")
            cols["ref"][k], cols["refv"][k] = ref.position, ref.velocity
            cols["s"][k], cols["sd"][k] = res.state.position, res.state.velocity
            p = res.state.pose
            cols["pose"][k] = (p.heave, p.roll, p.pitch) if p is not None else np.nan
            cols["f"][k], cols["v"][k] = res.output.forces, res.output.volts
            sat[k] = res.output.saturated
            counts[k] = hardware.raw_counts
            iters[k] = res.fk_iterations
            cost[k] = (res.estimate_ns + res.control_ns) / 1e3
    finally:
        if hardware.state is Lifecycle.ACTIVE:
            hardware.deactivate()
    return RunLog(np.arange(n) * T, cols["ref"], cols["refv"], cols["s"], cols["sd"], cols["pose"],
                  cols["f"], cols["v"], sat, counts, iters, cost,
                  controller.title or controller.name, T, dict(meta or {}))
