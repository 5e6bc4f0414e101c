"""Homing of the incremental encoders: set their offsets before any controller runs.

Two procedures (``hardware.homing``):

- ``known_pose``: the operator confirms that the sliders stand at known heights (by default
  the parked pose, every slider resting at the bottom of its stroke) and
  :func:`home_at_known_pose` sets the offsets at once.
- ``hard_stop``: :class:`HardStopHoming`, stepped by the loop once a cycle, drives every
  slider down at ``homing_speed`` with the force bounded by ``homing_force``, so that it
  meets its lower hard stop slowly and then presses on it with at most that force. A slider
  whose speed stays below ``homing_speed_tolerance`` for ``homing_settle_time`` stands at
  its stop; when all three do, the offsets are set so that each reads ``geometry.stroke``
  low. Driving at one speed (rather than one force) keeps the sliders level on the way
  down, which a parallel mechanism needs.

Limitation: a slider held by friction stronger than ``homing_force`` also stands still;
choose the force above the static friction the slider sees.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np
import numpy.typing as npt

from server.model.params import RobotParams

__all__ = ["HardStopHoming", "Homeable", "HomingStatus", "home_at_known_pose", "parked_sliders"]

Array = npt.NDArray[np.float64]


class Homeable(Protocol):
    """What homing needs of a hardware interface (``HardwareInterface`` has it)."""

    @property
    def positions(self) -> Array: ...

    def set_command(self, volts: npt.ArrayLike) -> None: ...

    def home_to(self, positions: npt.ArrayLike) -> None: ...


class HomingStatus(enum.Enum):
    """Progress of a homing procedure."""

    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


def parked_sliders(params: RobotParams) -> tuple[float, float, float]:
    """Slider heights of the parked pose: every slider at the bottom of its stroke [m]."""
    low = params.geometry.stroke[0]
    return low, low, low


def home_at_known_pose(hw: Homeable, sliders: Sequence[float]) -> None:
    """Set the offsets so that the last reading is ``sliders`` [m] (operator-confirmed pose).

    Raises:
        ValueError: not three finite heights.
    """
    if len(sliders) != 3 or not all(math.isfinite(s) for s in sliders):
        raise ValueError(f"known pose must be three finite slider heights [m], got {list(sliders)}")
    hw.home_to(np.asarray(sliders, dtype=np.float64))


class HardStopHoming:
    """Drive to the lower hard stops at low speed and force, then set the offsets.

    Each cycle, after ``hw.read()`` and before ``hw.write()``, the loop calls :meth:`step`;
    it sets the hardware's command and returns the status. On DONE the offsets are set and
    the command is 0 V; on FAILED (timeout, or a slider running upward, which means a wrong
    sign in ``hardware.dac_signs`` / ``encoder_signs``) the command is 0 V and
    :attr:`reason` says why.

    Args:
        hw: the hardware (positions, set_command, home_to).
        params: the robot (``hardware.homing_*``, ``drive.force_per_volt``, ``geometry.stroke``).
        stop_position: slider height at the lower hard stop [m]; default ``geometry.stroke`` low.
        speed_gain: proportional gain k_p of the speed loop [N·s/m].
        integral_gain: integral gain k_i of the speed loop [N/m]; it holds the speed against
            gravity and, against a stop, winds up to press with ``homing_force``.
        filter_time: time constant of the speed estimate's low-pass filter [s].

    The speed loop is F = k_p·e + k_i·∫e dt with e = −homing_speed − v, the integral and F
    clipped to ±``homing_force`` (anti-windup).
    """

    def __init__(self, hw: Homeable, params: RobotParams, *, stop_position: float | None = None,
                 speed_gain: float = 500.0, integral_gain: float = 5000.0, filter_time: float = 0.005) -> None:
        if not speed_gain > 0.0 or not integral_gain >= 0.0 or not filter_time >= 0.0:
            raise ValueError(f"speed_gain must be > 0 [N*s/m], integral_gain >= 0 [N/m] and filter_time >= 0 [s], "
                             f"got {speed_gain!r}, {integral_gain!r}, {filter_time!r}")
        h = params.hardware
        self._hw = hw
        self._force = h.homing_force
        self._speed = h.homing_speed
        self._tolerance = h.homing_speed_tolerance
        self._settle = h.homing_settle_time
        self._timeout = h.homing_timeout
        self._gain = float(speed_gain)
        self._integral_gain = float(integral_gain)
        self._integral = [0.0, 0.0, 0.0]
        self._volts_per_newton = 1.0 / params.drive.force_per_volt
        self._stop = params.geometry.stroke[0] if stop_position is None else float(stop_position)
        self._filter_time = filter_time
        self._previous = [0.0, 0.0, 0.0]
        self._speeds = [0.0, 0.0, 0.0]
        self._still = [0.0, 0.0, 0.0]
        self._volts = np.zeros(3)
        self._started = False
        self.elapsed = 0.0
        """Time since the first step [s]."""
        self.status = HomingStatus.RUNNING
        self.reason = ""
        """Why homing failed ("" otherwise)."""

    @property
    def speeds(self) -> tuple[float, float, float]:
        """Filtered slider speeds [m/s]."""
        return self._speeds[0], self._speeds[1], self._speeds[2]

    def step(self, t: float, dt: float) -> HomingStatus:
        """Advance one cycle of measured period ``dt`` [s] and set the hardware's command."""
        if self.status is not HomingStatus.RUNNING:
            return self.status
        pos = self._hw.positions
        if not self._started:
            self._started = True
            for i in range(3):
                self._previous[i] = float(pos[i])
            return self._command(0.0, 0.0, 0.0)
        self.elapsed += dt
        if self.elapsed > self._timeout:
            return self._finish(HomingStatus.FAILED, f"homing did not finish within "
                                f"hardware.homing_timeout {self._timeout:g} s")
        alpha = dt / (self._filter_time + dt) if dt > 0.0 else 0.0
        forces = [0.0, 0.0, 0.0]
        settled = 0
        for i in range(3):
            p = float(pos[i])
            if dt > 0.0:
                self._speeds[i] += alpha * ((p - self._previous[i]) / dt - self._speeds[i])
            self._previous[i] = p
            v = self._speeds[i]
            if v > self._speed:
                return self._finish(HomingStatus.FAILED, f"slider {i + 1} moves up at {v:.4g} m/s while "
                                    f"driven down: check hardware.dac_signs and hardware.encoder_signs")
            self._still[i] = self._still[i] + dt if abs(v) < self._tolerance else 0.0
            settled += self._still[i] >= self._settle
            e = -self._speed - v
            fmax = self._force
            i_term = self._integral[i] + self._integral_gain * e * dt
            self._integral[i] = i_term = -fmax if i_term < -fmax else fmax if i_term > fmax else i_term
            f = self._gain * e + i_term
            forces[i] = -fmax if f < -fmax else fmax if f > fmax else f
        if settled == 3:
            self._hw.home_to(np.full(3, self._stop))
            return self._finish(HomingStatus.DONE, "")
        k = self._volts_per_newton
        return self._command(forces[0] * k, forces[1] * k, forces[2] * k)

    def abort(self, reason: str = "aborted") -> None:
        """Stop homing: 0 V, status FAILED."""
        if self.status is HomingStatus.RUNNING:
            self._finish(HomingStatus.FAILED, reason)

    def _command(self, v0: float, v1: float, v2: float) -> HomingStatus:
        v = self._volts
        v[0], v[1], v[2] = v0, v1, v2
        self._hw.set_command(v)
        return HomingStatus.RUNNING

    def _finish(self, status: HomingStatus, reason: str) -> HomingStatus:
        self._command(0.0, 0.0, 0.0)
        self.status, self.reason = status, reason
        return status
