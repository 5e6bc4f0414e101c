"""The safety supervisor: operating states, their allowed transitions, limits and e-stop.

States and what the output may do in each:

========  ==============================================================  =========
state     meaning                                                         output
========  ==============================================================  =========
idle      amplifiers off; homed or not                                    0 V, off
homing    a homing procedure sets the encoder offsets                     on
ready     homed, amplifiers on, holding the pose                          on
running   a controller follows a trajectory or a jog                      on
parking   moving to the parked pose at the bottom of the stroke          on
fault     a limit or the hardware failed; waits for reset()               0 V, off (1)
estop     latched emergency stop; waits for the cause to clear + reset()  0 V, off (1)
========  ==============================================================  =========

(1) Stop categories (IEC 60204-1): a latch in category 0 cuts the output at once; in category
1 (:attr:`Supervisor.braking`) the state is latched all the same (commands refused, reset
needed) but the output stays on while the loop brakes the robot to rest, until the loop calls
:meth:`Supervisor.end_braking` (at rest and brakes engaged, or the braking time is up). The
category of a latch is the configured one (``estop_category``, ``fault_category``) when it
comes from ready, running or parking with homed encoders, and 0 otherwise or for a cause in
:data:`CATEGORY_0_CAUSES`. While braking, only the limits in :data:`CATEGORY_0_CAUSES` are
checked, and each switches to category 0 at once, as does an e-stop with ``category=0``.

:data:`TRANSITIONS` is the table of allowed moves; :meth:`Supervisor.request` refuses any
other (with the reason). ``fault`` is entered through a broken limit or :meth:`fault`,
``estop`` through an e-stop-severity limit or :meth:`estop` from *any* state (also from
estop itself, which re-latches). Both are left only by :meth:`reset`, which is refused while
the last cycle still broke a limit or a held cause (:meth:`hold`, e.g. an e-stop input or
an unconfigured card) is active.

With the output off (idle, or a latched state not braking) a slider below the lower hard
stroke latches nothing: an unpowered platform lands on its lower stops, and the stops'
compliance lets it read past them for a moment; reset is refused until it reads within.

Reset rule: reset always leads to ``idle`` (amplifiers stay off until the operator enables
them). The homing is kept unless the latched cause makes the positions doubtful
(:data:`UNHOMING_CAUSES`: encoder jump, hard stroke, hardware): then the homing is void from
the moment of the latch, and the robot must be homed again before it may leave idle for
ready.

The loop each cycle, after the control law::

    out = cycle.step(t, dt, sliders, ref)   # the law's forces + saturation flags -> volts
    violation = supervisor.update(t, dt, sliders, velocity, out.volts, saturated=out.saturated,
                                  count_step=hw.max_count_step, reference=s_ref, pose_code=code)
    hw.set_command(supervisor.gate(out.volts))   # 0 V the same cycle a limit breaks
    hw.write(t, dt)
    if hw.state is Lifecycle.ACTIVE and not supervisor.amplifiers_enabled:
        hw.deactivate()                      # amplifiers off
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

import numpy as np
import numpy.typing as npt

from server.control.safety.limits import LimitChecker, Limits, Violation
from server.errors import SafetyError

__all__ = [
    "CATEGORY_0_CAUSES",
    "Decision",
    "OUTPUT_STATES",
    "SafetyEvent",
    "SafetyState",
    "Supervisor",
    "TRANSITIONS",
    "UNHOMING_CAUSES",
]

Array = npt.NDArray[np.float64]


class SafetyState(str, enum.Enum):  # noqa: UP042 - StrEnum would change str() and format() of a state
    """Operating state of the robot (the value is what the console and the recorder show)."""

    IDLE = "idle"
    HOMING = "homing"
    READY = "ready"
    RUNNING = "running"
    PARKING = "parking"
    FAULT = "fault"
    ESTOP = "estop"

    @property
    def code(self) -> int:
        """Small integer for the state channel and run files (index in declaration order)."""
        return _CODES[self]


_CODES = {s: i for i, s in enumerate(SafetyState)}

TRANSITIONS: Mapping[SafetyState, frozenset[SafetyState]] = MappingProxyType({
    SafetyState.IDLE: frozenset({SafetyState.HOMING, SafetyState.READY, SafetyState.FAULT, SafetyState.ESTOP}),
    SafetyState.HOMING: frozenset({SafetyState.IDLE, SafetyState.READY, SafetyState.FAULT, SafetyState.ESTOP}),
    SafetyState.READY: frozenset({SafetyState.IDLE, SafetyState.HOMING, SafetyState.RUNNING, SafetyState.PARKING,
                                  SafetyState.FAULT, SafetyState.ESTOP}),
    SafetyState.RUNNING: frozenset({SafetyState.READY, SafetyState.PARKING, SafetyState.FAULT, SafetyState.ESTOP}),
    SafetyState.PARKING: frozenset({SafetyState.IDLE, SafetyState.READY, SafetyState.FAULT, SafetyState.ESTOP}),
    SafetyState.FAULT: frozenset({SafetyState.IDLE, SafetyState.ESTOP}),
    SafetyState.ESTOP: frozenset({SafetyState.IDLE}),
})
"""Allowed transitions. Leaving fault/estop for idle is reset()'s alone; ready, running and
parking also need the encoders homed."""

OUTPUT_STATES: frozenset[SafetyState] = frozenset({SafetyState.HOMING, SafetyState.READY, SafetyState.RUNNING,
                                                    SafetyState.PARKING})
"""States in which the output reaches the enabled amplifiers."""

UNHOMING_CAUSES: frozenset[str] = frozenset({"encoder_jump", "hard_stroke", "hardware"})
"""Latched causes after which the positions are doubtful and homing must be repeated."""

CATEGORY_0_CAUSES: frozenset[str] = frozenset({"encoder_jump", "hard_stroke", "hardware", "non_finite_output",
                                               "estop_input"})
"""Causes that always stop in category 0: the positions or the output cannot be trusted to
brake with (or the e-stop input was pressed), so the power goes off at once."""

_BRAKABLE = frozenset({SafetyState.READY, SafetyState.RUNNING, SafetyState.PARKING})
_NEEDS_HOMED = frozenset({SafetyState.READY, SafetyState.RUNNING, SafetyState.PARKING})
_LATCHED = frozenset({SafetyState.FAULT, SafetyState.ESTOP})
_SOFT_STATES = frozenset({SafetyState.READY, SafetyState.RUNNING})


@dataclass(frozen=True, slots=True)
class Decision:
    """Answer to a transition request: accepted, or refused with the reason (truthy if accepted)."""

    accepted: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.accepted


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    """Something the supervisor did or refused, for the log, the console and the run file."""

    t: float
    kind: Literal["transition", "violation", "refused", "reset"]
    source: SafetyState
    target: SafetyState
    message: str
    violation: Violation | None = None


class Supervisor:
    """The state machine, the per-cycle limit check and the output gate.

    Args:
        limits: the bounds (:meth:`Limits.from_params`).
        estop_category, fault_category: IEC 60204-1 stop category (0 or 1) of an e-stop and
            of a fault (``safety.estop_category``, ``safety.fault_category``).
        on_event: called with every :class:`SafetyEvent` (must not block: it runs in the loop).
        history: how many events :attr:`events` keeps.
    """

    def __init__(self, limits: Limits, *, estop_category: int = 0, fault_category: int = 0,
                 on_event: Callable[[SafetyEvent], None] | None = None, history: int = 256) -> None:
        for name, value in (("estop_category", estop_category), ("fault_category", fault_category)):
            if value not in (0, 1) or isinstance(value, bool):
                raise SafetyError(f"{name} must be the stop category 0 or 1, got {value!r}", reason=name)
        self._categories = {SafetyState.ESTOP: int(estop_category), SafetyState.FAULT: int(fault_category)}
        self._braking = False
        self.checker = LimitChecker(limits)
        self._state = SafetyState.IDLE
        self._homed = False
        self._cause = ""
        self._cause_violation: Violation | None = None
        self._last_violation: Violation | None = None
        self._held: dict[str, str] = {}
        self._on_event = on_event
        self.events: deque[SafetyEvent] = deque(maxlen=history)
        self._zeros = np.zeros(3)
        self._zeros.setflags(write=False)

    # -- state -------------------------------------------------------------------------------
    @property
    def state(self) -> SafetyState:
        return self._state

    @property
    def homed(self) -> bool:
        return self._homed

    @property
    def cause(self) -> str:
        """What latched fault/estop ("" otherwise)."""
        return self._cause

    @property
    def braking(self) -> bool:
        """A category-1 stop is in progress: latched, but the output stays on to brake."""
        return self._braking

    @property
    def output_enabled(self) -> bool:
        """Whether commanded volts may reach the DAC this cycle."""
        return self._braking or self._state in OUTPUT_STATES

    @property
    def amplifiers_enabled(self) -> bool:
        """Whether the amplifiers should be enabled (the loop makes the hardware follow)."""
        return self._braking or self._state in OUTPUT_STATES

    @property
    def last_violation(self) -> Violation | None:
        """The violation the latest :meth:`update` found (None if the cycle was clean)."""
        return self._last_violation

    def set_homed(self, homed: bool = True) -> None:
        """Record that the encoders were homed (or no longer are)."""
        self._homed = bool(homed)

    # -- transitions -----------------------------------------------------------------------------
    def request(self, target: SafetyState, *, t: float = math.nan, reason: str = "") -> Decision:
        """Move to ``target`` if the table allows it; refused requests are recorded too."""
        target = SafetyState(target)
        refusal = self._refusal(target)
        if refusal:
            self._record(SafetyEvent(t, "refused", self._state, target, refusal))
            return Decision(False, refusal)
        self._enter(target, t, reason or "requested")
        return Decision(True)

    def require(self, target: SafetyState, *, t: float = math.nan, reason: str = "") -> None:
        """Like :meth:`request` but raises :class:`SafetyError` when refused."""
        decision = self.request(target, t=t, reason=reason)
        if not decision:
            raise SafetyError(f"transition {self._state.value} -> {SafetyState(target).value} refused: "
                              f"{decision.reason}", reason=decision.reason)

    def estop(self, cause: str, message: str = "", *, t: float = math.nan, category: int | None = None) -> None:
        """Latch the e-stop from any state (category 0: 0 V, amplifiers off; 1: :attr:`braking`).

        Args:
            cause: short name ("operator", "estop_input", a limit name...).
            message: details for the event ("" uses the cause).
            category: 0 forces a category-0 stop (also ending a braking); None: the configured one.
        """
        self._latch(SafetyState.ESTOP, cause, None, t, message, category)

    def fault(self, cause: str, message: str = "", *, t: float = math.nan, category: int | None = None) -> None:
        """Enter fault (e.g. cause "hardware" with the backend's last_error); an e-stop stays one."""
        if self._state is not SafetyState.ESTOP:
            self._latch(SafetyState.FAULT, cause, None, t, message, category)
        elif category == 0 or cause in CATEGORY_0_CAUSES:
            self.end_braking(f"{cause}: {message or cause}", t=t)

    def end_braking(self, reason: str, *, t: float = math.nan) -> None:
        """End a category-1 stop: the output goes off now (at rest, time up, or category 0)."""
        if self._braking:
            self._braking = False
            self._record(SafetyEvent(t, "transition", self._state, self._state,
                                     f"category-1 stop ended, power off: {reason}"))

    def hold(self, cause: str, message: str = "") -> None:
        """Keep ``cause`` active: reset is refused until :meth:`release` (e.g. an e-stop input)."""
        self._held[cause] = message or cause

    def release(self, cause: str) -> None:
        """The held ``cause`` has cleared."""
        self._held.pop(cause, None)

    def reset(self, *, t: float = math.nan) -> Decision:
        """Leave fault/estop for idle once the cause has cleared (see the module's reset rule)."""
        if self._state not in _LATCHED:
            return self._refuse(SafetyState.IDLE, t, f"reset only leaves fault or estop, state is {self._state.value}")
        if self._braking:
            return self._refuse(SafetyState.IDLE, t,
                                "a category-1 stop is still braking the robot to rest: wait for power off")
        if self._held:
            message = next(iter(self._held.values()))
            return self._refuse(SafetyState.IDLE, t, f"cause still active: {message}")
        if self._last_violation is not None:
            return self._refuse(SafetyState.IDLE, t, f"limit still broken: {self._last_violation.message}")
        source = self._state
        self._state = SafetyState.IDLE
        self.checker.disarm()
        self._record(SafetyEvent(t, "reset", source, SafetyState.IDLE, f"reset after {self._cause}"))
        self._cause, self._cause_violation = "", None
        return Decision(True)

    # -- per cycle -------------------------------------------------------------------------------
    def update(self, t: float, dt: float, sliders: Array, velocity: Array, volts: Array, *,
               saturated: npt.NDArray[np.bool_] | None = None, count_step: int = 0,
               reference: Array | None = None, pose_code: int | None = None) -> Violation | None:
        """Check this cycle's values; on a violation fault or e-stop at once. Returns it or None.

        Args:
            t: time of the cycle [s]; dt: measured period [s].
            sliders: measured heights [m]; velocity: estimated slider velocity ṡ [m/s].
            volts: the command [V] (before :meth:`gate`; checked to be finite).
            saturated: the law's saturation flags this cycle (``ControlOutput.saturated``),
                counted by the ``saturation_time`` limit; None: no slider saturated.
            count_step: largest |count change| of an encoder this cycle [count].
            reference: slider references [m] when a reference is followed (running, parking).
            pose_code: workspace reason code of the measured pose (0: inside); None skips.
        """
        state = self._state
        if self._braking:
            return self._update_braking(t, dt, sliders, velocity, volts, count_step)
        active = state in OUTPUT_STATES
        soft = state in _SOFT_STATES
        if not soft:
            self.checker.disarm()
        v = self.checker.check(dt, sliders, velocity, volts, count_step, saturated=saturated,
                               positions_valid=self._homed and state is not SafetyState.HOMING, soft=soft,
                               output_active=active, reference=reference if active else None,
                               pose_code=pose_code)
        self._last_violation = v
        if v is not None and not active and v.limit == "hard_stroke" and v.value < v.bound:
            # Unpowered, the platform lands on (and bounces off) its lower stops: nothing to cut,
            # no reason to doubt the encoders. Reset waits until it reads within the tolerance.
            return v
        if v is not None and (state not in _LATCHED or (v.severity == "estop" and state is SafetyState.FAULT)):
            self._latch(SafetyState.ESTOP if v.severity == "estop" else SafetyState.FAULT, v.limit, v, t)
        return v

    def gate(self, volts: Array) -> Array:
        """``volts`` if the output is enabled in the current state, else 0 V (read-only zeros)."""
        return volts if self._braking or self._state in OUTPUT_STATES else self._zeros

    def _update_braking(self, t: float, dt: float, sliders: Array, velocity: Array, volts: Array,
                        count_step: int) -> Violation | None:
        """While braking: only the category-0 limits count, and each ends the braking at once."""
        v = self.checker.check(dt, sliders, velocity, volts, count_step, positions_valid=self._homed, soft=False,
                               output_active=True, reference=None, pose_code=None)
        if v is not None and v.limit not in CATEGORY_0_CAUSES:
            v = None  # speed, saturation: the braking reference and its time bound deal with them
        self._last_violation = v
        if v is not None:
            estop = v.severity == "estop" or self._state is SafetyState.ESTOP
            target = SafetyState.ESTOP if estop else SafetyState.FAULT
            self._latch(target, v.limit, v, t, category=0)
        return v

    # -- helpers ---------------------------------------------------------------------------------
    def _refusal(self, target: SafetyState) -> str:
        source = self._state
        if target is source:
            return f"already {source.value}"
        if source in _LATCHED and target is SafetyState.IDLE:
            return f"leaving {source.value} needs reset() (cause: {self._cause})"
        if target in _LATCHED:
            return f"enter {target.value} through fault() or estop(), not request()"
        if target not in TRANSITIONS[source]:
            allowed = ", ".join(sorted(s.value for s in TRANSITIONS[source]))
            return f"{source.value} -> {target.value} is not allowed (from {source.value}: {allowed})"
        if target in _NEEDS_HOMED and not self._homed:
            return f"{target.value} needs homed encoders: home first"
        return ""

    def _refuse(self, target: SafetyState, t: float, reason: str) -> Decision:
        self._record(SafetyEvent(t, "refused", self._state, target, reason))
        return Decision(False, reason)

    def _latch(self, target: SafetyState, cause: str, violation: Violation | None, t: float,
               message: str = "", category: int | None = None) -> None:
        source = self._state
        category = self._categories[target] if category is None else category
        if cause in CATEGORY_0_CAUSES or cause in UNHOMING_CAUSES:
            category = 0
        if self._braking:
            self._braking = category == 1  # a braking goes on, unless this latch is category 0
        else:
            self._braking = category == 1 and source in _BRAKABLE and self._homed
        self._state = target
        self._cause, self._cause_violation = cause, violation
        if cause in UNHOMING_CAUSES:
            self._homed = False
        self.checker.disarm()
        message = violation.message if violation is not None else (message or cause)
        self._record(SafetyEvent(t, "violation" if violation is not None else "transition", source, target,
                                 message, violation))

    def _enter(self, target: SafetyState, t: float, reason: str) -> None:
        source = self._state
        self._state = target
        if target not in _SOFT_STATES:
            self.checker.disarm()
        self._record(SafetyEvent(t, "transition", source, target, reason))

    def _record(self, event: SafetyEvent) -> None:
        self.events.append(event)
        if self._on_event is not None:
            self._on_event(event)
