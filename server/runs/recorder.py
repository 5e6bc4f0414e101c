"""Run recorder: every sample of the loop's history ring into a run file, never lost silently.

::

    with record(client, "run.parquet", {"trajectory": "sine 1 Hz", "operator": "ab"}) as rec:
        ...                                  # rec.error shows a write failure while it lasts
    run = read_run("run.parquet")

A :class:`Recorder` drains a :class:`~server.control.link.shm.RingReader` into a
:class:`~server.runs.writer.RunWriter` (crash-safe part files, flushed at least every
``flush_interval``). Nothing is lost silently:

- a write failure keeps the samples in memory and is retried at every flush, so a directory
  that becomes writable again loses nothing; :attr:`Recorder.error` shows it meanwhile and
  :func:`record` raises :class:`~server.errors.RunFileError` at the end of its block if the
  run could not be closed (the recorder it yielded can be closed again later);
- a recorder that dies (a SIGKILLed front end) leaves parts naming the last index written;
  :func:`recover` (or ``record(..., resume=True)``) continues the run from the next index
  still held in the ring (32.8 s at 1 kHz by default), so the run has no gap.

Gain changes: the controller column changes at the exact sample of a switch; gains are read
from the loop's status at every switch and every ``status_interval``, so a change of gains
alone is dated when the recorder saw it (at most ``status_interval`` late).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

from server.control.link.shm import RingReader, SharedState
from server.errors import InputTypeError, RunFileError
from server.runs.schema import GainChange, RunMetadata, RunSummary, parse_gains
from server.runs.writer import RunWriter

__all__ = ["LoopHandle", "Recorder", "metadata_from_status", "record", "recover", "status_mapping"]

log = logging.getLogger("prs3.runs")


class LoopHandle(Protocol):
    """What recording needs of a loop client (:class:`~server.control.link.client.LoopClient`)."""

    state: SharedState

    def status(self) -> Any: ...


class Recorder:
    """Drains a :class:`SharedState` history ring into a run file.

    Args:
        state: the attached shared state.
        path: run file to write (``.parquet``); it and its parts must not exist.
        metadata: the run's metadata; the start time, the prs3 version and the shared
            state's identity are filled in here.
        flush_interval: longest time between two flushes to disk [s].
        start: record from the next sample written (``"latest"``), the oldest still held,
            or an index.

    Raises:
        RunFileError: the run exists, its directory cannot be written, or a bad ``flush_interval``.
    """

    def __init__(self, state: SharedState, path: str | Path, metadata: RunMetadata | None = None, *,
                 flush_interval: float = 1.0, start: Literal["oldest", "latest"] | int = "latest") -> None:
        _check_interval(flush_interval)
        meta = dataclasses.replace(metadata or RunMetadata(), producer="recorder", started_unix=time.time(),
                                   shared_state=(state.name, float(state.created)))
        self._setup(RunWriter(path, meta), state.reader(start), flush_interval)

    def _setup(self, writer: RunWriter, reader: RingReader, flush_interval: float) -> None:
        self._writer = writer
        self._reader = reader
        self._lost_before = writer.lost
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._controller_id: int | None = None
        self._stopped = False
        self.switches: list[float] = []
        """Loop times [s] of controller switches seen in the records and not yet noted."""

    @classmethod
    def resume(cls, state: SharedState, path: str | Path, *, flush_interval: float = 1.0) -> Recorder:
        """Continue an unclosed recording from the sample after the last one its parts hold.

        Raises:
            RunFileError: the run is closed, has no parts, or was recorded from another loop
                (another shared-state name or a loop started since: its samples are gone).
        """
        _check_interval(flush_interval)
        writer = RunWriter.resume(path)
        ident = (state.name, float(state.created))
        if writer.metadata.shared_state is not None and tuple(writer.metadata.shared_state) != ident:
            name, created = writer.metadata.shared_state
            raise RunFileError(f"run {writer.path} was recorded from loop {name!r} created at {created:.3f} "
                               f"(unix time); this is {ident[0]!r} created at {ident[1]:.3f}: the samples after "
                               f"index {writer.last_index} are gone with that loop")
        start = writer.last_index + 1
        if start > state.written:
            raise RunFileError(f"run {writer.path} ends at index {writer.last_index}, past loop {state.name!r}'s "
                               f"{state.written} records")
        self = cls.__new__(cls)
        self._setup(writer, state.reader(start), flush_interval)
        return self

    # -- state -------------------------------------------------------------------------------------
    @property
    def path(self) -> Path:
        return self._writer.path

    @property
    def metadata(self) -> RunMetadata:
        return self._writer.metadata

    @property
    def samples(self) -> int:
        """Samples written to disk."""
        return self._writer.samples

    @property
    def buffered(self) -> int:
        """Samples drained but held in memory (not on disk yet)."""
        return self._writer.buffered

    @property
    def behind(self) -> int:
        """Samples in the ring not drained yet."""
        return self._reader.behind

    @property
    def lost(self) -> int:
        """Samples the ring overwrote before the recorder (or a recorder before it) read them."""
        return self._lost_before + self._reader.lost

    @property
    def gaps(self) -> int:
        """Missing indices found between consecutive samples."""
        return self._writer.gaps

    @property
    def error(self) -> RunFileError | None:
        """The write failure in progress (samples kept in memory and retried), else ``None``."""
        return self._writer.error

    @property
    def closed(self) -> bool:
        return self._writer.closed

    # -- work --------------------------------------------------------------------------------------
    def note_change(self, change: GainChange) -> None:
        """Record a change of law or gains (stored with the next part and in the closed run)."""
        self._writer.metadata = self._writer.metadata.with_change(change)

    def poll(self) -> npt.NDArray[Any]:
        """Drain the ring; flush if ``flush_interval`` has passed. Returns the records drained."""
        records = self._reader.drain()
        if len(records):
            self._watch_controller(records)
            self._writer.append(records)
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()
        return records

    def flush(self) -> bool:
        """Write the buffered samples as one part; False if that failed (see :attr:`error`)."""
        self._last_flush = time.monotonic()
        self._writer.note_lost(self.lost)
        return self._writer.flush()

    def run(self, stop: threading.Event, *, poll_interval: float = 0.05,
            on_poll: Callable[[Recorder], None] | None = None) -> RunSummary:
        """Poll until ``stop`` is set, then close (for a recorder thread).

        Raises:
            RunFileError: the run could not be closed (see :meth:`close`).
        """
        while not stop.wait(poll_interval):
            self.poll()
            if on_poll is not None:
                on_poll(self)
        self.poll()
        if on_poll is not None:
            on_poll(self)
        return self.close()

    def close(self) -> RunSummary:
        """Drain (the first time), flush, merge the parts into the run file and remove them.

        Raises:
            RunFileError: the samples could not all be written (path, OS error, samples on
                disk and in memory named); they stay in memory and ``close`` may be called again.
        """
        if not self._writer.closed and not self._stopped:
            records = self._reader.drain()
            if len(records):
                self._writer.append(records)
            self._writer.note_lost(self.lost)
            self._stopped = True  # a retried close writes what was recorded, not what came since
        return self._writer.close()

    def _watch_controller(self, records: npt.NDArray[Any]) -> None:
        ids = records["controller"]
        prev = ids[0] if self._controller_id is None else self._controller_id
        changed = np.flatnonzero(np.diff(ids, prepend=prev) != 0)
        self.switches += [float(t) for t in records["t"][changed]]
        self._controller_id = int(ids[-1])


def _check_interval(flush_interval: float) -> None:
    if not flush_interval > 0.0:
        raise RunFileError(f"flush_interval must be > 0 [s], got {flush_interval!r}")


def _status(client: LoopHandle) -> Mapping[str, Any]:
    """The loop's status as a mapping (:func:`status_mapping`)."""
    return status_mapping(client.status())


