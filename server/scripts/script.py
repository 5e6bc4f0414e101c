"""Motion scripts: the TOML format, the script kinds, the shipped scripts and the preview.

A script is a TOML file::

    name = "lane change"
    application = "driving"            # a script kind: "driving", "ankle" or a plug-in's
    description = "a double lane change at 80 km/h"
    [parameters]                       # the kind's profile / patient / options
    tilt_rate_limit_dps = 3.0
    [[segments]]                       # what runs, in order; each has a type and the kind's keys
    type = "synthetic"
    kind = "lane_change"
    [end]                              # where the run ends: pose = "neutral" | "start",
    pose = "neutral"                   # or heave_m, roll_deg, pitch_deg (default: neutral)

:func:`load_script` reads and validates one (the kind validates its parameters and
segments); every error is a :class:`~server.errors.ScriptError` whose message names the line,
the key (``segments[2].amplitude_deg``: segments counted from 1), the unit and the bound. A
telemetry CSV given in place of a script is a driving script with the default profile and one
``telemetry`` segment.

Script kinds (:class:`ScriptKind`) turn a script into a task trajectory. The built-ins are
``"driving"`` (classical washout of vehicle telemetry, :mod:`server.scripts.washout`) and
``"ankle"`` (rehabilitation exercises, :mod:`server.scripts.ankle`); third parties add kinds
through the entry-point group ``prs3.script_kinds`` (an object, or a class built without
arguments, with ``name``, ``validate`` and ``build``).

Every run starts at the pose the robot is in with a smooth approach (a quintic point-to-point
move, speed-limited) to the script's first pose and ends at the defined end pose
(:func:`build_script`); :func:`preview` samples the whole of it and checks it against the
workspace and the slider speed and acceleration limits (:mod:`server.scripts.limits`).
"""

from __future__ import annotations

import importlib.metadata
import math
import re
import tomllib
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from server.control.trajectories import PointToPoint, SegmentSequence, TaskTrajectory
from server.errors import ConfigError, Prs3Error, ScriptError, TrajectoryError
from server.model.robot import Robot
from server.runs.catalog import trajectory_key
from server.scripts._toml_lines import KeyLines, syntax_error_line
from server.scripts.limits import SliderLimits, Violation, measure_motion

__all__ = ["APPROACH_ACCEL", "APPROACH_SPEED", "BuiltScript", "ENTRY_POINT_GROUP", "EXAMPLES_DIR", "MotionScript",
           "ScriptContext", "ScriptInfo", "ScriptKind", "ScriptPreview", "TELEMETRY_HEADER", "build_script",
           "list_scripts", "load_script", "neutral_pose", "preview", "script_kinds"]

Array = npt.NDArray[np.float64]

ENTRY_POINT_GROUP = "prs3.script_kinds"
"""Entry-point group through which other packages add script kinds."""
EXAMPLES_DIR = Path(__file__).resolve().parent / "examples"
"""The scripts that ship with prs3."""
TELEMETRY_HEADER = "time_s,accel_x_mps2,accel_y_mps2,accel_z_mps2,roll_rate_dps,pitch_rate_dps"
"""First line of a telemetry CSV (:func:`server.scripts.telemetry.read_telemetry_csv`)."""
APPROACH_SPEED = (0.05, math.radians(15.0), math.radians(15.0))
"""Peak rates of the approach and end moves (heave [m/s], roll, pitch [rad/s]): gentle for an occupant."""
APPROACH_ACCEL = (0.25, math.radians(60.0), math.radians(60.0))
"""Peak accelerations of the approach and end moves [m/s², rad/s², rad/s²]."""
MIN_MOVE_S = 0.5
"""Shortest approach or end move [s]."""

_TOP_KEYS = ("application", "description", "end", "name", "parameters", "segments")
_END_KEYS = ("duration_s", "heave_m", "pitch_deg", "pose", "roll_deg")
_END_POSES = ("neutral", "start")
_MAX_SEGMENTS = 10_000
_MAX_END_S = 60.0


