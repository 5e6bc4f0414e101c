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
    "ASSIST_ACCEL_MAX_RADPS2",
    "ASSIST_DAMPING_RANGE",
    "ASSIST_DEADBAND_MAX_NM",
    "ASSIST_DURATION_RANGE",
    "ASSIST_INERTIA_RANGE",
    "ASSIST_RANGE_MAX_RAD",
    "ASSIST_RATE_MAX_RADPS",
    "ASSIST_STIFFNESS_MAX",
    "Ack",
    "COMMANDS",
    "Command",
    "CommandChannel",
    "DISTURBANCE_MAX_N",
    "Disable",
    "ESTOP_CAUSE_BYTES",
    "EStop",
    "Enable",
    "FORCE_LIMIT_MAX_N",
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
    "STREAM_BANDWIDTH_RANGE",
    "STREAM_FADE_RANGE",
    "STREAM_TIMEOUT_RANGE",
    "SelectController",
    "SetDisturbance",
    "SetGains",
    "StartAssist",
    "StartStream",
    "StatusQuery",
    "StatusReply",
    "Stop",
    "StopAssist",
    "StopStream",
    "StreamPose",
    "check",
    "estop_cause",
    "force_limit",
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
FORCE_LIMIT_MAX_N = 1e4
"""Largest force limit of a force-guarded motion [N]."""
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