def status_mapping(status: Any) -> Mapping[str, Any]:
    """A loop status as a mapping: a mapping as it is, a typed status object converted.

    Raises:
        InputTypeError: neither (the type named).
    """
    if isinstance(status, Mapping):
        return status
    to_dict = getattr(status, "to_dict", None)
    if callable(to_dict):
        return dict(to_dict())
    if dataclasses.is_dataclass(status) and not isinstance(status, type):
        return dataclasses.asdict(status)
    dump = getattr(status, "model_dump", None)
    if callable(dump):
        return dict(dump())
    raise InputTypeError(f"loop status of type {type(status).__name__} is not a mapping")


def metadata_from_status(status: Mapping[str, Any], notes: Mapping[str, Any] | None = None) -> RunMetadata:
    """A recording's metadata: the loop's account of itself plus ``notes``.

    ``notes["trajectory"]`` (or ``notes["script"]``) describes what ran; every other note is
    kept under :attr:`RunMetadata.notes`.
    """
    extra = dict(notes or {})
    trajectory = str(extra.pop("trajectory", "") or extra.pop("script", ""))
    period = status.get("period")
    return RunMetadata(producer="recorder", robot=status.get("robot_file"), model=status.get("model_file"),
                       controller=str(status.get("controller") or ""), gains=parse_gains(status.get("gains") or {}),
                       controllers=tuple(status.get("controllers") or ()), states=tuple(status.get("states") or ()),
                       backend=str(status.get("backend") or ""),
                       period=None if period is None else float(period),
                       trajectory=trajectory, notes=extra)


