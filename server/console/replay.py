"""Replay of a recorded run beside the live robot: :class:`ReplayClock` and :class:`ReplayManager`.

The console holds at most one replay at a time (the 3D view is shared by every page, as the
scene is). :class:`ReplayClock` is the server-side clock: a position in the run [s] that
advances at ``speed`` × the monotonic clock while playing, with play, pause, seek and speed
changes; it ends at the run's length. :class:`ReplayManager` loads a run's pose columns,
answers the 3D view's question "what does the replay robot show now" (the measured pose and
the reference ghost of the sample at or before the clock's position: sample and hold) and
builds the stream's ``replay`` frames (:class:`~server.console.models.ReplayFrame`, at most
10 a second, one more when it stops).

Times: ``t_s`` counts from the run's first sample [s]; the run's own loop time is
``t0 + t_s``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from server.console.models import MAX_REPLAY_SPEED, MIN_REPLAY_SPEED
from server.errors import CommandError, NotFoundError

__all__ = ["FRAME_INTERVAL", "ReplayClock", "ReplayManager", "ReplayPose", "ReplayState"]

ReplayState = Literal["playing", "paused", "ended", "stopped"]
FRAME_INTERVAL = 0.1
"""Shortest time between two ``replay`` stream frames [s] (at most 10 Hz)."""
_IDLE_FRAME = 1.0
"""A paused or ended replay repeats its frame this often [s] (a page that connects late sees it)."""


def _check_speed(speed: float) -> float:
    if not (isinstance(speed, (int, float)) and math.isfinite(speed)
            and MIN_REPLAY_SPEED <= speed <= MAX_REPLAY_SPEED):
        raise CommandError(f"replay speed [× real time] must be in [{MIN_REPLAY_SPEED:g}, {MAX_REPLAY_SPEED:g}], "
                           f"got {speed!r}")
    return float(speed)


class ReplayClock:
    """Position in a run [s] that advances at ``speed`` × ``clock`` while playing.

    Args:
        duration: the run's length [s] (>= 0); the clock ends there.
        speed: replay speed [× real time], in [0.1, 10].
        t: start position [s], clipped to [0, duration].
        clock: the time source [s] (default :func:`time.monotonic`; tests pass a fake one).

    ``played_s`` is the clock time spent playing since the last :meth:`seek` (or the start): a
    2 s run played at 2× from 0 ends with ``played_s`` = 1 s exactly (the end is computed, not
    sampled).
    """

    def __init__(self, duration: float, *, speed: float = 1.0, t: float = 0.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(duration) and duration >= 0.0):
            raise CommandError(f"replay duration [s] must be finite and >= 0, got {duration!r}")
        self.duration = float(duration)
        self._clock = clock
        self._speed = _check_speed(speed)
        self._lock = threading.Lock()
        self._t0 = self._clip(t)   # position at the anchor [s]
        self._c0 = clock()         # clock at the anchor [s]
        self._playing = False
        self._played = 0.0         # playing time before the anchor, since the last seek [s]

    def _clip(self, t: float) -> float:
        if not math.isfinite(t):
            raise CommandError(f"replay t_s [s] must be finite, got {t!r}")
        return min(max(float(t), 0.0), self.duration)

    def _advance(self, now: float) -> tuple[float, float, bool]:
        """(position [s], played since the last seek [s], ended) at clock time ``now``."""
        if not self._playing:
            return self._t0, self._played, self._t0 >= self.duration
        left = (self.duration - self._t0) / self._speed   # clock time until the end
        spent = max(0.0, now - self._c0)
        if spent >= left:
            return self.duration, self._played + left, True
        return self._t0 + spent * self._speed, self._played + spent, False

    def _anchor(self) -> None:
        now = self._clock()
        t, played, ended = self._advance(now)
        self._t0, self._c0, self._played = t, now, played
        if ended:
            self._playing = False

    @property
    def speed(self) -> float:
        """Replay speed [× real time]."""
        return self._speed

    def position(self) -> float:
        """Where the replay is [s from the run's first sample]."""
        with self._lock:
            return self._advance(self._clock())[0]

    def snapshot(self) -> tuple[float, ReplayState, float]:
        """(position [s], state, played_s [s]) read together."""
        with self._lock:
            t, played, ended = self._advance(self._clock())
            state: ReplayState = "ended" if ended else "playing" if self._playing else "paused"
            return t, state, played

    @property
    def state(self) -> ReplayState:
        """``playing``, ``paused`` or ``ended`` (at the end, whether it played there or was sought)."""
        return self.snapshot()[1]

    def play(self, speed: float | None = None) -> None:
        """Play (at a new ``speed`` if given); an ended replay starts again from 0."""
        with self._lock:
            self._anchor()
            if speed is not None:
                self._speed = _check_speed(speed)
            if self._t0 >= self.duration:
                self._t0, self._played = 0.0, 0.0
            self._playing = True

    def pause(self) -> None:
        """Hold the position."""
        with self._lock:
            self._anchor()
            self._playing = False

    def set_speed(self, speed: float) -> None:
        """A new speed from now on (the position so far is kept)."""
        with self._lock:
            self._anchor()
            self._speed = _check_speed(speed)

    def seek(self, t: float) -> None:
        """Move to ``t`` [s] (clipped to the run); playing goes on from there; ``played_s`` restarts."""
        with self._lock:
            self._anchor()
            self._t0, self._c0, self._played = self._clip(t), self._clock(), 0.0


@dataclass(frozen=True)
class ReplayPose:
    """What the 3D view's replay robot shows: measured pose and reference [m, rad, rad], a label.

    ``key`` changes whenever the picture does (the run and the sample index).
    """

    key: tuple[str, int]
    pose: tuple[float, float, float]
    pose_ref: tuple[float, float, float]
    label: str


@dataclass(frozen=True)
class _Loaded:
    run_id: str
    t: npt.NDArray[np.float64]         # from the first sample [s]
    pose: npt.NDArray[np.float64]      # (N, 3)
    pose_ref: npt.NDArray[np.float64]  # (N, 3)
    trajectory_start_s: float | None
    label: str
    clock: ReplayClock


class ReplayManager:
    """The console's one replay: load, play, pause, seek, stop; poses for the scene, frames for the stream.

    Args:
        clock: the time source of the replay clocks [s] (tests pass a fake one).
    """

    def __init__(self, *, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._loaded: _Loaded | None = None
        self._stopped_frame = False
        self._last_sent: tuple[Any, ...] | None = None
        self._last_sent_at = -math.inf
        self._listeners: list[Callable[[], None]] = []

    def on_change(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` after every load, play, pause, seek, speed change or stop."""
        self._listeners.append(callback)

    def _changed(self) -> None:
        for callback in list(self._listeners):
            callback()

    # -- commands ------------------------------------------------------------------------------
    def load(self, run_id: str, records: npt.NDArray[Any], *, speed: float = 1.0, t_s: float = 0.0,
             play: bool = True, trajectory_start_t: float | None = None, label: str = "") -> dict[str, Any]:
        """Replace the replay by run ``run_id`` (its RECORD_DTYPE ``records``); returns its frame.

        Args:
            trajectory_start_t: loop time of the trajectory's first sample [s] (None: unknown).
            label: the 3D view's label (default: ``replay <id>``).

        Raises:
            CommandError: an empty run, a speed out of [0.1, 10] or a non-finite ``t_s``.
        """
        if len(records) == 0:
            raise CommandError(f"run {run_id} has no samples: nothing to replay")
        t_loop = np.asarray(records["t"], dtype=np.float64)
        t = t_loop - t_loop[0]
        clock = ReplayClock(float(t[-1]), speed=speed, t=t_s, clock=self._clock)
        start = None if trajectory_start_t is None else float(trajectory_start_t - t_loop[0])
        loaded = _Loaded(run_id, t, np.asarray(records["pose"], dtype=np.float64),
                         np.asarray(records["pose_ref"], dtype=np.float64), start, label or f"replay {run_id}", clock)
        if play:
            clock.play()
        with self._lock:
            self._loaded, self._stopped_frame, self._last_sent = loaded, False, None
        self._changed()
        return self.state()

    def _current(self) -> _Loaded:
        loaded = self._loaded
        if loaded is None:
            raise NotFoundError("no replay is loaded: POST /api/replay {id, speed, t_s} first")
        return loaded

    def play(self, speed: float | None = None) -> dict[str, Any]:
        """Play on (at ``speed`` if given). Raises NotFoundError if nothing is loaded."""
        self._current().clock.play(speed)
        self._changed()
        return self.state()

    def pause(self) -> dict[str, Any]:
        self._current().clock.pause()
        self._changed()
        return self.state()

    def seek(self, t_s: float) -> dict[str, Any]:
        self._current().clock.seek(t_s)
        self._changed()
        return self.state()

    def set_speed(self, speed: float) -> dict[str, Any]:
        self._current().clock.set_speed(speed)
        self._changed()
        return self.state()

    def stop(self) -> dict[str, Any]:
        """Unload the replay (the 3D view hides its robot); idempotent."""
        with self._lock:
            had = self._loaded is not None
            self._loaded = None
            self._stopped_frame = had or self._stopped_frame
        self._changed()
        return self.state()

    # -- views ---------------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """A run is loaded (playing, paused or ended)."""
        return self._loaded is not None

    def state(self) -> dict[str, Any]:
        """The :class:`~server.console.models.ReplayFrame` of now."""
        loaded = self._loaded
        if loaded is None:
            return {"type": "replay", "id": "", "state": "stopped", "t_s": 0.0, "duration_s": 0.0, "speed": 1.0,
                    "played_s": 0.0, "trajectory_start_s": None}
        t, state, played = loaded.clock.snapshot()
        return {"type": "replay", "id": loaded.run_id, "state": state, "t_s": t, "duration_s": loaded.clock.duration,
                "speed": loaded.clock.speed, "played_s": played, "trajectory_start_s": loaded.trajectory_start_s}

    def scene_pose(self) -> ReplayPose | None:
        """The replay robot's picture now (None: no replay; the 3D view hides it)."""
        loaded = self._loaded
        if loaded is None:
            return None
        position = loaded.clock.position()
        k = max(0, int(np.searchsorted(loaded.t, position, side="right")) - 1)
        pose = tuple(float(v) for v in loaded.pose[k])
        ref = tuple(float(v) for v in loaded.pose_ref[k])
        return ReplayPose((loaded.run_id, k), pose, ref, loaded.label)  # type: ignore[arg-type]

    def stream_frame(self) -> dict[str, Any] | None:
        """The next ``replay`` frame for the stream, or None (call at most every :data:`FRAME_INTERVAL`).

        Playing: every call. Paused or ended: when it changed, else once a second. After a
        stop: one ``stopped`` frame, then nothing.
        """
        now = self._clock()
        with self._lock:
            if self._loaded is None:
                if not self._stopped_frame:
                    return None
                self._stopped_frame = False
                return self.state()
        frame = self.state()
        key = (frame["id"], frame["state"], frame["t_s"], frame["speed"])
        if frame["state"] != "playing" and key == self._last_sent and now - self._last_sent_at < _IDLE_FRAME:
            return None
        self._last_sent, self._last_sent_at = key, now
        return frame
