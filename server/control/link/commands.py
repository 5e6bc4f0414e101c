"""Commands from the front end to the control loop, and the loop's answers.

Each command is a small frozen dataclass that validates itself (on construction and again in
the loop, because unpickling skips ``__init__``) and carries an ``id``. The front end sends
them through a :class:`CommandChannel`; the loop drains the queue *between* cycles, never
blocking, and answers every command with an :class:`Ack` or a :class:`Reject` saying why.

The heartbeat has its own slot in shared memory (:meth:`server.control.link.shm.SharedState.beat`,
no queue traffic at high rate); :class:`Heartbeat` is for front ends without it.
"""

from __future__ import annotations

import dataclasses
import itertools
import multiprocessing as mp
import queue
import reprlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from server.control.link.status import LoopStatus
from server.control.trajectories.sources import SliderGoal
from server.errors import CommandError

__all__ = [
    "Ack",
    "COMMANDS",
    "Command",
    "CommandChannel",
    "Disable",
    "ESTOP_CAUSE_BYTES",
    "EStop",
    "Enable",
    "Heartbeat",
    "Home",
    "ID_RANGE",
    "INJECTABLE_FAULTS",
    "InjectFault",
    "Jog",
    "Park",
    "Reject",
    "Reply",
    "Reset",
    "RunTrajectory",
    "SelectController",
    "SetGains",
    "StatusQuery",
    "StatusReply",
    "Stop",
    "check",
    "estop_cause",
    "show",
]

_MAX_NAME = 64
_MAX_GAINS = 16


_MAX_MAGNITUDE = 1e300
"""Largest magnitude of a number in a command (a bigger int cannot become a float)."""
_MAX_TEXT = 2048
"""Longest message or reason of an answer [characters] (a longer one is cut)."""
ID_RANGE = (-(1 << 63), 1 << 63)
"""Command ids are integers in [low, high): what an answer can carry back (int64)."""
ESTOP_CAUSE_BYTES = 96
"""Longest e-stop cause kept (UTF-8 bytes; as the shared e-stop word; a longer one is cut)."""
_SHOW = reprlib.Repr()
_SHOW.maxstring = _SHOW.maxother = 40


def show(value: Any) -> str:
    """A short, safe rendering of any value for a message (never the whole of a huge one)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > _MAX_MAGNITUDE:
        return f"an integer of {value.bit_length()} bits"
    try:
        return _SHOW.repr(value)[:80]
    except Exception:  # a value whose repr fails is named by its type
        return f"a {type(value).__name__}"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _finite(value: Any, field: str, unit: str) -> float:
    """``value`` as a float: a real number (not a bool), finite, within ±1e300."""
    if not _is_number(value) or not abs(value) <= _MAX_MAGNITUDE:
        raise CommandError(f"{field} must be a finite number [{unit}] within ±{_MAX_MAGNITUDE:g}, got {show(value)}")
    return float(value)


def _real(value: Any, field: str, unit: str) -> float:
    """``value`` as a float: a real number (not a bool) within ±1e300, or NaN/inf (for the receiver to judge)."""
    if not _is_number(value) or (isinstance(value, int) and abs(value) > _MAX_MAGNITUDE):
        raise CommandError(f"{field} must be a number [{unit}] within ±{_MAX_MAGNITUDE:g}, got {show(value)}")
    return float(value)


def _vector3(value: Any, field: str, unit: str, *, number: Callable[[Any, str, str], float] = _finite,
             ) -> tuple[float, float, float]:
    if not isinstance(value, (tuple, list)) or len(value) != 3:
        what = "finite numbers" if number is _finite else "numbers"
        raise CommandError(f"{field} must be 3 {what} [{unit}] (a tuple), got {show(value)}")
    return tuple(number(v, field, unit) for v in value)  # type: ignore[return-value]


def _name(value: Any, field: str) -> str:
    if not isinstance(value, str) or not value or len(value) > _MAX_NAME:
        raise CommandError(f"{field} must be a non-empty string of at most {_MAX_NAME} characters, got {show(value)}")
    return value


def _integer(value: Any, field: str, unit: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value < high:
        raise CommandError(f"{field} must be an integer [{unit}] in [{low}, {high}), got {show(value)}")
    return value


def estop_cause(cause: object) -> str:
    """Any value as an e-stop cause: text, cut to :data:`ESTOP_CAUSE_BYTES` UTF-8 bytes;
    ``None`` and ``""`` become ``"operator"`` (an e-stop is never refused for its cause)."""
    if cause is None or (isinstance(cause, str) and not cause):
        return "operator"
    try:
        text = cause if isinstance(cause, str) else str(cause)
    except Exception:  # str() of a huge int or a broken object
        text = show(cause)
    return text[:ESTOP_CAUSE_BYTES].encode("utf-8", "replace")[:ESTOP_CAUSE_BYTES].decode("utf-8", "ignore") \
        or "operator"


@dataclass(frozen=True, kw_only=True)
class Command:
    """Base of every command: ``id`` (assigned by :meth:`CommandChannel.send` when < 0)."""

    id: int = -1
    kind: ClassVar[str] = "command"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`CommandError` naming the field, unit and bound of a bad value.

        Types are checked before anything else, so a value of any type, size or shape is
        refused with this error and nothing else (no comparison of an array, no float of a
        huge int, no echo of a megabyte).
        """
        _integer(self.id, f"{self.kind}.id", "", *ID_RANGE)