# -- the script ---------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MotionScript:
    """A loaded, validated motion script.

    Attributes:
        name: its name. application: its script kind's name. description: in words.
        parameters: the ``[parameters]`` table (the kind's profile / patient / options).
        segments: the ``[[segments]]`` tables in order (each with ``type``).
        end: the ``[end]`` table (``{"pose": "neutral"}`` when the file has none).
        path: the file (None: given as text). text: the TOML text (line numbers refer to it).
    """

    name: str
    application: str
    description: str
    parameters: dict[str, Any]
    segments: list[dict[str, Any]]
    end: dict[str, Any]
    path: Path | None
    text: str
    _lines: KeyLines = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_lines", KeyLines(self.text))

    @property
    def base_dir(self) -> Path:
        """Directory that relative file names in the script (telemetry CSVs) are taken from."""
        return self.path.parent if self.path is not None else Path.cwd()

    @property
    def source(self) -> str:
        """The file, or ``<script name>`` for a script given as text."""
        return str(self.path) if self.path is not None else f"<script {self.name or '?'}>"

    def line_of(self, key: str) -> int | None:
        """Line (1-based) of a dotted key in :attr:`text` (or of its nearest located parent)."""
        return self._lines.line(key)

    def error(self, key: str, message: str) -> ScriptError:
        """A :class:`ScriptError` at ``key``, its message prefixed with the file, the line and the key."""
        return _error(self.source, self._lines, key, message)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "application": self.application, "description": self.description,
                "parameters": self.parameters, "segments": self.segments, "end": self.end,
                "path": None if self.path is None else str(self.path)}

    def key(self) -> str:
        """The catalog's canonical key of what this script runs (same content, same key)."""
        return trajectory_key({"script": self.name, "application": self.application, "parameters": self.parameters,
                               "segments": self.segments, "end": self.end})


def _error(source: str, lines: KeyLines, key: str, message: str) -> ScriptError:
    line = lines.line(key) if key else None
    where = ", ".join(p for p in (source, f"line {line}" if line else "", key) if p)
    return ScriptError(f"{where}: {message}", line=line, key=key)


# -- script kinds -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScriptContext:
    """What a kind may need besides the script and the robot.

    Attributes:
        data_dir: the data directory (patients, profiles; None: ``server.runs.paths.default_data_dir``).
    """

    data_dir: Path | None = None


@dataclass(frozen=True, eq=False)
class BuiltScript:
    """A script turned into motion.

    Attributes:
        trajectory: the task trajectory the run follows.
        description: what runs, in words.
        key: the catalog's canonical key of the run's spec.
        segments: spans for progress and plots: ``label``, ``t0_s``, ``t1_s`` [s] on the
            trajectory's time.
        extras: what the kind keeps for after the run (e.g. the ankle's exercise spans).
    """

    trajectory: TaskTrajectory
    description: str
    key: str
    segments: list[dict[str, Any]]
    extras: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class ScriptKind(Protocol):
    """A kind of motion script (an application): validates scripts and builds their motion."""

    name: str

    def validate(self, script: MotionScript) -> None:
        """Check the parameters and segments; raise :class:`ScriptError` (``script.error(key, ...)``)."""

    def build(self, script: MotionScript, robot: Robot, start_pose: Array, period: float, *,
              context: ScriptContext) -> BuiltScript:
        """The motion of ``script`` for ``robot``, the run starting at ``start_pose`` [m, rad, rad].

        The trajectory may start anywhere: :func:`build_script` adds the approach from
        ``start_pose`` and the end move if it does not start or end there itself.
        """

    # Optional: ``summarize(script, built, records, robot, *, context) -> dict`` — what the kind
    # makes of a finished run's records (the ankle's therapy log); merged into the run's extras.


def _builtin_kinds() -> dict[str, ScriptKind]:
    from server.scripts.kinds import AnkleKind, DrivingKind

    return {k.name: k for k in (DrivingKind(), AnkleKind())}


def _plugin(ep: Any) -> ScriptKind:
    obj = ep.load()
    if isinstance(obj, type):
        obj = obj()
    name = getattr(obj, "name", None)
    if not (isinstance(name, str) and name.strip()):
        raise ConfigError(f"it has no `name` (a non-empty text), got {name!r}")
    for method in ("validate", "build"):
        if not callable(getattr(obj, method, None)):
            raise ConfigError(f"script kind {name!r} has no method {method}()")
    return obj


