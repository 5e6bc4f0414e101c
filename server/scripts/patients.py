"""Patients of the ankle platform: profiles, visits (therapy logs), range-of-motion charts, teach mode.

A :class:`PatientProfile` holds one foot's range of motion and speed limit and the resistance
that stops an exercise; it is always inside the robot's workspace (checked when saved).
:class:`PatientStore` keeps one JSON file per patient under ``<data dir>/patients/``
(``<id>.json``: ``{"profile": {...}, "visits": [...]}``; the data directory is
:func:`server.runs.paths.default_data_dir` unless given), written atomically.

After a run, :func:`therapy_log` turns its records (:data:`~server.control.link.shm.RECORD_DTYPE`:
``t``, ``pose``, ``sliders``, ``slider_velocity``, ``forces``) and the exercise spans
(:func:`server.scripts.ankle.ankle_trajectory`) into a :class:`TherapyLog`, appended to the
patient's visits; :meth:`PatientStore.rom_chart` plots the range reached across visits.
:class:`TeachSession` records a range while the operator jogs slowly to each end.
"""

from __future__ import annotations

import builtins
import datetime as dt
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError, NotFoundError
from server.model.robot import Robot
from server.scripts.ankle import (
    DIRECTIONS,
    MAX_SPEED_DPS,
    AnkleParameters,
    ExerciseSpan,
    Foot,
    RangeOfMotion,
    motion_limit_deg,
    reached_angles,
)

__all__ = [
    "PATIENTS_SUBDIR",
    "PatientProfile",
    "PatientStore",
    "TeachSession",
    "TherapyLog",
    "check_in_workspace",
    "therapy_log",
]

Array = npt.NDArray[np.float64]

