"""The live stream: :class:`StreamHub`, one reader of the loop's shared memory for every page.

One thread wakes ``stream_rate`` times a second, copies the newest snapshot from shared
memory (never the command socket: no number of viewers touches the loop), turns it into the
``sample`` frame of the contract once, and hands the text to every WebSocket's bounded
queue on the event loop. A slow client's queue drops its oldest frames: it never slows
the hub or anyone else. ``status`` frames go out every 0.5 s and whenever the phase, the
loop's state or the lease change (:meth:`StreamHub.poke`). Other producers add their own
frames at their own rate (:meth:`StreamHub.add_frames`: the replay's position).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.control.safety.supervisor import SafetyState

__all__ = ["QUEUE_FRAMES", "STATUS_INTERVAL", "StreamHub", "sample_frame"]

log = logging.getLogger("prs3.console")

QUEUE_FRAMES = 32
"""Frames a client may lag behind before its oldest are dropped (about 0.5 s at 60 Hz)."""
STATUS_INTERVAL = 0.5
"""Period of the status frames [s]."""
_STATES = tuple(s.value for s in SafetyState)
_SATURATED = (1, 2, 4)
_LATE = 128


def _vec(record: np.void, name: str) -> list[float]:
    return record[name].tolist()


def sample_frame(record: np.void, published: float, controllers: tuple[str, ...]) -> dict[str, Any]:
    """The contract's ``sample`` frame of one shared-memory record.

    Args:
        record: a :data:`~server.control.link.shm.RECORD_DTYPE` record.
        published: wall-clock time of its publish [s, Unix time].
        controllers: law names by the record's controller id.
    """
    sliders, ref = record["sliders"], record["slider_ref"]
    controller = int(record["controller"])
    state = int(record["state"])
    flags = int(record["flags"])
    return {"type": "sample", "index": int(record["index"]), "t": float(record["t"]), "published": published,
            "pose": _vec(record, "pose"), "pose_ref": _vec(record, "pose_ref"), "sliders": sliders.tolist(),
            "slider_ref": ref.tolist(), "errors": (sliders - ref).tolist(),
            "velocity": _vec(record, "slider_velocity"), "volts": _vec(record, "volts"),
            "state": _STATES[state] if 0 <= state < len(_STATES) else str(state),
            "controller": controllers[controller] if 0 <= controller < len(controllers) else str(controller),
            "flags": flags, "saturated": [bool(flags & b) for b in _SATURATED], "late_cycle": bool(flags & _LATE)}


def _dumps(frame: dict[str, Any]) -> str:
    """JSON text; a non-finite number (JSON has none) becomes null."""
    try:
        return json.dumps(frame, allow_nan=False, separators=(",", ":"))
    except ValueError:
        return json.dumps(_finite(frame), allow_nan=False, separators=(",", ":"))


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


class StreamHub:
    """Fan-out of the loop's samples and the console's status to WebSocket clients.

    Args:
        source: what to read: an object with ``client`` (a LoopClient or None) and
            ``controller_names()`` (the :class:`~server.console.service.LoopService`).
        status: builds the status frame's body (the viewer's ConsoleStatus) on demand.
        rate: sample frames per second [Hz].
        queue_frames: per-client queue length (oldest dropped when full).
    """

    def __init__(self, source: Any, status: Callable[[], dict[str, Any]], *, rate: float = 60.0,
                 queue_frames: int = QUEUE_FRAMES) -> None:
        self._source = source
        self._status = status
        self.rate = float(rate)
        self._queue_frames = queue_frames
        self._clients: set[asyncio.Queue[str]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        self._poked = threading.Event()
        self._thread: threading.Thread | None = None
        self._extra: list[tuple[Callable[[], dict[str, Any] | None], float]] = []
        self.frames = 0
        """Sample frames built so far."""

    @property
    def clients(self) -> int:
        """WebSocket clients connected now."""
        return len(self._clients)

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start the reader thread, delivering on ``loop`` (the server's event loop)."""
        self._loop = loop
        self._thread = threading.Thread(target=self._run, name="prs3-stream", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the reader thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def poke(self) -> None:
        """Send a status frame at the next tick (a phase, state or lease change)."""
        self._poked.set()

    def add_frames(self, source: Callable[[], dict[str, Any] | None], interval: float) -> None:
        """Also send ``source()``'s frame (None: nothing this time) at most every ``interval`` seconds."""
        self._extra.append((source, float(interval)))

    def subscribe(self) -> asyncio.Queue[str]:
        """A new client's queue of JSON text frames (call on the event loop)."""
        q: asyncio.Queue[str] = asyncio.Queue(self._queue_frames)
        self._clients.add(q)
        self._poked.set()  # its first status frame at once
        return q

    def unsubscribe(self, q: asyncio.Queue[str]) -> None:
        self._clients.discard(q)

    def _deliver(self, texts: list[str]) -> None:
        """On the event loop: put the frames into every queue, dropping the oldest of a full one."""
        for q in list(self._clients):
            for text in texts:
                if q.full():
                    q.get_nowait()
                q.put_nowait(text)

    def _run(self) -> None:
        step = 1.0 / self.rate
        deadline = time.monotonic()
        last_index = -1
        last_status = 0.0
        last_extra: dict[int, float] = {}
        while not self._stop.is_set():
            deadline += step
            now = time.monotonic()
            if deadline < now:  # fell behind (a stall): start afresh rather than burst
                deadline = now + step
            self._stop.wait(deadline - now)
            if not self._clients:
                continue
            texts: list[str] = []
            try:
                frame = self._sample(last_index)
            except Exception as exc:  # the loop went away between two reads: no sample this tick
                log.debug("stream: no sample: %s", exc)
                frame = None
            if frame is not None:
                last_index = frame["index"]
                self.frames += 1
                texts.append(_dumps(frame))
            now = time.monotonic()
            if self._poked.is_set() or now - last_status >= STATUS_INTERVAL:
                self._poked.clear()
                last_status = now
                try:
                    texts.append(_dumps({"type": "status", **self._status()}))
                except Exception:
                    log.exception("stream: status frame failed")
            for k, (source, interval) in enumerate(self._extra):
                if now - last_extra.get(k, -math.inf) >= interval:
                    last_extra[k] = now
                    try:
                        extra = source()
                    except Exception:
                        log.exception("stream: a frame source failed")
                        extra = None
                    if extra is not None:
                        texts.append(_dumps(extra))
            loop = self._loop
            if texts and loop is not None and not loop.is_closed():
                loop.call_soon_threadsafe(self._deliver, texts)

    def _sample(self, last_index: int) -> dict[str, Any] | None:
        """The newest sample's frame, or None if there is none or it was sent already."""
        client = self._source.client
        if client is None:
            return None
        state = client.state
        age = state.loop_age()
        record = state.snapshot()
        index = int(record["index"])
        if index == last_index or not math.isfinite(age):
            return None
        # The liveness stamp is monotonic; the page compares with its wall clock.
        return sample_frame(record, time.time() - age, self._source.controller_names())
