"""The built-in script kinds: ``driving`` (washout cueing of telemetry) and ``ankle`` (rehabilitation).

Thin adapters between the script format (:mod:`server.scripts.script`) and each
application's own modules, imported only when a script of the kind is validated or built:

- ``driving``: ``[parameters]`` is a driving profile
  (:meth:`server.scripts.driving_profile.DrivingProfile.from_dict`); segments of type ``telemetry``
  (``file``: a telemetry CSV, relative to the script) and ``synthetic`` (``kind`` and its
  parameters) become one telemetry log (:func:`server.scripts.telemetry.driving_segments_to_telemetry`)
  that the classical washout cues (:func:`server.scripts.washout.cue_trajectory`).
- ``ankle``: ``[parameters]`` are the exercise's (:meth:`server.scripts.ankle.AnkleParameters.from_dict`:
  foot, patient id, heave, force threshold, mode); segments are exercises (``dorsi_plantar``,
  ``inversion_eversion``, ``circumduction``, ``hold``, ``rest``) turned into minimum-jerk
  motion within the patient's range and speed (:func:`server.scripts.ankle.ankle_trajectory`;
  the patient from :class:`server.scripts.patients.PatientStore` of the context's data
  directory). The exercise spans go into the run's extras, for the therapy log.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from server.errors import NotFoundError, ScriptError
from server.model.robot import Robot
from server.scripts.script import BuiltScript, MotionScript, ScriptContext

__all__ = ["ANKLE_SEGMENTS", "AnkleKind", "DRIVING_SEGMENTS", "DrivingKind"]

Array = npt.NDArray[np.float64]

DRIVING_SEGMENTS = ("synthetic", "telemetry")
"""Segment types of a driving script."""
ANKLE_SEGMENTS = ("circumduction", "dorsi_plantar", "hold", "inversion_eversion", "rest")
"""Segment types of an ankle script."""


def _check_types(script: MotionScript, types: tuple[str, ...]) -> None:
    for i, seg in enumerate(script.segments, start=1):
        if seg.get("type") not in types:
            raise script.error(f"segments[{i}].type", f"unknown {script.application} segment type "
                               f"{seg.get('type')!r}; the types are {', '.join(types)}")


class DrivingKind:
    """Driving simulation: vehicle telemetry (logged or synthetic) cued by the classical washout."""

    name = "driving"

    def _profile(self, script: MotionScript, context: ScriptContext | None) -> Any:
        """The driving profile of ``[parameters]``; without a context (at load) a saved base
        profile (``profile = "<name>"``) is not looked up, only the other keys are checked."""
        from server.scripts.driving_profile import DrivingProfile

        if context is None:
            return DrivingProfile.from_dict({k: v for k, v in script.parameters.items() if k != "profile"},
                                            where="parameters")
        return DrivingProfile.from_dict(script.parameters, where="parameters", data_dir=context.data_dir)

    def _telemetry(self, script: MotionScript) -> Any:
        from server.scripts.telemetry import driving_segments_to_telemetry

        return driving_segments_to_telemetry(script.segments, script.base_dir)

    def validate(self, script: MotionScript) -> None:
        """The profile's keys and every segment (a telemetry file must exist and read)."""
        _check_types(script, DRIVING_SEGMENTS)
        self._profile(script, None)
        for i, seg in enumerate(script.segments, start=1):
            if seg["type"] == "telemetry":
                file = seg.get("file")
                if not (isinstance(file, str) and file):
                    raise script.error(f"segments[{i}].file", f"a telemetry segment needs file = \"<CSV>\" "
                                       f"(relative to the script), got {file!r}")
                if not (script.base_dir / file).is_file():
                    raise script.error(f"segments[{i}].file", f"telemetry file {script.base_dir / file} not found")
        self._telemetry(script)

    def build(self, script: MotionScript, robot: Robot, start_pose: Array, period: float, *,
              context: ScriptContext) -> BuiltScript:
        from server.scripts.washout import cue_trajectory

        profile = self._profile(script, context)
        telemetry = self._telemetry(script)
        trajectory = cue_trajectory(telemetry, profile, robot, period)
        spans = [{"label": sp.label, "t0_s": float(sp.t0_s), "t1_s": float(sp.t1_s)} for sp in telemetry.spans]
        end = spans[-1]["t1_s"] if spans else 0.0
        if float(trajectory.duration) > end + 1e-9:  # the washout settling back to neutral after the log
            spans.append({"label": "washout to neutral", "t0_s": end, "t1_s": float(trajectory.duration)})
        words = script.description or f"{script.name}: driving cue of {len(script.segments)} segment(s)"
        return BuiltScript(trajectory, words, script.key(), spans,
                           {"profile": getattr(profile, "to_dict", lambda: {})()})


