"""The console's patients panel (issue 12, ankle rehabilitation): profiles, visits, ROM chart, teach mode.

Mounted by :func:`server.console.app.create_app` (:func:`patients_router`); the patients are the
:class:`~server.scripts.patients.PatientStore` of the console's data directory
(``<data dir>/patients/<id>.json``, the store ``prs3 patient`` and ``prs3 script run`` use).

- ``GET /api/patients`` (public): every patient: ``id``, ``name``, ``foot``, ``range``
  (``dorsi_deg``, ``plantar_deg``, ``inversion_deg``, ``eversion_deg``), ``speed``
  (``max_speed_dps``), ``threshold`` (``force_threshold_n``), ``heave_m``, ``visits`` (count); and
  ``reachable_deg``: the largest angle the robot reaches from neutral per foot and direction at
  its home heave (the bounds of the form).
- ``GET /api/patients/{id}`` (public): ``profile`` (:meth:`PatientProfile.to_dict`) and ``visits``
  (the therapy logs, oldest first); 404 naming the stored ids.
- ``POST /api/patients`` (the operator token): create or replace a profile (the visits of a
  replaced one are kept; replacing needs ``"replace": true``, else 409). Every field is checked
  here (422, each ``detail`` entry naming the ``field``, its ``unit`` and ``bound``), then the range
  against the robot's workspace at the profile's heave: a direction the robot cannot reach is
  refused (422) naming the direction, the value and the largest reachable angle (``limit_deg``).
- ``GET /api/patients/{id}/chart.png`` (public): the range reached per direction across the
  visits, the profile's range dashed (:meth:`PatientStore.rom_chart`, matplotlib Agg), ``image/png``;
  404 if the patient has no visits (or does not exist).
- Teach mode: ``POST /api/patients/{id}/teach/start`` (token and lease; body ``{"slow_dps": 5}``
  optional: the jog speed a teach should stay below [deg/s]) starts a
  :class:`~server.scripts.patients.TeachSession` fed by a thread that reads the loop's newest
  sample (``LoopService.latest_sample``) every :data:`TEACH_INTERVAL_S` while the operator jogs the
  foot slowly to each end with the console's jog (``POST /api/jog``). One session at a time (409
  while another patient's records; starting the same patient's again restarts it). 503 while the
  loop is not up, 409 while the robot's pose is not known (not homed).
  ``GET /api/patients/{id}/teach`` (public): ``state`` (``idle``, ``recording``, ``stopped``,
  ``saved``), ``reached_deg`` per direction, ``samples``, ``fast_samples`` (faster than
  ``slow_dps``), ``peak_speed_dps``, ``elapsed_s``, ``heave_m`` (mean measured heave).
  ``POST /api/patients/{id}/teach/stop`` (token; body ``{"save": true|false, "directions": [...]}``)
  ends the recording; with ``save`` the ranges reached (of ``directions``; default: every direction
  reached at least :data:`MIN_TAUGHT_DEG`, the others keep the profile's) replace the profile's and
  the profile is saved after the workspace check (422 as above; the
  recording stays stopped, not saved, and can be stopped again with other directions).

The robot does not move by itself in teach mode: only the operator's jog moves it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends, Request
from fastapi.exceptions import HTTPException
from fastapi.responses import Response

from server.errors import ConfigError, NotFoundError, Prs3Error
from server.model.params import json_safe

__all__ = ["MAX_FORCE_THRESHOLD_N", "MAX_HEAVE_M", "MIN_TAUGHT_DEG", "PatientsService", "TEACH_INTERVAL_S",
           "patients_router", "profile_problems", "workspace_problem"]

log = logging.getLogger("prs3.console")

TEACH_INTERVAL_S = 0.01
"""How often the teach thread reads the loop's newest sample [s] (~100 Hz)."""
MAX_FORCE_THRESHOLD_N = 1e4
"""Largest force threshold accepted [N] (as ``prs3 patient add``)."""
MAX_HEAVE_M = 10.0
"""Largest exercise heave accepted at the edge [m] (the workspace bounds it further)."""
MIN_TAUGHT_DEG = 0.5
"""A direction counts as taught once the recording reached this far into it [deg] (a save without
``directions`` replaces only the taught ones)."""
_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")  # the store's ids (server.scripts.patients)
_MAX_NAME = 200
_MAX_NOTES = 4000
_RANGE_FIELDS: dict[str, str] = {"dorsiflexion": "dorsi_deg", "plantarflexion": "plantar_deg",
                                 "inversion": "inversion_deg", "eversion": "eversion_deg"}
