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
import math
import multiprocessing as mp
import queue
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from server.errors import CommandError

__all__ = [
    "Ack",
    "COMMANDS",
    "Command",
    "CommandChannel",
    "Disable",
    "EStop",
    "Enable",
    "Heartbeat",
    "Home",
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
    "Stop",
    "check",
]

_MAX_NAME = 64


def _finite(value: Any, field: str, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CommandError(f"{field} must be a finite number [{unit}], got {value!r}")
    return float(value)


def _vector3(value: Any, field: str, unit: str) -> tuple[float, float, float]:
    try:
        items = tuple(value)
    except TypeError:
        raise CommandError(f"{field} must be 3 finite numbers [{unit}], got {value!r}") from None
    if len(items) != 3:
        raise CommandError(f"{field} must be 3 finite numbers [{unit}], got {len(items)}")
    return tuple(_finite(v, field, unit) for v in items)  # type: ignore[return-value]


def _name(value: Any, field: str) -> str:
    if not isinstance(value, str) or not value or len(value) > _MAX_NAME:
        raise CommandError(f"{field} must be a non-empty string of at most {_MAX_NAME} characters, got {value!r}")
    return value


@dataclass(frozen=True, kw_only=True)
class Command:
    """Base of every command: ``id`` (assigned by :meth:`CommandChannel.send` when < 0)."""

    id: int = -1
    kind: ClassVar[str] = "command"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`CommandError` naming the field, unit and bound of a bad value."""
        if isinstance(self.id, bool) or not isinstance(self.id, int):
            raise CommandError(f"{self.kind}: id must be an integer, got {self.id!r}")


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
    """New gains of the running controller: name -> scalar or one value per slider (units per gain spec)."""

    gains: tuple[tuple[str, tuple[float, float, float]], ...]
    kind: ClassVar[str] = "gains"

    @classmethod
    def of(cls, gains: Mapping[str, float | tuple[float, float, float]], *, id: int = -1) -> SetGains:
        """Build from a mapping; scalars are spread to the three sliders."""
        if not isinstance(gains, Mapping) or not gains:
            raise CommandError(f"gains must be a non-empty mapping name -> value, got {gains!r}")
        items = []
        for name, value in sorted(gains.items()):
            vec = (value, value, value) if isinstance(value, (int, float)) and not isinstance(value, bool) else value
            items.append((name, _vector3(vec, f"gains.{name}", "gain unit")))
        return cls(gains=tuple(items), id=id)

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.gains, tuple) or not self.gains:
            raise CommandError("gains must be a non-empty tuple of (name, (v1, v2, v3)); use SetGains.of(mapping)")
        for item in self.gains:
            if not (isinstance(item, tuple) and len(item) == 2):
                raise CommandError(f"gains entry {item!r} must be (name, (v1, v2, v3))")
            name, value = item
            if not (isinstance(name, str) and name.isidentifier()):
                raise CommandError(f"gain name {name!r} must be an identifier")
            _vector3(value, f"gains.{name}", "gain unit")

    def as_dict(self) -> dict[str, tuple[float, float, float]]:
        """name -> per-slider values."""
        return dict(self.gains)


@dataclass(frozen=True, kw_only=True)
class RunTrajectory(Command):
    """Follow a task-space trajectory (any picklable object with ``duration`` and ``evaluate``)."""

    trajectory: Any
    description: str = ""
    """Short text for the console and the run file's metadata."""
    kind: ClassVar[str] = "trajectory"

    def validate(self) -> None:
        super().validate()
        duration = getattr(self.trajectory, "duration", None)
        if not callable(getattr(self.trajectory, "evaluate", None)) or duration is None:
            raise CommandError(f"trajectory must have .duration [s] and .evaluate(t), got {type(self.trajectory).__name__}")
        if _finite(duration, "trajectory.duration", "s") <= 0.0:
            raise CommandError(f"trajectory.duration must be > 0 [s], got {duration!r}")
        if not isinstance(self.description, str) or len(self.description) > 256:
            raise CommandError("trajectory.description must be a string of at most 256 characters")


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
        if self.method not in ("hard_stop", "known_pose"):
            raise CommandError(f"home.method must be 'hard_stop' or 'known_pose', got {self.method!r}")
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
    """Emergency stop: latch estop (0 V, amplifiers off)."""

    cause: str = "operator"
    kind: ClassVar[str] = "estop"

    def validate(self) -> None:
        super().validate()
        _name(self.cause, "estop.cause")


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
    """Ask for :meth:`~server.control.runtime.loop.ControlLoop.status`; the Ack's message holds it as JSON."""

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
        if self.fault not in INJECTABLE_FAULTS:
            raise CommandError(f"inject.fault must be one of {', '.join(INJECTABLE_FAULTS)}, got {self.fault!r}")
        if isinstance(self.counts, bool) or not isinstance(self.counts, int):
            raise CommandError(f"inject.counts must be an integer [count], got {self.counts!r}")
        if self.channel not in (0, 1, 2):
            raise CommandError(f"inject.channel must be 0, 1 or 2, got {self.channel!r}")


COMMANDS: Mapping[str, type[Command]] = {c.kind: c for c in (
    SelectController, SetGains, RunTrajectory, Jog, Home, Park, Enable, Disable, Stop, EStop, Reset, Heartbeat,
    StatusQuery, InjectFault)}
"""Every command class by its ``kind``."""


@dataclass(frozen=True)
class Ack:
    """The command was accepted (and carried out or started)."""

    id: int
    kind: str
    message: str = ""
    accepted: ClassVar[bool] = True


@dataclass(frozen=True)
class Reject:
    """The command was refused; ``reason`` says why (state, limit, malformed field)."""

    id: int
    kind: str
    reason: str
    accepted: ClassVar[bool] = False


Reply = Ack | Reject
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
    """Re-validate a received item (unpickling skipped ``__init__``): the command or a Reject."""
    if not isinstance(item, Command):
        return Reject(-1, "unknown", f"not a command: {type(item).__name__}")
    try:
        item.validate()
    except CommandError as exc:
        return Reject(item.id if isinstance(item.id, int) else -1, item.kind, str(exc))
    return item
