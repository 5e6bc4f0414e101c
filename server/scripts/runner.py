"""Running a motion script offline on the virtual robot, through the loop's control path.

:func:`run_script` builds the script's whole motion (approach, the kind's motion, end move;
:func:`~server.scripts.script.build_script`), refuses it before any motion if a sample leaves
the workspace or a slider speed or acceleration limit (the first violation named: time,
axis, value, bound), plans it on the control period, runs it closed-loop on a fresh virtual
robot (:func:`server.control.runtime.runner.run_closed_loop` with the twin's plant,
:func:`server.twin.job.plant_hardware`, as :func:`server.twin.job.run_twin` does), computes
the error table (:func:`server.runs.metrics.error_figures`, and the paper's Table 6 row) and,
given a catalog, saves the run there (kind ``"motion"``, the trajectory being the script's
name and description). A run whose kind summarizes it into a therapy log for a named patient
(an ankle script with ``patient = "<id>"``) adds that log to the patient's visits
(:func:`record_visit`, which the console calls too for its runs on the loop).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.controller import JointReference
from server.control.trajectories import JointTrajectory, plan
from server.errors import ConfigError, Prs3Error, TrajectoryError
from server.model.robot import Robot
from server.runs.metrics import ErrorFigures, ErrorRow, error_figures, error_row
from server.scripts.limits import Violation, measure_motion
from server.scripts.script import BuiltScript, MotionScript, ScriptContext, build_script, script_kinds

__all__ = ["ProgressCallback", "ScriptRunResult", "VisitRecord", "record_visit", "refusal", "run_script"]

ProgressCallback = Callable[[float, float, str], None]
"""on_progress(t [s], duration [s], label of the span running) during a run."""
_PROGRESS_CALLS = 200


@dataclass(frozen=True, eq=False)
class ScriptRunResult:
    """What a script's run on the virtual robot did.

    Attributes:
        name, application, description: the script's.
        controller: the law's registry name. gains: its gains (3 values each).
        errors: the run's error figures per joint (Σe, √Σe², RMS, max |e| [m], peak volts,
            saturated time). table: the paper's Table 6 row (Σe, √(Σe²/n), max |e|).
        violations: limits the law hit during the run (``t_s``, ``limit``, ``axis``, ``value``,
            ``unit``, ``bound``, ``message``); the run is not stopped by them (figures of the law).
        duration_s: robot time [s]. samples: periods run. period: [s]. wall_s: wall-clock [s].
        segments: the spans (``label``, ``t0_s``, ``t1_s``).
        extras: the kind's (e.g. the ankle's exercise spans, a therapy log).
        records: every period (:data:`~server.control.link.shm.RECORD_DTYPE`).
        run_id, run_path: the catalog's run (None: not saved).
        key: the catalog's canonical key of the script's spec.
    """

    name: str
    application: str
    description: str
    controller: str
    gains: dict[str, list[float]]
    errors: ErrorFigures
    table: ErrorRow
    violations: list[dict[str, Any]]
    duration_s: float
    samples: int
    period: float
    wall_s: float
    segments: list[dict[str, Any]]
    extras: dict[str, Any] = field(default_factory=dict)
    records: npt.NDArray[Any] | None = None
    run_id: str | None = None
    run_path: Path | None = None
    key: str = ""

    @property
    def rms_m(self) -> float:
        """RMS tracking error over the three joints [m]."""
        return float(math.sqrt(sum(v * v for v in self.errors.rms) / 3.0))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able, without the samples (``extras`` only where JSON-able)."""
        return {"name": self.name, "application": self.application, "description": self.description,
                "controller": self.controller, "gains": self.gains, "errors": self.errors.to_dict(),
                "table": self.table.as_dict(), "rms_m": self.rms_m, "violations": self.violations,
                "duration_s": self.duration_s, "samples": self.samples, "period_s": self.period,
                "wall_s": self.wall_s, "segments": self.segments, "extras": _jsonable(self.extras),
                "run_id": self.run_id, "run_path": None if self.run_path is None else str(self.run_path),
                "key": self.key}


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        pairs = ((str(k), _jsonable(v)) for k, v in value.items())
        return {k: v for k, v in pairs if v is not _SKIP}
    if isinstance(value, (list, tuple)):
        return [v for v in (_jsonable(x) for x in value) if v is not _SKIP]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    to_dict = getattr(value, "to_dict", None)
    if callable(to_dict):
        return _jsonable(to_dict())
    return _SKIP


_SKIP = object()


