"""Ankle rehabilitation exercises: minimum-jerk motion within the patient's range and speed.

The foot lies along +x with the toes at +x (the README's Conventions): dorsiflexion (toes up)
is pitch < 0, plantarflexion pitch > 0; inversion raises the foot's medial edge — roll > 0 for
a right foot, roll < 0 for a left one — and eversion the lateral edge. Every exercise starts
and ends at the neutral pose (the exercise heave, roll = pitch = 0), so segments chain.

Segment types and their keys (an ankle script's ``[[segments]]``; angles are magnitudes ≥ 0
from neutral [deg], the sign comes from the motion and the foot):

- ``dorsi_plantar``: ``dorsi_deg``, ``plantar_deg``; each repetition goes neutral → full
  dorsiflexion → hold → full plantarflexion → hold → neutral (a zero range skips its side).
- ``inversion_eversion``: ``inversion_deg``, ``eversion_deg``; likewise.
- ``circumduction``: ``dorsi_deg``, ``plantar_deg``, ``inversion_deg``, ``eversion_deg``,
  ``reverse`` (bool); a min-jerk move to full dorsiflexion, then each repetition one turn of
  the ellipse through the four ends (dorsiflexion → inversion → plantarflexion → eversion;
  reversed with ``reverse = true``), then back to neutral. Its ``hold_s`` holds at the start.
- ``hold``: ``position`` (``"neutral"``, ``"dorsiflexion"``, ``"plantarflexion"``,
  ``"inversion"``, ``"eversion"``), ``angle_deg``; neutral → position → hold → neutral.
- ``rest``: ``rest_s`` at neutral.

and, for all but ``rest``: ``speed_dps`` (the peak angular rate |(roll rate, pitch rate)| of
every move, default the
parameters' ``speed_dps``), ``hold_s`` (at each end of the range), ``repetitions``,
``rest_s`` (at neutral after the repetitions).

Every move is rest-to-rest minimum-jerk (the quintic 10τ³ − 15τ⁴ + 6τ⁵ of
:mod:`server.control.trajectories.profiles`): a move of Δ [deg] at ``speed_dps`` v lasts
T = (15/8)·Δ/v, so its peak rate is exactly v. A circumduction turn with half-axes a, b lasts
T = (15/8)·2π·max(a, b)/v (its rate ≤ v along the whole ellipse).

Refusals (:class:`~server.errors.ScriptError`, ``key`` = ``segments[i].<key>``, i from 1)
happen before any motion and name the segment, the motion, the value and the limit: a range
beyond the patient's range of motion, a speed beyond the patient's maximum, or a pose outside
the robot's workspace at the exercise heave (with the largest reachable angle).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from server.control.trajectories import Hold, PointToPoint, SegmentSequence, TaskTrajectory
from server.control.trajectories.profiles import PEAK_VELOCITY, blend
from server.errors import ConfigError, ScriptError
from server.model.robot import Robot
from server.model.workspace import REASONS, reach_codes

if TYPE_CHECKING:
    from server.scripts.patients import PatientProfile

__all__ = [
    "AnkleParameters",
    "DIRECTIONS",
    "ExerciseSegment",
    "ExerciseSpan",
    "Foot",
    "MAX_ANGLE_DEG",
    "MAX_SPEED_DPS",
    "Mode",
    "RangeOfMotion",
    "SEGMENT_TYPES",
    "ankle_trajectory",
    "direction_angles",
    "motion_limit_deg",
    "motion_pose",
    "parse_segments",
    "reached_angles",
]

Array = npt.NDArray[np.float64]
Foot = Literal["left", "right"]
Mode = Literal["passive", "active_assisted"]

SEGMENT_TYPES: tuple[str, ...] = ("circumduction", "dorsi_plantar", "hold", "inversion_eversion", "rest")
DIRECTIONS: tuple[str, ...] = ("dorsiflexion", "plantarflexion", "inversion", "eversion")
"""The four directions of the ankle's range of motion."""
MAX_ANGLE_DEG = 60.0
"""Largest range any exercise key accepts [deg] (the patient and the workspace bound it further)."""
MAX_SPEED_DPS = 120.0
"""Largest exercise speed accepted [deg/s]."""
_MAX_HOLD_S, _MAX_REST_S, _MAX_REPETITIONS = 600.0, 3600.0, 1000
_DIRECTION_KEY = {"dorsiflexion": "dorsi_deg", "plantarflexion": "plantar_deg", "inversion": "inversion_deg",
                  "eversion": "eversion_deg"}