def _discover() -> tuple[dict[str, ScriptKind], dict[str, str]]:
    """The kinds by name and the plug-ins that could not be loaded (entry point name -> why)."""
    kinds = _builtin_kinds()
    problems: dict[str, str] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            kind = _plugin(ep)
        except Exception as exc:  # a broken plug-in must not take the built-in kinds down
            problems[ep.name] = f"{ep.value}: {type(exc).__name__}: {exc}"
            continue
        if kind.name in kinds:
            problems[ep.name] = f"{ep.value}: kind {kind.name!r} exists already"
            continue
        kinds[kind.name] = kind
    return kinds, problems


def script_kinds() -> dict[str, ScriptKind]:
    """Every script kind by name: the built-ins and the entry points of :data:`ENTRY_POINT_GROUP`.

    A plug-in that cannot be loaded (or whose name is taken) is skipped with a
    ``RuntimeWarning`` naming its entry point and why.
    """
    kinds, problems = _discover()
    for name, why in problems.items():
        warnings.warn(f"skipping script kind entry point {name} = {why}", RuntimeWarning, stacklevel=2)
    return kinds


def _kind(application: str, lines: KeyLines, source: str) -> ScriptKind:
    kinds, problems = _discover()
    if application in kinds:
        return kinds[application]
    broken = f"; plug-ins that failed to load: {'; '.join(f'{k} ({v})' for k, v in problems.items())}" \
        if problems else ""
    raise _error(source, lines, "application", f"unknown application {application!r}: the script kinds are "
                 f"{', '.join(sorted(kinds))}{broken}")


# -- loading ------------------------------------------------------------------------------------
def _telemetry_script(path: Path) -> MotionScript:
    text = (f'name = "{path.stem}"\napplication = "driving"\n'
            f'description = "telemetry replay of {path.name} with the default driving profile"\n'
            f'\n[[segments]]\ntype = "telemetry"\nfile = "{path.name}"\n')
    return MotionScript(path.stem, "driving", f"telemetry replay of {path.name} with the default driving profile",
                        {}, [{"type": "telemetry", "file": path.name}], {"pose": "neutral"}, path, text)


def _is_telemetry(path: Path | None, text: str) -> bool:
    first = text.lstrip("\ufeff").split("\n", 1)[0].strip().replace(" ", "")
    return first == TELEMETRY_HEADER or (path is not None and path.suffix.lower() == ".csv")


