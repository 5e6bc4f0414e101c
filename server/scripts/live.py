"""Live cueing: UDP telemetry → classical washout → streamed poses, one washout period at a time.

:class:`LiveCue` glues a :class:`~server.scripts.udp.TelemetryReceiver` to a
:class:`~server.scripts.washout.ClassicalWashout`. The front end calls :meth:`LiveCue.advance`
with the time elapsed (from its own clock); the cue steps the washout once per washout period
with the latest sample (zero-order hold between datagrams, which arrive at the game's rate)
and returns the poses, which the front end streams to the loop
(:meth:`server.control.link.client.LoopClient.stream_pose`, whose stream source checks and
smooths them and fades to neutral if they stop). When no datagram has come for ``stale_s``
the input fades to a vehicle at rest over ``fade_s``, so the cue washes back to neutral by
itself before the loop's own stream timeout has to.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError
from server.scripts.telemetry import TelemetrySample
from server.scripts.udp import TelemetryReceiver
from server.scripts.washout import ClassicalWashout

__all__ = ["LiveCue"]

Array = npt.NDArray[np.float64]
_MAX_STEPS = 1000
"""Most washout periods one :meth:`LiveCue.advance` runs (a stalled caller does not replay its backlog)."""


class LiveCue:
    """Streaming driving cue from UDP telemetry.

    Args:
        washout: the washout (its period is the cue's).
        receiver: where samples come from (None: only :meth:`push`).
        stale_s: no sample for this long [s] and the input fades to rest.
        fade_s: length of that fade [s].
    """

    def __init__(self, washout: ClassicalWashout, receiver: TelemetryReceiver | None = None, *,
                 stale_s: float = 0.5, fade_s: float = 1.0) -> None:
        for name, value in (("stale_s", stale_s), ("fade_s", fade_s)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"live cue {name} must be a finite number > 0 [s], got {value!r}")
        self.washout = washout
        self.receiver = receiver
        self.stale_s = float(stale_s)
        self.fade_s = float(fade_s)
        self.start()

    def start(self, neutral_pose: npt.ArrayLike | None = None) -> None:
        """Reset the washout (about ``neutral_pose``) and the clock; the next pose is at t = one period."""
        self.washout.reset(neutral_pose)
        self.t = 0.0
        """Cue time [s] of the last pose."""
        self._latest: TelemetrySample | None = None
        self._age = math.inf  # time since the latest sample [s]
        self._debt = 0.0
        self.samples = 0
        """Samples taken (received or pushed)."""

    def push(self, sample: TelemetrySample) -> None:
        """A sample from elsewhere (a test, another transport); it becomes the latest."""
        self._latest, self._age = sample, 0.0
        self.samples += 1

    def advance(self, elapsed_s: float) -> list[tuple[float, Array]]:
        """Poll, then step the washout for ``elapsed_s`` [s] of the caller's clock; the (t [s], pose) made."""
        if self.receiver is not None:
            for sample in self.receiver.poll():
                self.push(sample)
        period = self.washout.period
        self._debt += max(0.0, float(elapsed_s))
        n = min(_MAX_STEPS, int(self._debt / period + 1e-9))
        self._debt = min(self._debt - n * period, period)
        out = []
        for _ in range(n):
            self._age += period
            self.t += period
            out.append((self.t, self.washout.step(self._input())))
        return out

    def _input(self) -> TelemetrySample:
        latest = self._latest
        if latest is None:
            return TelemetrySample.of(self.t, (0.0, 0.0, 0.0))
        late = self._age - self.stale_s
        if late <= 0.0:
            return latest
        w = 0.5 + 0.5 * math.cos(math.pi * min(1.0, late / self.fade_s))  # raised-cosine fade to rest
        return TelemetrySample.of(latest.t, w * latest.accel, w * latest.rate)