@dataclass(frozen=True)
class VisitRecord:
    """A therapy log added to a patient's visits: ``patient`` (id), ``visit`` (its number, from 1,
    the patient's visit count after it), ``log`` (:class:`~server.scripts.patients.TherapyLog`)."""

    patient: str
    visit: int
    log: Any

    def to_dict(self) -> dict[str, Any]:
        return {"patient": self.patient, "visit": self.visit, "log": self.log.to_dict()}


def _patient_id(extras: Mapping[str, Any]) -> str | None:
    for value in (extras.get("patient_id"), getattr(extras.get("patient"), "id", None),
                  getattr(extras.get("parameters"), "patient", None)):
        if isinstance(value, str) and value:
            return value
    return None


def record_visit(result: ScriptRunResult | Mapping[str, Any], context: ScriptContext | None = None
                 ) -> VisitRecord | None:
    """Add a run's therapy log to its patient's visits (:meth:`~server.scripts.patients.PatientStore.add_visit`).

    Args:
        result: a :class:`ScriptRunResult`, or the extras of a run (the built script's extras
            updated with the kind's ``summarize``: ``therapy_log`` and the patient, as
            ``patient_id``, a ``patient`` profile or ``parameters.patient``).
        context: where the patients are (its ``data_dir``; None: the default data directory).

    Returns:
        The visit added, or None when the run has no therapy log or names no patient.

    Raises:
        NotFoundError: the patient is not (or no longer) stored. ConfigError: the patient's file
            cannot be read or written.
    """
    extras = result.extras if isinstance(result, ScriptRunResult) else result
    log = extras.get("therapy_log")
    patient = _patient_id(extras)
    if log is None or patient is None:
        return None
    from server.scripts.patients import PatientStore

    number = PatientStore((context or ScriptContext()).data_dir).add_visit(patient, log)
    return VisitRecord(patient, number, log)


def refusal(script: MotionScript, violation: Violation) -> TrajectoryError:
    """The error that refuses ``script`` before motion for its first ``violation``."""
    return TrajectoryError(f"motion script {script.name!r} refused before motion: {violation.message}",
                           time=violation.t_s, reason=violation.axis)


class _Reference:
    def __init__(self, joint: JointTrajectory, on_step: Callable[[int], None] | None) -> None:
        self.joint = joint
        self.n = len(joint)
        self.end = JointReference.hold(joint.position[-1])
        self.on_step = on_step

    def __call__(self, k: int, t: float) -> JointReference:
        if self.on_step is not None:
            self.on_step(k)
        if k >= self.n:
            return self.end
        j = self.joint
        return JointReference(j.position[k], j.velocity[k], j.acceleration[k])


