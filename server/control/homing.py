"""Homing at the lower hard stops, as a control law the loop runs like any other.

``hardware.homing = "hard_stop"``: :class:`HardStopHoming` drives every slider down at
``homing_speed`` with the force bounded by ``homing_force``, so that it meets its lower hard
stop slowly and then presses on it with at most that force. A slider whose speed stays below
``homing_speed_tolerance`` for ``homing_settle_time`` stands at its stop; when all three do,
homing is DONE and the loop sets the encoder offsets so that each reads
:attr:`HardStopHoming.stop_position` (``geometry.stroke`` low by default). Driving at one
speed (rather than one force) keeps the sliders level on the way down, which a parallel
mechanism needs.

Like a law it only computes: each period :meth:`HardStopHoming.step` takes the measured
slider heights and returns forces with their saturation flags
(:class:`~server.control.controller.LawOutput`); the loop turns them into volts through the
one conversion (:meth:`server.control.cycle.ControlCycle.command`) and writes them through
the supervisor's gate like any law's. It never touches the hardware.

Limitation: a slider held by friction stronger than ``homing_force`` also stands still;
choose the force above the static friction the slider sees. (The known-pose procedure is
:func:`server.io.homing.home_at_known_pose`.)
"""

from __future__ import annotations

import enum

import numpy as np
import numpy.typing as npt

from server.control.controller import LawOutput
from server.errors import ConfigError
from server.model.drive import force_limit
from server.model.params import RobotParams

__all__ = ["HardStopHoming", "HomingStatus"]

Array = npt.NDArray[np.float64]


class HomingStatus(enum.Enum):
    """Progress of a homing procedure."""

    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


def _ro(values: list[float]) -> Array:
    a = np.array(values, dtype=np.float64)
    a.setflags(write=False)
    return a


class HardStopHoming:
    """Drive to the lower hard stops at low speed and force; DONE when all three stand there.

    Each period, after ``hw.read()``, the loop calls :meth:`step` with the measured sliders and
    writes the returned forces like any law's. On DONE the forces are 0 N and the loop sets
    the offsets (``hw.home_to`` at :attr:`stop_position`); on FAILED (timeout, :meth:`abort`,
    or a slider running upward, which means a wrong sign in ``hardware.dac_signs`` /
    ``encoder_signs``) the forces are 0 N and :attr:`reason` says why.

    Args:
        params: the robot (``hardware.homing_*``, the drive's force range, ``geometry.stroke``).
        stop_position: slider height at the lower hard stop [m]; default ``geometry.stroke`` low.
        speed_gain: proportional gain k_p of the speed loop [N·s/m].
        integral_gain: integral gain k_i of the speed loop [N/m]; it holds the speed against
            gravity and, against a stop, winds up to press with ``homing_force``.
        filter_time: time constant of the speed estimate's low-pass filter [s].

    The speed loop is F = k_p·e + k_i·∫e dt with e = −homing_speed − v, the integral and F
    clipped to ±``homing_force`` (anti-windup), then to the drive's force range.
    """

    def __init__(self, params: RobotParams, *, stop_position: float | None = None,
                 speed_gain: float = 500.0, integral_gain: float = 5000.0, filter_time: float = 0.005) -> None:
        if not speed_gain > 0.0 or not integral_gain >= 0.0 or not filter_time >= 0.0:
            raise ConfigError(f"speed_gain must be > 0 [N*s/m], integral_gain >= 0 [N/m] and filter_time >= 0 [s], "
                              f"got {speed_gain!r}, {integral_gain!r}, {filter_time!r}")
        h = params.hardware
        self._force = h.homing_force
        self._speed = h.homing_speed
        self._tolerance = h.homing_speed_tolerance
        self._settle = h.homing_settle_time
        self._timeout = h.homing_timeout
        self._gain = float(speed_gain)
        self._integral_gain = float(integral_gain)
        self._flo, self._fhi = force_limit(params.drive)
        self._integral = [0.0, 0.0, 0.0]
        self._stop = params.geometry.stroke[0] if stop_position is None else float(stop_position)
        self._filter_time = filter_time
        self._previous = [0.0, 0.0, 0.0]
        self._velocity = [0.0, 0.0, 0.0]
        self._still = [0.0, 0.0, 0.0]
        self._started = False
        self._rest = LawOutput(_ro([0.0, 0.0, 0.0]), np.zeros(3, dtype=np.bool_), _ro([0.0, 0.0, 0.0]))
        self._rest.saturated.setflags(write=False)
        self.elapsed = 0.0
        """Time since the first step [s]."""
        self.status = HomingStatus.RUNNING
        self.reason = ""
        """Why homing failed ("" otherwise)."""

    @property
    def stop_position(self) -> float:
        """The height every slider reads once homed, at its lower hard stop [m]."""
        return self._stop

    @property
    def velocity(self) -> tuple[float, float, float]:
        """Filtered slider velocity ṡ [m/s]."""
        return self._velocity[0], self._velocity[1], self._velocity[2]

    def step(self, t: float, dt: float, positions: Array) -> LawOutput:
        """Advance one period of measured length ``dt`` [s] at the measured sliders [m].

        Returns:
            The forces for this period [N] (0 N unless :attr:`status` is RUNNING after it).
        """
        if self.status is not HomingStatus.RUNNING:
            return self._rest
        pos = positions.tolist()
        if not self._started:
            self._started = True
            self._previous[:] = pos
            return self._rest
        self.elapsed += dt
        if self.elapsed > self._timeout:
            return self._finish(HomingStatus.FAILED, f"homing did not finish within "
                                f"hardware.homing_timeout {self._timeout:g} s")
        alpha = dt / (self._filter_time + dt) if dt > 0.0 else 0.0
        demanded = [0.0, 0.0, 0.0]
        settled = 0
        fmax = self._force
        for i in range(3):
            p = pos[i]
            if dt > 0.0:
                self._velocity[i] += alpha * ((p - self._previous[i]) / dt - self._velocity[i])
            self._previous[i] = p
            v = self._velocity[i]
            if v > self._speed:
                return self._finish(HomingStatus.FAILED, f"slider {i + 1} moves up at {v:.4g} m/s while "
                                    f"driven down: check hardware.dac_signs and hardware.encoder_signs")
            self._still[i] = self._still[i] + dt if abs(v) < self._tolerance else 0.0
            settled += self._still[i] >= self._settle
            e = -self._speed - v
            i_term = self._integral[i] + self._integral_gain * e * dt
            self._integral[i] = i_term = -fmax if i_term < -fmax else min(i_term, fmax)
            f = self._gain * e + i_term
            demanded[i] = -fmax if f < -fmax else min(f, fmax)
        if settled == 3:
            return self._finish(HomingStatus.DONE, "")
        lo, hi = self._flo, self._fhi
        forces = [lo if f < lo else min(f, hi) for f in demanded]
        saturated = np.array([f < lo or f > hi for f in demanded], dtype=np.bool_)
        saturated.setflags(write=False)
        return LawOutput(_ro(forces), saturated, _ro(demanded))

    def abort(self, reason: str = "aborted") -> None:
        """Stop homing: 0 N from now on, status FAILED with ``reason``."""
        if self.status is HomingStatus.RUNNING:
            self._finish(HomingStatus.FAILED, reason)

    def _finish(self, status: HomingStatus, reason: str) -> LawOutput:
        self.status, self.reason = status, reason
        return self._rest
