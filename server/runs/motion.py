"""Every motion of the loop its own run: :class:`MotionRecorder`.

A thread drains the loop's history ring all the time. A **motion** starts at the first
record whose state is ``homing``, ``running`` or ``parking`` (with ``pre_roll`` seconds of
the records before it, kept in a small buffer) and ends once the state has left those for
``post_roll`` seconds; after an e-stop or a fault it ends once the braking came to rest
(every slider slower than 1 mm/s for ``post_roll``), at most ``brake_max`` seconds after it
began. A front end that says what it starts (:meth:`MotionRecorder.note_motion`) also ends the
motion before, if it is still in its post-roll: two commands, two runs.

Each motion is one run file written through :class:`~server.runs.writer.RunWriter`'s
crash-safe parts (flushed every ``flush_interval``) and one catalog row: ``begin`` at its
start (outcome ``"recording"``), ``finish`` at its end with the outcome:

- ``"estop"`` / ``"fault"``: the state went there (reason: the loop's cause);
- ``"stopped"``: :meth:`~MotionRecorder.note_command` said ``stop``, ``park`` or ``disable``
  while it moved;
- ``"finished"`` otherwise; ``"interrupted"`` if :meth:`~MotionRecorder.close` came while it moved;
- ``"failed"``: the disk took no more (below).

Changes of law or gains during a motion are recorded with their loop time (the controller
column dates a switch to the sample; a change of gains alone is dated when the status shows
it, at most ``status_interval`` late).

Full disk: a write that fails keeps the samples in memory and is retried at every flush
(:attr:`MotionRecorder.error` says what failed). Once more than ``memory_limit`` seconds of
samples are held, the run is stopped: its catalog outcome is ``"failed"`` with a reason
naming the directory and the OS error, the samples already on disk stay readable (its parts,
:func:`~server.runs.read_run`), and the rest of that motion is not recorded. The recorder only
reads shared memory: the loop is never touched, whatever the disk does.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import sqlite3
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.link.shm import RingReader, SharedState
from server.control.safety.supervisor import SafetyState
from server.errors import NotFoundError, Prs3Error, RunFileError
from server.runs.catalog import KINDS, Catalog
from server.runs.recorder import metadata_from_status, status_mapping
from server.runs.schema import GainChange, RunMetadata, parse_gains
from server.runs.writer import RunWriter

__all__ = ["MOVING_STATES", "MotionRecorder", "STOP_COMMANDS"]

log = logging.getLogger("prs3.runs")

MOVING_STATES = frozenset({SafetyState.HOMING, SafetyState.RUNNING, SafetyState.PARKING})
"""States in which the platform is in a motion (a run)."""
STOP_COMMANDS = frozenset({"stop", "park", "disable"})
"""Commands that end a motion as ``"stopped"``."""
_MOVING = np.array(sorted(s.code for s in MOVING_STATES), dtype=np.int8)
_BRAKING = np.array(sorted(s.code for s in (SafetyState.ESTOP, SafetyState.FAULT)), dtype=np.int8)
_REST_SPEED = 1e-3
"""A slider slower than this is at rest [m/s]."""
_NOTE_WINDOW = 5.0
"""A motion takes a front end's note made at most this long before it started [s, loop time]."""
_STATES = tuple(SafetyState)


def _mapping(status: Any) -> Mapping[str, Any] | None:
    return None if status is None else status_mapping(status)


@dataclasses.dataclass
class _Note:
    t: float
    description: str
    key: str
    kind_hint: str


@dataclasses.dataclass
class _Motion:
    run_id: str
    path: Path
    writer: RunWriter | None
    start_t: float
    notes: list[_Note]
    last_moving_t: float
    brake_t: float | None = None
    brake_state: int | None = None
    last_flush: float = 0.0
    samples_t: float = 0.0
    failed: str = ""
    last_was_moving: bool = True
    lost_before: int = 0
    unrest_t: float = -math.inf
    unrest_t_next: npt.NDArray[np.float64] | None = None