@dataclass(frozen=True, kw_only=True)
class SelectController(Command):
    """Switch to the controller registered as ``name`` (bumplessly, between cycles)."""

    name: str
    kind: ClassVar[str] = "controller"

    def validate(self) -> None:
        super().validate()
        _name(self.name, "controller.name")


@dataclass(frozen=True, kw_only=True)
class SetGains(Command):
    """New gains of the running controller: name -> one value per slider (units per the law's gain spec).

    The command checks the form (identifier names, three real numbers each); the running law
    checks the values against its gain spec (finite, within bounds: InvalidGain names the
    gain, its unit and the bound), so a NaN is refused by the law with the gain's unit.
    """

    gains: tuple[tuple[str, tuple[float, float, float]], ...]
    kind: ClassVar[str] = "gains"

    @classmethod
    def of(cls, gains: Mapping[str, float | tuple[float, float, float]], *, id: int = -1) -> SetGains:
        """Build from a mapping; scalars are spread to the three sliders."""
        if not isinstance(gains, Mapping) or not gains or len(gains) > _MAX_GAINS:
            raise CommandError(f"gains must be a non-empty mapping name -> value (at most {_MAX_GAINS}), "
                               f"got {show(gains)}")
        items = []
        for name, value in gains.items():
            if not isinstance(name, str):
                raise CommandError(f"gain name {show(name)} must be an identifier")
            vec = (value, value, value) if _is_number(value) else value
            if not isinstance(vec, (tuple, list)) and hasattr(vec, "tolist"):  # a numpy array
                vec = vec.tolist()
            items.append((name, _vector3(vec, f"gains.{name}", "gain unit", number=_real)))
        return cls(gains=tuple(sorted(items)), id=id)

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.gains, (tuple, list)) or not self.gains or len(self.gains) > _MAX_GAINS:
            raise CommandError(f"gains must be a non-empty tuple of at most {_MAX_GAINS} (name, (v1, v2, v3)); "
                               f"use SetGains.of(mapping), got {show(self.gains)}")
        for item in self.gains:
            if not (isinstance(item, (tuple, list)) and len(item) == 2):
                raise CommandError(f"gains entry {show(item)} must be (name, (v1, v2, v3))")
            name, value = item
            if not (isinstance(name, str) and name.isidentifier() and len(name) <= _MAX_NAME):
                raise CommandError(f"gains: gain name {show(name)} must be an identifier")
            _vector3(value, f"gains.{name}", "gain unit", number=_real)

    def as_dict(self) -> dict[str, tuple[float, float, float]]:
        """name -> per-slider values."""
        return dict(self.gains)


