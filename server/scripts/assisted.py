"""How an active-assisted ankle script (``mode = "active_assisted"``) becomes one assist session of the loop.

The loop's active-assisted exercise (``LoopClient.start_assist``, :mod:`server.control.trajectories.assist`)
is one session: the patient leads within a range box about a centre, for a duration. An ankle
script is a list of segments; the mapping (:func:`assist_plan`) is deliberately simple:

- **Passive prefix**: the ``hold`` and ``rest`` segments before the first exercise segment
  (``dorsi_plantar``, ``inversion_eversion``, ``circumduction``) are played as planned, with the
  approach from the present pose, as one trajectory (:attr:`AssistPlan.trajectory`). It ends at
  the neutral pose (the exercise heave, level): the assist's **centre**.
- **Assisted block**: from the first exercise segment to the last segment, one session. Its
  range box is the union of the block's exercise ranges (per direction the largest
  ``dorsi_deg``, ``plantar_deg``, ``inversion_deg``, ``eversion_deg`` of its segments; a direction
  no segment names is locked at 0), converted with the foot's signs (the README's Conventions:
  dorsiflexion = pitch < 0, so pitch range = (−dorsi, +plantar); inversion is roll > 0 for a
  right foot: roll range = (−eversion, +inversion), for a left foot (−inversion, +eversion)).
  The build already refused any range beyond the patient's range of motion, so the box lies
  inside it. Its **duration** is the block's planned time (the sum of its segments' durations in
  the passive plan, repetitions, holds and rests included); ``rest`` segments inside the block only
  add their time (the patient rests; the platform stays where the patient leaves it).
  A ``hold`` inside the block cannot be mapped (a session has no positions to hold) and is
  refused naming ``segments[i].type``. **Rate**: the block's largest ``speed_dps`` (each already
  within the patient's ``max_speed_dps``), at most the loop's 1 rad/s. **Force limit**: the
  script's ``force_threshold_n``, else the patient's (the console's ``force_limit_n`` overrides).
- **End**: the script's end move (``[end]``; none when the end is the neutral pose) after the
  session has glided back to the centre (:attr:`AssistPlan.end`).

A script with no exercise segment is refused (``parameters.mode``). The range box's corners are
checked against the workspace before motion (:func:`server.control.trajectories.assist.check_range`).
Offline (``prs3 script run``, :func:`server.scripts.runner.run_script`) an active-assisted script
is refused: it needs the loop's force estimate (:func:`offline_refusal`). Its preview is the
passive plan (the box's extent at the planned speed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.trajectories import SegmentSequence, TaskTrajectory
from server.errors import ScriptError
from server.model.robot import Robot
from server.scripts.script import BuiltScript, MotionScript, ScriptContext, build_script

__all__ = ["ASSISTED_TYPES", "AssistPlan", "assist_plan", "is_active_assisted", "offline_refusal"]

Array = npt.NDArray[np.float64]

ASSISTED_TYPES = ("circumduction", "dorsi_plantar", "inversion_eversion")
"""The exercise segment types an assist session takes over."""
_EPS = 1e-9


def is_active_assisted(script: MotionScript) -> bool:
    """Whether ``script`` is an ankle script whose ``parameters.mode`` is ``"active_assisted"``."""
    return script.application == "ankle" and script.parameters.get("mode") == "active_assisted"


def offline_refusal(script: MotionScript) -> ScriptError:
    """The error that refuses an active-assisted script off the loop (``prs3 script run``)."""
    return script.error("parameters.mode", "active-assisted exercises run on the loop: use the console "
                        "(prs3 serve, Trajectory panel; POST /api/scripts/run), or set mode = \"passive\" to run "
                        "the plan offline")


@dataclass(frozen=True, eq=False)
class AssistPlan:
    """An active-assisted script as the console runs it (module docstring: the mapping).

    Attributes:
        built: the whole passive plan (:func:`server.scripts.script.build_script`; its extras keep
            the spans and parameters for the therapy log).
        trajectory: the approach and the passive prefix, ending at the centre (None: the robot is
            there already and there is no prefix).
        centre: (heave [m], roll [rad], pitch [rad]) of the session: the neutral pose.
        roll_range_rad, pitch_range_rad: (low, high) offsets about the centre [rad].
        max_rate_radps: [rad/s]. force_limit_n: [N] (None: none). duration_s: the session's [s].
        end: the end move after the session (None: it ends at the centre).
        prefix_spans: the ankle spans of the passive prefix (body time, as ``built.extras["spans"]``).
        block: the ankle spans the session replaces. first_segment: the block's first segment (from 1).
        speed_dps: the rate as the script gave it [deg/s]. range_deg: the box per direction [deg].
        segments: progress spans (``label``, ``t0_s``, ``t1_s``) on the run's time: approach,
            prefix, the session, the end.
    """

    built: BuiltScript
    trajectory: TaskTrajectory | None
    centre: tuple[float, float, float]
    roll_range_rad: tuple[float, float]
    pitch_range_rad: tuple[float, float]
    max_rate_radps: float
    force_limit_n: float | None
    duration_s: float
    end: TaskTrajectory | None
    prefix_spans: list[Any] = field(default_factory=list)
    block: list[Any] = field(default_factory=list)
    first_segment: int = 1
    speed_dps: float = 0.0
    range_deg: dict[str, float] = field(default_factory=dict)
    segments: list[dict[str, Any]] = field(default_factory=list)

    @property
    def trajectory_s(self) -> float:
        """Duration of the approach and prefix [s] (0 without)."""
        return 0.0 if self.trajectory is None else float(self.trajectory.duration)

    @property
    def end_s(self) -> float:
        """Duration of the end move [s] (0 without)."""
        return 0.0 if self.end is None else float(self.end.duration)

    @property
    def duration(self) -> float:
        """Planned time of the whole run [s]: prefix, session (its glide back not counted), end."""
        return self.trajectory_s + self.duration_s + self.end_s

    def label(self) -> str:
        """The session's progress label, e.g. "2-3 active-assisted"."""
        return _label(self.first_segment, self.block[-1].segment if self.block else self.first_segment)

    def therapy_built(self, session_t0_s: float, session_t1_s: float) -> BuiltScript:
        """:attr:`built` with the spans of the run as it went, for the kind's ``summarize`` (the therapy log):
        the prefix spans, then one span of type ``active_assisted`` over the session as it ran, from
        ``session_t0_s`` to ``session_t1_s`` [s, the run's time: 0 at its start] (its repetitions are not
        counted: the patient leads; the range reached per direction is)."""
        import dataclasses

        from server.scripts.ankle import ExerciseSpan

        shift = float(self.built.extras.get("approach_s", 0.0))
        motions = tuple(d for d, v in self.range_deg.items() if v > 0.0)
        span = ExerciseSpan(self.label(), "active_assisted", self.first_segment, session_t0_s - shift,
                            max(session_t1_s, session_t0_s) - shift, 0, (), motions,
                            {d: self.range_deg[d] for d in motions})
        extras = {**self.built.extras, "spans": [*self.prefix_spans, span]}
        return dataclasses.replace(self.built, extras=extras)

    def to_dict(self) -> dict[str, Any]:
        """The session's settings in the files' units (deg, deg/s, N, s)."""
        return {"centre": {"heave_m": self.centre[0], "roll_deg": math.degrees(self.centre[1]),
                           "pitch_deg": math.degrees(self.centre[2])},
                "roll_range_deg": [math.degrees(v) for v in self.roll_range_rad],
                "pitch_range_deg": [math.degrees(v) for v in self.pitch_range_rad],
                "range_deg": dict(self.range_deg), "speed_dps": self.speed_dps,
                "max_rate_radps": self.max_rate_radps, "force_limit_n": self.force_limit_n,
                "duration_s": self.duration_s, "first_segment": self.first_segment}


