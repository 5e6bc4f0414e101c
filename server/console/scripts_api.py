"""The console's motion-script endpoints (issue 12): list, preview, run and follow a script.

Mounted by :func:`server.console.app.create_app` (:func:`scripts_router`):

- ``GET /api/scripts`` (public): the scripts :func:`server.scripts.list_scripts` finds (the
  shipped examples, ``<data dir>/scripts/*.toml`` of the console's data directory), each with
  ``name``, ``application``, ``path`` and ``description``, and the script kinds known.
- ``POST /api/scripts/preview`` (the operator token, not the lease, as ``/api/trajectory/preview``):
  a listed script (by ``name`` or ``path``) or an uploaded TOML text (``text``, optional
  ``filename``) previewed from the present reference pose: the contract's ScriptPreview dict
  (``ok, duration_s, t_s, heave_m, roll_deg, pitch_deg, violations, segments,
  peak_slider_speed_mps, peak_slider_accel_mps2``) plus ``name``, ``application``,
  ``description``, ``path`` ("" for an upload) and ``start_pose`` (``heave_m, roll_deg, pitch_deg``: where the
  preview starts; ``start_from`` says whether that is the loop's reference or, while the loop
  is not up or the robot not homed, the home pose). With a 3D view, the preview also draws the
  paths of the platform's joints and of a mast above it there (:func:`preview_path`, node
  :data:`PATH_NODE`; one 3D view for every page: the latest preview shows);
  ``DELETE /api/scripts/preview`` (the token) takes them out.
- ``POST /api/scripts/run`` (token and lease, as ``/api/trajectory``): the script is built from
  the present reference pose (:func:`server.scripts.build_script`: a smooth approach to the
  script's first pose, its kind's motion, the end move); anything beyond the workspace or the
  slider speed and acceleration limits (:func:`server.scripts.limits.check_motion`) is refused
  with 422 naming the first time, axis, value and bound; else the motion is noted in the runs
  catalog with the script's name (:meth:`LoopService._note_motion`, kind hint ``script``) and
  the loop follows it (``LoopClient.run_trajectory``). ``force_limit_n`` [N] (or, if not given,
  a limit the build reports: ``BuiltScript.extras["force_limit_n"]``, or the ``force_threshold_n``
  of its extras' ``parameters`` or ``patient``, the ankle kind's) is passed to the loop's force
  guard when the loop client has one; asking for it explicitly from a loop client without one
  is refused (422) rather than run unguarded. A robot whose pose is not known (not homed) is 409.
- ``GET /api/scripts/progress`` (public): the script that runs or ran last: ``state``
  (``idle``, ``running``, ``done``, ``stopped``), ``elapsed_s`` and ``duration_s`` (loop time,
  from the start of the motion), ``fraction``, the present ``segment`` label of
  ``BuiltScript.segments`` and, once stopped, ``cause`` (and ``force_latch``: the force guard's
  latch message when it stopped the run); ``mode`` (``passive`` or ``active_assisted``), ``phase``
  and ``assist`` (below); ``visit_state``, ``therapy``, ``visit``, ``visit_error`` (below).

Therapy visits. A run of a script whose kind summarizes runs and that names a patient (an ankle
script with ``patient = "<id>"``) has ``visit_state`` ``pending`` from its start; once it ends
(done or stopped, a force-guard stop included), a thread of its own (never the request's, nor
the watcher's) waits for the console's motion recorder to close the catalogued run(s) that
began while it ran (outcome no longer ``recording``; one of them with the script's
``trajectory_key``), reads their samples (``server.runs.reader.read_run``), shifts their time so
that 0 is the script's start (the loop time the run was accepted at), has the kind summarize
them (``AnkleKind.summarize``: the therapy log; ``stopped`` = the latch message or the stop's
cause) and adds the log to the patient's visits (:func:`server.scripts.runner.record_visit`).
Then ``therapy`` is the log's dict, ``visit`` the patient's visit number and ``visit_state``
``recorded``; or ``visit_state`` ``failed`` and ``visit_error`` says why (e.g. a console that
does not record: no samples).

Active-assisted ankle scripts (``parameters.mode = "active_assisted"``; the mapping of the
segments to one session: :mod:`server.scripts.assisted`): ``phase`` ``trajectory`` (the approach
and the passive ``hold``/``rest`` segments before the first exercise, a trajectory of the loop,
force-guarded), then, once the loop is ready at the centre after it, ``assist``
(``LoopClient.start_assist`` with the range box, rate, force limit and duration of the plan;
``assist`` is the loop's ``LoopStatus.assist`` dict plus ``offset_deg``, read every 0.1 s), then
``end`` (the script's end move, if its end is not the centre). The run is ``done`` once the
session glided back to the centre (and the end move finished), ``stopped`` if it ended
otherwise (``POST /api/stop``, the force guard, an e-stop). The run's answer carries ``assist``
(the session's settings in deg, deg/s, N, s); it is checked before motion as its preview shows it
(the passive plan of its range) and its range box against the workspace.

Stopping is the console's ordinary ``POST /api/stop`` (or the e-stop): a script is one trajectory
of the loop. A watcher thread per run follows the loop's samples (every 50 ms) and freezes the
elapsed time where the motion ended: ``done`` if it reached its end, ``stopped`` otherwise.

Script errors (:class:`~server.errors.ScriptError`) are 422 whose ``detail`` entry carries the
script's ``line`` and ``key`` beside the message; a name or path that is not a listed script is 404.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import math
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends, Request
from fastapi.exceptions import HTTPException
from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

from server.control.link import commands
from server.control.safety.supervisor import SafetyState
from server.errors import ConfigError, Prs3Error
from server.model.params import json_safe

__all__ = ["MAST", "MAX_FORCE_LIMIT_N", "MAX_SCRIPT_S", "MAX_TEXT_CHARS", "PATH_NODE", "ScriptRunRequest",
           "ScriptSource", "ScriptsService", "preview_path", "scripts_router"]

log = logging.getLogger("prs3.console")

MAX_TEXT_CHARS = 60_000
"""Longest uploaded script text [characters] (the console's bodies are at most 64 KiB)."""
MAX_SCRIPT_S = 1800.0
"""Longest script motion the console plans and runs [s] (1.8 million samples at 1 kHz, planned on the
request's thread; a longer session belongs in several scripts)."""
MAX_FORCE_LIMIT_N = 1e4
"""Largest force limit accepted at the edge [N] (the loop's own, ``commands.FORCE_LIMIT_MAX_N``)."""
PATH_NODE = "/script_preview"
"""The 3D view's node of the previewed script's path (:func:`preview_path`)."""
MAST = 2.0
"""Length of the preview's mast above the platform [platform radii]: its tip draws the tilt large."""
_PATH_OK = (120, 220, 160)   # the scene's ghost colour
_PATH_BAD = (220, 60, 60)    # the scene's stop colour
_WATCH_INTERVAL = 0.05
"""How often a run's watcher reads the loop's newest sample [s]."""
_START_GRACE_S = 0.5
"""Loop time a run may take to show as running in the samples before a non-running sample means
it stopped [s] (the reply comes before the loop's next publish)."""
_END_TOLERANCE_PERIODS = 5
"""A motion that leaves the running state within this many periods of its end is done, not stopped."""
_ASSIST_STATUS_EVERY = 2
"""An assist session's watcher asks the loop for its status every this many watch intervals (every 0.1 s)."""
_VISIT_WAIT_S = 60.0
"""Longest wait for the recorder to close a run's catalogued samples before its therapy visit fails [s]."""
_VISIT_POLL_S = 0.2
"""How often the catalog is read while waiting for that [s]."""


# -- requests -------------------------------------------------------------------------------------
class ScriptSource(BaseModel):
    """Which script: a listed one by ``name`` or ``path``, or an uploaded TOML ``text``; exactly one."""

    model_config = ConfigDict(extra="forbid", strict=True)
    name: str | None = Field(None, min_length=1, max_length=200,
                             description="a listed script's name (GET /api/scripts)")
    path: str | None = Field(None, min_length=1, max_length=4096, description="a listed script's path")
    text: str | None = Field(None, min_length=1, max_length=MAX_TEXT_CHARS,
                             description="the TOML text of a script (an uploaded file)")
    filename: str | None = Field(None, min_length=1, max_length=255,
                                 description="the uploaded file's name (its messages name it; relative files of "
                                             "the script are looked up in <data dir>/scripts/)")

    @model_validator(mode="after")
    def _one_source(self) -> ScriptSource:
        given = [k for k in ("name", "path", "text") if getattr(self, k) is not None]
        if len(given) != 1:
            raise PydanticCustomError("script_source", "give exactly one of name, path or text (the script), got "
                                      "{given}", {"given": ", ".join(given) or "none"})
        if self.filename is not None and self.text is None:
            raise PydanticCustomError("script_source", "filename goes with text (an uploaded script)")
        return self


class ScriptRunRequest(ScriptSource):
    """Run a script from the present reference pose (optionally with a force limit for the loop's guard)."""

    force_limit_n: float | None = Field(None, gt=0.0, le=MAX_FORCE_LIMIT_N, allow_inf_nan=False,
                                        description="stop smoothly and latch above this estimated interaction "
                                                    "force [N] (None: the script's own, if any)",
                                        json_schema_extra={"unit": "N"})


# -- the service ----------------------------------------------------------------------------------
@dataclass
class _Run:
    """One script motion the loop was given, and what became of it."""

    name: str
    application: str
    path: str
    duration: float
    segments: list[dict[str, Any]]
    t0: float                     # loop time at acceptance [s]
    period: float
    force_limit_n: float | None
    started_unix: float = field(default_factory=time.time)
    state: str = "running"        # running, done, stopped
    elapsed: float = 0.0
    cause: str = ""
    seen_running: bool = False
    cancel: threading.Event = field(default_factory=threading.Event)
    script: Any = None            # the MotionScript (for the therapy log)
    built: Any = None             # its BuiltScript
    plan: Any = None              # an active-assisted run's AssistPlan (None: a passive run)
    phase: str = ""               # an active-assisted run's: trajectory, assist, end
    assist: dict[str, Any] | None = None   # the loop's LoopStatus.assist while (and as) it ran
    assist_t: list[float] = field(default_factory=list)   # loop times the session started and ended [s]
    end_t: float | None = None    # loop time the run was seen to end [s]
    ended_unix: float | None = None
    force_latch: str = ""         # the force guard's latch message if the run stopped on it
    visit_state: str = ""         # "" (no therapy log), pending, recorded, failed
    therapy: dict[str, Any] | None = None
    visit: int | None = None
    visit_error: str = ""

    def segment_at(self, t: float) -> str:
        """The label of the segment at ``t`` [s] ("" if the script named none)."""
        label = ""
        for seg in self.segments:
            t0 = float(seg.get("t0_s", 0.0))
            t1 = float(seg.get("t1_s", t0))
            if t0 <= t < t1 or (t >= t1 and seg is self.segments[-1]):
                return str(seg.get("label", ""))
            if t >= t1:
                label = str(seg.get("label", ""))
        return label

    def to_dict(self) -> dict[str, Any]:
        elapsed = min(max(self.elapsed, 0.0), self.duration)
        return {"script": self.name, "application": self.application, "path": self.path, "state": self.state,
                "elapsed_s": elapsed, "duration_s": self.duration,
                "fraction": elapsed / self.duration if self.duration > 0 else 1.0,
                "segment": self.segment_at(elapsed), "segments": self.segments, "cause": self.cause,
                "force_limit_n": self.force_limit_n, "started_unix": self.started_unix,
                "mode": "passive" if self.plan is None else "active_assisted", "phase": self.phase,
                "assist": self.assist, "force_latch": self.force_latch, "visit_state": self.visit_state,
                "therapy": self.therapy, "visit": self.visit, "visit_error": self.visit_error}


_IDLE: dict[str, Any] = {"script": None, "application": None, "path": None, "state": "idle", "elapsed_s": 0.0,
                         "duration_s": 0.0, "fraction": 0.0, "segment": "", "segments": [], "cause": "",
                         "force_limit_n": None, "started_unix": None, "mode": "passive", "phase": "",
                         "assist": None, "force_latch": "", "visit_state": "", "therapy": None, "visit": None,
                         "visit_error": ""}


class ScriptsService:
    """The console's scripts: find, load, preview, build and run them, and follow the run.

    Args:
        service: the :class:`~server.console.service.LoopService` (robot, period, reference pose,
            loop client, motion notes).
        scene: the console's :class:`~server.console.scene.RobotScene` (None: no 3D view): a preview
            draws its path there (:data:`PATH_NODE`).
    """

    def __init__(self, service: Any, *, scene: Any = None) -> None:
        self.service = service
        self.scene = scene
        self._run: _Run | None = None
        self._lock = threading.Lock()
        self._path: Any = None  # the viser handle of the preview path shown in the 3D view

    # -- finding and loading ------------------------------------------------------------------------
    def user_dir(self) -> Path:
        """``<data dir>/scripts`` of the console's data directory (users' own scripts)."""
        return Path(self.service.config.data_path) / "scripts"

    def infos(self) -> list[Any]:
        """The listed scripts (:class:`server.scripts.ScriptInfo`): the shipped ones, then the console's
        ``<data dir>/scripts/*.toml``."""
        from server.scripts import list_scripts

        return list_scripts(data_dir=self.service.config.data_path)

    def context(self) -> Any:
        """The :class:`server.scripts.ScriptContext` of the console (its data directory: patients, profiles)."""
        from server.scripts import ScriptContext

        return ScriptContext(data_dir=Path(self.service.config.data_path))

    def listing(self) -> dict[str, Any]:
        """``GET /api/scripts``: the scripts and the kinds (application names) known."""
        from server.scripts import script_kinds

        scripts = [{"name": i.name, "application": i.application, "path": str(i.path),
                    "description": i.description or "", "error": getattr(i, "error", "")} for i in self.infos()]
        return {"scripts": scripts, "applications": sorted(script_kinds()), "user_dir": str(self.user_dir())}

    def find(self, name: str | None, path: str | None) -> Any:
        """The listed script of that name or path.

        Raises:
            HTTPException: 404 none is listed so; 422 a name that several listed scripts share.
        """
        infos = self.infos()
        if path is not None:
            want = str(Path(path).expanduser().resolve())
            hits = [i for i in infos if str(Path(i.path).resolve()) == want]
            if not hits:
                raise HTTPException(404, f"path: {path!r} is not a listed script (GET /api/scripts; users' scripts "
                                         f"go in {self.user_dir()})")
            return hits[0]
        hits = [i for i in infos if i.name == name]
        if not hits:
            names = ", ".join(sorted({i.name for i in infos})) or "none"
            raise HTTPException(404, f"name: no listed script is called {name!r}; listed: {names}")
        if len(hits) > 1:
            raise HTTPException(422, f"name: {len(hits)} listed scripts are called {name!r} "
                                     f"({', '.join(str(i.path) for i in hits)}): give its path instead")
        return hits[0]

    @contextlib.contextmanager
    def load(self, body: ScriptSource) -> Iterator[Any]:
        """The :class:`server.scripts.MotionScript` a request names (or carries), while it is used.

        An uploaded script is loaded as if it were ``<data dir>/scripts/<filename>`` (its relative
        telemetry files are looked up there); an uploaded telemetry CSV (its first line the
        telemetry header) is written to a temporary file for as long as the script is used.

        Raises:
            ScriptError: the script is malformed (line, key, unit and bound named); HTTPException 404.
        """
        from server.scripts import load_script

        if body.text is None:
            yield load_script(Path(self.find(body.name, body.path).path))
            return
        filename = Path(body.filename or "uploaded.toml").name
        if filename in ("", ".", ".."):
            filename = "uploaded.toml"
        if body.text.lstrip("\ufeff").split("\n", 1)[0].strip().startswith("time_s,"):
            folder = Path(tempfile.mkdtemp(prefix="prs3-upload-"))
            try:
                path = folder / (Path(filename).stem + ".csv")
                path.write_text(body.text, encoding="utf-8")
                yield load_script(path)
            finally:
                shutil.rmtree(folder, ignore_errors=True)
            return
        yield load_script(self.user_dir() / filename, text=body.text)

    def start_pose(self) -> tuple[np.ndarray, str]:
        """Where a motion would start now: the loop's reference pose ("reference"), or, while the loop
        is not up or its pose is not known (not homed), the home pose ("home")."""
        try:
            pose = np.asarray(self.service._reference(), dtype=np.float64)
            if pose.shape == (3,) and np.all(np.isfinite(pose)):
                return pose, "reference"
        except Prs3Error:  # NotReadyError; a kinematics error for the unknown sliders of a robot not homed
            pass
        robot = self.service.robot
        return np.array([robot.params.geometry.home_heave, 0.0, 0.0]), "home"

    # -- preview ----------------------------------------------------------------------------------
    def preview(self, body: ScriptSource) -> dict[str, Any]:
        """``POST /api/scripts/preview``: the script sampled and checked from the present reference pose."""
        from server.scripts import preview

        start, start_from = self.start_pose()
        with self.load(body) as script:
            answer = _plain(preview(script, self.service.robot, start, self.service.period,
                                    context=self.context()).to_dict())
        for key, value in (("name", script.name), ("application", script.application),
                           ("description", script.description or "")):
            answer.setdefault(key, value)
        self.show_path(np.column_stack([answer["heave_m"], np.radians(answer["roll_deg"]),
                                        np.radians(answer["pitch_deg"])]), bool(answer["ok"]))
        uploaded = body.text is not None
        answer.update(path="" if uploaded or script.path is None else str(script.path), start_from=start_from,
                      start_pose={"heave_m": float(start[0]), "roll_deg": math.degrees(start[1]),
                                  "pitch_deg": math.degrees(start[2])})
        return answer

    def show_path(self, pose: np.ndarray | None, ok: bool = True) -> bool:
        """Draw the paths of the platform's joints and mast tip (:func:`preview_path`) through ``pose``
        ((N, 3) heave [m], roll, pitch [rad]) in the 3D view (green within limits, red if refused);
        None clears them.
        A 3D view that fails to draw is logged, never an error of the request. Returns whether drawn."""
        scene = self.scene
        if scene is None:
            return False
        try:
            api = scene.server.scene
            with self._lock:
                if self._path is not None:
                    self._path.remove()
                    self._path = None
                if pose is None:
                    return False
                segments = preview_path(self.service.robot.geometry, pose)
                if not len(segments):
                    return False
                self._path = api.add_line_segments(PATH_NODE, segments, _PATH_OK if ok else _PATH_BAD,
                                                   thickness=3.0, thickness_units="screen")
            return True
        except Exception as exc:  # the 3D view is a display: the preview answers all the same
            log.warning("the 3D view cannot show the script's preview path: %s", exc)
            return False

    # -- run ----------------------------------------------------------------------------------------
    def build(self, script: Any, start: np.ndarray) -> Any:
        """The :class:`server.scripts.BuiltScript` of a run of ``script`` from ``start``: the approach,
        the kind's motion, the end move (:func:`server.scripts.build_script`)."""
        from server.scripts import build_script

        return build_script(script, self.service.robot, start_pose=start, period=self.service.period,
                            context=self.context())

    def run(self, body: ScriptRunRequest) -> dict[str, Any]:
        """``POST /api/scripts/run``: build, check, note in the catalog, have the loop follow it.

        An active-assisted ankle script (``parameters.mode = "active_assisted"``) runs its approach and
        passive prefix as a trajectory, then one assist session of the loop
        (:func:`server.scripts.assisted.assist_plan`: the mapping), then its end move.

        Raises:
            HTTPException: 422 a limit the motion would break (first time, axis, value, bound) or a
                force limit the loop cannot guard; 409 the loop refused it.
            ScriptError (422), NotReadyError (503).
        """
        from server.scripts.assisted import assist_plan, is_active_assisted
        from server.scripts.limits import check_motion

        service = self.service
        client = service._ready()
        start, start_from = self.start_pose()
        if start_from != "reference":
            raise HTTPException(409, "the robot's pose is not known (home it first): a script starts from the "
                                     "present reference pose")
        plan = None
        with self.load(body) as script:
            if is_active_assisted(script):
                if not callable(getattr(client, "start_assist", None)):
                    raise HTTPException(422, "parameters.mode: this control loop has no active-assisted exercise "
                                             "(StartAssist); run the script with mode = \"passive\"")
                plan = assist_plan(script, service.robot, start, service.period, context=self.context(),
                                   force_limit_n=body.force_limit_n)
                built = plan.built
            else:
                built = self.build(script, start)
        trajectory = built.trajectory if plan is None else plan.trajectory
        duration = float(built.trajectory.duration) if plan is None else plan.duration
        if not duration <= MAX_SCRIPT_S:
            raise HTTPException(422, f"script {script.name!r} lasts {duration:g} s: the console runs at most "
                                     f"{MAX_SCRIPT_S:g} s [s] of motion at once")
        # an active-assisted script is checked as its preview shows it: the passive plan of its range
        violations = sorted(check_motion(service.robot, built.trajectory, service.period), key=lambda v: v.t_s)
        if violations:
            first = violations[0]
            raise HTTPException(422, [{"loc": ["body"], "type": "limit", "violation": _plain(first.to_dict()),
                                       "msg": f"script {script.name!r} refused before motion: {first.message}"}])
        if plan is not None:
            force = plan.force_limit_n
        else:
            force = body.force_limit_n if body.force_limit_n is not None else _script_force_limit(built.extras or {})
        kwargs: dict[str, Any] = {} if force is None else {"force_limit_n": force}
        # the catalog's trajectory text and key as `prs3 script run` saves them (server.scripts.runner)
        description = f"{script.name}: {built.description}" if built.description else script.name
        with self._lock:
            old = self._run
        if old is not None:
            old.cancel.set()
        service._note_motion(description, str(built.key), "script")
        if trajectory is not None:
            reply = client.run_trajectory(trajectory, description=f"console script {script.name}"[:96], **kwargs)
        else:  # active-assisted, already at the centre with no passive prefix: the session at once
            assert plan is not None
            reply = self._start_assist(client, plan)
        if isinstance(reply, commands.Reject):
            raise HTTPException(409, reply.reason)
        sample = service.latest_sample()
        segments = _plain(list(built.segments or [] if plan is None else plan.segments))
        run = _Run(script.name, script.application,
                   "" if body.text is not None or script.path is None else str(script.path),
                   duration, segments, float(sample.t) if sample is not None else 0.0,
                   float(service.period), force, script=script, built=built, plan=plan)
        if self._visits(script, built):
            run.visit_state = "pending"
        if plan is not None:
            run.phase = "trajectory" if trajectory is not None else "assist"
            if trajectory is None:
                run.assist_t.append(run.t0)
        with self._lock:
            self._run = run
        watch = self._watch if plan is None else self._watch_assisted
        threading.Thread(target=watch, args=(run,), name="prs3-console-script", daemon=True).start()
        service._after(reply)
        answer = {"accepted": True, "kind": reply.kind, "message": reply.message, "script": script.name,
                  "application": script.application, "duration_s": duration, "trajectory_key": str(built.key),
                  "description": built.description, "force_limit_n": force, "segments": run.segments,
                  "mode": "passive" if plan is None else "active_assisted"}
        if plan is not None:
            answer["assist"] = _plain(plan.to_dict())
        return answer

    def _start_assist(self, client: Any, plan: Any) -> Any:
        """Start the plan's assist session (``LoopClient.start_assist``)."""
        return client.start_assist(plan.centre, plan.roll_range_rad, plan.pitch_range_rad,
                                   max_rate_radps=plan.max_rate_radps, force_limit_n=plan.force_limit_n,
                                   duration_s=plan.duration_s)

    def _follow(self, run: _Run, t0: float, duration: float, offset: float, *, until_ready: bool = False) -> str:
        """Follow one trajectory of ``run`` that the loop took at loop time ``t0`` [s] and that lasts
        ``duration`` [s] (``offset`` [s]: its start on the run's time) in the loop's samples: ``"done"``
        (it reached its end; with ``until_ready`` only once the loop is ready after it), ``"stopped"``
        (``run.cause`` says why) or ``"cancelled"`` (another run replaced it, the console closes)."""
        service = self.service
        tolerance = _END_TOLERANCE_PERIODS * run.period + 1e-9
        seen = False
        while not run.cancel.wait(_WATCH_INTERVAL):
            sample = service.latest_sample()
            if sample is None:
                if service.phase in ("failed", "stopping"):
                    run.cause = service.error or "the console is stopping"
                    return "stopped"
                continue
            elapsed = float(sample.t) - t0
            run.elapsed, run.end_t = offset + elapsed, float(sample.t)
            if sample.state == SafetyState.RUNNING:
                seen = run.seen_running = True
                if elapsed >= duration and not until_ready:
                    return "done"
                continue
            if not seen and elapsed < _START_GRACE_S:
                continue
            if elapsed >= duration - tolerance and (not until_ready or sample.state == SafetyState.READY):
                run.elapsed = offset + duration
                return "done"
            self._stopped(run, sample.state.value)
            return "stopped"
        return "cancelled"

    def _stopped(self, run: _Run, state: str) -> None:
        """Note why ``run`` stopped (the loop's cause now; the force guard's latch message if it latched)."""
        service = self.service
        service._refresh_status()  # the cause now, not the last poll's
        status = service.loop_status()
        cause = status.cause if status is not None else ""
        run.force_latch = str(getattr(status, "force_latch", "") or "")
        run.cause = f"{state}{f': {cause}' if cause else ''}"

    def _watch(self, run: _Run) -> None:
        """Follow the run in the loop's samples until it ends (or another run replaces it)."""
        outcome = self._follow(run, run.t0, run.duration, 0.0)
        if outcome == "done":
            run.elapsed, run.state = run.duration, "done"
        elif outcome == "stopped":
            run.state = "stopped"
        else:  # replaced by a newer run before it ended
            run.state, run.cause = "stopped", "another script was started"
        self._ended(run)

    def _watch_assisted(self, run: _Run) -> None:
        """An active-assisted run: its trajectory (approach and passive prefix) until the loop is ready at the
        centre, then the assist session until it is done (glided back to the centre), then the end move."""
        plan = run.plan
        service = self.service
        try:
            if run.phase == "trajectory":
                outcome = self._follow(run, run.t0, plan.trajectory_s, 0.0, until_ready=True)
                if outcome != "done":
                    return self._halt(run, outcome)
                client = service._ready()
                reply = self._start_assist(client, plan)
                if isinstance(reply, commands.Reject):
                    run.state, run.cause = "stopped", f"the assist session was refused: {reply.reason}"
                    return None
                service._after(reply)
                sample = service.latest_sample()
                run.assist_t.append(float(sample.t) if sample is not None else run.end_t or run.t0)
                run.phase = "assist"
            outcome = self._follow_assist(run)
            sample = service.latest_sample()
            run.assist_t.append(float(sample.t) if sample is not None else run.end_t or run.t0)
            if outcome != "done":
                return self._halt(run, outcome)
            if plan.end is not None:
                run.phase = "end"
                reply = service._ready().run_trajectory(plan.end, description=f"console script {run.name} end"[:96])
                if isinstance(reply, commands.Reject):
                    run.state, run.cause = "stopped", f"the end move was refused: {reply.reason}"
                    return None
                sample = service.latest_sample()
                t0 = float(sample.t) if sample is not None else run.t0
                outcome = self._follow(run, t0, plan.end_s, plan.trajectory_s + plan.duration_s)
                if outcome != "done":
                    return self._halt(run, outcome)
            run.elapsed, run.state = run.duration, "done"
            return None
        except Exception as exc:  # the watcher must always end the run
            log.error("script %s: following the active-assisted run failed: %s", run.name, exc)
            run.state, run.cause = "stopped", f"{type(exc).__name__}: {exc}"
            return None
        finally:
            self._ended(run)

    def _halt(self, run: _Run, outcome: str) -> None:
        run.state = "stopped"
        if outcome == "cancelled":
            run.cause = "another script was started"

    def _follow_assist(self, run: _Run) -> str:
        """Follow the loop's assist session (``LoopStatus.assist``): ``"done"`` once it glided back to the
        centre, ``"stopped"`` if it ended otherwise (a stop, the force guard, an e-stop), ``"cancelled"``."""
        service = self.service
        plan = run.plan
        polls = 0
        while not run.cancel.wait(_WATCH_INTERVAL):
            polls += 1
            if polls % _ASSIST_STATUS_EVERY == 0:
                service._refresh_status()
            status = service.loop_status()
            assist = getattr(status, "assist", None)
            sample = service.latest_sample()
            if sample is not None:
                run.end_t = float(sample.t)
            if assist is not None:
                shown = _plain(assist.to_dict())
                shown["offset_deg"] = [math.degrees(v) for v in assist.offset_rad]
                run.assist = shown
                run.elapsed = plan.trajectory_s + min(float(assist.elapsed_s), plan.duration_s)
                if assist.phase == "done":
                    return "done"
                if assist.phase == "ended":
                    self._stopped(run, sample.state.value if sample is not None else "ready")
                    if assist.reason and not run.force_latch:
                        run.cause = f"{run.cause}; assist: {assist.reason}"
                    return "stopped"
            if sample is not None and sample.state in (SafetyState.ESTOP, SafetyState.FAULT):
                self._stopped(run, sample.state.value)
                return "stopped"
            if service.phase in ("failed", "stopping"):
                run.cause = service.error or "the console is stopping"
                return "stopped"
        return "cancelled"

    # -- therapy visits ------------------------------------------------------------------------------
    @staticmethod
    def _visits(script: Any, built: Any) -> bool:
        """Whether a run of ``script`` adds a therapy visit: its kind summarizes runs and it names a patient
        (an ankle script with ``patient``)."""
        from server.scripts import script_kinds

        return (_patient_of(built.extras or {}) is not None
                and callable(getattr(script_kinds().get(script.application), "summarize", None)))

    def _ended(self, run: _Run) -> None:
        """After a run ends: its therapy log and the patient's visit on a thread of their own, if it adds one
        (``visit_state`` is ``pending`` from the run's start until the visit is recorded or failed)."""
        run.ended_unix = time.time()
        if run.visit_state == "pending":
            threading.Thread(target=self._visit, args=(run,), name="prs3-console-visit", daemon=True).start()

    def _visit(self, run: _Run) -> None:
        """The run's samples from the catalog, the kind's therapy log, the patient's visit
        (:func:`server.scripts.runner.record_visit`); failures go to ``visit_error``."""
        from server.scripts import script_kinds
        from server.scripts.runner import record_visit

        try:
            records = self._run_records(run)
            records["t"] = records["t"] - run.t0   # 0 at the script's start
            built = run.built
            if run.plan is not None:
                a0 = (run.assist_t[0] if run.assist_t else run.end_t or run.t0) - run.t0
                a1 = (run.assist_t[1] if len(run.assist_t) > 1 else run.end_t or run.t0) - run.t0
                built = run.plan.therapy_built(a0, a1)
            summarize = getattr(script_kinds()[run.application], "summarize")  # noqa: B009 (not in ScriptKind)
            kwargs: dict[str, Any] = {}
            if run.state == "stopped" and "stopped" in inspect.signature(summarize).parameters:
                kwargs["stopped"] = run.force_latch or run.cause
            context = self.context()
            extras = {**built.extras, **summarize(run.script, built, records, self.service.robot, context=context,
                                                  **kwargs)}
            therapy: Any = extras.get("therapy_log")
            run.therapy = _plain(therapy.to_dict() if callable(getattr(therapy, "to_dict", None)) else therapy)
            visit = record_visit(extras, context)
            run.visit = visit.visit if visit is not None else None
            run.visit_state = "recorded"
        except Exception as exc:  # the run happened; say why its visit is missing
            log.warning("script %s: no therapy visit recorded: %s", run.name, exc)
            run.visit_error = f"{type(exc).__name__}: {exc}"
            run.visit_state = "failed"

    def _run_records(self, run: _Run) -> np.ndarray:
        """The samples of ``run`` (its loop time from the start to the end), from the runs the console's
        motion recorder catalogued over that time, once they are closed (outcome no longer ``recording``).

        Raises:
            ConfigError: the console does not record; no closed run of the script within
                :data:`_VISIT_WAIT_S`.
        """
        from server.runs.reader import read_run

        service = self.service
        if not service.config.record:
            raise ConfigError("the console does not record its motions (ConsoleConfig.record = False): no samples "
                              "for the therapy log")
        key = str(run.built.key)
        end_t = run.end_t if run.end_t is not None else run.t0 + run.duration
        deadline = time.monotonic() + _VISIT_WAIT_S
        while True:
            catalog = service.catalog_db
            entries = [e for e in catalog.query(since=run.started_unix - 60.0, limit=50)
                       if _starts_within(e, run, end_t)]
            if any(e.trajectory_key == key for e in entries) and all(e.outcome != "recording" for e in entries):
                break
            if time.monotonic() > deadline:
                raise ConfigError(f"no closed run of script {run.name!r} (trajectory_key {key}) in the catalog "
                                  f"{_VISIT_WAIT_S:g} s [s] after it ended")
            time.sleep(_VISIT_POLL_S)
        parts = [read_run(e.path).records for e in sorted(entries, key=lambda e: e.started_unix)]
        records = np.concatenate(parts) if len(parts) > 1 else parts[0].copy()
        records = records[np.argsort(records["t"], kind="stable")]
        t = records["t"]
        keep = np.concatenate([[True], np.diff(t) > 0.0]) & (t <= end_t + 1e-9)
        return records[keep]

    def progress(self) -> dict[str, Any]:
        """``GET /api/scripts/progress``: the script that runs or ran last (``state`` idle if none yet)."""
        run = self._run
        return dict(_IDLE) if run is None else run.to_dict()

    def close(self) -> None:
        """End the watcher of the present run (nothing else to close)."""
        run = self._run
        if run is not None:
            run.cancel.set()


def preview_path(geometry: Any, pose: np.ndarray) -> np.ndarray:
    """Line segments (M, 2, 3) [m, base frame] along the paths, through ``pose`` ((N, 3) heave [m],
    roll, pitch [rad]), of the platform's three spherical joints and of a mast tip :data:`MAST`
    platform radii above the platform's origin along its normal (the tilt drawn large: a circumduction
    traces a loop), by inverse kinematics (the parasitic x, y and yaw included). Per pair of
    consecutive samples, four segments: joints 1, 2, 3, then the mast tip; a sample that cannot
    be assembled breaks the paths there."""
    from server.model.kinematics import inverse_kinematics_batch

    batch = inverse_kinematics_batch(geometry, np.ascontiguousarray(pose, dtype=np.float64).reshape(-1, 3))
    joints = np.asarray(batch.joints, dtype=np.float64)   # (N, leg, xyz)
    x, y, z, roll, pitch, yaw = np.asarray(batch.pose6, dtype=np.float64).T
    # R·e_z of R = Rz(yaw)·Ry(pitch)·Rx(roll) (the README's Conventions)
    normal = np.column_stack([np.cos(yaw) * np.sin(pitch) * np.cos(roll) + np.sin(yaw) * np.sin(roll),
                              np.sin(yaw) * np.sin(pitch) * np.cos(roll) - np.cos(yaw) * np.sin(roll),
                              np.cos(pitch) * np.cos(roll)])
    tip = np.column_stack([x, y, z]) + MAST * geometry.platform_radius * normal
    points = np.concatenate([joints, tip[:, None, :]], axis=1)   # (N, 4, xyz)
    ok = np.asarray(batch.assembled, dtype=np.bool_) & np.all(np.isfinite(points), axis=(1, 2))
    pair = ok[:-1] & ok[1:]
    return np.stack([points[:-1][pair], points[1:][pair]], axis=2).reshape(-1, 2, 3)


def _script_force_limit(extras: dict[str, Any]) -> float | None:
    """The force limit a built script carries [N]: ``extras["force_limit_n"]``, else the threshold of
    its ``parameters`` or ``patient`` (``force_threshold_n``, the ankle kind's); None if none (or not > 0)."""
    candidates = [extras.get("force_limit_n"), getattr(extras.get("parameters"), "force_threshold_n", None),
                  getattr(extras.get("patient"), "force_threshold_n", None)]
    for value in candidates:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0:
            return float(value)
    return None


def _patient_of(extras: dict[str, Any]) -> str | None:
    """The patient id a built script's extras name (``patient_id``, its ``patient`` or ``parameters.patient``)."""
    for value in (extras.get("patient_id"), getattr(extras.get("patient"), "id", None),
                  getattr(extras.get("parameters"), "patient", None)):
        if isinstance(value, str) and value:
            return value
    return None


def _starts_within(entry: Any, run: _Run, end_t: float) -> bool:
    """Whether a catalogued run began while ``run`` ran: its first sample's loop time (else its wall-clock
    start) from a little before the run's start (the recorder's pre-roll) to the run's end."""
    start = getattr(entry, "trajectory_start_t", None)
    if isinstance(start, (int, float)) and math.isfinite(start):
        return run.t0 - 2.0 <= float(start) <= end_t
    stop = run.ended_unix if run.ended_unix is not None else time.time()
    return run.started_unix - 2.0 <= float(entry.started_unix) <= stop


def _plain(value: Any) -> Any:
    """``value`` with numpy arrays and scalars as lists and floats, non-finite floats as None (JSON)."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return json_safe(value)


def _script_error(exc: ConfigError) -> HTTPException:
    """A ScriptError as 422 whose detail entry carries its line and key."""
    key = getattr(exc, "key", None)
    loc = ["body", *(str(key).split(".") if key else [])]
    return HTTPException(422, [{"loc": loc, "msg": str(exc), "type": "script_error", "line": getattr(exc, "line", None),
                                "key": key}])


# -- router -----------------------------------------------------------------------------------------
def scripts_router(scripts: ScriptsService, authorized: Callable[[Request], Any],
                   operator: Callable[[Request], Any]) -> APIRouter:
    """``/api/scripts...``.

    Args:
        scripts: the console's scripts.
        authorized: the app's token check (401/403).
        operator: the app's token-and-lease check (401/403/409), as every command endpoint has.
    """
    router = APIRouter(tags=["scripts"])
    TOKEN = Depends(authorized)
    OPERATOR = Depends(operator)

    def guarded(call: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        try:
            return call()
        except ConfigError as exc:  # a ScriptError (line, key) or another bad-file error
            raise _script_error(exc) from None

    @router.get("/api/scripts")
    def list_scripts() -> dict[str, Any]:
        """The motion scripts: shipped examples and ``<data dir>/scripts/*.toml`` (name, application, path,
        description)."""
        return guarded(scripts.listing)

    @router.post("/api/scripts/preview")
    def preview_script(body: Annotated[ScriptSource, Body()], who: Any = TOKEN) -> dict[str, Any]:
        """Preview a listed or uploaded script from the present reference pose: pose over time, the limits it
        would break (token, not the lease)."""
        return guarded(lambda: scripts.preview(body))

    @router.delete("/api/scripts/preview")
    def clear_preview(who: Any = TOKEN) -> dict[str, bool]:
        """Take the previewed path out of the 3D view (the token)."""
        scripts.show_path(None)
        return {"cleared": True}

    @router.post("/api/scripts/run")
    def run_script(body: Annotated[ScriptRunRequest, Body()], who: Any = OPERATOR) -> dict[str, Any]:
        """Run a listed or uploaded script from the present reference pose (refused before motion, with the
        first time, axis, value and bound, if it would break a limit). Stop: ``POST /api/stop``."""
        return guarded(lambda: scripts.run(body))

    @router.get("/api/scripts/progress")
    def script_progress() -> dict[str, Any]:
        """The script that runs or ran last: state, elapsed and total loop time [s], the present segment."""
        return json_safe(scripts.progress())

    return router
