"""The hardware interface every I/O backend implements (ros2_control's SystemInterface).

Lifecycle (ros2_control's managed states)::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
    UNCONFIGURED <--cleanup()---- INACTIVE <--deactivate()- ACTIVE
    any --handle_error()--> UNCONFIGURED (on_error succeeded) or FINALIZED (it failed)
    any --shutdown()--> FINALIZED

Each transition calls its ``on_*`` hook. The hooks are written once here in terms of five
primitives a backend provides (open/close the device, read raw counts, write volts, switch
the amplifiers) and two with a default (the brake line, the watchdog output), so a backend
is small and the safe sequencing (0 V before the amplifiers are enabled, 0 V, disabled and
brakes engaged before anything is closed) lives in one place.

Holding brakes (``hardware.holding_brakes``) are spring-applied: engaged whenever the
release line is off. They are released when the amplifiers are enabled and engaged when
they are disabled; :meth:`HardwareInterface.engage_brakes` engages them with the amplifiers
still on (the end of a category-1 stop: hold under power until the brakes hold, then cut).
:attr:`HardwareInterface.brakes_settled` says when the last brake command has taken effect
(``brake_engage_time`` / ``brake_release_time`` of writes later). Every :meth:`write` also
toggles the watchdog output, which a hardware watchdog relay in series with the amplifier
enable watches (README, "Real hardware").

Each cycle the loop calls::

    status = hw.read(t, dt)          # encoders -> hw.positions [m], hw.max_count_step
    ...                              # control law, safety
    hw.set_command(volts)            # [V], copied
    status = hw.write(t, dt)         # volts -> DAC (0 V unless ACTIVE)

``read`` and ``write`` never raise: a failure returns :attr:`Status.ERROR` and the message is
kept in :attr:`HardwareInterface.last_error` for the safety supervisor.

The clip of the command to the drive's volt range in :meth:`HardwareInterface.write` is a
guard only: the law already limits its forces to the drive's range and reports its
saturation, and forces become volts once (:meth:`server.control.cycle.ControlCycle.command`);
the guard keeps a wrong caller from commanding more than the amplifiers take.
"""

from __future__ import annotations

import abc
import enum
import math
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from server.errors import HardwareError
from server.io.encoders import Encoders
from server.model.drive import volt_limits
from server.model.params import RobotParams

__all__ = ["HardwareInterface", "Lifecycle", "Status"]

Array = npt.NDArray[np.float64]


class Status(enum.Enum):
    """What ``read``/``write`` report each cycle (ros2_control's return_type)."""

    OK = "ok"
    ERROR = "error"
    """The cycle failed; :attr:`HardwareInterface.last_error` says why. The loop faults."""
    DEACTIVATE = "deactivate"
    """The backend asks to be deactivated (e.g. its amplifiers tripped); the loop stops."""


