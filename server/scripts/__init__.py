"""Motion scripts: driving-simulation cueing and ankle rehabilitation (issue 12).

- :mod:`server.scripts.script`: the TOML script format, the script kinds (built-in
  ``driving`` and ``ankle``, plug-ins through the entry-point group ``prs3.script_kinds``),
  the shipped scripts and the preview;
- :mod:`server.scripts.limits`: the workspace and slider speed/acceleration check of a motion;
- :mod:`server.scripts.runner`: a script's closed-loop run on the virtual robot;
- the kinds' own modules (washout, telemetry, vestibular, udp; ankle, patients).

Rank: beside the experiments and the twin (it may use them; the console and the CLI use it).
"""

from server.scripts.ankle import AnkleParameters, ExerciseSpan, ankle_trajectory
from server.scripts.driving_profile import DEFAULT_PROFILE, DrivingProfile, list_profiles, load_profile, save_profile
from server.scripts.limits import SliderLimits, Violation, check_motion, slider_limits
from server.scripts.live import LiveCue
from server.scripts.patients import PatientProfile, PatientStore, TeachSession, TherapyLog, therapy_log
from server.scripts.runner import ScriptRunResult, VisitRecord, record_visit, run_script
from server.scripts.script import (
    BuiltScript,
    MotionScript,
    ScriptContext,
    ScriptInfo,
    ScriptKind,
    ScriptPreview,
    build_script,
    list_scripts,
    load_script,
    preview,
    script_kinds,
)
from server.scripts.telemetry import (
    Telemetry,
    TelemetrySample,
    driving_segments_to_telemetry,
    read_telemetry_csv,
    synthetic_drive,
    write_telemetry_csv,
)
from server.scripts.udp import TelemetryReceiver
from server.scripts.vestibular import CueScore, compare_profiles, perceived, score
from server.scripts.washout import ClassicalWashout, CueLimits, CueResult, cue, cue_trajectory, workspace_limits

__all__ = [
    "AnkleParameters",
    "BuiltScript",
    "ClassicalWashout",
    "CueLimits",
    "CueResult",
    "CueScore",
    "DEFAULT_PROFILE",
    "DrivingProfile",
    "ExerciseSpan",
    "LiveCue",
    "MotionScript",
    "PatientProfile",
    "PatientStore",
    "ScriptContext",
    "ScriptInfo",
    "ScriptKind",
    "ScriptPreview",
    "ScriptRunResult",
    "SliderLimits",
    "TeachSession",
    "Telemetry",
    "TelemetryReceiver",
    "TelemetrySample",
    "TherapyLog",
    "Violation",
    "VisitRecord",
    "ankle_trajectory",
    "build_script",
    "check_motion",
    "compare_profiles",
    "cue",
    "cue_trajectory",
    "driving_segments_to_telemetry",
    "list_profiles",
    "list_scripts",
    "load_profile",
    "load_script",
    "perceived",
    "preview",
    "read_telemetry_csv",
    "record_visit",
    "run_script",
    "save_profile",
    "score",
    "script_kinds",
    "slider_limits",
    "synthetic_drive",
    "therapy_log",
    "workspace_limits",
    "write_telemetry_csv",
]