@dataclass(frozen=True, kw_only=True)
class RunTrajectory(Command):
    """Follow a planned trajectory, or move the sliders to a goal: exactly one of ``plan``,
    ``goal`` (what crosses the socket) and ``trajectory`` (in-process only) is set.

    Attributes:
        plan: name of a shared-memory plan segment (:mod:`server.control.link.plan_shm`,
            ``prs3_plan_<hex>``) holding the planned joint trajectory; the loop copies and
            checks it before playing it (:meth:`LoopClient.run_trajectory` writes one).
        goal: a slider-space move to a goal (:class:`SliderGoal`).
        trajectory: a trajectory object with ``duration`` and ``evaluate`` (in-process use:
            tests and :meth:`ControlLoop.submit`; it never crosses the socket).
        description: short text for the console and the run file's metadata.
    """

    plan: str = ""
    goal: SliderGoal | None = None
    trajectory: Any = None
    description: str = ""
    kind: ClassVar[str] = "trajectory"

    def validate(self) -> None:
        super().validate()
        given = [n for n, v in (("plan", self.plan), ("goal", self.goal), ("trajectory", self.trajectory))
                 if v is not None and not (isinstance(v, str) and not v)]
        if len(given) != 1:
            raise CommandError(f"trajectory: exactly one of plan, goal and trajectory must be given, got "
                               f"{', '.join(given) or 'none'}")
        if not isinstance(self.description, str) or len(self.description) > 256:
            raise CommandError("trajectory.description must be a string of at most 256 characters")
        if self.plan:
            from server.control.link.plan_shm import check_plan_name

            check_plan_name(self.plan)
        elif self.goal is not None:
            g = self.goal
            if not isinstance(g, SliderGoal):
                raise CommandError(f"trajectory.goal must be a SliderGoal, got {type(g).__name__}")
            _vector3(g.goal, "trajectory.goal.goal", "m")
            for name, unit in (("duration", "s"), ("max_speed", "m/s"), ("max_accel", "m/s^2")):
                if not _finite(getattr(g, name), f"trajectory.goal.{name}", unit) > 0.0:
                    raise CommandError(f"trajectory.goal.{name} must be > 0 [{unit}], got {getattr(g, name)!r}")
        else:
            duration = getattr(self.trajectory, "duration", None)
            if not callable(getattr(self.trajectory, "evaluate", None)) or duration is None:
                raise CommandError(f"trajectory must have .duration [s] and .evaluate(t), got "
                                   f"{type(self.trajectory).__name__}")
            if _finite(duration, "trajectory.duration", "s") <= 0.0:
                raise CommandError(f"trajectory.duration must be > 0 [s], got {duration!r}")


@dataclass(frozen=True, kw_only=True)
class Jog(Command):
    """Jog at ``rates`` (heave [m/s], roll [rad/s], pitch [rad/s]); repeat it to keep going, zeros stop."""

    rates: tuple[float, float, float]
    kind: ClassVar[str] = "jog"

    def validate(self) -> None:
        super().validate()
        _vector3(self.rates, "jog.rates", "m/s, rad/s, rad/s")


@dataclass(frozen=True, kw_only=True)
class Home(Command):
    """Home the encoders: at the hard stops, or at a known pose the operator has confirmed."""

    method: Literal["hard_stop", "known_pose"] = "hard_stop"
    sliders: tuple[float, float, float] | None = None
    """Known slider heights [m] (known_pose only; None: the parked pose)."""
    confirmed: bool = False
    """The operator confirmed that the robot stands at the known pose (required for known_pose)."""
    kind: ClassVar[str] = "home"

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.method, str) or self.method not in ("hard_stop", "known_pose"):
            raise CommandError(f"home.method must be one of 'hard_stop', 'known_pose', got {show(self.method)}")
        if not isinstance(self.confirmed, bool):
            raise CommandError(f"home.confirmed must be True or False, got {show(self.confirmed)}")
        if self.method == "known_pose" and self.confirmed is not True:
            raise CommandError("home.method 'known_pose' needs confirmed=True: the operator must confirm the pose")
        if self.sliders is not None:
            if self.method != "known_pose":
                raise CommandError("home.sliders is only for method 'known_pose'")
            _vector3(self.sliders, "home.sliders", "m")


@dataclass(frozen=True, kw_only=True)
class Park(Command):
    """Move to the parked pose and switch the amplifiers off."""

    kind: ClassVar[str] = "park"


@dataclass(frozen=True, kw_only=True)
class Enable(Command):
    """Amplifiers on, hold the current pose (idle -> ready)."""

    kind: ClassVar[str] = "enable"


@dataclass(frozen=True, kw_only=True)
class Disable(Command):
    """Amplifiers off (ready -> idle)."""

    kind: ClassVar[str] = "disable"


@dataclass(frozen=True, kw_only=True)
class Stop(Command):
    """End the trajectory or jog and hold where the robot is (running -> ready)."""

    kind: ClassVar[str] = "stop"