def _number(script_err: Any, key: str, value: Any, unit: str, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise script_err(key, f"must be a finite number [{unit}] in [{low:g}, {high:g}], got {value!r}")
    if not low <= value <= high:
        raise script_err(key, f"{value:g} {unit} must be in [{low:g}, {high:g}] {unit}")
    return float(value)


def _end(raw: Any, err: Any) -> dict[str, Any]:
    if raw is None:
        return {"pose": "neutral"}
    if not isinstance(raw, dict):
        raise err("end", f"must be a table (pose = \"neutral\"|\"start\", or heave_m, roll_deg, pitch_deg), "
                  f"got {type(raw).__name__}")
    unknown = sorted(set(raw) - set(_END_KEYS))
    if unknown:
        raise err(f"end.{unknown[0]}", f"unknown key; [end] takes {', '.join(_END_KEYS)}")
    out: dict[str, Any] = {}
    if "duration_s" in raw:
        out["duration_s"] = _number(err, "end.duration_s", raw["duration_s"], "s", MIN_MOVE_S, _MAX_END_S)
    axes = [k for k in ("heave_m", "roll_deg", "pitch_deg") if k in raw]
    if "pose" in raw:
        if axes:
            raise err(f"end.{axes[0]}", "give either pose or heave_m, roll_deg and pitch_deg, not both")
        if raw["pose"] not in _END_POSES:
            raise err("end.pose", f"must be one of {', '.join(repr(p) for p in _END_POSES)}, got {raw['pose']!r}")
        out["pose"] = raw["pose"]
        return out
    if not axes:
        out["pose"] = "neutral"
        return out
    missing = [k for k in ("heave_m", "roll_deg", "pitch_deg") if k not in raw]
    if missing:
        raise err(f"end.{missing[0]}", "missing: an end pose needs heave_m, roll_deg and pitch_deg")
    out["heave_m"] = _number(err, "end.heave_m", raw["heave_m"], "m", 0.0, 5.0)
    out["roll_deg"] = _number(err, "end.roll_deg", raw["roll_deg"], "deg", -90.0, 90.0)
    out["pitch_deg"] = _number(err, "end.pitch_deg", raw["pitch_deg"], "deg", -90.0, 90.0)
    return out


def _located(exc: Exception, script: MotionScript) -> ScriptError:
    """A kind's error as a :class:`ScriptError` at the first key of the script its message names."""
    if isinstance(exc, ScriptError) and exc.line is not None:
        return exc
    message = str(exc)
    key = getattr(exc, "key", "") or ""
    if not key:
        for m in re.finditer(r"\b((?:parameters|segments|end)(?:\[\d+\])?(?:\.[A-Za-z_][\w]*(?:\[\d+\])?)*)", message):
            key = m.group(1)
            break
    if key and message.startswith(f"{key}: "):
        message = message[len(key) + 2:]
    elif key and message.startswith(key):  # "segments[1].duration_s = 0.5 s must be ...": the key leads already
        line = script.line_of(key)
        return ScriptError(f"{script.source}{f', line {line}' if line else ''}: {message}", line=line, key=key)
    return script.error(key, message)


def load_script(source: str | Path, *, text: str | None = None) -> MotionScript:
    """Read and validate a motion script (or a telemetry CSV, see the module's docstring).

    Args:
        source: the file; with ``text``, only the name errors give it.
        text: the script's text (then the file is not read).

    Raises:
        ScriptError: a file that cannot be read, a TOML syntax error, a missing or wrong key,
            an unknown application (the kinds listed), or what the kind refuses; the message
            names the line, the key, the unit and the bound.
    """
    path = Path(source).expanduser().absolute() if text is None or str(source) else None
    if text is None:
        assert path is not None
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ScriptError(f"cannot read the motion script {path}: {exc}") from None
    label = str(source) if str(source) else "<script>"
    if _is_telemetry(path, text):
        if path is None:
            raise ScriptError(f"{label}: a telemetry CSV must be given as a file (its samples are read from it)")
        return _validated(_telemetry_script(path))
    lines = KeyLines(text)

    def err(key: str, message: str) -> ScriptError:
        return _error(label, lines, key, message)

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        line = syntax_error_line(str(exc))
        raise ScriptError(f"{label}{f', line {line}' if line else ''}: TOML syntax error: {exc}", line=line) from None
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise err(unknown[0], f"unknown key; a script has {', '.join(_TOP_KEYS)}")
    name = data.get("name")
    if not (isinstance(name, str) and name.strip() and len(name) <= 200):
        raise err("name", f"must be a non-empty text of at most 200 characters, got {name!r}")
    application = data.get("application")
    if not (isinstance(application, str) and application):
        raise err("application", f"must be the name of a script kind (e.g. \"driving\", \"ankle\"), "
                  f"got {application!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise err("description", f"must be a text, got {type(description).__name__}")
    parameters = data.get("parameters", {})
    if not isinstance(parameters, dict):
        raise err("parameters", f"must be a table ([parameters]), got {type(parameters).__name__}")
    segments = data.get("segments")
    if not (isinstance(segments, list) and segments):
        raise err("segments", "missing: a script needs at least one [[segments]] table")
    if len(segments) > _MAX_SEGMENTS:
        raise err("segments", f"{len(segments)} segments, at most {_MAX_SEGMENTS}")
    for i, seg in enumerate(segments, start=1):
        if not isinstance(seg, dict):
            raise err(f"segments[{i}]", f"must be a table ([[segments]]), got {type(seg).__name__}")
        if not (isinstance(seg.get("type"), str) and seg["type"]):
            raise err(f"segments[{i}].type", f"missing or not a text: every segment names its type, got "
                      f"{seg.get('type')!r}")
    end = _end(data.get("end"), err)
    script = MotionScript(name.strip(), application, description.strip(), parameters, segments, end, path, text)
    return _validated(script)


def _validated(script: MotionScript) -> MotionScript:
    kind = _kind(script.application, script._lines, script.source)
    try:
        kind.validate(script)
    except ScriptError as exc:
        raise _located(exc, script) from None
    except (Prs3Error, ValueError, TypeError, KeyError) as exc:
        raise _located(exc, script) from None
    return script


# -- building the run's motion ------------------------------------------------------------------
def neutral_pose(robot: Robot) -> Array:
    """The robot's neutral pose: home heave, level (heave [m], roll, pitch [rad])."""
    return np.array([robot.params.geometry.home_heave, 0.0, 0.0])


def _end_pose(script: MotionScript, robot: Robot, start: Array) -> Array:
    end = script.end
    if "heave_m" in end:
        return np.array([end["heave_m"], math.radians(end["roll_deg"]), math.radians(end["pitch_deg"])])
    return start.copy() if end.get("pose") == "start" else neutral_pose(robot)


def _move(a: Array, b: Array, duration: float | None = None) -> PointToPoint | None:
    if float(np.max(np.abs(b - a))) <= 1e-9:
        return None
    move = PointToPoint(a, b, max_speed=APPROACH_SPEED, max_accel=APPROACH_ACCEL)
    need = max(move.duration, MIN_MOVE_S)
    return PointToPoint(a, b, max(need, duration or 0.0))


def build_script(script: MotionScript, robot: Robot, *, start_pose: npt.ArrayLike | None = None,
                 period: float | None = None, context: ScriptContext | None = None) -> BuiltScript:
    """The whole motion of a run of ``script``: approach, the kind's motion, the end move.

    Args:
        script: a loaded script.
        robot: the robot it runs on.
        start_pose: the pose the robot is in (default: :func:`neutral_pose`) [m, rad, rad].
        period: control period [s] (default: the robot's).
        context: what the kind may need (default: the default data directory).

    Raises:
        ScriptError: the kind refuses the script (a patient's limit, a missing telemetry file).
    """
    start = neutral_pose(robot) if start_pose is None else np.array(start_pose, dtype=np.float64).reshape(3)
    T = robot.params.control.period if period is None else float(period)
    kind = _kind(script.application, script._lines, script.source)
    try:
        built = kind.build(script, robot, start.copy(), T, context=context or ScriptContext())
    except ScriptError as exc:
        raise _located(exc, script) from None
    except (ConfigError, TrajectoryError) as exc:
        raise _located(exc, script) from None
    body = built.trajectory
    approach = _move(start, np.asarray(body.start))
    finish = _move(np.asarray(body.end), _end_pose(script, robot, start), script.end.get("duration_s"))
    parts = [p for p in (approach, body, finish) if p is not None]
    shift = approach.duration if approach is not None else 0.0
    spans: list[dict[str, Any]] = []
    if approach is not None:
        spans.append({"label": "approach", "t0_s": 0.0, "t1_s": shift})
    spans += [{**s, "t0_s": float(s["t0_s"]) + shift, "t1_s": float(s["t1_s"]) + shift} for s in built.segments]
    if finish is not None:
        t0 = shift + body.duration
        spans.append({"label": "end", "t0_s": t0, "t1_s": t0 + finish.duration})
    trajectory = parts[0] if len(parts) == 1 else SegmentSequence(parts)
    extras = {**built.extras, "approach_s": shift}
    return BuiltScript(trajectory, built.description or script.description or script.name,
                       built.key or script.key(), spans, extras)


# -- the shipped and the user's scripts ---------------------------------------------------------
@dataclass(frozen=True)
class ScriptInfo:
    """One script file found by :func:`list_scripts` (``error``: why it does not load, "" if it does)."""

    name: str
    application: str
    path: Path
    description: str = ""
    error: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "application": self.application, "path": str(self.path),
                "description": self.description, "error": self.error}


def _info(path: Path) -> ScriptInfo:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        return ScriptInfo(path.stem, "", path, "", f"{type(exc).__name__}: {exc}")
    name, app, desc = data.get("name"), data.get("application"), data.get("description", "")
    return ScriptInfo(name if isinstance(name, str) else path.stem, app if isinstance(app, str) else "", path,
                      desc if isinstance(desc, str) else "",
                      "" if isinstance(name, str) and isinstance(app, str) else "no name or application")


def list_scripts(extra_dirs: Iterable[str | Path] = (), *, data_dir: str | Path | None = None) -> list[ScriptInfo]:
    """The shipped scripts (:data:`EXAMPLES_DIR`), the user's (``<data dir>/scripts/*.toml``) and
    those of ``extra_dirs``, each directory's sorted by file name (read lightly: the name,
    application and description; :func:`load_script` validates)."""
    from server.runs.paths import default_data_dir

    user = (default_data_dir() if data_dir is None else Path(data_dir)) / "scripts"
    out: list[ScriptInfo] = []
    seen: set[Path] = set()
    for folder in (EXAMPLES_DIR, user, *(Path(d).expanduser() for d in extra_dirs)):
        if not folder.is_dir():
            continue
        for path in sorted(folder.glob("*.toml")):
            p = path.resolve()
            if p not in seen:
                seen.add(p)
                out.append(_info(p))
    return out


# -- preview ------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ScriptPreview:
    """A script's whole motion, sampled and checked before it runs.

    Attributes:
        name, application, description: the script's.
        ok: no violation: it may run.
        duration_s: the run's length, approach and end move included [s].
        t_s: at most 600 sample times (N,) [s]. pose: the poses there (N, 3) [m, rad, rad].
        violations: the first violation of each limit (:class:`~server.scripts.limits.Violation`).
        segments: the spans (``label``, ``t0_s``, ``t1_s``).
        peak_slider_speed_mps [m/s], peak_slider_accel_mps2 [m/s²]: over the whole motion.
        limits: the slider limits checked against.
        key: the catalog's key of the run's spec.
    """

    name: str
    application: str
    description: str
    ok: bool
    duration_s: float
    t_s: Array
    pose: Array
    violations: list[Violation]
    segments: list[dict[str, Any]]
    peak_slider_speed_mps: float
    peak_slider_accel_mps2: float
    limits: SliderLimits
    key: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: ``ok, duration_s, t_s, heave_m, roll_deg, pitch_deg, violations, segments,
        peak_slider_speed_mps, peak_slider_accel_mps2`` and the name, application, description,
        limits and key."""
        deg = np.degrees
        return {"name": self.name, "application": self.application, "description": self.description,
                "ok": self.ok, "duration_s": self.duration_s, "t_s": self.t_s.tolist(),
                "heave_m": self.pose[:, 0].tolist(), "roll_deg": deg(self.pose[:, 1]).tolist(),
                "pitch_deg": deg(self.pose[:, 2]).tolist(), "violations": [v.to_dict() for v in self.violations],
                "segments": self.segments, "peak_slider_speed_mps": self.peak_slider_speed_mps,
                "peak_slider_accel_mps2": self.peak_slider_accel_mps2,
                "slider_speed_limit_mps": self.limits.speed_mps, "slider_accel_limit_mps2": self.limits.accel_mps2,
                "key": self.key}


def _decimate(n: int, points: int) -> npt.NDArray[np.intp]:
    step = max(1, math.ceil(n / max(points - 1, 1)))
    return np.unique(np.append(np.arange(0, n, step), n - 1))


def preview(script: MotionScript, robot: Robot, start_pose: npt.ArrayLike | None = None,
            period: float | None = None, *, context: ScriptContext | None = None,
            points: int = 600) -> ScriptPreview:
    """Build ``script``'s run (:func:`build_script`) and check every control period of it.

    Args:
        script, robot, start_pose, period, context: as :func:`build_script`.
        points: most samples kept for display (the check covers every period).

    Raises:
        ScriptError: the kind refuses the script.
    """
    T = robot.params.control.period if period is None else float(period)
    built = build_script(script, robot, start_pose=start_pose, period=T, context=context)
    check = measure_motion(robot, built.trajectory, T)
    idx = _decimate(len(check.t), points)
    return ScriptPreview(script.name, script.application, built.description, check.ok,
                         float(built.trajectory.duration), check.t[idx], check.pose[idx], check.violations,
                         built.segments, check.peak_speed_mps, check.peak_accel_mps2, check.limits, built.key)

