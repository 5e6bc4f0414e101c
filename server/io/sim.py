"""The simulated backend: the virtual robot behind the same hardware interface as the cards.

Like ros2_control's ``mock_components/GenericSystem``, it is a full implementation of
:class:`~server.io.hardware.HardwareInterface`: the loop reads raw 32-bit encoder counts
(unknown power-up offsets, wrap-around) and writes volts to a 12-bit DAC, and the
:class:`~server.model.simulator.VirtualRobot` integrates the dynamics for the measured
period after each write (sample and hold). With the amplifiers disabled the drives produce
no force, as on the real robot. ``inject_fault`` makes the card stop answering, for tests of
what the loop does when a real card fails.

The card's output registers (volts, amplifier enable, brake line, watchdog output) are a
:class:`~server.io.sim_card.SimCard`: shared memory ``card`` when given (the loop process
names it, so that its guardian can make the outputs safe if the process dies), else private.
The plant is driven from those registers. With ``hardware.holding_brakes`` the plant's
brakes follow the brake line after ``brake_engage_time`` / ``brake_release_time`` of
simulated time and hold each slider up to ``brake_holding_force``.

The control path's measurement-to-output latency ``params.sim.latency(period)`` (``[sim]
delay`` + ``delay_periods`` x period; the paper computes within 4 ms of its 10 ms period and
writes at the next tick) delays each written command on its way to the plant: a command
written at plant time t drives the plant from t + latency on (a queue of apply times and
volts; a period that a switch falls in is run in pieces). Latency 0 is the plain sample and
hold. The amplifier enable is not delayed (a hardware line: disabling cuts the current at
once and drops the commands still in flight).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from server.errors import CommandError
from server.io.hardware import HardwareInterface, Lifecycle, Status
from server.io.sim_card import SimCard
from server.model.params import RobotParams
from server.model.simulator import VirtualRobot

__all__ = ["FAULTS", "SimHardware"]

Fault = Literal["encoder_jump", "read", "write", "none"]
FAULTS: tuple[str, ...] = ("encoder_jump", "read", "write", "none")


class SimHardware(HardwareInterface):
    """A :class:`HardwareInterface` on a :class:`VirtualRobot`.

    Args:
        params: the robot file (drives the interface's encoder and DAC chain).
        plant: the virtual robot; default: a new one from ``params`` (and ``plant_options``).
        seed: seed of a new plant.
        start: power-up pose of a new plant, slider heights [m] (default: home at rest).
        card: name of a shared card block to create at the first configure (None: private
            registers). Created then, not here: by configure the loop process has made sure
            that no live loop of that name exists (whose block this would replace).
        plant_options: passed to :class:`VirtualRobot` (noise, friction, substeps ...).
    """

    def __init__(self, params: RobotParams, *, plant: VirtualRobot | None = None, seed: int = 0,
                 start: npt.ArrayLike | None = None, card: str | None = None, **plant_options: Any) -> None:
        super().__init__(params)
        self.plant = plant if plant is not None else VirtualRobot(params, seed=seed, **plant_options)
        if start is not None:
            self.plant.reset(start)
        self._card_name = card
        self.card = SimCard.private()
        """The output registers (read them, never write: the guardian and tests only look)."""
        hw = params.hardware
        self._brake_force = hw.brake_holding_force if hw.holding_brakes else 0.0
        self._period = params.control.period  # [s]
        self._brake_line = True  # the card's brake register as the plant last saw it
        self._brake_age = 0.0  # simulated time since the brake register changed [s]
        self._brake_delays = (hw.brake_release_time, hw.brake_engage_time)  # by "engaged"
        self._applied = np.zeros(3)
        self._latency = params.sim.latency(self._period)  # [s]
        self._in_flight: deque[tuple[float, npt.NDArray[np.float64]]] = deque()  # (plant time [s], volts)
        self._due = np.zeros(3)  # the delayed command the plant sees now [V]
        if self._brake_force > 0.0:
            self.plant.set_brakes(True, self._brake_force)  # spring-applied: engaged at power-up
        self._fault: Fault = "none"
        self._count_offset = [0, 0, 0]

    def inject_fault(self, kind: Fault, *, channel: int = 1, counts: int = 200_000) -> None:
        """Make the simulated cards misbehave from the next call on (tests of the loop's reaction).

        Args:
            kind: ``"encoder_jump"``: encoder ``channel`` reads ``counts`` off from the next read
                on (a noisy line, lost counts); ``"read"`` / ``"write"``: every later read / write
                fails like a card that stopped answering; ``"none"``: undo every fault.
            channel: encoder 0, 1 or 2 (``encoder_jump`` only).
            counts: size of the jump [count] (``encoder_jump`` only).

        Raises:
            CommandError: an unknown fault kind or channel.
        """
        if kind not in FAULTS:
            raise CommandError(f"fault must be one of {', '.join(FAULTS)}, got {kind!r}")
        if kind == "encoder_jump":
            if channel not in (0, 1, 2):
                raise CommandError(f"encoder_jump channel must be 0, 1 or 2, got {channel!r}")
            self._count_offset[channel] += int(counts)
            return
        if kind == "none":
            self._count_offset = [0, 0, 0]
        self._fault = kind

    # -- primitives ----------------------------------------------------------------------
    def _open(self) -> None:
        if self._card_name is not None and not self.card.name:
            self.card = SimCard.create(self._card_name)  # registers safe from the start
        self.card.make_safe()

    def _close(self) -> None:
        self.card.make_safe()

    def _read_counts(self, raw: list[int]) -> None:
        if self._fault == "read":
            raise OSError("simulated counter card does not answer")
        c, o = self.plant.read_encoders(), self._count_offset
        raw[0], raw[1], raw[2] = int(c[0]) + o[0], int(c[1]) + o[1], int(c[2]) + o[2]

    def _write_volts(self, volts: npt.NDArray[np.float64]) -> None:
        out = self.card.volts
        if self._fault == "write":
            out[:] = 0.0  # a dead card leaves its outputs at 0 V (power-on reset)
            raise OSError("simulated DAC card does not answer")
        out[:] = volts if self.amplifiers_enabled else 0.0
        if self._latency > 0.0:
            self._in_flight.append((self.plant.time + self._latency, out.copy()))

    def _set_amplifiers(self, enabled: bool) -> None:
        card = self.card
        card.enable = enabled
        if not enabled:
            card.volts[:] = 0.0
            self._in_flight.clear()
            self._due[:] = 0.0

    def _set_brakes(self, engaged: bool) -> None:
        self.card.brakes_engaged = engaged

    def _toggle_watchdog(self) -> None:
        self.card.toggle_watchdog()

    def shutdown(self) -> None:
        """Leave the outputs safe, then release the card block (its name is removed)."""
        super().shutdown()
        self.card.make_safe()
        self.card.close()

    # -- per cycle -------------------------------------------------------------------------
    def read(self, t: float, dt: float) -> Status:
        """Let the plant run for the elapsed period ``dt`` [s] with the held command (each written
        command from its apply time on, with a latency), then read.

        Advancing at read time by the period that really elapsed keeps the encoders' count
        step consistent with ``dt`` even after a stall (sample and hold of the last write).
        """
        if dt > 0.0 and self.state in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            try:
                self._advance(dt)
            except Exception as exc:  # the loop must never see an exception from a backend
                return self._fail(f"read: the virtual robot: {exc}")
        return super().read(t, dt)

    def _advance(self, dt: float) -> None:
        """Run the plant for ``dt`` [s]. The card holds the last command for at most
        ``hardware.watchdog`` [s]: after a longer stall (a VM pause, a stopped process) the
        watchdog relay, in series with the amplifier enable and the brake-release supply
        (README, "Real hardware"), has dropped: the rest of it runs at 0 V with the brakes
        told to grip."""
        card = self.card
        applied = self._applied  # a plain float64 3-vector: the plant's fast path
        held = min(dt, self._watchdog)
        if self._latency > 0.0:
            self._run_delayed(held, card.brakes_engaged)
        else:
            applied[:] = card.volts if card.enable else 0.0
            self._run_plant(applied, held, card.brakes_engaged)
        if dt > held:
            if self._latency > 0.0:
                self._take_due(self.plant.time + (dt - held))  # relay open: they arrive unpowered
            applied[:] = 0.0
            self._run_plant(applied, dt - held, True)

    def _take_due(self, t: float) -> None:
        """Make the latest command due by plant time ``t`` [s] the one in effect (the earlier ones
        are over)."""
        tol = 1e-9 * self._period  # float sums of the periods: a switch at the edge is at the edge
        queue = self._in_flight
        while queue and queue[0][0] <= t + tol:
            self._due = queue.popleft()[1]

    def _run_delayed(self, dt: float, brake_line: bool) -> None:
        """``dt`` [s] of plant time with each queued command from its apply time on: the
        period is run in pieces between the switch times that fall inside it."""
        applied, card, plant, queue = self._applied, self.card, self.plant, self._in_flight
        end = plant.time + dt
        tol = 1e-9 * self._period
        left = dt  # a period without a switch is one step of exactly dt, as without latency
        while left > 0.0:
            t = plant.time
            self._take_due(t)
            h = queue[0][0] - t if queue and queue[0][0] < end - tol else left
            applied[:] = self._due if card.enable else 0.0
            self._run_plant(applied, h, brake_line)
            left = 0.0 if h == left else left - h

    def _run_plant(self, volts: npt.NDArray[np.float64], dt: float, brake_line: bool) -> None:
        """``dt`` [s] of plant time: up to two periods (a period and its jitter) in one step, as
        the plant is built for; a stall in steps of one period (one long step would integrate
        the end stops with a step of a quarter second)."""
        T = self._period
        n = 1 if dt <= 2.0 * T else math.ceil(dt / T - 1e-9)
        h = dt / n
        for _ in range(n):
            if self._brake_force > 0.0:
                self._brakes_follow(brake_line, h)
            self.plant.step(volts, h)

    def _brakes_follow(self, line: bool, dt: float) -> None:
        """The plant's brakes grip ``brake_engage_time`` after the line says engage, and let go
        ``brake_release_time`` after it says release (simulated time, in whole periods)."""
        if line != self._brake_line:
            self._brake_line, self._brake_age = line, 0.0
        self._brake_age += dt
        if self._brake_age >= self._brake_delays[line] and self.plant.brakes_engaged != line:
            self.plant.set_brakes(line, self._brake_force)