_POSITIONS = ("neutral", *DIRECTIONS)
_CHECK_STEP_S = 0.01  # [s] sampling of the backstop workspace check


def _err(key: str, message: str) -> ScriptError:
    return ScriptError(f"{key}: {message}", key=key)


def _number(d: Mapping[str, Any], key: str, where: str, unit: str, low: float, high: float, default: float,
            *, open_low: bool = False) -> float:
    value = d.get(key, default)
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
    if ok:
        ok = (low < value if open_low else low <= value) and value <= high
    if not ok:
        bracket = "(" if open_low else "["
        raise _err(f"{where}.{key}", f"must be a number in {bracket}{low:g}, {high:g}] [{unit}], got {value!r}")
    return float(value)


def _choice(d: Mapping[str, Any], key: str, where: str, options: Sequence[str], default: str) -> str:
    value = d.get(key, default)
    if value not in options:
        raise _err(f"{where}.{key}", f"must be one of {', '.join(repr(o) for o in options)}, got {value!r}")
    return str(value)


def _unknown(d: Mapping[str, Any], allowed: Sequence[str], where: str) -> None:
    for key in d:
        if key not in allowed:
            raise _err(f"{where}.{key}", f"unknown key; the keys here are {', '.join(sorted(allowed))}")


# -- directions and poses ---------------------------------------------------------------------
def direction_angles(direction: str, angle: float, foot: Foot) -> tuple[float, float]:
    """(roll, pitch) [rad] of ``angle`` [rad, ≥ 0] of ``direction`` for ``foot`` (signs: module docstring)."""
    side = 1.0 if foot == "right" else -1.0
    if direction == "dorsiflexion":
        return 0.0, -angle
    if direction == "plantarflexion":
        return 0.0, angle
    if direction == "inversion":
        return side * angle, 0.0
    if direction == "eversion":
        return -side * angle, 0.0
    raise ConfigError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")


def motion_pose(heave: float, direction: str, angle_deg: float, foot: Foot) -> Array:
    """The pose (heave [m], roll [rad], pitch [rad]) ``angle_deg`` [deg] into ``direction`` from neutral."""
    roll, pitch = direction_angles(direction, math.radians(angle_deg), foot)
    return np.array([heave, roll, pitch])


def reached_angles(roll: npt.ArrayLike, pitch: npt.ArrayLike, foot: Foot) -> dict[str, float]:
    """The largest angle reached in each direction [deg] (≥ 0) over samples of roll, pitch [rad]."""
    r = np.asarray(roll, dtype=np.float64) * (1.0 if foot == "right" else -1.0)
    p = np.asarray(pitch, dtype=np.float64)
    if r.size == 0:
        return dict.fromkeys(DIRECTIONS, 0.0)

    def peak(x: Array) -> float:
        finite = x[np.isfinite(x)]
        return float(max(0.0, math.degrees(float(finite.max())))) if finite.size else 0.0

    return {"dorsiflexion": peak(-p), "plantarflexion": peak(p), "inversion": peak(r), "eversion": peak(-r)}


def motion_limit_deg(robot: Robot, heave: float, direction: str, foot: Foot, *, step_deg: float = 0.05,
                     up_to_deg: float = 90.0) -> tuple[float, str]:
    """The largest angle [deg] reachable from neutral into ``direction`` at ``heave`` [m], and the
    limit that stops it (a :data:`~server.model.workspace.REASONS` name; "" if none up to ``up_to_deg``).

    Walks the straight line from neutral on a ``step_deg`` grid (the workspace check of every pose)."""
    angles = np.arange(0.0, up_to_deg + step_deg / 2, step_deg)
    poses = np.array([motion_pose(heave, direction, a, foot) for a in angles])
    codes = reach_codes(robot.params, poses)
    bad = np.flatnonzero(codes != 0)
    if bad.size == 0:
        return float(angles[-1]), ""
    k = int(bad[0])
    return (float(angles[k - 1]) if k > 0 else math.nan), REASONS[int(codes[k])]