PATIENTS_SUBDIR = "patients"
"""Where the patients live under the data directory."""
_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
_ELLIPSE_POINTS = 72


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def _positive(value: Any, key: str, unit: str, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0.0 < value <= high:
        raise ConfigError(f"patient {key} = {value!r} [{unit}] must be a number in (0, {high:g}]")
    return float(value)


@dataclass(frozen=True)
class PatientProfile:
    """One foot of one patient.

    Attributes:
        id: the store's key (1-64 characters from A-Z, a-z, 0-9, ``_`` and ``-``).
        name: how the console shows the patient.
        foot: "left" or "right".
        rom: range of motion from neutral per direction [deg].
        max_speed_dps: fastest angular rate any exercise may move the foot [deg/s].
        force_threshold_n: estimated resistance that stops an exercise [N]
            (:class:`~server.control.observer.ForceGuard`; keep it above the sliders' static
            friction, 15 N on the default robot, or a still platform may trip it).
        heave_m: the exercise heave the range was checked at [m] (None: the robot's home heave).
        notes: free text.
    """

    id: str
    name: str
    foot: Foot
    rom: RangeOfMotion
    max_speed_dps: float = 10.0
    force_threshold_n: float = 40.0
    heave_m: float | None = None
    notes: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or _ID.fullmatch(self.id) is None:
            raise ConfigError(f"patient id {self.id!r} must be 1-64 characters from A-Z, a-z, 0-9, _ and -")
        if not isinstance(self.name, str):
            raise ConfigError(f"patient name must be text, got {self.name!r}")
        if self.foot not in ("left", "right"):
            raise ConfigError(f"patient foot must be 'left' or 'right', got {self.foot!r}")
        if not isinstance(self.rom, RangeOfMotion):
            raise ConfigError(f"patient rom must be a RangeOfMotion, got {type(self.rom).__name__}")
        object.__setattr__(self, "max_speed_dps", _positive(self.max_speed_dps, "max_speed_dps", "deg/s",
                                                            MAX_SPEED_DPS))
        object.__setattr__(self, "force_threshold_n", _positive(self.force_threshold_n, "force_threshold_n", "N",
                                                                1e4))
        if self.heave_m is not None:
            object.__setattr__(self, "heave_m", _positive(self.heave_m, "heave_m", "m", 10.0))

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "name": self.name, "foot": self.foot, "rom": self.rom.to_dict(),
                "max_speed_dps": self.max_speed_dps, "force_threshold_n": self.force_threshold_n,
                "heave_m": self.heave_m, "notes": self.notes}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PatientProfile:
        """From :meth:`to_dict`'s form; errors name the key, unit and bound."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"a patient profile must be a table, got {type(d).__name__}")
        missing = [k for k in ("id", "foot", "rom") if k not in d]
        if missing:
            raise ConfigError(f"patient profile is missing {', '.join(missing)}")
        return cls(d["id"], str(d.get("name", d["id"])), d["foot"], RangeOfMotion.from_dict(d["rom"]),
                   d.get("max_speed_dps", 10.0), d.get("force_threshold_n", 40.0), d.get("heave_m"),
                   str(d.get("notes", "")))


def check_in_workspace(profile: PatientProfile, robot: Robot) -> None:
    """Refuse a range of motion the robot cannot reach at the profile's heave.

    Each direction's end along its straight line from neutral, and the circumduction ellipse
    through the four ends (:mod:`server.scripts.ankle`), must be reachable.

    Raises:
        ConfigError: naming the direction, the value and the largest reachable angle.
    """
    from server.model.workspace import REASONS, reach_codes

    heave = robot.params.geometry.home_heave if profile.heave_m is None else profile.heave_m
    for direction in DIRECTIONS:
        value = profile.rom.of(direction)
        limit, reason = motion_limit_deg(robot, heave, direction, profile.foot, up_to_deg=value)
        if reason:
            raise ConfigError(f"patient {profile.id}: {direction} {value:g} deg is outside the robot's workspace at "
                              f"heave {heave:g} m; the largest reachable {direction} there is {limit:.4g} deg "
                              f"(limit: {reason})")
    r = profile.rom
    theta = np.linspace(0.0, 2 * math.pi, _ELLIPSE_POINTS, endpoint=False)
    side = 1.0 if profile.foot == "right" else -1.0
    pitch = np.radians((r.plantar_deg - r.dorsi_deg) / 2 - (r.plantar_deg + r.dorsi_deg) / 2 * np.cos(theta))
    roll = side * np.radians((r.inversion_deg - r.eversion_deg) / 2 + (r.inversion_deg + r.eversion_deg) / 2
                             * np.sin(theta))
    codes = reach_codes(robot.params, np.column_stack([np.full_like(theta, heave), roll, pitch]))
    bad = np.flatnonzero(codes != 0)
    if bad.size:
        k = int(bad[0])
        raise ConfigError(f"patient {profile.id}: the circumduction through the range of motion leaves the robot's "
                          f"workspace at heave {heave:g} m (roll {math.degrees(roll[k]):.4g} deg, pitch "
                          f"{math.degrees(pitch[k]):.4g} deg: {REASONS[int(codes[k])]}); reduce the range")


# -- therapy logs -------------------------------------------------------------------------------
@dataclass(frozen=True)
class TherapyLog:
    """What one run of an exercise did.

    Attributes:
        exercise: the script's (or exercise's) name.
        repetitions_done: repetitions completed, over every segment. repetitions_planned: planned.
        range_reached_deg: the largest angle reached per direction (:data:`~server.scripts.ankle.DIRECTIONS`)
            [deg], from the measured pose.
        peak_force_n: the largest estimated resistance during the exercise [N]
            (:func:`server.control.observer.resistance`).
        duration_s: time from the first exercise to the end of the records [s].
        when: ISO 8601 time of the run (UTC).
        stopped: why the run stopped early ("" if it completed).
        segments: per segment: ``segment``, ``type``, ``repetitions_done``, ``repetitions_planned``,
            ``range_reached_deg``.
    """

    exercise: str
    repetitions_done: int
    range_reached_deg: dict[str, float]
    peak_force_n: float
    duration_s: float
    when: str = field(default_factory=_now)
    repetitions_planned: int = 0
    stopped: str = ""
    segments: tuple[dict[str, Any], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"exercise": self.exercise, "repetitions_done": self.repetitions_done,
                "repetitions_planned": self.repetitions_planned, "range_reached_deg": dict(self.range_reached_deg),
                "peak_force_n": self.peak_force_n, "duration_s": self.duration_s, "when": self.when,
                "stopped": self.stopped, "segments": [dict(s) for s in self.segments]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TherapyLog:
        return cls(str(d["exercise"]), int(d["repetitions_done"]),
                   {str(k): float(v) for k, v in d["range_reached_deg"].items()}, float(d["peak_force_n"]),
                   float(d["duration_s"]), str(d.get("when", "")), int(d.get("repetitions_planned", 0)),
                   str(d.get("stopped", "")), tuple(dict(s) for s in d.get("segments", ())))


def _estimated_resistance(records: npt.NDArray[Any], robot: Robot | None, model: Any) -> Array:
    """Resistance per record [N]: the record's ``force_estimate_n`` if it has one, else the
    observer run over the records (the loop's state and commanded forces)."""
    names = records.dtype.names or ()
    if "force_estimate_n" in names:
        est = np.asarray(records["force_estimate_n"], dtype=np.float64)
        return np.max(np.abs(est), axis=1) if est.ndim == 2 else np.abs(est)
    from server.control.observer import MomentumObserver, resistance

    if model is None:
        if robot is None:
            from server.model import load_robot

            robot = load_robot(None)
        model = robot.dynamics
    t = np.asarray(records["t"], dtype=np.float64)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.001
    observer = MomentumObserver(model, period)
    out = np.empty(len(records))
    for k in range(len(records)):
        out[k] = resistance(observer.update(records["sliders"][k], records["slider_velocity"][k],
                                            records["forces"][k]))
    return out


def therapy_log(records: npt.NDArray[Any], spans: Sequence[ExerciseSpan | Mapping[str, Any]],
                parameters: AnkleParameters, *, exercise: str = "", t0_s: float | None = None,
                stopped: str = "", robot: Robot | None = None, model: Any = None,
                when: str | None = None) -> TherapyLog:
    """The therapy log of one run from its records and the exercise spans.

    Args:
        records: the run's samples (:data:`~server.control.link.shm.RECORD_DTYPE` fields ``t``,
            ``pose``, ``sliders``, ``slider_velocity``, ``forces``; ``force_estimate_n`` if present).
        spans: the exercise spans of :func:`~server.scripts.ankle.ankle_trajectory` (or their dicts).
        parameters: the script's parameters (the foot gives the inversion sign).
        exercise: the exercise's name (the script's).
        t0_s: record time [s] at which the spans' time 0 happened (default: the first record's;
            add the approach when the run began with one).
        stopped: why the run stopped early, if it did (e.g. the force guard's cause).
        robot, model: the model the force estimate uses when the records carry none (default:
            the robot's nominal model; the default robot without either).
        when: the run's time (ISO 8601; default now).
    """
    items = [s if isinstance(s, ExerciseSpan) else ExerciseSpan.from_dict(s) for s in spans]
    items = [s for s in items if s.type != "approach"]
    t = np.asarray(records["t"], dtype=np.float64) if len(records) else np.zeros(0)
    local = t - (t[0] if t0_s is None and len(t) else (t0_s or 0.0))
    pose = np.asarray(records["pose"], dtype=np.float64).reshape(-1, 3)
    last = float(local[-1]) if len(local) else 0.0
    start = items[0].t0_s if items else 0.0
    inside = (local >= start) & (local <= (items[-1].t1_s if items else last))
    per_segment = []
    done_total = planned_total = 0
    for s in items:
        mask = (local >= s.t0_s) & (local <= s.t1_s)
        done = sum(1 for end in s.repetition_ends_s if end <= last + 1e-9)
        reached = reached_angles(pose[mask, 1], pose[mask, 2], parameters.foot)
        per_segment.append({"segment": s.segment, "type": s.type, "repetitions_done": done,
                            "repetitions_planned": s.repetitions,
                            "range_reached_deg": {d: reached[d] for d in s.motions}})
        done_total += done
        planned_total += s.repetitions
    reached = reached_angles(pose[inside, 1], pose[inside, 2], parameters.foot)
    force = _estimated_resistance(records, robot, model) if len(records) else np.zeros(0)
    peak = float(np.max(force[inside])) if np.any(inside) else 0.0
    duration = max(0.0, min(last, items[-1].t1_s if items else last) - start)
    return TherapyLog(exercise, done_total, reached, peak, duration, when or _now(), planned_total, stopped,
                      tuple(per_segment))


# -- the store ----------------------------------------------------------------------------------
class PatientStore:
    """Patients under ``<data dir>/patients/``, one JSON file each (profile and visits).

    Args:
        data_dir: the data directory (None: :func:`server.runs.paths.default_data_dir`).
    """

    def __init__(self, data_dir: str | Path | None = None) -> None:
        from server.runs.paths import default_data_dir

        base = default_data_dir() if data_dir is None else Path(data_dir)
        self.root = base / PATIENTS_SUBDIR

    def __repr__(self) -> str:
        return f"PatientStore({str(self.root)!r})"

    def _file(self, patient_id: str) -> Path:
        if not isinstance(patient_id, str) or _ID.fullmatch(patient_id) is None:
            raise ConfigError(f"patient id {patient_id!r} must be 1-64 characters from A-Z, a-z, 0-9, _ and -")
        return self.root / f"{patient_id}.json"

    def _read(self, patient_id: str) -> dict[str, Any]:
        file = self._file(patient_id)
        if not file.is_file():
            known = ", ".join(self.ids()) or "none"
            raise NotFoundError(f"no patient {patient_id!r} in {self.root} (patients: {known})")
        try:
            data = json.loads(file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"patient file {file} cannot be read: {exc}") from None
        if not isinstance(data, dict) or "profile" not in data:
            raise ConfigError(f"patient file {file} has no profile")
        return data

    def _write(self, patient_id: str, data: Mapping[str, Any]) -> None:
        file = self._file(patient_id)
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = file.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(data, indent=2, allow_nan=False), encoding="utf-8")
        os.replace(tmp, file)

    def ids(self) -> builtins.list[str]:
        """The stored patients' ids, sorted."""
        if not self.root.is_dir():
            return []
        return sorted(p.stem for p in self.root.glob("*.json") if _ID.fullmatch(p.stem))

    def save(self, profile: PatientProfile, *, robot: Robot | None = None) -> Path:
        """Store (or replace) a profile, keeping its visits; the range is checked against the
        robot's workspace first (:func:`check_in_workspace`; default robot if none given).

        Raises:
            ConfigError: the range of motion leaves the workspace (direction, value, limit named).
        """
        if robot is None:
            from server.model import load_robot

            robot = load_robot(None)
        check_in_workspace(profile, robot)
        visits: builtins.list[Any] = []
        if self._file(profile.id).is_file():
            visits = list(self._read(profile.id).get("visits", []))
        self._write(profile.id, {"profile": profile.to_dict(), "visits": visits})
        return self._file(profile.id)

    def get(self, patient_id: str) -> PatientProfile:
        """The profile of ``patient_id``.

        Raises:
            NotFoundError: no such patient (the message lists the stored ones).
        """
        return PatientProfile.from_dict(self._read(patient_id)["profile"])

    def list(self) -> builtins.list[PatientProfile]:
        """Every stored profile, by id."""
        return [self.get(i) for i in self.ids()]

    def add_visit(self, patient_id: str, log: TherapyLog) -> int:
        """Append a run's therapy log to the patient's visits; the number of visits now."""
        data = self._read(patient_id)
        visits = list(data.get("visits", []))
        visits.append(log.to_dict())
        data["visits"] = visits
        self._write(patient_id, data)
        return len(visits)

    def visits(self, patient_id: str) -> builtins.list[TherapyLog]:
        """The patient's therapy logs, oldest first."""
        return [TherapyLog.from_dict(v) for v in self._read(patient_id).get("visits", [])]

    def rom_chart(self, patient_id: str, out_png: str | Path) -> Path:
        """A PNG of the range reached per direction across the patient's visits, with the
        profile's range of motion dashed (matplotlib, Agg backend).

        Raises:
            NotFoundError: no such patient. ConfigError: the patient has no visits.
        """
        profile, visits = self.get(patient_id), self.visits(patient_id)
        if not visits:
            raise ConfigError(f"patient {patient_id} has no visits to chart")
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.figure import Figure

        fig = Figure(figsize=(7.0, 4.0), dpi=100)
        ax = fig.add_subplot(1, 1, 1)
        x = np.arange(1, len(visits) + 1)
        for k, direction in enumerate(DIRECTIONS):
            color = f"C{k}"
            ax.plot(x, [v.range_reached_deg.get(direction, 0.0) for v in visits], "o-", color=color,
                    label=direction)
            ax.axhline(profile.rom.of(direction), color=color, linestyle="--", linewidth=0.8)
        ax.set_xticks(x, [v.when[:10] or str(i) for i, v in zip(x, visits, strict=True)], rotation=30,
                      fontsize=8)
        ax.set_xlabel("visit")
        ax.set_ylabel("range reached [deg]")
        ax.set_title(f"{profile.name} ({profile.foot} foot): range of motion per visit (dashed: profile)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        out = Path(out_png)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out)
        return out


# -- teach mode ---------------------------------------------------------------------------------
class TeachSession:
    """Record a range of motion while the operator jogs the foot slowly to each end.

    Feed every pose sample (:meth:`add`); :attr:`ranges` is the largest angle reached per
    direction from neutral. Jogging faster than ``slow_dps`` is counted (:attr:`fast_samples`),
    as a range recorded in a hurry overshoots what the patient tolerates.

    Args:
        foot: "left" or "right" (the inversion sign).
        slow_dps: the jog speed a teach run should stay below [deg/s].
    """

    def __init__(self, foot: Foot, *, slow_dps: float = 5.0) -> None:
        if foot not in ("left", "right"):
            raise ConfigError(f"teach foot must be 'left' or 'right', got {foot!r}")
        self.foot: Foot = foot
        self.slow_dps = _positive(slow_dps, "slow_dps", "deg/s", MAX_SPEED_DPS)
        self._reached = dict.fromkeys(DIRECTIONS, 0.0)
        self._last: tuple[float, float, float] | None = None
        self.samples = 0
        self.fast_samples = 0
        self.peak_speed_dps = 0.0

    def add(self, pose: npt.ArrayLike, t: float | None = None) -> None:
        """One sample: the measured pose (heave [m], roll [rad], pitch [rad]) at time ``t`` [s].

        Non-finite samples are skipped (a lost FK solution)."""
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        if p.shape != (3,):
            raise ConfigError(f"teach pose must be (heave [m], roll [rad], pitch [rad]), got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            return
        for d, v in reached_angles(p[1:2], p[2:3], self.foot).items():
            self._reached[d] = max(self._reached[d], v)
        self.samples += 1
        if t is not None and self._last is not None and t > self._last[0]:
            dtime = t - self._last[0]
            speed = math.degrees(max(abs(p[1] - self._last[1]), abs(p[2] - self._last[2]))) / dtime
            self.peak_speed_dps = max(self.peak_speed_dps, speed)
            if speed > self.slow_dps:
                self.fast_samples += 1
        if t is not None:
            self._last = (float(t), float(p[1]), float(p[2]))

    def extend(self, poses: Iterable[npt.ArrayLike], times: Iterable[float] | None = None) -> None:
        """Several samples (poses (N, 3), times (N,) [s] or None)."""
        if times is None:
            for p in poses:
                self.add(p)
        else:
            for p, t in zip(poses, times, strict=True):
                self.add(p, t)

    @property
    def reached_deg(self) -> dict[str, float]:
        """The largest angle reached per direction so far [deg]."""
        return dict(self._reached)

    @property
    def ranges(self) -> RangeOfMotion:
        """The range of motion recorded so far."""
        return RangeOfMotion.from_directions(self._reached)

    def profile(self, patient_id: str, name: str = "", *, max_speed_dps: float = 10.0,
                force_threshold_n: float = 40.0, heave_m: float | None = None) -> PatientProfile:
        """A profile with the recorded range (save it with :meth:`PatientStore.save`)."""
        return PatientProfile(patient_id, name or patient_id, self.foot, self.ranges, max_speed_dps,
                              force_threshold_n, heave_m)