@dataclass(frozen=True, kw_only=True)
class EStop(Command):
    """Emergency stop: latch estop (0 V, amplifiers off).

    Never refused: any ``cause`` becomes text (:func:`estop_cause`: ``None`` and ``""`` are
    ``"operator"``, cut to 96 UTF-8 bytes) on construction, and :func:`check` carries out an
    e-stop whatever its fields hold. :meth:`LoopClient.estop` also writes the shared e-stop
    word first, which no queue delays.
    """

    cause: str = "operator"
    kind: ClassVar[str] = "estop"

    def __post_init__(self) -> None:
        object.__setattr__(self, "cause", estop_cause(self.cause))
        if not (isinstance(self.id, int) and not isinstance(self.id, bool) and ID_RANGE[0] <= self.id < ID_RANGE[1]):
            object.__setattr__(self, "id", -1)

    @classmethod
    def of(cls, cause: object = "operator", id: object = -1) -> EStop:
        """An e-stop from any cause and id (a bad id becomes -1): never refused."""
        return cls(cause=cause, id=id)  # type: ignore[arg-type]  # both coerced in __post_init__

    def validate(self) -> None:
        """Nothing to refuse (see the class): the cause is coerced, a bad id answered as -1."""


@dataclass(frozen=True, kw_only=True)
class Reset(Command):
    """Clear a fault or a released e-stop (to idle)."""

    kind: ClassVar[str] = "reset"


@dataclass(frozen=True, kw_only=True)
class Heartbeat(Command):
    """The front end is alive (its monotonic time ``t`` [s])."""

    t: float
    kind: ClassVar[str] = "heartbeat"

    def validate(self) -> None:
        super().validate()
        _finite(self.t, "heartbeat.t", "s")


@dataclass(frozen=True, kw_only=True)
class StatusQuery(Command):
    """Ask for :meth:`~server.control.runtime.loop.ControlLoop.status`: answered by a :class:`StatusReply`."""

    kind: ClassVar[str] = "status"


INJECTABLE_FAULTS = ("encoder_jump", "read", "write", "none")


@dataclass(frozen=True, kw_only=True)
class InjectFault(Command):
    """Test hook: make the hardware misbehave from the next cycle on (accepted only by a loop
    started with ``LoopOptions(test_hooks=True)``; rejected with that reason otherwise).

    Attributes:
        fault: ``"encoder_jump"``: encoder ``channel`` reads ``counts`` off from the next read
            on (a noisy line, lost counts; any backend). ``"read"`` / ``"write"``: the card stops
            answering reads / writes (sim backend). ``"none"``: undo both.
        counts: size of the jump [count].
        channel: encoder 0, 1 or 2.
    """

    fault: str
    counts: int = 200_000
    channel: int = 1
    kind: ClassVar[str] = "inject"

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.fault, str) or self.fault not in INJECTABLE_FAULTS:
            raise CommandError(f"inject.fault must be one of {', '.join(INJECTABLE_FAULTS)}, got {show(self.fault)}")
        _integer(self.counts, "inject.counts", "count", -(1 << 31), 1 << 31)
        if isinstance(self.channel, bool) or not isinstance(self.channel, int) or self.channel not in (0, 1, 2):
            raise CommandError(f"inject.channel must be one of 0, 1, 2, got {show(self.channel)}")


COMMANDS: Mapping[str, type[Command]] = {c.kind: c for c in (
    SelectController, SetGains, RunTrajectory, Jog, Home, Park, Enable, Disable, Stop, EStop, Reset, Heartbeat,
    StatusQuery, InjectFault)}
"""Every command class by its ``kind``."""


def _cut(text: Any) -> str:
    text = text if isinstance(text, str) else show(text)
    return text if len(text) <= _MAX_TEXT else text[:_MAX_TEXT - 3] + "..."


@dataclass(frozen=True)
class Ack:
    """The command was accepted (and carried out or started); ``message`` may say how (cut to 2048 characters)."""

    id: int
    kind: str
    message: str = ""
    accepted: ClassVar[bool] = True
    reply: ClassVar[str] = "ack"

    def __post_init__(self) -> None:
        object.__setattr__(self, "message", _cut(self.message))