@dataclass(frozen=True)
class RangeOfMotion:
    """Range of motion from neutral per direction [deg] (magnitudes ≥ 0)."""

    dorsi_deg: float = 0.0
    plantar_deg: float = 0.0
    inversion_deg: float = 0.0
    eversion_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("dorsi_deg", "plantar_deg", "inversion_deg", "eversion_deg"):
            value = getattr(self, name)
            _number({name: value}, name, "rom", "deg", 0.0, MAX_ANGLE_DEG, 0.0)
            object.__setattr__(self, name, float(value))

    def of(self, direction: str) -> float:
        """The range [deg] of one of :data:`DIRECTIONS`."""
        return float(getattr(self, _DIRECTION_KEY[direction]))

    def to_dict(self) -> dict[str, float]:
        return {"dorsi_deg": self.dorsi_deg, "plantar_deg": self.plantar_deg, "inversion_deg": self.inversion_deg,
                "eversion_deg": self.eversion_deg}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "rom") -> RangeOfMotion:
        """From ``dorsi_deg``, ``plantar_deg``, ``inversion_deg``, ``eversion_deg`` (missing: 0)."""
        if not isinstance(d, Mapping):
            raise _err(where, f"must be a table of {', '.join(_DIRECTION_KEY.values())} [deg], got {d!r}")
        _unknown(d, tuple(_DIRECTION_KEY.values()), where)
        values = {k: _number(d, k, where, "deg", 0.0, MAX_ANGLE_DEG, 0.0) for k in _DIRECTION_KEY.values()}
        return cls(**values)

    @classmethod
    def from_directions(cls, reached: Mapping[str, float]) -> RangeOfMotion:
        """From a mapping of direction name (:data:`DIRECTIONS`) to angle [deg]."""
        return cls(**{_DIRECTION_KEY[d]: min(MAX_ANGLE_DEG, float(reached.get(d, 0.0))) for d in DIRECTIONS})


# -- parameters and segments ------------------------------------------------------------------
_PARAMETER_KEYS = ("foot", "force_threshold_n", "heave_m", "mode", "patient", "speed_dps")