def force_limit(value: Any) -> float | None:
    """A force-guarded motion's limit (None: not guarded) as a float in (0, FORCE_LIMIT_MAX_N] [N],
    or CommandError naming the field, unit and bound."""
    if value is None:
        return None
    f = _finite(value, "trajectory.force_limit_n", "N")
    if not 0.0 < f <= FORCE_LIMIT_MAX_N:
        raise CommandError(f"trajectory.force_limit_n must be in (0, {FORCE_LIMIT_MAX_N:g}] [N], got {f!r}")
    return f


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
        force_limit_n: a force-guarded motion (None: not guarded): while it runs the loop
            estimates the external force on the platform (a momentum observer on the model)
            and, when the estimated resistance passes this [N], stops smoothly where it is and
            latches ("force limit: ..." in the status) until a Reset.
    """

    plan: str = ""
    goal: SliderGoal | None = None
    trajectory: Any = None
    description: str = ""
    force_limit_n: float | None = None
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
        force_limit(self.force_limit_n)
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


def _in_range(value: Any, field: str, unit: str, low: float, high: float) -> float:
    """A finite number in [low, high], or CommandError naming the field, its unit and the bounds."""
    v = _finite(value, field, unit)
    if not low <= v <= high:
        raise CommandError(f"{field} must be in [{low:g}, {high:g}] [{unit}], got {v!r}")
    return v


STREAM_TIMEOUT_RANGE = (0.005, 10.0)
"""Bounds of StartStream.timeout_s [s]."""
STREAM_FADE_RANGE = (0.1, 60.0)
"""Bounds of StartStream.fade_s [s]."""
STREAM_BANDWIDTH_RANGE = (0.1, 50.0)
"""Bounds of StartStream.bandwidth_hz [Hz]."""


@dataclass(frozen=True, kw_only=True)
class StartStream(Command):
    """Follow a stream of poses (:class:`StreamPose`) from the current reference (ready -> running).

    Each sample is checked (workspace, soft stroke, slider speed and acceleration limits) and
    smoothed by a rate- and acceleration-limited second-order tracker in slider space
    (:mod:`server.control.trajectories.stream`); when no sample is accepted for ``timeout_s``
    the platform fades to ``neutral`` over ``fade_s`` and then parks.

    Attributes:
        neutral: the pose a stale stream fades to (heave [m], roll [rad], pitch [rad]; inside the workspace).
        timeout_s: a stream without an accepted sample for this long is stale [s], in [0.005, 10].
        fade_s: duration of the fade to neutral [s], in [0.1, 60].
        bandwidth_hz: natural frequency of the (critically damped) tracker [Hz], in [0.1, 50].
        max_speed_mps: slider speed bound of the smoothed reference [m/s] (None: 0.8 x the slider
            speed limit drive.max_speed·lead/2π; at most that limit).
        max_accel_mps2: slider acceleration bound of the smoothed reference [m/s²] (None: 0.5 x
            safety.braking_deceleration; at most that).
    """

    neutral: tuple[float, float, float]
    timeout_s: float = 0.5
    fade_s: float = 2.0
    bandwidth_hz: float = 4.0
    max_speed_mps: float | None = None
    max_accel_mps2: float | None = None
    kind: ClassVar[str] = "stream_start"

    def validate(self) -> None:
        super().validate()
        _vector3(self.neutral, "stream_start.neutral", "m, rad, rad")
        _in_range(self.timeout_s, "stream_start.timeout_s", "s", *STREAM_TIMEOUT_RANGE)
        _in_range(self.fade_s, "stream_start.fade_s", "s", *STREAM_FADE_RANGE)
        _in_range(self.bandwidth_hz, "stream_start.bandwidth_hz", "Hz", *STREAM_BANDWIDTH_RANGE)
        for name, unit in (("max_speed_mps", "m/s"), ("max_accel_mps2", "m/s^2")):
            value = getattr(self, name)
            if value is not None and not _finite(value, f"stream_start.{name}", unit) > 0.0:
                raise CommandError(f"stream_start.{name} must be > 0 [{unit}] (or None for the default), got {value!r}")


@dataclass(frozen=True, kw_only=True)
class StreamPose(Command):
    """One sample of a stream: the sender's time ``t`` [s] (strictly increasing) and the pose
    (heave [m], roll [rad], pitch [rad]). Refused (and counted) when it is unreachable or asks
    for a slider speed or acceleration beyond the limits; it is then not played."""

    t: float
    pose: tuple[float, float, float]
    kind: ClassVar[str] = "stream_pose"

    def validate(self) -> None:
        super().validate()
        _finite(self.t, "stream_pose.t", "s")
        _vector3(self.pose, "stream_pose.pose", "m, rad, rad")


@dataclass(frozen=True, kw_only=True)
class StopStream(Command):
    """End the stream: glide to the neutral pose over the stream's fade_s (``to_neutral``) or come to
    rest where it is; then hold (running -> ready)."""

    to_neutral: bool = True
    kind: ClassVar[str] = "stream_stop"

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.to_neutral, bool):
            raise CommandError(f"stream_stop.to_neutral must be True or False, got {show(self.to_neutral)}")


DISTURBANCE_MAX_N = 1e4
"""Largest test disturbance per slider [N]."""


@dataclass(frozen=True, kw_only=True)
class SetDisturbance(Command):
    """Test hook: a constant external force on each slider of the virtual robot [N] (sim backend,
    loop started with ``LoopOptions(test_hooks=True)``; zeros remove it)."""

    forces: tuple[float, float, float]
    kind: ClassVar[str] = "disturbance"

    def validate(self) -> None:
        super().validate()
        for f in _vector3(self.forces, "disturbance.forces", "N"):
            if not abs(f) <= DISTURBANCE_MAX_N:
                raise CommandError(f"disturbance.forces must be within ±{DISTURBANCE_MAX_N:g} [N], got {f!r}")


ASSIST_RANGE_MAX_RAD = 0.6
"""Largest magnitude of an assist range end about the centre [rad] (~34 deg; the workspace bounds it further)."""
ASSIST_INERTIA_RANGE = (1e-3, 100.0)
"""Bounds of StartAssist.inertia_kgm2 [kg·m²]."""
ASSIST_DAMPING_RANGE = (1e-2, 1e4)
"""Bounds of StartAssist.damping_nms_per_rad [N·m·s/rad]."""
ASSIST_STIFFNESS_MAX = 1e4
"""Largest StartAssist.stiffness_nm_per_rad [N·m/rad]."""
ASSIST_DEADBAND_MAX_NM = 100.0
"""Largest StartAssist.deadband_nm [N·m]."""
ASSIST_RATE_MAX_RADPS = 1.0
"""Largest StartAssist.max_rate_radps [rad/s] (57 deg/s; a patient's limit is usually far lower)."""
ASSIST_ACCEL_MAX_RADPS2 = 20.0
"""Largest StartAssist.max_accel_radps2 [rad/s²]."""
ASSIST_DURATION_RANGE = (0.1, 3600.0)
"""Bounds of StartAssist.duration_s [s]."""


def _pair(value: Any, field: str, unit: str, low: float, high: float, *, open_low: bool = False
          ) -> tuple[float, float]:
    """(roll, pitch) values, each finite in [low, high] (or (low, high]), or CommandError naming field, unit, bound."""
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise CommandError(f"{field} must be 2 finite numbers (roll, pitch) [{unit}] (a tuple), got {show(value)}")
    out = tuple(_finite(v, field, unit) for v in value)
    for v in out:
        if not (low < v <= high if open_low else low <= v <= high):
            span = f"({low:g}, {high:g}]" if open_low else f"[{low:g}, {high:g}]"
            raise CommandError(f"{field} must be in {span} [{unit}] (roll, pitch), got {v!r}")
    return out  # type: ignore[return-value]


def _span(value: Any, field: str) -> tuple[float, float]:
    """A (low, high) offset range [rad] with -ASSIST_RANGE_MAX_RAD <= low <= 0 <= high <= ASSIST_RANGE_MAX_RAD."""
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise CommandError(f"{field} must be 2 finite numbers (low, high) [rad] (a tuple), got {show(value)}")
    lo, hi = (_finite(v, field, "rad") for v in value)
    m = ASSIST_RANGE_MAX_RAD
    if not -m <= lo <= 0.0 <= hi <= m:
        raise CommandError(f"{field} must be (low, high) with -{m:g} <= low <= 0 <= high <= {m:g} [rad] "
                           f"(offsets about the centre), got {(lo, hi)!r}")
    return lo, hi


@dataclass(frozen=True, kw_only=True)
class StartAssist(Command):
    """Active-assisted exercise (ready -> running): the patient leads within a range.

    The loop's momentum observer estimates the moments the patient puts on the platform; a
    virtual inertia-damper(-spring) per axis (roll, pitch) turns them into the motion, heave held
    at the centre's, the pose kept inside the range box (it slows into a bound and stops there)
    and the workspace (:mod:`server.control.trajectories.assist`). The force guard stays on:
    above ``force_limit_n`` of estimated resistance it stops smoothly and latches (as
    RunTrajectory's). The platform must be at ``centre`` (within the trajectory start tolerance).

    Attributes:
        centre: the pose the range is about (heave [m], roll [rad], pitch [rad]; reachable).
        roll_range_rad, pitch_range_rad: (low, high) offsets about the centre [rad],
            -0.6 <= low <= 0 <= high <= 0.6; every corner and edge of the box must be reachable.
        inertia_kgm2: virtual inertia (roll, pitch) [kg·m²], in [0.001, 100].
        damping_nms_per_rad: virtual damping (roll, pitch) [N·m·s/rad], in [0.01, 10000]:
            a steady moment w moves the axis at (w − deadband)/damping.
        stiffness_nm_per_rad: spring back to the centre (roll, pitch) [N·m/rad], in [0, 10000] (0: none).
        deadband_nm: moments below this do nothing (roll, pitch) [N·m], in [0, 100]; None: the
            drives' static friction seen as a moment, at the worst pose of the box (~3.0 and ~3.4 N·m
            on the default robot; :func:`server.control.trajectories.assist.default_deadband`).
        max_rate_radps: rate limit of each axis [rad/s], in (0, 1] (the patient's speed limit).
        max_accel_radps2: acceleration limit of each axis, also the braking into a bound [rad/s²], in (0, 20].
        force_limit_n: the force guard's limit [N], in (0, 10000] (None: the estimate runs, no latch).
        duration_s: the exercise ends after this [s], in [0.1, 3600], with a minimum-jerk return
            to the centre (None: until StopAssist).
    """

    centre: tuple[float, float, float]
    roll_range_rad: tuple[float, float]
    pitch_range_rad: tuple[float, float]
    inertia_kgm2: tuple[float, float] = (0.5, 0.5)
    damping_nms_per_rad: tuple[float, float] = (20.0, 20.0)
    stiffness_nm_per_rad: tuple[float, float] = (0.0, 0.0)
    deadband_nm: tuple[float, float] | None = None
    max_rate_radps: float = 0.35
    max_accel_radps2: float = 2.0
    force_limit_n: float | None = None
    duration_s: float | None = None
    kind: ClassVar[str] = "assist"

    def validate(self) -> None:
        super().validate()
        _vector3(self.centre, "assist.centre", "m, rad, rad")
        _span(self.roll_range_rad, "assist.roll_range_rad")
        _span(self.pitch_range_rad, "assist.pitch_range_rad")
        _pair(self.inertia_kgm2, "assist.inertia_kgm2", "kg*m^2", *ASSIST_INERTIA_RANGE)
        _pair(self.damping_nms_per_rad, "assist.damping_nms_per_rad", "N*m*s/rad", *ASSIST_DAMPING_RANGE)
        _pair(self.stiffness_nm_per_rad, "assist.stiffness_nm_per_rad", "N*m/rad", 0.0, ASSIST_STIFFNESS_MAX)
        if self.deadband_nm is not None:
            _pair(self.deadband_nm, "assist.deadband_nm", "N*m", 0.0, ASSIST_DEADBAND_MAX_NM)
        for name, unit, high in (("max_rate_radps", "rad/s", ASSIST_RATE_MAX_RADPS),
                                 ("max_accel_radps2", "rad/s^2", ASSIST_ACCEL_MAX_RADPS2)):
            v = _finite(getattr(self, name), f"assist.{name}", unit)
            if not 0.0 < v <= high:
                raise CommandError(f"assist.{name} must be in (0, {high:g}] [{unit}], got {v!r}")
        if self.force_limit_n is not None:
            f = _finite(self.force_limit_n, "assist.force_limit_n", "N")
            if not 0.0 < f <= FORCE_LIMIT_MAX_N:
                raise CommandError(f"assist.force_limit_n must be in (0, {FORCE_LIMIT_MAX_N:g}] [N], got {f!r}")
        if self.duration_s is not None:
            _in_range(self.duration_s, "assist.duration_s", "s", *ASSIST_DURATION_RANGE)


@dataclass(frozen=True, kw_only=True)
class StopAssist(Command):
    """End the active-assisted exercise: the push is ignored, the motion coasts to rest, then glides to
    the centre by a minimum-jerk profile (``to_centre``) or stays where it came to rest; then hold
    (running -> ready). Stop ends it too, holding at once where the reference is."""

    to_centre: bool = True
    kind: ClassVar[str] = "assist_stop"

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.to_centre, bool):
            raise CommandError(f"assist_stop.to_centre must be True or False, got {show(self.to_centre)}")


COMMANDS: Mapping[str, type[Command]] = {c.kind: c for c in (
    SelectController, SetGains, RunTrajectory, Jog, Home, Park, Enable, Disable, Stop, EStop, Reset, Heartbeat,
    StatusQuery, InjectFault, StartStream, StreamPose, StopStream, SetDisturbance, StartAssist, StopAssist)}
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