_FIELDS = ("id", "name", "foot", *_RANGE_FIELDS.values(), "max_speed_dps", "force_threshold_n", "heave_m", "notes",
           "replace")


def _entry(field_name: str, message: str, *, unit: str = "", bound: str = "", kind: str = "value_error",
           **extra: Any) -> dict[str, Any]:
    return {"loc": ["body", field_name], "msg": message, "type": kind, "field": field_name, "unit": unit,
            "bound": bound, **extra}


def _number(body: Mapping[str, Any], key: str, unit: str, low: float, high: float, *, low_open: bool = False,
            default: Any = None, optional: bool = False) -> tuple[float | None, dict[str, Any] | None]:
    """The number ``body[key]`` and None, or None and the problem (field, unit and bound named)."""
    span = f"{'(' if low_open else '['}{low:g}, {high:g}]"
    value = body.get(key, default)
    if value is None:
        if optional:
            return None, None
        return None, _entry(key, f"{key} [{unit}] is required, a number in {span}", unit=unit, bound=span,
                            kind="missing")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None, _entry(key, f"{key} = {value!r} [{unit}] must be a finite number in {span}", unit=unit,
                            bound=span)
    if value < low or (low_open and value == low) or value > high:
        return None, _entry(key, f"{key} = {value:g} {unit} must be in {span} {unit}", unit=unit, bound=span)
    return float(value), None