class Lifecycle(enum.Enum):
    """The managed lifecycle states of a hardware component."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    """Configured: encoders are read, 0 V is written, the amplifiers are disabled."""
    ACTIVE = "active"
    """Amplifiers enabled; commanded volts reach the DAC."""
    FINALIZED = "finalized"


_READABLE = (Lifecycle.INACTIVE, Lifecycle.ACTIVE)


class HardwareInterface(abc.ABC):
    """Base of the I/O backends: lifecycle, encoder chain, command path, error keeping.

    Args:
        params: the robot; uses ``drive`` (DAC range, peak current, encoder resolution)
            and ``hardware`` (signs, watchdog).
    """

    def __init__(self, params: RobotParams) -> None:
        self.params = params
        drive, hw = params.drive, params.hardware
        self.encoders = Encoders(drive.counts_per_metre, bits=drive.encoder_counter_bits,
                                 signs=hw.encoder_signs)
        self._v_lo, self._v_hi = volt_limits(drive)
        self._dac_signs = tuple(float(s) for s in hw.dac_signs)
        self._watchdog = hw.watchdog
        self._raw = [0, 0, 0]
        self._command = np.zeros(3)
        self._output = np.zeros(3)
        self._zeros = np.zeros(3)
        self._state = Lifecycle.UNCONFIGURED
        self._amplifiers = False
        self._deactivate_reason: str | None = None
        self._has_brakes = hw.holding_brakes
        self._brake_times = (hw.brake_release_time, hw.brake_engage_time)  # by "engaged"
        self._brakes_engaged = True  # spring-applied: engaged until released
        self._brake_clock = math.inf  # [s] of writes since the last brake command
        self.last_error: str | None = None
        """Message of the latest failure (kept until the next successful configure)."""
        self.error_count = 0
        """Failed read/write calls since construction."""

    # -- primitives a backend provides -------------------------------------------------------
    @abc.abstractmethod
    def _open(self) -> None:
        """Open and check the devices; raise :class:`HardwareError` naming what is missing."""

    @abc.abstractmethod
    def _close(self) -> None:
        """Release the devices (must not raise for an already closed device)."""

    @abc.abstractmethod
    def _read_counts(self, raw: list[int]) -> None:
        """Fill ``raw`` with the three counters' raw values; raise on failure."""

    @abc.abstractmethod
    def _write_volts(self, volts: Array) -> None:
        """Put out three voltages [V] (already signed, clipped and finite); raise on failure."""

    @abc.abstractmethod
    def _set_amplifiers(self, enabled: bool) -> None:
        """Drive the amplifier-enable line; raise on failure."""

    def _set_brakes(self, engaged: bool) -> None:  # noqa: B027 (optional hook: no line, nothing to do)
        """Drive the brake-release line (off: brakes engaged); raise on failure.

        Called only when ``hardware.holding_brakes`` is set; a backend without such a line
        keeps this default, which has nothing to drive.
        """

    def _toggle_watchdog(self) -> None:  # noqa: B027 (optional hook: no line, nothing to do)
        """Flip the watchdog output (once per :meth:`write`); raise on failure.

        A backend without a watchdog output keeps this default, which has nothing to drive.
        """

    # -- lifecycle hooks (ros2_control names) ------------------------------------------------
    def on_configure(self) -> None:
        """Open the devices, put out 0 V with the amplifiers disabled, take the first counts."""
        self._open()
        self._amplifiers_to(False)
        self._brakes_to(True)
        self._write_volts(self._zeros)
        self._read_counts(self._raw)
        self.encoders.start(self._raw)

    def on_activate(self) -> None:
        """0 V first, then enable the amplifiers, then release the brakes."""
        self._command[:] = 0.0
        self._write_volts(self._zeros)
        self._amplifiers_to(True)
        self._brakes_to(False)

    def on_deactivate(self) -> None:
        """0 V, then disable the amplifiers and engage the brakes."""
        self._command[:] = 0.0
        self._write_volts(self._zeros)
        self._amplifiers_to(False)
        self._brakes_to(True)

    def on_cleanup(self) -> None:
        """Release the devices."""
        self._close()

    def on_error(self) -> None:
        """Best effort to leave the robot safe: 0 V, amplifiers off, brakes engaged, devices closed.

        Every step is tried even if an earlier one failed; the first failure is raised.
        """
        first: BaseException | None = None
        for step in (lambda: self._write_volts(self._zeros), lambda: self._amplifiers_to(False),
                     lambda: self._brakes_to(True), self._close):
            try:
                step()
            except Exception as exc:  # keep going: the next step may still make it safe
                first = first or exc
        if first is not None:
            raise HardwareError(f"on_error could not make the hardware safe: {first}") from first

    # -- transitions ---------------------------------------------------------------------------
    @property
    def state(self) -> Lifecycle:
        """Current lifecycle state."""
        return self._state

    @property
    def amplifiers_enabled(self) -> bool:
        """Whether the amplifier-enable line was last driven on."""
        return self._amplifiers

    @property
    def brakes_engaged(self) -> bool:
        """Whether the brakes were last commanded engaged (always True without holding brakes)."""
        return self._brakes_engaged

    @property
    def brakes_settled(self) -> bool:
        """Whether the last brake command has had its engage or release time (of writes) to act."""
        return not self._has_brakes or self._brake_clock >= self._brake_times[self._brakes_engaged]

    def engage_brakes(self) -> None:
        """Engage the brakes now, amplifiers left as they are (end of a category-1 stop).

        Raises:
            HardwareError: the brake line could not be driven.
        """
        self._transition(lambda: self._brakes_to(True), "engage_brakes")

    def configure(self) -> None:
        """UNCONFIGURED -> INACTIVE. Raises :class:`HardwareError` (state unchanged) on failure."""
        self._require(Lifecycle.UNCONFIGURED, "configure")
        try:
            self.on_configure()
        except Exception as exc:
            self._safe_close()
            if isinstance(exc, HardwareError):
                raise
            raise HardwareError(f"{type(self).__name__}.configure failed: {exc}") from exc
        self.last_error = None
        self._deactivate_reason = None
        self._state = Lifecycle.INACTIVE

    def activate(self) -> None:
        """INACTIVE -> ACTIVE (amplifiers on). Raises :class:`HardwareError` on failure."""
        self._require(Lifecycle.INACTIVE, "activate")
        self._transition(self.on_activate, "activate")
        self._state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """ACTIVE -> INACTIVE (0 V, amplifiers off). Raises :class:`HardwareError` on failure."""
        self._require(Lifecycle.ACTIVE, "deactivate")
        self._transition(self.on_deactivate, "deactivate")
        self._state = Lifecycle.INACTIVE

    def cleanup(self) -> None:
        """INACTIVE -> UNCONFIGURED (devices closed)."""
        self._require(Lifecycle.INACTIVE, "cleanup")
        self._transition(self.on_cleanup, "cleanup")
        self._state = Lifecycle.UNCONFIGURED

    def handle_error(self) -> Lifecycle:
        """Run :meth:`on_error`; UNCONFIGURED if it made the hardware safe, else FINALIZED."""
        try:
            self.on_error()
        except Exception as exc:
            self.last_error = str(exc)
            self._state = Lifecycle.FINALIZED
        else:
            self._state = Lifecycle.UNCONFIGURED
        return self._state

    def shutdown(self) -> None:
        """Any state -> FINALIZED, leaving the hardware safe as far as it still answers."""
        if self._state is not Lifecycle.FINALIZED and self._state is not Lifecycle.UNCONFIGURED:
            try:
                self.on_error()
            except HardwareError as exc:
                self.last_error = str(exc)
        self._state = Lifecycle.FINALIZED

    def request_deactivate(self, reason: str) -> None:
        """Make the next :meth:`write` return DEACTIVATE (a backend's own stop request)."""
        self._deactivate_reason = reason

    # -- per cycle -----------------------------------------------------------------------------
    @property
    def positions(self) -> Array:
        """Slider positions of the last read [m] (read-only view, updated in place)."""
        return self.encoders.positions

    @property
    def raw_counts(self) -> tuple[int, int, int]:
        """The counters' raw values of the last read [count] (for recording)."""
        r = self._raw
        return (r[0], r[1], r[2])

    @property
    def max_count_step(self) -> int:
        """Largest |count change| of any encoder in the last read [count]."""
        return self.encoders.max_step

    @property
    def command(self) -> Array:
        """Commanded volts, as last set [V] (read-only copy)."""
        return self._command.copy()

    @property
    def output(self) -> Array:
        """Volts last written to the DAC, after signs and clipping [V] (read-only copy)."""
        return self._output.copy()

    @property
    def homed(self) -> bool:
        """Whether the encoder offsets were set since the last configure."""
        return self.encoders.homed

    def home_to(self, positions: npt.ArrayLike) -> None:
        """Set the encoder offsets so that the last reading is ``positions`` [m] (homing)."""
        self.encoders.home_to(positions)

    def set_command(self, volts: Sequence[float] | npt.NDArray[np.float64]) -> None:
        """Set the three commanded volts for the next :meth:`write` [V] (copied)."""
        c = self._command
        c[0], c[1], c[2] = volts[0], volts[1], volts[2]

    def read(self, t: float, dt: float) -> Status:
        """Read the encoders. Never raises.

        Args:
            t: time of this cycle [s].
            dt: measured period since the previous cycle [s].
        """
        if self._state is not Lifecycle.ACTIVE and self._state is not Lifecycle.INACTIVE:
            return self._fail(f"read in state {self._state.value}: configure first")
        try:
            self._read_counts(self._raw)
        except Exception as exc:  # the loop must never see an exception from a backend
            return self._fail(f"read: {exc}")
        self.encoders.update(self._raw)
        return Status.OK

    def write(self, t: float, dt: float) -> Status:
        """Write the command (0 V unless ACTIVE). Never raises.

        A non-finite command on a channel, or a period longer than ``hardware.watchdog``,
        writes 0 V on every channel and returns ERROR.

        Args:
            t: time of this cycle [s].
            dt: measured period since the previous cycle [s].
        """
        state = self._state
        if state is not Lifecycle.ACTIVE and state is not Lifecycle.INACTIVE:
            return self._fail(f"write in state {state.value}: configure first")
        out = self._output
        problem = None
        if state is Lifecycle.ACTIVE:
            problem = self._fill_output(dt)
        else:
            out[0] = out[1] = out[2] = 0.0
        try:
            self._write_volts(out)
            self._toggle_watchdog()
        except Exception as exc:
            return self._fail(f"write: {exc}")
        self._brake_clock += dt
        if problem is not None:
            return self._fail(problem)
        if self._deactivate_reason is not None:
            return Status.DEACTIVATE
        return Status.OK

    # -- helpers -------------------------------------------------------------------------------
    def _fill_output(self, dt: float) -> str | None:
        # The clip below is a guard (see the module docstring): on the normal path the
        # command is already inside [lo, hi] and it changes nothing.
        out, cmd, signs, lo, hi = self._output, self._command, self._dac_signs, self._v_lo, self._v_hi
        if dt > self._watchdog:
            out[0] = out[1] = out[2] = 0.0
            return f"watchdog: period {dt:.6g} s > hardware.watchdog {self._watchdog:g} s, 0 V written"
        for i in range(3):
            v = float(cmd[i])
            if not math.isfinite(v):
                out[0] = out[1] = out[2] = 0.0
                return f"non-finite command {v} V on slider {i + 1}, 0 V written"
            v *= signs[i]
            out[i] = lo if v < lo else hi if v > hi else v
        return None

    def _amplifiers_to(self, enabled: bool) -> None:
        self._set_amplifiers(enabled)
        self._amplifiers = enabled

    def _brakes_to(self, engaged: bool) -> None:
        if not self._has_brakes:
            return
        if engaged != self._brakes_engaged:
            self._brake_clock = 0.0
        self._set_brakes(engaged)
        self._brakes_engaged = engaged

    def _fail(self, message: str) -> Status:
        self.last_error = message
        self.error_count += 1
        return Status.ERROR

    def _require(self, state: Lifecycle, transition: str) -> None:
        if self._state is not state:
            raise HardwareError(f"{type(self).__name__}.{transition}() needs state {state.value}, "
                                f"is {self._state.value}")

    def _transition(self, hook: Callable[[], object], name: str) -> None:
        try:
            hook()
        except Exception as exc:
            self.last_error = f"{name}: {exc}"
            if isinstance(exc, HardwareError):
                raise
            raise HardwareError(f"{type(self).__name__}.{name} failed: {exc}") from exc

    def _safe_close(self) -> None:
        try:
            self._close()
        except Exception:  # configure already failed; its error is the one to report
            pass