class _GainWatch:
    """Notes every change of law or gains the loop's status shows (on switches and every interval)."""

    def __init__(self, client: LoopHandle, status_interval: float | None) -> None:
        self._client = client
        self._interval = status_interval
        self._last = time.monotonic()
        self._failed = -math.inf

    def __call__(self, rec: Recorder) -> None:
        now = time.monotonic()
        due = self._interval is not None and now - self._last >= self._interval
        if not ((rec.switches and now - self._failed >= 1.0) or due):
            return
        self._last = now
        try:
            status = _status(self._client)
        except Exception as exc:  # a status that fails must not stop the recording
            self._failed = now
            log.warning("recording %s: loop status unavailable (%s); gains read again later", rec.path, exc)
            return
        controller, gains = str(status.get("controller") or ""), parse_gains(status.get("gains") or {})
        if (controller, gains) != rec.metadata.gains_at(float("inf")):
            t = rec.switches[0] if rec.switches else float(status.get("t") or 0.0)
            rec.note_change(GainChange(t, controller, gains))
        rec.switches.clear()


@contextlib.contextmanager
def record(client: LoopHandle, path: str | Path, metadata: Mapping[str, Any] | None = None, *,
           resume: bool = False, poll_interval: float = 0.05, flush_interval: float = 1.0,
           status_interval: float | None = 1.0) -> Iterator[Recorder]:
    """Record every history sample into a run file from a thread while the block runs.

    Args:
        client: the loop's client (its shared state and status).
        path: the run file.
        metadata: notes on the run: ``"trajectory"`` (or ``"script"``) and anything else
            (the operator, the purpose); the robot, model, backend, period, controller and
            gains come from the loop's status.
        resume: continue the unclosed run at ``path`` (a recorder that died) from the
            sample after its last one, instead of starting a new run.
        poll_interval: how often the thread drains the ring [s].
        flush_interval: longest time between two writes to disk [s].
        status_interval: how often the loop's status is read for gain changes [s]
            (``None``: only at controller switches).

    Raises:
        RunFileError: at the start, the run exists (or, with ``resume``, cannot be
            resumed); at the end of the block, the run could not be written (path, OS
            error, samples on disk and in memory): the yielded recorder keeps the samples
            and ``close()`` may be called again once the directory is writable.
    """
    status = _status(client)
    if resume:
        rec = Recorder.resume(client.state, path, flush_interval=flush_interval)
    else:
        rec = Recorder(client.state, path, metadata_from_status(status, metadata), flush_interval=flush_interval)
    watch = _GainWatch(client, status_interval)
    stop = threading.Event()
    failure: list[BaseException] = []

    def work() -> None:
        try:
            rec.run(stop, poll_interval=poll_interval, on_poll=watch)
        except Exception as exc:  # handed to the block's end: a recording never fails silently
            failure.append(exc)

    thread = threading.Thread(target=work, name="prs3-recorder", daemon=True)
    thread.start()
    try:
        yield rec
    except BaseException as exc:
        stop.set()
        thread.join()
        if failure:  # the block's own error goes on; the recording's rides along with it
            exc.add_note(f"and the recording failed: {failure[0]}")
        raise
    stop.set()
    thread.join()
    if failure:
        raise failure[0]

def recover(source: LoopHandle | SharedState, path: str | Path, *, flush_interval: float = 1.0) -> Recorder:
    """Continue an unclosed recording (its recorder died) from the ring, from the next index.

    Every sample the ring still holds after the last one on disk is drained at once; go on
    with :meth:`Recorder.poll` or :meth:`Recorder.close` (or use ``record(..., resume=True)``).

    Args:
        source: the loop's client or its attached shared state.
        path: the run file whose parts the dead recorder left.

    Raises:
        RunFileError: see :meth:`Recorder.resume`.
    """
    state = source if isinstance(source, SharedState) else source.state
    rec = Recorder.resume(state, path, flush_interval=flush_interval)
    rec.poll()
    return rec