def _label(first: int, last: int) -> str:
    return f"{first if last == first else f'{first}-{last}'} active-assisted"


def _flat(trajectory: TaskTrajectory) -> tuple[list[TaskTrajectory], list[float]]:
    parts = list(trajectory.segments) if isinstance(trajectory, SegmentSequence) else [trajectory]
    starts = list(np.cumsum([0.0] + [p.duration for p in parts[:-1]]))
    return parts, [float(s) for s in starts]


def _chain(parts: Sequence[TaskTrajectory]) -> TaskTrajectory | None:
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else SegmentSequence(parts)


def assist_plan(script: MotionScript, robot: Robot, start_pose: npt.ArrayLike, period: float, *,
                context: ScriptContext | None = None, force_limit_n: float | None = None) -> AssistPlan:
    """Map an active-assisted ankle script to one assist session (module docstring).

    Args:
        script: an ankle script with ``mode = "active_assisted"``.
        robot: the robot. start_pose: where it is (heave [m], roll, pitch [rad]). period: [s].
        context: the data directory of the patients.
        force_limit_n: overrides the script's and the patient's threshold [N].

    Raises:
        ScriptError: not an active-assisted ankle script; no exercise segment (``parameters.mode``);
            a ``hold`` after the first exercise segment (``segments[i].type``); the range box
            leaves the workspace (the block's first segment named); anything the passive build refuses.
    """
    from server.control.link.commands import ASSIST_RATE_MAX_RADPS
    from server.control.trajectories.assist import check_range
    from server.control.trajectories.jog import pose_code_function
    from server.scripts.ankle import parse_segments

    if not is_active_assisted(script):
        raise script.error("parameters.mode", "not an active-assisted ankle script (mode = \"active_assisted\")")
    built = build_script(script, robot, start_pose=start_pose, period=period, context=context)
    parameters = built.extras["parameters"]
    spans = [s for s in built.extras["spans"] if s.type != "approach"]
    segs = {s.index: s for s in parse_segments(script.segments, speed_dps=parameters.speed_dps)}
    first = next((k for k, s in enumerate(spans) if s.type in ASSISTED_TYPES), None)
    if first is None:
        raise script.error("parameters.mode", "an active_assisted script needs at least one "
                           f"{', '.join(ASSISTED_TYPES)} segment (the assisted exercise); its hold and rest "
                           "segments alone make no session: use mode = \"passive\"")
    block = spans[first:]
    for s in block:
        if s.type == "hold":
            raise script.error(f"segments[{s.segment}].type", f"a hold (segment {s.segment}) after the first "
                               f"exercise segment ({block[0].segment}) cannot be mapped to the assist session: "
                               "put holds before the first exercise, or use mode = \"passive\"")
    range_deg = {d: 0.0 for d in ("dorsiflexion", "plantarflexion", "inversion", "eversion")}
    for s in block:
        for direction, angle in s.targets_deg.items():
            range_deg[direction] = max(range_deg[direction], float(angle))
    speed = max(segs[s.segment].speed_dps for s in block if s.type in ASSISTED_TYPES)
    side = 1.0 if parameters.foot == "right" else -1.0
    r = math.radians
    inv, ev = r(range_deg["inversion"]), r(range_deg["eversion"])
    roll = (-ev, inv) if side > 0 else (-inv, ev)
    pitch = (-r(range_deg["dorsiflexion"]), r(range_deg["plantarflexion"]))
    heave = robot.params.geometry.home_heave if parameters.heave_m is None else parameters.heave_m
    centre = (float(heave), 0.0, 0.0)
    problem = check_range(robot, pose_code_function(robot.params), centre, roll, pitch)
    if problem:
        raise script.error(f"segments[{block[0].segment}]", f"the assisted range box (segments "
                           f"{block[0].segment}-{block[-1].segment}) cannot be played: {problem}; reduce the ranges")
    approach_s = float(built.extras.get("approach_s", 0.0))
    t_block = approach_s + block[0].t0_s
    duration = float(block[-1].t1_s - block[0].t0_s)
    parts, starts = _flat(built.trajectory)
    prefix = [p for p, t in zip(parts, starts, strict=True) if t + p.duration <= t_block + _EPS]
    has_end = bool(built.segments) and built.segments[-1].get("label") == "end"
    end_t0 = float(built.segments[-1]["t0_s"]) if has_end else math.inf
    end = _chain([p for p, t in zip(parts, starts, strict=True) if t >= end_t0 - _EPS])
    trajectory = _chain(prefix)
    if trajectory is not None and float(np.max(np.abs(np.asarray(trajectory.end) - np.asarray(centre)))) > 1e-6:
        raise script.error("parameters.mode", "the passive prefix does not end at the centre of the assist session")
    force = force_limit_n
    if force is None:
        patient = built.extras.get("patient")
        force = next((float(v) for v in (getattr(parameters, "force_threshold_n", None),
                                          getattr(patient, "force_threshold_n", None)) if v), None)
    t_pre = 0.0 if trajectory is None else float(trajectory.duration)
    progress = [dict(s) for s in built.segments if float(s["t1_s"]) <= t_pre + _EPS and s.get("label") != "end"]
    progress.append({"label": _label(block[0].segment, block[-1].segment), "t0_s": t_pre, "t1_s": t_pre + duration})
    if end is not None:
        progress.append({"label": "end", "t0_s": t_pre + duration, "t1_s": t_pre + duration + float(end.duration)})
    return AssistPlan(built, trajectory, centre, roll, pitch, min(r(speed), ASSIST_RATE_MAX_RADPS), force, duration,
                      end, spans[:first], block, int(block[0].segment), float(speed), range_deg, progress)