@dataclass(frozen=True)
class Reject:
    """The command was refused; ``reason`` says why (state, limit, malformed field; cut to 2048 characters)."""

    id: int
    kind: str
    reason: str
    accepted: ClassVar[bool] = False
    reply: ClassVar[str] = "reject"

    def __post_init__(self) -> None:
        object.__setattr__(self, "reason", _cut(self.reason))


@dataclass(frozen=True)
class StatusReply:
    """The answer to a :class:`StatusQuery`: the loop's :class:`~server.control.link.status.LoopStatus`."""

    id: int
    kind: str
    status: LoopStatus
    accepted: ClassVar[bool] = True
    reply: ClassVar[str] = "status"

    @property
    def message(self) -> str:
        """No message (as an :class:`Ack` without one)."""
        return ""


Reply = Ack | Reject | StatusReply
Handler = Callable[[Command], "Reply | str | None"]


class CommandChannel:
    """A command queue and a reply queue between the front end and the loop.

    Args:
        context: multiprocessing context whose queues to use (default: the default context).
    """

    def __init__(self, context: Any = None) -> None:
        ctx = context or mp.get_context()
        self.commands = ctx.Queue()
        self.replies = ctx.Queue()
        self._ids = itertools.count(1)

    # -- front end ------------------------------------------------------------------------------
    def send(self, command: Command) -> int:
        """Queue a command (assigning an id if it has none); returns its id."""
        if not isinstance(command, Command):
            raise CommandError(f"not a command: {type(command).__name__}")
        if command.id < 0:
            command = dataclasses.replace(command, id=next(self._ids))
        self.commands.put(command)
        return command.id

    def reply(self, timeout: float | None = None) -> Reply | None:
        """Next answer from the loop, or None after ``timeout`` [s]."""
        try:
            return self.replies.get(timeout=timeout)
        except queue.Empty:
            return None

    # -- loop -----------------------------------------------------------------------------------
    def pending(self, max_commands: int = 16) -> Iterator[Command | Reject]:
        """Queued commands, without blocking; malformed items come out as :class:`Reject`."""
        for _ in range(max_commands):
            try:
                item = self.commands.get_nowait()
            except queue.Empty:
                return
            yield check(item)

    def drain(self, handler: Handler, max_commands: int = 16) -> int:
        """Hand each queued command to ``handler`` and answer it; returns how many were handled.

        ``handler`` returns an :class:`Ack`/:class:`Reject`, a rejection reason (str), or None
        (accepted); a :class:`CommandError` it raises becomes a rejection with its message.
        """
        n = 0
        for item in self.pending(max_commands):
            n += 1
            if isinstance(item, Reject):
                self.replies.put_nowait(item)
                continue
            try:
                answer = handler(item)
            except CommandError as exc:
                answer = str(exc)
            except Exception as exc:  # a handler bug must not end the loop
                answer = f"internal error: {type(exc).__name__}: {show(str(exc))}"
            if answer is None:
                answer = Ack(item.id, item.kind)
            elif isinstance(answer, str):
                answer = Reject(item.id, item.kind, answer)
            self.replies.put_nowait(answer)
        return n

    def close(self) -> None:
        """Release both queues (their feeder threads)."""
        for q in (self.commands, self.replies):
            q.close()
            q.join_thread()


def check(item: Any) -> Command | Reject:
    """Re-validate a received item (decoding skipped ``__init__``): the command or a Reject.

    Never raises. An :class:`EStop` always passes (rebuilt with its cause coerced): an e-stop
    is never refused.
    """
    if not isinstance(item, Command):
        return Reject(-1, "unknown", f"not a command: {type(item).__name__}")
    if isinstance(item, EStop):
        return EStop.of(getattr(item, "cause", None), getattr(item, "id", -1))
    try:
        item.validate()
    except CommandError as exc:
        return Reject(_answer_id(item), item.kind, str(exc))
    except Exception as exc:  # a validate() bug is a rejection, never a crash
        return Reject(_answer_id(item), item.kind, f"command check failed: {type(exc).__name__}: {show(str(exc))}")
    return item


def _answer_id(item: Any) -> int:
    """The id to answer ``item`` with (-1 if its own cannot be carried back)."""
    i = getattr(item, "id", -1)
    return i if isinstance(i, int) and not isinstance(i, bool) and ID_RANGE[0] <= i < ID_RANGE[1] else -1