class AnkleKind:
    """Ankle rehabilitation: exercises within the patient's range and speed, minimum-jerk."""

    name = "ankle"

    def _parameters(self, script: MotionScript) -> Any:
        from server.scripts.ankle import AnkleParameters

        return AnkleParameters.from_dict(script.parameters)

    def _patient(self, parameters: Any, context: ScriptContext) -> Any:
        patient_id = getattr(parameters, "patient", None)
        if not patient_id:
            return None
        from server.scripts.patients import PatientStore

        try:
            return PatientStore(context.data_dir).get(patient_id)
        except NotFoundError as exc:
            raise ScriptError(str(exc), key="parameters.patient") from None

    def validate(self, script: MotionScript) -> None:
        """The parameters' and the segments' keys (the patient's and the robot's limits are checked at build)."""
        from server.scripts.ankle import parse_segments

        _check_types(script, ANKLE_SEGMENTS)
        parameters = self._parameters(script)
        parse_segments(script.segments, speed_dps=parameters.speed_dps)

    def build(self, script: MotionScript, robot: Robot, start_pose: Array, period: float, *,
              context: ScriptContext) -> BuiltScript:
        from server.scripts.ankle import ankle_trajectory

        parameters = self._parameters(script)
        patient = self._patient(parameters, context)
        trajectory, spans = ankle_trajectory(parameters, script.segments, patient, robot, start_pose)
        segments = [_span(s, i) for i, s in enumerate(spans, start=1)]
        words = script.description or f"{script.name}: ankle exercises, {len(script.segments)} segment(s)"
        force = next((v for v in (getattr(parameters, "force_threshold_n", None),
                                  getattr(patient, "force_threshold_n", None)) if v), None)
        return BuiltScript(trajectory, words, script.key(), segments,
                           {"spans": list(spans), "parameters": parameters, "patient": patient,
                            "force_limit_n": force})

    def summarize(self, script: MotionScript, built: BuiltScript, records: Any, robot: Robot, *,
                  context: ScriptContext, stopped: str = "") -> dict[str, Any]:
        """The run's therapy log (:func:`server.scripts.patients.therapy_log`) and the patient's id (None: no
        patient); :func:`server.scripts.runner.run_script` adds the log to that patient's visits
        (:func:`server.scripts.runner.record_visit`), and so does the console for its runs on the loop.

        ``records["t"]`` is the run's time [s] (0 at the start of the approach); ``stopped`` says why
        the run ended early ("" if it completed; e.g. the force guard's latch message)."""
        from server.scripts.patients import therapy_log

        log = therapy_log(records, built.extras["spans"], built.extras["parameters"], exercise=script.name,
                          t0_s=float(built.extras.get("approach_s", 0.0)), robot=robot, stopped=stopped)
        return {"therapy_log": log, "patient_id": built.extras["parameters"].patient}


def _span(span: Any, index: int) -> dict[str, Any]:
    """A span of the ankle module as ``label``, ``t0_s``, ``t1_s`` (a mapping or an object)."""
    get = span.get if isinstance(span, dict) else lambda k, d=None: getattr(span, k, d)
    label = get("label") or get("exercise") or get("type") or f"segment {index}"
    t0 = float(get("t0_s", get("t0", 0.0)) or 0.0)
    t1 = float(get("t1_s", get("t1", t0)) or t0)
    return {"label": str(label), "t0_s": t0, "t1_s": t1}