@dataclass(frozen=True)
class AnkleParameters:
    """An ankle script's ``[parameters]``.

    Attributes:
        foot: "left" or "right" (the inversion sign; must match the patient's).
        patient: the patient's id in the :class:`~server.scripts.patients.PatientStore` (None: no
            patient limits; the robot's workspace still bounds the motion).
        heave_m: the exercise's heave [m] (None: the robot's home heave).
        force_threshold_n: the resistance that stops the exercise [N] (None: the patient's).
        mode: "passive" (the robot moves the foot along the plan) or "active_assisted" (the loop
            adds an admittance offset on the force estimate, bounded to the plan's range).
        speed_dps: default peak angular rate of a segment's moves [deg/s].
    """

    foot: Foot = "right"
    patient: str | None = None
    heave_m: float | None = None
    force_threshold_n: float | None = None
    mode: Mode = "passive"
    speed_dps: float = 10.0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "parameters") -> AnkleParameters:
        """Validate a parameters table; errors name the key (``parameters.<key>``), its unit and bound.

        Raises:
            ScriptError: an unknown key or a value of the wrong type or out of bounds.
        """
        if not isinstance(d, Mapping):
            raise _err(where, f"must be a table, got {type(d).__name__}")
        _unknown(d, _PARAMETER_KEYS, where)
        foot = _choice(d, "foot", where, ("left", "right"), "right")
        patient = d.get("patient")
        if patient is not None and not (isinstance(patient, str) and patient):
            raise _err(f"{where}.patient", f"must be a patient id (a non-empty string), got {patient!r}")
        heave = None if d.get("heave_m") is None else _number(d, "heave_m", where, "m", 0.0, 10.0, 0.0,
                                                                open_low=True)
        threshold = None if d.get("force_threshold_n") is None else _number(
            d, "force_threshold_n", where, "N", 0.0, 1e4, 0.0, open_low=True)
        mode = _choice(d, "mode", where, ("passive", "active_assisted"), "passive")
        speed = _number(d, "speed_dps", where, "deg/s", 0.0, MAX_SPEED_DPS, 10.0, open_low=True)
        return cls(foot, patient, heave, threshold, mode, speed)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"foot": self.foot, "mode": self.mode, "speed_dps": self.speed_dps}
        for key in ("patient", "heave_m", "force_threshold_n"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out


_COMMON = ("type", "speed_dps", "hold_s", "repetitions", "rest_s")
_SEGMENT_KEYS: dict[str, tuple[str, ...]] = {
    "dorsi_plantar": (*_COMMON, "dorsi_deg", "plantar_deg"),
    "inversion_eversion": (*_COMMON, "inversion_deg", "eversion_deg"),
    "circumduction": (*_COMMON, "dorsi_deg", "plantar_deg", "inversion_deg", "eversion_deg", "reverse"),
    "hold": (*_COMMON, "position", "angle_deg"),
    "rest": ("type", "rest_s"),
}


@dataclass(frozen=True)
class ExerciseSegment:
    """One validated segment (module docstring for the types and keys; angles [deg], times [s])."""

    type: str
    index: int
    rom: RangeOfMotion = field(default_factory=RangeOfMotion)
    speed_dps: float = 10.0
    hold_s: float = 0.0
    repetitions: int = 1
    rest_s: float = 0.0
    position: str = "neutral"
    angle_deg: float = 0.0
    reverse: bool = False

    @property
    def where(self) -> str:
        return f"segments[{self.index}]"

    def motions(self) -> tuple[str, ...]:
        """The directions this segment moves into, in the order it visits them."""
        if self.type == "dorsi_plantar":
            return tuple(d for d in ("dorsiflexion", "plantarflexion") if self.rom.of(d) > 0.0)
        if self.type == "inversion_eversion":
            return tuple(d for d in ("inversion", "eversion") if self.rom.of(d) > 0.0)
        if self.type == "circumduction":
            if self.reverse:
                return ("dorsiflexion", "eversion", "plantarflexion", "inversion")
            return ("dorsiflexion", "inversion", "plantarflexion", "eversion")
        if self.type == "hold" and self.position != "neutral":
            return (self.position,)
        return ()

    def angle(self, direction: str) -> float:
        """The angle [deg] this segment reaches into ``direction``."""
        if self.type == "hold":
            return self.angle_deg if direction == self.position else 0.0
        return self.rom.of(direction)

    def key_of(self, direction: str) -> str:
        """The script key that sets the angle into ``direction``."""
        return f"{self.where}.{'angle_deg' if self.type == 'hold' else _DIRECTION_KEY[direction]}"


def _segment(d: Mapping[str, Any], index: int, default_speed: float) -> ExerciseSegment:
    where = f"segments[{index}]"
    if not isinstance(d, Mapping):
        raise _err(where, f"must be a table with a type, got {d!r}")
    kind = d.get("type")
    if kind not in _SEGMENT_KEYS:
        raise _err(f"{where}.type", f"unknown ankle segment type {kind!r}; the types are {', '.join(SEGMENT_TYPES)}")
    _unknown(d, _SEGMENT_KEYS[kind], where)
    if kind == "rest":
        return ExerciseSegment("rest", index, rest_s=_number(d, "rest_s", where, "s", 0.0, _MAX_REST_S, 0.0,
                                                             open_low=True))
    reps = d.get("repetitions", 1)
    if isinstance(reps, bool) or not isinstance(reps, int) or not 1 <= reps <= _MAX_REPETITIONS:
        raise _err(f"{where}.repetitions", f"must be an integer in [1, {_MAX_REPETITIONS}], got {reps!r}")
    common = {"speed_dps": _number(d, "speed_dps", where, "deg/s", 0.0, MAX_SPEED_DPS, default_speed, open_low=True),
              "hold_s": _number(d, "hold_s", where, "s", 0.0, _MAX_HOLD_S, 0.0),
              "repetitions": reps, "rest_s": _number(d, "rest_s", where, "s", 0.0, _MAX_REST_S, 0.0)}
    if kind == "hold":
        position = _choice(d, "position", where, _POSITIONS, "neutral")
        angle = _number(d, "angle_deg", where, "deg", 0.0, MAX_ANGLE_DEG, 0.0)
        if position != "neutral" and angle == 0.0:
            raise _err(f"{where}.angle_deg", f"a hold at {position} needs angle_deg > 0 [deg]")
        if common["hold_s"] == 0.0:
            raise _err(f"{where}.hold_s", "a hold needs hold_s > 0 [s]")
        return ExerciseSegment("hold", index, position=position, angle_deg=angle, **common)  # type: ignore[arg-type]
    keys = [k for k in _SEGMENT_KEYS[kind] if k.endswith("_deg")]
    rom = RangeOfMotion(**{k: _number(d, k, where, "deg", 0.0, MAX_ANGLE_DEG, 0.0) for k in keys})
    if all(getattr(rom, k) == 0.0 for k in keys):
        raise _err(f"{where}.{keys[0]}", f"a {kind} segment needs a range > 0 [deg] in {' or '.join(keys)}")
    if kind == "circumduction":
        for pair in (("dorsi_deg", "plantar_deg"), ("inversion_deg", "eversion_deg")):
            if getattr(rom, pair[0]) + getattr(rom, pair[1]) == 0.0:
                raise _err(f"{where}.{pair[0]}", f"a circumduction needs {pair[0]} or {pair[1]} > 0 [deg] "
                           "(a turn spans both axes)")
    reverse = d.get("reverse", False)
    if not isinstance(reverse, bool):
        raise _err(f"{where}.reverse", f"must be true or false, got {reverse!r}")
    return ExerciseSegment(kind, index, rom=rom, reverse=reverse, **common)  # type: ignore[arg-type]


def parse_segments(segments: Sequence[Mapping[str, Any]], *, speed_dps: float = 10.0) -> list[ExerciseSegment]:
    """Validate a script's segments (numbered from 1 in errors).

    Args:
        segments: the ``[[segments]]`` tables.
        speed_dps: the default ``speed_dps`` [deg/s] of a segment without one.

    Raises:
        ScriptError: no segment, an unknown type or key, a value out of bounds (key, unit, bound named).
    """
    if isinstance(segments, (str, bytes)) or not isinstance(segments, Sequence) or not segments:
        raise _err("segments", "an ankle script needs at least one [[segments]] table")
    return [_segment(d, i, speed_dps) for i, d in enumerate(segments, start=1)]


# -- the motion -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExerciseSpan:
    """Where one segment lies on the trajectory's time (0 at the first exercise pose).

    Attributes:
        label: for progress displays, e.g. "2 dorsi_plantar x3".
        type: the segment type. segment: its number in the script (from 1).
        t0_s, t1_s: start and end [s]. repetitions: planned.
        repetition_ends_s: the time each repetition is complete [s] (a stopped run counts
            the repetitions it finished).
        motions: the directions it moves into.
        targets_deg: the angle it aims at in each of those directions [deg].
    """

    label: str
    type: str
    segment: int
    t0_s: float
    t1_s: float
    repetitions: int = 0
    repetition_ends_s: tuple[float, ...] = ()
    motions: tuple[str, ...] = ()
    targets_deg: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "type": self.type, "segment": self.segment, "t0_s": self.t0_s,
                "t1_s": self.t1_s, "repetitions": self.repetitions, "repetition_ends_s": list(self.repetition_ends_s),
                "motions": list(self.motions), "targets_deg": dict(self.targets_deg)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ExerciseSpan:
        return cls(str(d["label"]), str(d["type"]), int(d["segment"]), float(d["t0_s"]), float(d["t1_s"]),
                   int(d.get("repetitions", 0)), tuple(float(x) for x in d.get("repetition_ends_s", ())),
                   tuple(str(x) for x in d.get("motions", ())),
                   {str(k): float(v) for k, v in d.get("targets_deg", {}).items()})


class _Ellipse(TaskTrajectory):
    """One circumduction turn, phase θ = 2π·p(t/T) (minimum jerk), rest to rest.

    pitch = c_p − a_p·cos θ, roll = side·(c_u + d·a_u·sin θ), with the extremes at the four ends
    of the range (c = (high − low)/2, a = (high + low)/2 per axis; d = −1 reversed)."""

    def __init__(self, heave: float, rom: RangeOfMotion, foot: Foot, reverse: bool, duration: float) -> None:
        r = math.radians
        self.heave = heave
        self.cp, self.ap = r(rom.plantar_deg - rom.dorsi_deg) / 2, r(rom.plantar_deg + rom.dorsi_deg) / 2
        self.cu, self.au = r(rom.inversion_deg - rom.eversion_deg) / 2, r(rom.inversion_deg + rom.eversion_deg) / 2
        self.side = 1.0 if foot == "right" else -1.0
        self.d = -1.0 if reverse else 1.0
        self._duration = float(duration)

    @staticmethod
    def turn_duration(rom: RangeOfMotion, speed_dps: float) -> float:
        a = max(rom.plantar_deg + rom.dorsi_deg, rom.inversion_deg + rom.eversion_deg) / 2
        return PEAK_VELOCITY["quintic"] * 2 * math.pi * a / speed_dps

    @property
    def duration(self) -> float:
        return self._duration

    def point(self, theta: float) -> Array:
        return np.array([self.heave, self.side * (self.cu + self.d * self.au * math.sin(theta)),
                         self.cp - self.ap * math.cos(theta)])

    def _evaluate(self, t: Array) -> tuple[Array, Array, Array]:
        T = self._duration
        p, dp, ddp = blend(t / T, "quintic")
        th, thd, thdd = 2 * math.pi * p, 2 * math.pi * dp / T, 2 * math.pi * ddp / (T * T)
        s, c = np.sin(th), np.cos(th)
        k = self.side * self.d * self.au
        pose = np.column_stack([np.full_like(th, self.heave), self.side * self.cu + k * s, self.cp - self.ap * c])
        rate = np.column_stack([np.zeros_like(th), k * c * thd, self.ap * s * thd])
        accel = np.column_stack([np.zeros_like(th), k * (c * thdd - s * thd ** 2),
                                 self.ap * (s * thdd + c * thd ** 2)])
        return pose, rate, accel


def _move(a: Array, b: Array, speed_dps: float) -> PointToPoint:
    """Rest-to-rest min-jerk move whose peak angular rate |(γ̇, β̇)| is ``speed_dps`` (T = 15/8·Δ/v,
    Δ the angle travelled in the roll–pitch plane)."""
    delta = math.degrees(float(np.hypot(b[1] - a[1], b[2] - a[2])))
    return PointToPoint(a, b, PEAK_VELOCITY["quintic"] * delta / speed_dps, profile="quintic")


class _Builder:
    """Collects the pieces of the plan with their times."""

    def __init__(self, neutral: Array) -> None:
        self.neutral = neutral
        self.parts: list[TaskTrajectory] = []
        self.t = 0.0

    def add(self, part: TaskTrajectory) -> None:
        self.parts.append(part)
        self.t += part.duration

    def out_and_back(self, target: Array, seg: ExerciseSegment) -> None:
        self.add(_move(self.neutral if not self.parts else np.asarray(self.parts[-1].end), target, seg.speed_dps))
        if seg.hold_s > 0.0:
            self.add(Hold(target, seg.hold_s))

    def home(self, seg: ExerciseSegment) -> None:
        end = np.asarray(self.parts[-1].end) if self.parts else self.neutral
        if np.max(np.abs(end - self.neutral)) > 1e-12:
            self.add(_move(end, self.neutral, seg.speed_dps))

    def rest(self, duration: float) -> None:
        if duration > 0.0:
            self.add(Hold(self.neutral, duration))


def _segment_motion(b: _Builder, seg: ExerciseSegment, heave: float, foot: Foot) -> list[float]:
    """Append one segment's repetitions to the plan; the time each repetition ends [s]."""
    ends: list[float] = []
    if seg.type == "rest":
        b.rest(seg.rest_s)
        return ends
    if seg.type == "circumduction":
        ellipse = _Ellipse(heave, seg.rom, foot, seg.reverse, _Ellipse.turn_duration(seg.rom, seg.speed_dps))
        start = ellipse.point(0.0)
        b.add(_move(np.asarray(b.parts[-1].end) if b.parts else b.neutral, start, seg.speed_dps))
        if seg.hold_s > 0.0:
            b.add(Hold(start, seg.hold_s))
        for _ in range(seg.repetitions):
            b.add(ellipse)
            ends.append(b.t)
        b.home(seg)
        ends[-1] = b.t
        b.rest(seg.rest_s)
        return ends
    for _ in range(seg.repetitions):
        for direction in seg.motions():
            b.out_and_back(motion_pose(heave, direction, seg.angle(direction), foot), seg)
        if seg.type == "hold" and seg.position == "neutral":
            b.add(Hold(b.neutral, seg.hold_s))
        b.home(seg)
        ends.append(b.t)
    b.rest(seg.rest_s)
    return ends


def _check_patient(seg: ExerciseSegment, patient: PatientProfile) -> None:
    if seg.type == "rest":
        return
    for direction in seg.motions():
        value, limit = seg.angle(direction), patient.rom.of(direction)
        if value > limit + 1e-9:
            raise _err(seg.key_of(direction), f"{seg.type} segment {seg.index}: {direction} {value:g} deg exceeds "
                       f"patient {patient.id}'s range of motion {limit:g} deg")
    if seg.speed_dps > patient.max_speed_dps + 1e-9:
        raise _err(f"{seg.where}.speed_dps", f"{seg.type} segment {seg.index}: speed {seg.speed_dps:g} deg/s exceeds "
                   f"patient {patient.id}'s maximum speed {patient.max_speed_dps:g} deg/s")


def _check_robot(seg: ExerciseSegment, robot: Robot, heave: float, foot: Foot) -> None:
    for direction in seg.motions():
        value = seg.angle(direction)
        pose = motion_pose(heave, direction, value, foot)
        code = int(reach_codes(robot.params, pose[None])[0])
        if code != 0:
            limit, reason = motion_limit_deg(robot, heave, direction, foot, up_to_deg=value)
            raise _err(seg.key_of(direction), f"{seg.type} segment {seg.index}: {direction} {value:g} deg leaves the "
                       f"robot's workspace at heave {heave:g} m ({REASONS[code]}); the largest reachable "
                       f"{direction} there is {limit:.4g} deg (limit: {reason or REASONS[code]})")


def _check_samples(trajectory: TaskTrajectory, spans: list[ExerciseSpan], robot: Robot) -> None:
    """Backstop: every 10 ms of the plan inside the workspace (a circumduction's ellipse between the ends)."""
    t = np.arange(0.0, trajectory.duration + _CHECK_STEP_S, _CHECK_STEP_S)
    samples = trajectory.evaluate(np.minimum(t, trajectory.duration))
    codes = reach_codes(robot.params, samples.pose)
    bad = np.flatnonzero(codes != 0)
    if bad.size == 0:
        return
    k = int(bad[0])
    tk, pose = float(t[k]), samples.pose[k]
    span = next((s for s in spans if s.t0_s <= tk <= s.t1_s), spans[-1])
    raise _err(f"segments[{span.segment}]", f"{span.type} segment {span.segment} leaves the robot's workspace at "
               f"t = {tk:.3f} s: heave {pose[0]:.4g} m, roll {math.degrees(pose[1]):.4g} deg, pitch "
               f"{math.degrees(pose[2]):.4g} deg ({REASONS[int(codes[k])]}); reduce the range")


def _label(seg: ExerciseSegment) -> str:
    if seg.type == "rest":
        return f"{seg.index} rest {seg.rest_s:g} s"
    if seg.type == "hold":
        what = seg.position if seg.position == "neutral" else f"{seg.position} {seg.angle_deg:g} deg"
        return f"{seg.index} hold {what} x{seg.repetitions}"
    return f"{seg.index} {seg.type} x{seg.repetitions}"


def ankle_trajectory(parameters: AnkleParameters, segments: Sequence[Mapping[str, Any]] | Sequence[ExerciseSegment],
                     patient: PatientProfile | None, robot: Robot, start_pose: npt.ArrayLike | None = None, *,
                     approach: bool = False) -> tuple[TaskTrajectory, list[ExerciseSpan]]:
    """The motion of an ankle script: every segment in turn, from and to the neutral pose.

    Args:
        parameters: the script's parameters (foot, heave, default speed).
        segments: the ``[[segments]]`` tables (or already parsed segments).
        patient: the patient's profile (range of motion, maximum speed; None: no patient limits).
        robot: the robot (its workspace bounds every pose).
        start_pose: where the robot is (heave [m], roll [rad], pitch [rad]); used with ``approach``.
        approach: begin at ``start_pose`` with a min-jerk move to neutral at the segments' first
            speed (:func:`server.scripts.script.build_script` adds its own approach and leaves this off).

    Returns:
        The trajectory (time 0 at the neutral pose, or at ``start_pose`` with ``approach``) and one
        :class:`ExerciseSpan` per segment (plus a first ``approach`` span with ``approach``).

    Raises:
        ScriptError: a malformed segment, or a motion beyond the patient's range or speed or the
            robot's workspace (segment, motion, value and limit named), before any motion.
    """
    parsed = [s if isinstance(s, ExerciseSegment) else None for s in segments]
    if all(p is not None for p in parsed) and parsed:
        segs = [p for p in parsed if p is not None]
    else:
        segs = parse_segments(segments, speed_dps=parameters.speed_dps)  # type: ignore[arg-type]
    heave = robot.params.geometry.home_heave if parameters.heave_m is None else parameters.heave_m
    neutral = np.array([heave, 0.0, 0.0])
    code = int(reach_codes(robot.params, neutral[None])[0])
    if code != 0:
        lo, hi = robot.params.workspace.heave_range
        raise _err("parameters.heave_m", f"the neutral pose at heave {heave:g} m is outside the robot's workspace "
                   f"({REASONS[code]}; workspace.heave_range [{lo:g}, {hi:g}] m)")
    if patient is not None and patient.foot != parameters.foot:
        raise _err("parameters.foot", f"the script is for the {parameters.foot} foot but patient {patient.id} is "
                   f"profiled for the {patient.foot} foot")
    for seg in segs:
        if patient is not None:
            _check_patient(seg, patient)
        _check_robot(seg, robot, heave, parameters.foot)
    b = _Builder(neutral)
    spans: list[ExerciseSpan] = []
    if approach and start_pose is not None:
        start = np.asarray(start_pose, dtype=np.float64).reshape(3)
        if np.max(np.abs(start - neutral)) > 1e-9:
            speed = min(s.speed_dps for s in segs if s.type != "rest") if any(s.type != "rest" for s in segs) \
                else parameters.speed_dps
            b.add(PointToPoint(start, neutral, max_speed=(0.02, math.radians(speed), math.radians(speed))))
            spans.append(ExerciseSpan("approach", "approach", 0, 0.0, b.t))
    for seg in segs:
        t0 = b.t
        ends = _segment_motion(b, seg, heave, parameters.foot)
        spans.append(ExerciseSpan(_label(seg), seg.type, seg.index, t0, b.t, len(ends), tuple(ends), seg.motions(),
                                  {d: seg.angle(d) for d in seg.motions()}))
    if not b.parts:
        raise _err("segments", "the segments make no motion")
    trajectory: TaskTrajectory = b.parts[0] if len(b.parts) == 1 else SegmentSequence(b.parts)
    _check_samples(trajectory, spans, robot)
    return trajectory, spans
