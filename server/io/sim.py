"""The simulated backend: the virtual robot behind the same hardware interface as the cards.

Like ros2_control's ``mock_components/GenericSystem``, it is a full implementation of
:class:`~server.io.hardware.HardwareInterface`: the loop reads raw 32-bit encoder counts
(unknown power-up offsets, wrap-around) and writes volts to a 12-bit DAC, and the
:class:`~server.model.simulator.VirtualRobot` integrates the dynamics for the measured
period after each write (sample and hold). With the amplifiers disabled the drives produce
no force, as on the real robot. ``inject_fault`` makes the card stop answering, for tests of
what the loop does when a real card fails.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from server.io.hardware import HardwareInterface, Lifecycle, Status
from server.model.params import RobotParams
from server.model.simulator import VirtualRobot

__all__ = ["SimHardware"]

Fault = Literal["read", "write", "none"]


class SimHardware(HardwareInterface):
    """A :class:`HardwareInterface` on a :class:`VirtualRobot`.

    Args:
        params: the robot file (drives the interface's encoder and DAC chain).
        plant: the virtual robot; default: a new one from ``params`` (and ``plant_options``).
        seed: seed of a new plant.
        start: power-up pose of a new plant, slider heights [m] (default: home at rest).
        plant_options: passed to :class:`VirtualRobot` (noise, friction, substeps ...).
    """

    def __init__(self, params: RobotParams, *, plant: VirtualRobot | None = None, seed: int = 0,
                 start: npt.ArrayLike | None = None, **plant_options: Any) -> None:
        super().__init__(params)
        self.plant = plant if plant is not None else VirtualRobot(params, seed=seed, **plant_options)
        if start is not None:
            self.plant.reset(start)
        self._applied = np.zeros(3)
        self._fault: Fault = "none"

    def inject_fault(self, kind: Fault) -> None:
        """Make every later ``read`` or ``write`` call fail like a card that stopped answering."""
        if kind not in ("read", "write", "none"):
            raise ValueError(f"fault must be 'read', 'write' or 'none', got {kind!r}")
        self._fault = kind

    # -- primitives ----------------------------------------------------------------------
    def _open(self) -> None:
        self._applied[:] = 0.0

    def _close(self) -> None:
        self._applied[:] = 0.0

    def _read_counts(self, raw: list[int]) -> None:
        if self._fault == "read":
            raise OSError("simulated counter card does not answer")
        c = self.plant.read_encoders()
        raw[0], raw[1], raw[2] = int(c[0]), int(c[1]), int(c[2])

    def _write_volts(self, volts: npt.NDArray[np.float64]) -> None:
        if self._fault == "write":
            self._applied[:] = 0.0  # a dead card leaves its outputs at 0 V (power-on reset)
            raise OSError("simulated DAC card does not answer")
        self._applied[:] = volts if self.amplifiers_enabled else 0.0

    def _set_amplifiers(self, enabled: bool) -> None:
        if not enabled:
            self._applied[:] = 0.0

    # -- per cycle -------------------------------------------------------------------------
    def read(self, t: float, dt: float) -> Status:
        """Let the plant run for the elapsed period ``dt`` [s] with the held command, then read.

        Advancing at read time by the period that really elapsed keeps the encoders' count
        step consistent with ``dt`` even after a stall (sample and hold of the last write).
        """
        if dt > 0.0 and self.state in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            if not self.amplifiers_enabled:
                self._applied[:] = 0.0
            self.plant.step(self._applied, dt)
        return super().read(t, dt)