def profile_problems(body: Mapping[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The checked values of a ``POST /api/patients`` body and its problems (each a 422 ``detail``
    entry naming ``field``, ``unit`` and ``bound``; empty when the body is good).

    The bounds are ``prs3 patient add``'s: ranges in [0, 60] deg (:data:`~server.scripts.ankle.MAX_ANGLE_DEG`),
    ``max_speed_dps`` in (0, 120] deg/s, ``force_threshold_n`` in (0, 1e4] N, ``heave_m`` in (0, 10] m
    (optional: the robot's home heave)."""
    from server.scripts.ankle import MAX_ANGLE_DEG, MAX_SPEED_DPS

    problems: list[dict[str, Any]] = []
    out: dict[str, Any] = {}
    if not isinstance(body, Mapping):
        return out, [_entry("body", "the body must be a JSON object of the profile's fields", kind="type")]
    unknown = sorted(str(k) for k in body if k not in _FIELDS)
    if unknown:
        problems.append(_entry(unknown[0], f"unknown field(s) {', '.join(unknown)}; the fields: {', '.join(_FIELDS)}",
                               kind="extra_forbidden"))
    pid = body.get("id")
    if not isinstance(pid, str) or _ID.fullmatch(pid) is None:
        problems.append(_entry("id", f"id = {pid!r} must be 1-64 characters from A-Z, a-z, 0-9, _ and -",
                               bound="1-64 characters"))
    out["id"] = pid
    name = body.get("name") or pid
    if not isinstance(name, str) or len(name) > _MAX_NAME:
        problems.append(_entry("name", f"name must be text of at most {_MAX_NAME} characters",
                               bound=f"{_MAX_NAME} characters"))
    out["name"] = name
    foot = body.get("foot")
    if foot not in ("left", "right"):
        problems.append(_entry("foot", f"foot = {foot!r} must be 'left' or 'right'", bound="left | right"))
    out["foot"] = foot
    checks: list[tuple[str, str, float, float, bool, float | None, bool]] = [
        (key, "deg", 0.0, MAX_ANGLE_DEG, False, None, False) for key in _RANGE_FIELDS.values()]
    checks += [("max_speed_dps", "deg/s", 0.0, MAX_SPEED_DPS, True, 10.0, False),
               ("force_threshold_n", "N", 0.0, MAX_FORCE_THRESHOLD_N, True, 40.0, False),
               ("heave_m", "m", 0.0, MAX_HEAVE_M, True, None, True)]
    for key, unit, low, high, low_open, default, optional in checks:
        value, problem = _number(body, key, unit, low, high, low_open=low_open, default=default, optional=optional)
        out[key] = value
        if problem:
            problems.append(problem)
    notes = body.get("notes", "")
    if not isinstance(notes, str) or len(notes) > _MAX_NOTES:
        problems.append(_entry("notes", f"notes must be text of at most {_MAX_NOTES} characters",
                               bound=f"{_MAX_NOTES} characters"))
    out["notes"] = notes if isinstance(notes, str) else ""
    replace = body.get("replace", False)
    if not isinstance(replace, bool):
        problems.append(_entry("replace", f"replace = {replace!r} must be true or false", bound="true | false"))
    out["replace"] = replace is True
    return out, problems


def workspace_problem(profile: Any, robot: Any) -> dict[str, Any] | None:
    """None if every direction of ``profile``'s range is reachable from neutral at its heave and the
    circumduction through the four ends stays inside (:func:`server.scripts.patients.check_in_workspace`),
    else the 422 ``detail`` entry: the ``field`` (e.g. ``dorsi_deg``), ``direction``, ``value_deg``,
    ``limit_deg`` (the largest reachable angle there) and the limit that stops it (``reason``)."""
    from server.scripts.ankle import motion_limit_deg
    from server.scripts.patients import check_in_workspace

    heave = robot.params.geometry.home_heave if profile.heave_m is None else profile.heave_m
    for direction, key in _RANGE_FIELDS.items():
        value = profile.rom.of(direction)
        limit, reason = motion_limit_deg(robot, heave, direction, profile.foot, up_to_deg=value)
        if reason and math.isnan(limit):  # not even the level pose at that heave
            low, high = robot.params.workspace.heave_range
            return _entry("heave_m", f"heave_m = {heave:g} m: the level pose there is outside the robot's workspace "
                                     f"(limit: {reason}); the heave range is [{low:g}, {high:g}] m", unit="m",
                          bound=f"[{low:g}, {high:g}]", kind="workspace", reason=reason)
        if reason:
            return _entry(key, f"{key} = {value:g} deg: {direction} {value:g} deg is outside the robot's workspace; "
                               f"at heave {heave:g} m the largest reachable {direction} of a {profile.foot} foot is "
                               f"{limit:.4g} deg (limit: {reason})", unit="deg", bound=f"[0, {limit:.4g}]",
                          kind="workspace", direction=direction, value_deg=value, limit_deg=round(limit, 4),
                          reason=reason, heave_m=heave)
    try:
        check_in_workspace(profile, robot)  # the circumduction ellipse through the four ends
    except ConfigError as exc:
        return _entry("rom", str(exc), unit="deg", kind="workspace")
    return None


# -- teach mode -----------------------------------------------------------------------------------
@dataclass
class _Teach:
    """One teach recording: its session, the thread that feeds it, what became of it."""

    patient: str
    session: Any  # TeachSession
    slow_dps: float
    started: float = field(default_factory=time.monotonic)
    started_unix: float = field(default_factory=time.time)
    ended: float | None = None
    state: str = "recording"  # recording, stopped, saved
    reason: str = ""
    heave_sum: float = 0.0
    last_index: int = -1
    lock: threading.Lock = field(default_factory=threading.Lock)
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None

    def to_dict(self) -> dict[str, Any]:
        with self.lock:
            s = self.session
            end = self.ended if self.ended is not None else time.monotonic()
            return {"patient": self.patient, "state": self.state, "foot": s.foot, "slow_dps": self.slow_dps,
                    "reached_deg": s.reached_deg, "samples": s.samples, "fast_samples": s.fast_samples,
                    "peak_speed_dps": s.peak_speed_dps, "elapsed_s": end - self.started,
                    "heave_m": self.heave_sum / s.samples if s.samples else None,
                    "started_unix": self.started_unix, "reason": self.reason}


def _idle(patient: str) -> dict[str, Any]:
    from server.scripts.ankle import DIRECTIONS

    return {"patient": patient, "state": "idle", "foot": None, "slow_dps": None,
            "reached_deg": dict.fromkeys(DIRECTIONS, 0.0), "samples": 0, "fast_samples": 0, "peak_speed_dps": 0.0,
            "elapsed_s": 0.0, "heave_m": None, "started_unix": None, "reason": ""}


class PatientsService:
    """The console's patients: the store of its data directory, the ROM chart, teach mode.

    Args:
        service: the :class:`~server.console.service.LoopService` (data directory, robot, newest sample).
    """

    def __init__(self, service: Any) -> None:
        from server.scripts.patients import PatientStore

        self.service = service
        self.store = PatientStore(Path(service.config.data_path))
        self._lock = threading.Lock()
        self._chart_lock = threading.Lock()
        self._teach: _Teach | None = None
        self._reachable: dict[str, dict[str, float]] | None = None

    # -- profiles -----------------------------------------------------------------------------------
    def reachable_deg(self) -> dict[str, dict[str, float]]:
        """The largest angle [deg] the robot reaches from neutral at its home heave, per foot and direction."""
        if self._reachable is None:
            from server.scripts.ankle import DIRECTIONS, MAX_ANGLE_DEG, motion_limit_deg

            robot = self.service.robot
            heave = robot.params.geometry.home_heave
            self._reachable = {foot: {d: round(motion_limit_deg(robot, heave, d, foot, up_to_deg=MAX_ANGLE_DEG)[0], 2)
                                      for d in DIRECTIONS} for foot in ("left", "right")}
        return self._reachable

    def listing(self) -> dict[str, Any]:
        """``GET /api/patients``."""
        rows = []
        for p in self.store.list():
            rows.append({"id": p.id, "name": p.name, "foot": p.foot, "range": p.rom.to_dict(),
                         "speed": p.max_speed_dps, "threshold": p.force_threshold_n, "heave_m": p.heave_m,
                         "visits": len(self.store.visits(p.id))})
        return {"patients": rows, "store": str(self.store.root), "reachable_deg": self.reachable_deg(),
                "home_heave_m": float(self.service.robot.params.geometry.home_heave)}

    def detail(self, patient_id: str) -> dict[str, Any]:
        """``GET /api/patients/{id}``: the profile and the visits (NotFoundError: 404)."""
        profile = self.store.get(patient_id)
        return {"profile": profile.to_dict(), "visits": [v.to_dict() for v in self.store.visits(patient_id)]}

    def save(self, body: Mapping[str, Any]) -> dict[str, Any]:
        """``POST /api/patients``: check, then create or replace (visits kept).

        Raises:
            HTTPException: 422 (every problem: field, unit, bound; or the workspace refusal: direction,
                value, largest reachable), 409 the id is stored and ``replace`` is not true.
        """
        from server.scripts.ankle import RangeOfMotion
        from server.scripts.patients import PatientProfile

        values, problems = profile_problems(body)
        if problems:
            raise HTTPException(422, problems)
        try:
            rom = RangeOfMotion(**{key: values[key] for key in _RANGE_FIELDS.values()})
            profile = PatientProfile(values["id"], values["name"], values["foot"], rom, values["max_speed_dps"],
                                     values["force_threshold_n"], values["heave_m"], values["notes"])
        except ConfigError as exc:  # checked above; a bound of the model's own
            raise HTTPException(422, [_entry("body", str(exc))]) from None
        exists = profile.id in self.store.ids()
        if exists and not values["replace"]:
            raise HTTPException(409, f"id: patient {profile.id!r} is stored already; send \"replace\": true to "
                                     "replace its profile (its visits are kept)")
        return self._store(profile, replaced=exists)

    def _store(self, profile: Any, *, replaced: bool) -> dict[str, Any]:
        robot = self.service.robot
        problem = workspace_problem(profile, robot)
        if problem:
            raise HTTPException(422, [problem])
        try:
            path = self.store.save(profile, robot=robot)
        except ConfigError as exc:  # the store's own check (the same one)
            raise HTTPException(422, [_entry("rom", str(exc), kind="workspace")]) from None
        return {"patient": profile.to_dict(), "path": str(path), "replaced": replaced}

    def chart_png(self, patient_id: str) -> bytes:
        """``GET /api/patients/{id}/chart.png``: the PNG bytes (NotFoundError: no patient or no visits)."""
        if not self.store.visits(patient_id):  # NotFoundError first for an unknown patient
            raise NotFoundError(f"patient {patient_id} has no visits to chart (run an ankle script that names it)")
        with self._chart_lock, tempfile.TemporaryDirectory(prefix="prs3-chart-") as folder:
            out = self.store.rom_chart(patient_id, Path(folder) / "rom.png")
            return out.read_bytes()

    # -- teach mode ---------------------------------------------------------------------------------
    def teach_start(self, patient_id: str, body: Mapping[str, Any] | None) -> dict[str, Any]:
        """``POST /api/patients/{id}/teach/start``.

        Raises:
            NotFoundError (404), NotReadyError (503), HTTPException 409 (another patient's teach
            records, or the robot's pose is not known), 422 a bad ``slow_dps``.
        """
        from server.scripts.ankle import MAX_SPEED_DPS
        from server.scripts.patients import TeachSession

        body = body or {}
        if not isinstance(body, Mapping) or set(body) - {"slow_dps"}:
            raise HTTPException(422, [_entry("body", "the body may carry only slow_dps [deg/s]",
                                             kind="extra_forbidden")])
        slow, problem = _number(body, "slow_dps", "deg/s", 0.0, MAX_SPEED_DPS, low_open=True, default=5.0)
        if problem:
            raise HTTPException(422, [problem])
        profile = self.store.get(patient_id)
        self.service._ready()
        sample = self.service.latest_sample()
        if sample is None or not all(math.isfinite(v) for v in sample.pose):
            raise HTTPException(409, "the robot's pose is not known (home it first): teach mode records the measured "
                                     "pose while you jog")
        with self._lock:
            old = self._teach
            if old is not None and old.state == "recording" and old.patient != patient_id:
                raise HTTPException(409, f"teach mode records patient {old.patient!r}: stop it first "
                                         f"(POST /api/patients/{old.patient}/teach/stop)")
            if old is not None:
                self._end(old, "restarted")
            teach = _Teach(patient_id, TeachSession(profile.foot, slow_dps=float(slow or 5.0)), float(slow or 5.0))
            teach.thread = threading.Thread(target=self._record, args=(teach,), name="prs3-console-teach",
                                            daemon=True)
            self._teach = teach
        teach.thread.start()
        log.info("teach mode: recording patient %s (%s foot)", patient_id, profile.foot)
        return teach.to_dict()

    def _record(self, teach: _Teach) -> None:
        """Feed the session with every new sample of the loop until stopped (or the loop is lost)."""
        service = self.service
        while not teach.stop.wait(TEACH_INTERVAL_S):
            sample = service.latest_sample()
            if sample is None:
                if service.phase in ("failed", "stopping"):
                    with teach.lock:
                        teach.state, teach.ended = "stopped", time.monotonic()
                        teach.reason = service.error or "the console is stopping"
                    return
                continue
            if sample.index == teach.last_index:
                continue
            with teach.lock:
                teach.last_index = sample.index
                before = teach.session.samples
                try:
                    teach.session.add(np.asarray(sample.pose, dtype=np.float64), float(sample.t))
                except ConfigError as exc:  # a malformed pose: not expected from the loop
                    log.warning("teach mode: sample skipped: %s", exc)
                    continue
                if teach.session.samples > before:
                    teach.heave_sum += float(sample.pose[0])

    def _end(self, teach: _Teach, reason: str = "") -> None:
        teach.stop.set()
        thread = teach.thread
        if thread is not None and thread is not threading.current_thread() and thread.is_alive():
            thread.join(timeout=2.0)
        with teach.lock:
            if teach.state == "recording":
                teach.state, teach.ended, teach.reason = "stopped", time.monotonic(), reason

    def _current(self, patient_id: str) -> _Teach | None:
        teach = self._teach
        return teach if teach is not None and teach.patient == patient_id else None

    def teach_status(self, patient_id: str) -> dict[str, Any]:
        """``GET /api/patients/{id}/teach`` (NotFoundError: no such patient)."""
        self.store.get(patient_id)
        teach = self._current(patient_id)
        return _idle(patient_id) if teach is None else teach.to_dict()

    def teach_stop(self, patient_id: str, body: Mapping[str, Any] | None) -> dict[str, Any]:
        """``POST /api/patients/{id}/teach/stop``: end the recording; with ``save``, the ranges reached
        (of ``directions``) into the profile, after the workspace check.

        Raises:
            NotFoundError (404: no such patient, or no teach session of it), HTTPException 422 (a bad
            body, nothing recorded, the workspace refusal).
        """
        from server.scripts.ankle import DIRECTIONS, RangeOfMotion

        body = body or {}
        if not isinstance(body, Mapping) or set(body) - {"save", "directions"}:
            raise HTTPException(422, [_entry("body", "the body carries save (true|false) and optionally directions",
                                             kind="extra_forbidden")])
        save = body.get("save", False)
        if not isinstance(save, bool):
            raise HTTPException(422, [_entry("save", f"save = {save!r} must be true or false", bound="true | false")])
        directions = body.get("directions")
        if directions is not None and (not isinstance(directions, list) or not directions
                                       or any(d not in DIRECTIONS for d in directions)):
            raise HTTPException(422, [_entry("directions", f"directions = {directions!r} must be a non-empty list of "
                                                           f"{', '.join(DIRECTIONS)}", bound=", ".join(DIRECTIONS))])
        profile = self.store.get(patient_id)
        with self._lock:
            teach = self._current(patient_id)
        if teach is None:
            raise NotFoundError(f"no teach session of patient {patient_id} "
                                f"(POST /api/patients/{patient_id}/teach/start)")
        self._end(teach, "stopped by the operator")
        answer = teach.to_dict()
        answer["saved"] = False
        if answer["fast_samples"]:
            answer["warning"] = (f"{answer['fast_samples']} sample(s) moved faster than {teach.slow_dps:g} deg/s (peak "
                                 f"{answer['peak_speed_dps']:.3g} deg/s): a range jogged in a hurry may overshoot "
                                 "what the patient tolerates")
        if not save:
            return answer
        if teach.session.samples == 0:
            raise HTTPException(422, [_entry("save", "teach mode recorded no sample: nothing to save", kind="empty")])
        reached = teach.session.ranges
        if directions is None:  # the directions the operator jogged into; the others keep the profile's
            directions = [d for d in DIRECTIONS if reached.of(d) >= MIN_TAUGHT_DEG]
            if not directions:
                raise HTTPException(422, [_entry("save", f"teach mode reached no direction beyond {MIN_TAUGHT_DEG:g} "
                                                         "deg: nothing to save", unit="deg", kind="empty",
                                                 bound=f">= {MIN_TAUGHT_DEG:g}")])
        rom = RangeOfMotion(**{key: (reached if d in directions else profile.rom).of(d)
                               for d, key in _RANGE_FIELDS.items()})
        new = dataclasses.replace(profile, rom=rom)
        stored = self._store(new, replaced=True)
        with teach.lock:
            teach.state = "saved"
        answer.update(stored, saved=True, state="saved", directions=list(directions))
        return answer

    def close(self) -> None:
        """End a teach recording's thread (the console stops)."""
        teach = self._teach
        if teach is not None:
            self._end(teach, "the console is stopping")


# -- router -----------------------------------------------------------------------------------------
def patients_router(service: Any, authorized: Callable[[Request], Any],
                    operator: Callable[[Request], Any]) -> APIRouter:
    """``/api/patients...``.

    Args:
        service: the console's :class:`~server.console.service.LoopService` (a :class:`PatientsService`
            is made over it) or a :class:`PatientsService`.
        authorized: the app's token check (401/403).
        operator: the app's token-and-lease check (401/403/409).

    The router's :class:`PatientsService` is ``router.patients`` (its ``close()`` ends a teach thread;
    the thread is a daemon and ends by itself when the loop service stops).
    """
    patients = service if isinstance(service, PatientsService) else PatientsService(service)
    router = APIRouter(tags=["patients"])
    TOKEN = Depends(authorized)
    OPERATOR = Depends(operator)

    def guarded(call: Callable[[], Any]) -> Any:
        try:
            return call()
        except NotFoundError as exc:
            raise HTTPException(404, str(exc)) from None
        except HTTPException:
            raise
        except ConfigError as exc:  # a bad id in the path, a malformed patient file
            raise HTTPException(422, [_entry("id", str(exc))]) from None
        except Prs3Error:  # NotReadyError: the app's 503
            raise

    @router.get("/api/patients")
    def list_patients(who: Any = TOKEN) -> Any:
        """The stored patients: id, name, foot, range [deg], speed [deg/s], threshold [N], visits; and the
        largest reachable angle per foot and direction [deg]."""
        return json_safe(guarded(patients.listing))

    @router.post("/api/patients")
    def save_patient(body: Annotated[dict[str, Any], Body(
            description="id, name, foot (left|right), dorsi_deg, plantar_deg, inversion_deg, eversion_deg [deg], "
                        "max_speed_dps [deg/s], force_threshold_n [N], heave_m [m] (optional), notes, replace",
            examples=[{"id": "p01", "name": "P. One", "foot": "right", "dorsi_deg": 10, "plantar_deg": 15,
                       "inversion_deg": 8, "eversion_deg": 6, "max_speed_dps": 10, "force_threshold_n": 40}])],
            who: Any = TOKEN) -> Any:
        """Create or replace a patient (token): fields checked (field, unit, bound), the range against the
        robot's workspace (direction, value, largest reachable)."""
        return json_safe(guarded(lambda: patients.save(body)))

    @router.get("/api/patients/{patient_id}")
    def get_patient(patient_id: str, who: Any = TOKEN) -> Any:
        """One patient's profile and visits (therapy logs, oldest first)."""
        return json_safe(guarded(lambda: patients.detail(patient_id)))

    @router.get("/api/patients/{patient_id}/chart.png", response_class=Response,
                responses={200: {"content": {"image/png": {}}}})
    def patient_chart(patient_id: str, who: Any = TOKEN) -> Response:
        """The range of motion reached per direction across the visits (PNG; 404 without visits)."""
        data = guarded(lambda: patients.chart_png(patient_id))
        return Response(data, media_type="image/png", headers={"Cache-Control": "no-cache"})

    @router.post("/api/patients/{patient_id}/teach/start")
    def teach_start(patient_id: str, body: Annotated[dict[str, Any] | None, Body()] = None,
                    who: Any = OPERATOR) -> Any:
        """Start recording the range while you jog the foot slowly to each end (token and lease)."""
        return json_safe(guarded(lambda: patients.teach_start(patient_id, body)))

    @router.get("/api/patients/{patient_id}/teach")
    def teach_status(patient_id: str, who: Any = TOKEN) -> Any:
        """The teach recording: ranges reached per direction [deg], samples, too-fast samples."""
        return json_safe(guarded(lambda: patients.teach_status(patient_id)))

    @router.post("/api/patients/{patient_id}/teach/stop")
    def teach_stop(patient_id: str, body: Annotated[dict[str, Any] | None, Body()] = None,
                   who: Any = TOKEN) -> Any:
        """Stop recording; ``{"save": true}`` puts the ranges reached into the profile (workspace checked)."""
        return json_safe(guarded(lambda: patients.teach_stop(patient_id, body)))

    router.patients = patients  # type: ignore[attr-defined]
    return router