def _progress(built: BuiltScript, joint: JointTrajectory, on_progress: ProgressCallback | None
              ) -> Callable[[int], None] | None:
    if on_progress is None:
        return None
    every = max(1, len(joint) // _PROGRESS_CALLS)
    duration = float(built.trajectory.duration)
    spans = built.segments

    def step(k: int) -> None:
        if k % every == 0 or k == len(joint) - 1:
            t = k * joint.period
            label = next((s["label"] for s in spans if s["t0_s"] <= t < s["t1_s"]), spans[-1]["label"] if spans else "")
            on_progress(min(t, duration), duration, str(label))

    return step


def run_script(script: MotionScript, robot: Robot, *, controller: str | None = None,
               on_progress: ProgressCallback | None = None, catalog: Any = None,
               gains: Mapping[str, Any] | None = None, start_pose: npt.ArrayLike | None = None,
               period: float | None = None, seconds_max: float | None = None,
               context: ScriptContext | None = None, robot_file: str | None = None,
               visits: bool = True) -> ScriptRunResult:
    """Run ``script`` on a fresh virtual robot, closed-loop, and report its tracking error.

    Args:
        script: a loaded script (:func:`~server.scripts.script.load_script`).
        robot: the robot (its parameters simulate the plant and plan the motion).
        controller: the law (registry name; default: the loop's default law).
        on_progress: called about 200 times with (t [s], duration [s], span label).
        catalog: a :class:`~server.runs.catalog.Catalog` to save the run into (None: not saved).
        gains: gains of the law (the others: its defaults).
        start_pose: the pose the robot is in at the start (default: neutral) [m, rad, rad].
        period: control period [s] (default: the robot's).
        seconds_max: refuse a run longer than this [s] (None: no bound but the check's).
        context: what the kind may need (the data directory of patients).
        robot_file: the robot file ``robot`` was loaded from (for the run's metadata).
        visits: add the run's therapy log to its patient's visits (:func:`record_visit`; the
            result's ``extras["visit"]`` is the :class:`VisitRecord`, or ``extras["visit_error"]``
            says why it could not be added: the run is kept either way).

    Raises:
        TrajectoryError: the motion leaves the workspace or a slider limit, refused before
            motion (the first violation's time, axis, value and bound named).
        ConfigError: a run longer than ``seconds_max``; ScriptError: the kind refuses the script, or
            an active-assisted ankle script (``parameters.mode``: it runs on the loop, from the console).
        ControllerError, InvalidGain: an unknown law or a bad gain.
    """
    from server.control.link.options import LoopOptions
    from server.control.registry import create_controller
    from server.control.runtime.runner import run_closed_loop
    from server.experiments.output import log_records
    from server.scripts.assisted import is_active_assisted, offline_refusal
    from server.twin.job import plant_hardware, violation_rows

    if is_active_assisted(script):  # the session needs the loop's force estimate (server.scripts.assisted)
        raise offline_refusal(script)
    t_wall = time.perf_counter()
    started = time.time()
    T = robot.params.control.period if period is None else float(period)
    built = build_script(script, robot, start_pose=start_pose, period=T, context=context)
    duration = float(built.trajectory.duration)
    if seconds_max is not None and duration > seconds_max:
        raise ConfigError(f"motion script {script.name!r} runs {duration:.6g} s, more than the "
                          f"{seconds_max:g} s allowed (seconds_max, --seconds-max)")
    check = measure_motion(robot, built.trajectory, T)
    if check.violations:
        raise refusal(script, check.violations[0])
    law = create_controller(controller or LoopOptions().controller, robot.dynamics, robot.params, dict(gains or {}),
                            period=T)
    joint = plan(robot, built.trajectory, period=T, check_speed=False)
    start = joint.position[0]
    hardware = plant_hardware(robot, start)
    law_gains = {k: [float(x) for x in np.asarray(v, dtype=float).reshape(-1)] for k, v in law.gains.items()}
    meta = {"controller": law.name, "robot": robot.params.name, "script": script.name, "gains": law_gains}
    log = run_closed_loop(robot, hardware, law, _Reference(joint, _progress(built, joint, on_progress)), len(joint),
                          period=T, start=start, meta=meta, on_violation="record")
    records = log_records(log, joint.task.pose)
    figures = error_figures(records, T)
    table = error_row(law.title or law.name, records["sliders"] - records["slider_ref"], kind="table6")
    extras = dict(built.extras)
    kind = script_kinds().get(script.application)
    summarize = getattr(kind, "summarize", None)
    if callable(summarize):
        try:
            extras.update(summarize(script, built, records, robot, context=context or ScriptContext()))
        except Exception as exc:  # the run happened: a kind's failing summary must not lose it
            extras["summary_error"] = f"{type(exc).__name__}: {exc}"
    if visits and "summary_error" not in extras:
        try:
            visit = record_visit(extras, context)
        except (Prs3Error, OSError) as exc:  # the run happened: keep it, say why the visit is missing
            extras["visit_error"] = f"{type(exc).__name__}: {exc}"
        else:
            if visit is not None:
                extras["visit"] = visit
    wall = time.perf_counter() - t_wall
    result = ScriptRunResult(script.name, script.application, built.description, law.name, law_gains, figures, table,
                             violation_rows(log), len(joint) * T, len(joint), T, wall, built.segments, extras, records,
                             key=built.key)
    if catalog is not None:
        result = _save(catalog, result, script, robot_file, started)
    return result


def _save(catalog: Any, result: ScriptRunResult, script: MotionScript, robot_file: str | None,
          started: float) -> ScriptRunResult:
    """Write the run's file into the catalog (kind ``"motion"``) and return the result with its id."""
    import dataclasses

    from server.control.safety.supervisor import SafetyState
    from server.runs.schema import RunMetadata, parse_gains
    from server.runs.writer import write_run

    run_id, path = catalog.new_run_path(started)
    words = f"{script.name}: {result.description}" if result.description else script.name
    notes = {"script": {"name": script.name, "application": script.application,
                        "path": None if script.path is None else str(script.path), "segments": result.segments,
                        "end": script.end, "wall_s": result.wall_s, "extras": _jsonable(result.extras)}}
    metadata = RunMetadata(producer="experiment", robot=robot_file, controller=result.controller,
                           gains=parse_gains(result.gains), controllers=(result.controller,),
                           states=tuple(s.value for s in SafetyState), backend="sim", period=result.period,
                           trajectory=words, started_unix=started, stopped_unix=started + result.wall_s, notes=notes)
    assert result.records is not None
    write_run(path, result.records, metadata)
    catalog.add(path, kind="motion", run_id=run_id, trajectory_key=result.key, tags=("script", script.application),
                note=f"motion script {script.name!r} on the virtual robot")
    return dataclasses.replace(result, run_id=run_id, run_path=Path(path))