class MotionRecorder:
    """Records every motion of one loop into its own run file and catalog row.

    Args:
        state: the loop's attached shared state (only read).
        catalog: where the runs are catalogued (their files in its run directory).
        status: the loop's status now (a :class:`~server.control.link.status.LoopStatus`, a
            mapping like its ``to_dict()``, or None while unknown); called from the
            recorder's thread at a motion's start and end and every ``status_interval``.
        pre_roll: samples kept before a motion's first moving sample [s].
        post_roll: samples kept after the state left the moving states [s].
        brake_max: longest an e-stop's or fault's braking is recorded [s].
        flush_interval: longest time between two writes to disk [s].
        poll_interval: how often the ring is drained [s].
        memory_limit: samples held in memory while writes fail before the run is stopped [s].
        status_interval: how often the status is read for gain changes [s].
        notes: kept in every run's metadata ``notes`` (e.g. ``{"source": "prs3 serve"}``).
        start: start the thread now (else call :meth:`start`).
    """

    def __init__(self, state: SharedState, catalog: Catalog, status: Callable[[], Any], *,
                 pre_roll: float = 0.5, post_roll: float = 0.5, brake_max: float = 3.0,
                 flush_interval: float = 1.0, poll_interval: float = 0.05, memory_limit: float = 30.0,
                 status_interval: float = 1.0, notes: Mapping[str, Any] | None = None, start: bool = True) -> None:
        for name, value in (("pre_roll", pre_roll), ("post_roll", post_roll), ("brake_max", brake_max),
                            ("flush_interval", flush_interval), ("poll_interval", poll_interval),
                            ("memory_limit", memory_limit), ("status_interval", status_interval)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise RunFileError(f"MotionRecorder {name} = {value!r} [s] must be a finite number >= 0")
        self.state = state
        self.catalog = catalog
        self._status_fn = status
        self.pre_roll, self.post_roll, self.brake_max = float(pre_roll), float(post_roll), float(brake_max)
        self.flush_interval, self.poll_interval = float(flush_interval), max(float(poll_interval), 1e-3)
        self.memory_limit, self.status_interval = float(memory_limit), float(status_interval)
        self._extra = dict(notes or {})
        self._reader: RingReader = state.reader("latest")
        self._lock = threading.Lock()
        self._pending_notes: list[_Note] = []
        self._commands: list[tuple[float, str]] = []
        self._pre = np.zeros(0, self._reader.drain().dtype)
        self._motion: _Motion | None = None
        self._last_status: Mapping[str, Any] | None = None
        self._last_status_read = -math.inf
        self._controller_id: int | None = None
        self._switch_t: float | None = None
        self._unfinished: list[tuple[str, str, str]] = []
        self._latest_t = -math.inf
        self._period = 1e-3
        self._error: str | None = None
        self.runs: list[str] = []
        """Ids of the runs closed so far, in order."""
        self._stop = threading.Event()
        self._closed = False
        self._thread: threading.Thread | None = None
        if start:
            self.start()

    # -- front end ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the recorder's thread (once)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="prs3-motion-recorder", daemon=True)
            self._thread.start()

    def _now_t(self) -> float:
        try:
            return float(self.state.snapshot()["t"])
        except Exception:  # a detached state: order by what was drained
            return self._latest_t

    def note_motion(self, description: str, key: str = "", kind_hint: str = "") -> None:
        """What the front end is starting (the next motion takes it: its trajectory text and key).

        Args:
            description: the motion in words ("console sine heave 5 mm 1 Hz").
            key: canonical key of its spec (:func:`~server.runs.catalog.trajectory_key`; "" unknown).
            kind_hint: what started it ("trajectory", "home", "jog", ...; kept in the run's notes);
                a catalog kind (:data:`~server.runs.catalog.KINDS`) is the run's kind.
        """
        note = _Note(self._now_t(), str(description), str(key), str(kind_hint))
        with self._lock:
            self._pending_notes.append(note)

    def note_command(self, kind: str) -> None:
        """A command the front end sends (``stop``, ``park``, ``disable`` during a motion: ``"stopped"``)."""
        with self._lock:
            self._commands.append((self._now_t(), str(kind)))

    @property
    def current(self) -> str:
        """The id of the run being recorded ("" between motions)."""
        m = self._motion
        return m.run_id if m is not None and m.writer is not None else ""

    @property
    def current_path(self) -> str:
        """The file of the run being recorded ("" between motions)."""
        m = self._motion
        return str(m.path) if m is not None and m.writer is not None else ""

    @property
    def error(self) -> str | None:
        """The latest recording failure (a write, the catalog), None once a later run was written."""
        return self._error

    @property
    def alive(self) -> bool:
        """The recorder's thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        """Stop the thread and finish the current motion (``"interrupted"`` if it still moves). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=30.0)
        try:
            self._step()
        except Exception as exc:  # shutdown goes on; the run stays recoverable (reconcile)
            log.error("motion recorder: final drain failed: %s", exc)
        m = self._motion
        if m is not None:
            self._end(m, forced="interrupted" if m.last_was_moving else "")
        self._retry_finish()

    # -- thread ------------------------------------------------------------------------------------
    def _work(self) -> None:
        while not self._stop.wait(self.poll_interval):
            try:
                self._step()
            except Exception as exc:  # never dies: a failing step is reported and retried next poll
                self._error = f"motion recorder: {exc}"
                log.exception("motion recorder step failed")

    def _step(self) -> None:
        records = self._reader.drain()
        if len(records):
            self._latest_t = float(records["t"][-1])
            self._watch_controller(records)
            self._feed(records)
        now = time.monotonic()
        if now - self._last_status_read >= self.status_interval:
            self._read_status()
            self._watch_gains()
        m = self._motion
        if m is not None and m.writer is not None and now - m.last_flush >= self.flush_interval:
            self._flush(m)
        if self._unfinished:
            self._retry_finish()
        self._drop_stale_notes()

    def _read_status(self) -> Mapping[str, Any] | None:
        self._last_status_read = time.monotonic()
        try:
            status = _mapping(self._status_fn())
        except Exception as exc:  # a status that fails must not stop the recording
            log.warning("motion recorder: loop status unavailable (%s)", exc)
            return self._last_status
        if status is not None:
            self._last_status = status
            period = status.get("period")
            if isinstance(period, (int, float)) and period > 0:
                self._period = float(period)
        return self._last_status

    # -- segmentation --------------------------------------------------------------------------------
    def _feed(self, records: npt.NDArray[Any]) -> None:
        i = 0
        while i < len(records):
            m = self._motion
            if m is None:
                moving = np.flatnonzero(np.isin(records["state"][i:], _MOVING))
                if not moving.size:
                    self._keep(records[i:])
                    return
                j = i + int(moving[0])
                self._keep(records[i:j])
                self._begin(records[j])
                i = j
                continue
            n, ended = self._segment(m, records[i:])
            self._append(m, records[i:i + n])
            self._keep(records[i:i + n])
            i += n
            if ended:
                self._end(m)

    def _keep(self, records: npt.NDArray[Any]) -> None:
        """The pre-roll buffer: the latest ``pre_roll`` seconds of records."""
        if not len(records):
            return
        buf = np.concatenate((self._pre, records)) if len(self._pre) else records
        self._pre = buf[buf["t"] > buf["t"][-1] - self.pre_roll].copy()

    def _segment(self, m: _Motion, chunk: npt.NDArray[Any]) -> tuple[int, bool]:
        """How many of ``chunk``'s records belong to motion ``m``, and whether it ends with them."""
        st, t = chunk["state"], chunk["t"].astype(np.float64)
        moving = np.isin(st, _MOVING)
        lm = np.maximum(np.maximum.accumulate(np.where(moving, t, -np.inf)), m.last_moving_t)
        brake = np.isin(st, _BRAKING)
        if m.brake_t is None and brake.any():
            k = int(np.flatnonzero(brake)[0])
            m.brake_t, m.brake_state, m.unrest_t = float(t[k]), int(st[k]), float(t[k])
        braked = t >= m.brake_t if m.brake_t is not None else np.zeros(len(t), bool)
        since = t - lm
        end = ~moving & ~braked & (since >= self.post_roll)
        if m.brake_t is not None:  # braking: ends once at rest for post_roll, or brake_max after it began
            rest = np.all(np.abs(chunk["slider_velocity"]) < _REST_SPEED, axis=1) | ~braked
            unrest = np.maximum(np.maximum.accumulate(np.where(rest, -np.inf, t)), m.unrest_t)
            end |= ~moving & braked & ((t - unrest >= self.post_roll) | (t - m.brake_t >= self.brake_max))
            m.unrest_t_next = unrest
        hits = np.flatnonzero(end)
        n = int(hits[0]) + 1 if hits.size else len(chunk)
        cut = self._note_cut(m, t[:n], moving[:n], braked[:n])
        ended = bool(hits.size)
        if cut is not None:
            n, ended = cut, True
        if n:
            m.last_moving_t = float(lm[n - 1])
            m.last_was_moving = bool(moving[n - 1])
            if m.unrest_t_next is not None:
                m.unrest_t = float(m.unrest_t_next[n - 1])
        m.unrest_t_next = None
        return n, ended

    def _note_cut(self, m: _Motion, t: npt.NDArray[np.float64], moving: npt.NDArray[np.bool_],
                  braked: npt.NDArray[np.bool_]) -> int | None:
        """A front end's note among these records: taken by the motion if it moved then; else the
        motion ended before it (returns the index of the note's motion's first record)."""
        if not len(t):
            return None
        with self._lock:
            notes = sorted((n for n in self._pending_notes if n.t <= t[-1]), key=lambda n: n.t)
        for note in notes:
            k = int(np.searchsorted(t, note.t, side="right")) - 1  # the record at the note's time
            was_moving = bool(moving[k] or braked[k]) if k >= 0 else m.last_was_moving
            if was_moving:
                self._attach(m, note)
                continue
            return k + 1
        return None

    def _attach(self, m: _Motion, note: _Note) -> None:
        with self._lock:
            if note in self._pending_notes:
                self._pending_notes.remove(note)
        if m.notes and m.notes[-1].description == note.description:
            return
        m.notes.append(note)
        try:
            self.catalog.set_trajectory(m.run_id, self._description(m), self._key(m))
        except (Prs3Error, sqlite3.Error, OSError) as exc:
            self._error = f"catalog: {exc}"
        if m.writer is not None:
            m.writer.metadata = dataclasses.replace(m.writer.metadata, trajectory=self._description(m))

    @staticmethod
    def _description(m: _Motion) -> str:
        return "; ".join(n.description for n in m.notes)

    @staticmethod
    def _key(m: _Motion) -> str:
        keys = {n.key for n in m.notes}
        return keys.pop() if len(keys) == 1 else ""

    def _drop_stale_notes(self) -> None:
        with self._lock:
            self._pending_notes = [n for n in self._pending_notes if n.t >= self._latest_t - _NOTE_WINDOW]
            self._commands = [c for c in self._commands if c[0] >= self._latest_t - 600.0]

    # -- one run -------------------------------------------------------------------------------------
    def _begin(self, first: np.void) -> None:
        start_t = float(first["t"])
        with self._lock:
            taken = [n for n in self._pending_notes if start_t - _NOTE_WINDOW <= n.t <= start_t]
            self._pending_notes = [n for n in self._pending_notes if n.t > start_t]
        notes = taken[-1:]
        status = self._read_status()
        description = notes[0].description if notes else self._default_description(first, status)
        extra = {**self._extra, "trajectory": description}
        hint = notes[0].kind_hint if notes else ""
        if hint:
            extra["command"] = hint
        kind = hint if hint in KINDS else "motion"
        meta = metadata_from_status(status or {}, extra)
        if not meta.states:
            meta = dataclasses.replace(meta, states=tuple(s.value for s in SafetyState))
        pre = self._pre
        first_t = float(pre["t"][0]) if len(pre) else start_t
        started = time.time() - max(0.0, start_t - first_t)  # the pre-roll's first sample (drain lag ignored)
        meta = dataclasses.replace(meta, producer="recorder", started_unix=started,
                                   shared_state=(self.state.name, float(self.state.created)))
        key = notes[0].key if notes else ""
        m = _Motion("", Path(), None, start_t, list(notes), start_t, last_flush=time.monotonic(),
                    lost_before=self._reader.lost)
        self._motion = m
        try:
            m.run_id, m.path = self.catalog.new_run_path(started)
            self.catalog.begin(m.run_id, m.path, meta, kind=kind, trajectory_key=key)
        except (Prs3Error, sqlite3.Error, OSError) as exc:
            m.failed = f"recording not started: {exc}"
            self._error = m.failed
            log.error("motion recorder: %s", m.failed)
            return
        try:
            m.writer = RunWriter(m.path, meta)
        except RunFileError as exc:
            m.failed = f"recording stopped: {exc}"
            self._error = m.failed
            self._finish(m.run_id, "failed", m.failed)
            return
        self._append(m, pre)
        self._controller_id = int(pre["controller"][-1]) if len(pre) else self._controller_id

    def _default_description(self, first: np.void, status: Mapping[str, Any] | None) -> str:
        state = _STATES[int(first["state"])] if 0 <= int(first["state"]) < len(_STATES) else None
        source = str((status or {}).get("source") or "")
        what = {SafetyState.HOMING: "homing", SafetyState.PARKING: "parking"}.get(state, "motion")  # type: ignore[arg-type]
        return f"{what} ({source}; not from this front end)" if source else f"{what} (not from this front end)"

    def _append(self, m: _Motion, records: npt.NDArray[Any]) -> None:
        if m.writer is None or not len(records):
            return
        m.writer.append(records)
        m.samples_t = float(records["t"][-1])
        if m.writer.error is not None and m.writer.buffered * self._period > self.memory_limit:
            self._fail(m)

    def _flush(self, m: _Motion) -> None:
        assert m.writer is not None
        m.last_flush = time.monotonic()
        m.writer.note_lost(self._reader.lost - m.lost_before)  # overwritten in the ring before it was read
        if m.writer.flush():
            if self._error and self._error.startswith("recording"):
                self._error = None
            return
        self._error = f"recording {m.run_id}: {m.writer.error}"
        log.warning("%s", self._error)
        if m.writer.buffered * self._period > self.memory_limit:
            self._fail(m)

    def _fail(self, m: _Motion) -> None:
        """Full disk: stop this run, keep what is on disk, tell why (the loop is not touched)."""
        writer = m.writer
        assert writer is not None
        m.writer = None
        held = writer.buffered
        m.failed = (f"recording stopped: cannot write into {writer.parts.parent} ({writer.error}); the "
                    f"{writer.samples} samples on disk are kept (readable), the {held} held in memory "
                    f"({held * self._period:.1f} s) and the rest of this motion are not recorded: free space "
                    f"in {writer.parts.parent}")
        self._error = m.failed
        log.error("motion recorder: %s", m.failed)
        self._finish(m.run_id, "failed", m.failed)

    def _end(self, m: _Motion, *, forced: str = "") -> None:
        """Close motion ``m``'s file and catalog row with its outcome."""
        self._motion = None
        self._pre = self._pre[:0]  # the next run's pre-roll starts after this one: no sample in two runs
        if not m.run_id:
            return
        if m.failed:
            if m.writer is not None:
                m.writer = None
            return
        outcome, reason = self._outcome(m)
        if forced:
            outcome = forced
            reason = "the recorder was closed (the front end stopped) while the platform moved"
        writer = m.writer
        m.writer = None
        if writer is not None:
            writer.note_lost(self._reader.lost - m.lost_before)
            try:
                writer.close()
            except RunFileError as exc:
                outcome, reason = "failed", f"recording not closed: {exc}"
                self._error = reason
        self._finish(m.run_id, outcome, reason)
        self.runs.append(m.run_id)

    def _outcome(self, m: _Motion) -> tuple[str, str]:
        if m.brake_state is not None:
            state = _STATES[m.brake_state]
            status = self._read_status() or {}
            cause = str(status.get("cause") or "")
            if not cause and state is SafetyState.ESTOP:
                with contextlib.suppress(Exception):
                    cause = self.state.estop_cause()
            return state.value, cause or f"{state.value} at loop time t = {m.brake_t:.3f} s"
        with self._lock:
            stops = [(t, k) for t, k in self._commands if k in STOP_COMMANDS and m.start_t <= t <= m.last_moving_t]
        if stops:
            t, kind = stops[0]
            return "stopped", f"{kind} at loop time t = {t:.3f} s"
        return "finished", ""

    def _finish(self, run_id: str, outcome: str, reason: str) -> None:
        try:
            self.catalog.finish(run_id, outcome=outcome, reason=reason)
        except NotFoundError as exc:  # removed meanwhile: nothing to finish
            log.warning("motion recorder: run %s: %s", run_id, exc)
        except (Prs3Error, sqlite3.Error, OSError) as exc:
            self._error = f"catalog: run {run_id} not finished ({exc}); retried"
            log.error("motion recorder: %s", self._error)
            self._unfinished.append((run_id, outcome, reason))

    def _retry_finish(self) -> None:
        pending, self._unfinished = self._unfinished, []
        for run_id, outcome, reason in pending:
            self._finish(run_id, outcome, reason)

    # -- gains -----------------------------------------------------------------------------------------
    def _watch_controller(self, records: npt.NDArray[Any]) -> None:
        ids = records["controller"]
        prev = ids[0] if self._controller_id is None else self._controller_id
        changed = np.flatnonzero(np.diff(ids, prepend=prev) != 0)
        if changed.size and self._switch_t is None:
            self._switch_t = float(records["t"][changed[0]])
            self._last_status_read = -math.inf  # read the new law's gains at once
        self._controller_id = int(ids[-1])

    def _watch_gains(self) -> None:
        m, status = self._motion, self._last_status
        if m is None or m.writer is None or status is None:
            self._switch_t = None
            return
        controller, gains = str(status.get("controller") or ""), parse_gains(status.get("gains") or {})
        meta: RunMetadata = m.writer.metadata
        if (controller, gains) != meta.gains_at(math.inf):
            t = self._switch_t if self._switch_t is not None else self._latest_t
            m.writer.metadata = meta.with_change(GainChange(t, controller, gains))
        self._switch_t = None


