"""A streamed reference: live pose samples checked, smoothed and, when they stop, faded to neutral.

:class:`StreamSource` is the loop's reference source while a front end streams poses (live
telemetry cueing: ~60-200 samples/s from the console). Samples arrive between two periods
(:meth:`StreamSource.push`, the StreamPose command's handler); the reference is made every
period (:meth:`StreamSource.step`).

A sample (sender time ``t`` [s], pose (heave [m], roll [rad], pitch [rad])) is accepted when

- its ``t`` is later than the last accepted sample's;
- the pose is reachable (:mod:`server.model.workspace` reason code 0) and its slider heights
  (exact IK) lie inside the soft stroke;
- the slider speed it implies from the last accepted sample, ``max|Δs|/Δt``, is at most the
  slider speed limit ``drive.max_speed·screw_lead/2π`` [m/s], and the change of that speed
  from the previous pair, ``max|Δv|/Δt``, at most the slider acceleration limit
  ``safety.braking_deceleration`` [m/s²] (what the supervisor can always brake from). The
  first sample (and the first after a rejected speed) has no speed to compare: the tracker
  below brings the platform there within its limits. A far sample (a respawn in a game) is
  refused until enough time has passed for the limit to allow the jump: the stream heals
  itself, a spike never plays.

A refused sample is counted and its reason kept (:attr:`StreamSource.last_rejection`); it
changes nothing. The accepted sample's slider heights become the target of a rate- and
acceleration-limited second-order tracker, per slider (joint space, so the slider limits
hold exactly)::

    e = target − s                   (held between samples: zero-order hold)
    v_goal = clamp(ω·e/2, ± min(v_max, √(2·a_max·|e|)))
    a = clamp(2ω·(v_goal − v), ± a_max);  v ← clamp(v + a·dt, ± v_max);  s ← s + v·dt

Unsaturated it is the critically damped s/target = ω²/(s² + 2ωs + ω²) (ω = 2π·bandwidth);
the √(2·a_max·|e|) cap makes a large step arrive without overshoot at the acceleration limit.
Each period the pose of the smoothed sliders (FK, warm-started) is checked against the
workspace too: a step that would leave it is not taken (the reference holds, counted in
:attr:`StreamSource.blocked`).

Phases (:attr:`StreamSource.phase`): ``waiting`` (no sample yet), ``tracking``, ``fading``
(no sample accepted for ``timeout_s``: the target glides to the neutral pose over ``fade_s``
by a minimum-jerk profile in slider space, the tracker follows), ``parking`` (faded: the
source asks the loop to park, :attr:`StreamSource.park_requested`), ``stopping`` (StopStream:
to neutral over ``fade_s``, or to rest where it is), ``done`` (stopped; the loop holds).
Once fading or stopping, samples are refused: a new stream needs StartStream.

Transport: the samples cross the command socket (StartStream, StreamPose, StopStream of
:mod:`server.control.link.commands`), not a shared-memory ring. At 60-200 samples/s that is
well inside the socket's per-connection rate (2000 commands/s); each sample keeps its order
with the other commands (a StopStream or an e-stop is never overtaken by stale samples), is
validated like every command, and is answered: a refused sample's Reject names why, to the
sender, at once. The price, measured on the shared 2-core VM (loop SCHED_FIFO, 1 kHz): the
handler (check, workspace code, IK, speed and acceleration checks) takes 23 µs median, 41 µs
p99 in-process; in the loop process the commands stage's p99 rises from ~5-8 µs to ~120-160
µs at 60-200 samples/s (the command thread's decoding and the GIL), its median stays ~5 µs,
no overrun; the front end's round trip is ~1.3-1.9 ms median, ~2-3 ms p99 (a sender thread
blocks that long per sample). :meth:`StreamSource.step` costs ~23 µs median per period (FK of
the smoothed sliders, warm-started, and its workspace code), against ~1.4 µs for a planned
trajectory's playback. A ring would save the socket's share at the cost of a second channel
with its own ordering, lifetime and refusal path; not needed at these rates.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.controller import JointReference
from server.errors import TrajectoryError
from server.model import workspace as ws
from server.model.robot import Robot

__all__ = ["PHASES", "STREAM_DT_CAP", "SmoothStop", "StreamSettings", "StreamSource", "slider_limits"]

PHASES = ("waiting", "tracking", "fading", "stopping", "parking", "done", "ended")
"""The phases of a stream, in the order a stream passes them (stopping and fading exclude each other;
"ended" is the loop's word for a stream another source replaced: a Stop, a park, a fault)."""
STREAM_DT_CAP = 0.01
"""Longest step the tracker integrates at once [s]: after a stall of the loop the smoothed
reference resumes from where it was instead of jumping (its time stretches by the stall)."""
_SETTLED_M = 2e-5
"""A faded or stopped tracker is at its goal within this [m] ..."""
_SETTLED_MPS = 2e-4
"""... and at rest below this slider speed [m/s]."""
_OVERTIME_S = 2.0
"""A fade that has not settled this long after its end [s] asks to park all the same."""
_NAN3 = (math.nan, math.nan, math.nan)


def slider_limits(robot: Robot) -> tuple[float, float]:
    """The slider speed limit ``drive.max_speed·screw_lead/2π`` [m/s] and the slider acceleration
    limit ``safety.braking_deceleration`` [m/s²] (what the supervisor can always brake from)."""
    p = robot.params
    return (p.drive.max_speed * p.drive.screw_lead / (2.0 * math.pi), float(p.safety.braking_deceleration))


@dataclass(frozen=True)
class StreamSettings:
    """How a stream is checked and smoothed (the StartStream command's values, in SI units).

    Attributes:
        neutral: the pose the stream fades to (heave [m], roll [rad], pitch [rad]).
        timeout_s: no sample accepted for this long [s]: the stream is stale and fades.
        fade_s: duration of the fade to neutral [s].
        bandwidth_hz: natural frequency of the tracker (critically damped) [Hz].
        max_speed_mps: slider speed bound of the smoothed reference [m/s].
        max_accel_mps2: slider acceleration bound of the smoothed reference [m/s²].
        sample_speed_mps: slider speed bound of the samples (the slider speed limit) [m/s].
        sample_accel_mps2: slider acceleration bound of the samples (the braking deceleration) [m/s²].
    """

    neutral: tuple[float, float, float]
    timeout_s: float
    fade_s: float
    bandwidth_hz: float
    max_speed_mps: float
    max_accel_mps2: float
    sample_speed_mps: float
    sample_accel_mps2: float

    def __post_init__(self) -> None:
        for name in ("timeout_s", "fade_s", "bandwidth_hz", "max_speed_mps", "max_accel_mps2", "sample_speed_mps",
                     "sample_accel_mps2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise TrajectoryError(f"stream {name} must be finite and > 0, got {value!r}")


class StreamSource:
    """Reference source (:class:`~server.control.trajectories.sources.ReferenceSource`) of a stream.

    Args:
        robot: kinematics (IK of the samples, FK of the smoothed reference).
        code: fast workspace check ``code(heave, roll, pitch) -> int`` (0: reachable;
            :func:`~server.control.trajectories.jog.pose_code_function`).
        settings: limits and timing (:class:`StreamSettings`).
        start: slider heights the stream starts from (the loop's reference) [m].
        t0: loop time of the start [s].
        soft_stroke: allowed slider heights (low, high) [m].
    """

    name = "stream"

    def __init__(self, robot: Robot, code: Callable[[float, float, float], int], settings: StreamSettings,
                 start: npt.ArrayLike, t0: float, *, soft_stroke: tuple[float, float]) -> None:
        self.robot, self._code, self.settings = robot, code, settings
        s0 = np.array(start, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(s0)):
            raise TrajectoryError(f"a stream needs finite start slider heights [m], got {s0.tolist()}")
        n = settings.neutral
        if code(*n) != 0:
            raise TrajectoryError(f"stream neutral pose {tuple(round(v, 6) for v in n)} (heave m, roll, pitch rad) "
                                  f"is outside the workspace: {ws.REASONS.get(code(*n), code(*n))}")
        self._neutral = np.array(robot.inverse_kinematics(*n).sliders, dtype=np.float64)
        self._stroke = (float(soft_stroke[0]), float(soft_stroke[1]))
        self._omega = 2.0 * math.pi * settings.bandwidth_hz
        self._vmax, self._amax = settings.max_speed_mps, settings.max_accel_mps2
        self._s = s0.tolist()
        self._v = [0.0, 0.0, 0.0]
        self._target = s0.tolist()
        self._position, self._velocity, self._acceleration = s0.copy(), np.zeros(3), np.zeros(3)
        self._ref = JointReference(self._position, self._velocity, self._acceleration)
        self._fk: Any = None
        self._pose = self._pose_of(s0)
        self.t0 = float(t0)
        self.phase = "waiting"
        """One of :data:`PHASES`."""
        self.stale = False
        """The stream went stale (no sample for ``timeout_s``) and faded."""
        self.samples = 0
        """Samples accepted."""
        self.rejected = 0
        """Samples refused (each with its reason; the last in :attr:`last_rejection`)."""
        self.last_rejection = ""
        self.blocked = 0
        """Periods the smoothed reference held because its next step would have left the workspace."""
        self.park_requested = False
        """Faded to neutral after going stale: the loop parks the platform now."""
        self.reason = ""
        """Why the stream ended or is ending ("" while it runs)."""
        self._last_sample_t = self.t0  # loop time of the last accepted sample (the stale clock)
        self._prev_t = -math.inf  # sender time of the last accepted sample [s]
        self._prev_s: list[float] | None = None
        self._prev_v: list[float] | None = None
        self._fade: tuple[float, float, list[float], list[float]] | None = None  # t0, T, from, to
        self._fade_end = math.inf
        self._t = self.t0

    # -- samples (between periods) -------------------------------------------------------------
    def push(self, t_s: float, pose: tuple[float, float, float], now: float) -> str:
        """Offer one sample (sender time ``t_s`` [s], pose) at loop time ``now`` [s]: "" if accepted,
        else the reason it was refused (counted; the sample is not played)."""
        why = self._judge(float(t_s), pose)
        if why:
            self.rejected += 1
            self.last_rejection = why
            return why
        self.samples += 1
        self._last_sample_t = now
        if self.phase == "waiting":
            self.phase = "tracking"
        return ""

    def _judge(self, t_s: float, pose: tuple[float, float, float]) -> str:
        if self.phase not in ("waiting", "tracking"):
            return (f"stream sample refused: the stream is {self.phase}"
                    + (f" ({self.reason})" if self.reason else "") + ": start a new stream")
        h, r, p = float(pose[0]), float(pose[1]), float(pose[2])
        if not (math.isfinite(t_s) and math.isfinite(h) and math.isfinite(r) and math.isfinite(p)):
            return f"stream sample t = {t_s!r} s, pose {pose!r} (heave m, roll, pitch rad) must be finite"
        if not t_s > self._prev_t:
            return (f"stream sample t = {t_s:.6g} s must be later than the last accepted sample's "
                    f"t = {self._prev_t:.6g} s")
        code = self._code(h, r, p)
        if code != 0:
            return (f"stream sample t = {t_s:.6g} s: pose ({h:.4g} m, {math.degrees(r):.3g} deg, "
                    f"{math.degrees(p):.3g} deg) is outside the workspace: {ws.REASONS.get(code, code)}")
        try:
            sliders = self.robot.inverse_kinematics(h, r, p).sliders
        except Exception as exc:  # reachable by the check but IK failed: refused, never raised
            return f"stream sample t = {t_s:.6g} s: no inverse kinematics ({type(exc).__name__}: {exc})"
        s = [float(sliders[0]), float(sliders[1]), float(sliders[2])]
        lo, hi = self._stroke
        for i in range(3):
            if not lo <= s[i] <= hi:
                return (f"stream sample t = {t_s:.6g} s: slider {i + 1} height {s[i]:.5g} m is outside the soft "
                        f"stroke [{lo:.5g}, {hi:.5g}] m")
        v: list[float] | None = None
        prev = self._prev_s
        if prev is not None:
            dt = t_s - self._prev_t
            v = [(s[i] - prev[i]) / dt for i in range(3)]
            st = self.settings
            for i in range(3):
                if abs(v[i]) > st.sample_speed_mps:
                    return (f"stream sample t = {t_s:.6g} s: slider {i + 1} speed {abs(v[i]):.4g} m/s "
                            f"exceeds the slider speed limit {st.sample_speed_mps:.4g} m/s "
                            f"({abs(s[i] - prev[i]) * 1e3:.3g} mm in {dt:.4g} s)")
            pv = self._prev_v
            if pv is not None:
                for i in range(3):
                    a = abs(v[i] - pv[i]) / dt
                    if a > st.sample_accel_mps2:
                        return (f"stream sample t = {t_s:.6g} s: slider {i + 1} acceleration {a:.4g} m/s^2 "
                                f"exceeds the slider acceleration limit {st.sample_accel_mps2:.4g} m/s^2")
        self._prev_t, self._prev_s, self._prev_v = t_s, s, v
        self._target = s
        return ""

    # -- the end ----------------------------------------------------------------------------------
    def stop(self, now: float, *, to_neutral: bool) -> None:
        """End the stream (StopStream): glide to neutral over ``fade_s`` (``to_neutral``) or come
        to rest where it is; then :attr:`done` (the loop holds)."""
        if self.phase in ("stopping", "fading", "parking", "done"):
            return
        self.phase = "stopping"
        self.reason = "stopped by the front end" + (", to neutral" if to_neutral else "")
        if to_neutral:
            self._start_fade(now)
        else:
            self._target = list(self._s)
            self._fade_end = now

    def _start_fade(self, now: float) -> None:
        T = self.settings.fade_s
        self._fade = (now, T, list(self._target), self._neutral.tolist())
        self._fade_end = now + T

    # -- every period ---------------------------------------------------------------------------
    def step(self, t: float, dt: float) -> JointReference:
        """The smoothed reference at ``t`` [s] (in-place arrays; no allocation beyond FK's)."""
        self._t = t
        phase = self.phase
        if phase in ("waiting", "tracking") and t - self._last_sample_t > self.settings.timeout_s:
            self.phase = phase = "fading"
            self.stale = True
            self.reason = (f"no sample for {t - self._last_sample_t:.3g} s (timeout_s {self.settings.timeout_s:g} s): "
                           f"fading to neutral over {self.settings.fade_s:g} s, then parking")
            self._start_fade(t)
        fade = self._fade
        target = self._target
        if fade is not None:
            f0, T, a0, b0 = fade
            u = min(max((t - f0) / T, 0.0), 1.0)
            k = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
            for i in range(3):
                target[i] = a0[i] + (b0[i] - a0[i]) * k
        h = min(max(dt, 0.0), STREAM_DT_CAP)
        w, vmax, amax = self._omega, self._vmax, self._amax
        s, v = self._s, self._v
        new_s, new_v, acc = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i in range(3):
            e = target[i] - s[i]
            cap = min(vmax, math.sqrt(2.0 * amax * abs(e)))
            vg = max(-cap, min(cap, 0.5 * w * e))
            a = max(-amax, min(amax, 2.0 * w * (vg - v[i])))
            vi = max(-vmax, min(vmax, v[i] + a * h))
            acc[i] = (vi - v[i]) / h if h > 0.0 else 0.0
            new_v[i] = vi
            new_s[i] = s[i] + vi * h
        pose = self._pose_of(new_s)
        if math.isnan(pose[0]) or self._code(*pose) != 0:
            self.blocked += 1  # the next step would leave the workspace: hold at rest where it is
            new_s, new_v, acc = list(s), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        else:
            self._pose = pose
        self._s[:], self._v[:] = new_s, new_v
        p, vel, ac = self._position, self._velocity, self._acceleration
        p[0], p[1], p[2] = new_s
        vel[0], vel[1], vel[2] = new_v
        ac[0], ac[1], ac[2] = acc
        if self.phase in ("fading", "stopping") and t >= self._fade_end:
            settled = all(abs(target[i] - new_s[i]) < _SETTLED_M and abs(new_v[i]) < _SETTLED_MPS for i in range(3))
            if settled or t >= self._fade_end + _OVERTIME_S:
                if self.phase == "fading":
                    self.phase = "parking"
                    self.park_requested = True
                else:
                    self.phase = "done"
        return self._ref

    def _pose_of(self, sliders: Any) -> tuple[float, float, float]:
        try:
            fk = self.robot.forward_kinematics(np.asarray(sliders, dtype=np.float64), self._fk)
        except Exception:  # FK failed: no pose (the step is then not taken)
            return _NAN3
        self._fk = fk
        return (float(fk.heave), float(fk.roll), float(fk.pitch))

    # -- what the loop reads ------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Stopped by the front end and at rest (the loop then holds)."""
        return self.phase == "done"

    @property
    def pose(self) -> tuple[float, float, float]:
        """Pose of the smoothed slider reference (heave [m], roll [rad], pitch [rad])."""
        return self._pose

    def age(self, now: float) -> float:
        """Loop time since the last accepted sample (or the start) [s]."""
        return now - self._last_sample_t


class SmoothStop:
    """Come to rest from a moving reference, smoothly, in slider space (the force guard's stop).

    From the reference (s₀ [m], v₀ [m/s]) at ``t0``, each slider's velocity falls along a
    smoothstep, v(τ) = v₀·(1 − 3u² + 2u³), u = τ/T, so the acceleration is continuous from
    zero and back to zero; s(τ) = s₀ + v₀·T·(u − u³ + u⁴/2) comes to rest at s₀ + v₀·T/2.
    T = max(``min_duration``, 1.5·max|v₀| / ``deceleration``) (the peak deceleration is
    1.5·|v₀|/T).

    Args:
        position: reference slider heights at the start [m].
        velocity: reference slider velocity at the start [m/s] (non-finite counts as 0).
        deceleration: peak deceleration [m/s²].
        t0: loop time of the start [s].
        min_duration: shortest stop [s].
        name: the source's name in the status.
    """

    def __init__(self, position: npt.ArrayLike, velocity: npt.ArrayLike, deceleration: float, t0: float, *,
                 min_duration: float = 0.1, name: str = "smooth-stop") -> None:
        if not (math.isfinite(deceleration) and deceleration > 0.0):
            raise TrajectoryError(f"stop deceleration must be finite and > 0 [m/s^2], got {deceleration!r}")
        self.name = name
        self._s0 = np.array(position, dtype=np.float64).reshape(3)
        self._v0 = np.nan_to_num(np.array(velocity, dtype=np.float64).reshape(3), nan=0.0, posinf=0.0, neginf=0.0)
        self.t0 = float(t0)
        self.duration = max(float(min_duration), 1.5 * float(np.abs(self._v0).max()) / float(deceleration))
        self.rest = self._s0 + 0.5 * self._v0 * self.duration
        """Where the sliders come to rest [m]."""
        self._position, self._velocity, self._acceleration = self._s0.copy(), self._v0.copy(), np.zeros(3)
        self._ref = JointReference(self._position, self._velocity, self._acceleration)
        self._elapsed = 0.0

    def step(self, t: float, dt: float) -> JointReference:
        T = self.duration
        e = t - self.t0
        self._elapsed = e
        u = min(max(e / T, 0.0), 1.0)
        fs = u - u ** 3 + 0.5 * u ** 4
        fv = 1.0 - 3.0 * u * u + 2.0 * u ** 3
        fa = (-6.0 * u + 6.0 * u * u) / T
        p, v, a, s0, v0 = self._position, self._velocity, self._acceleration, self._s0, self._v0
        for i in range(3):
            p[i] = s0[i] + v0[i] * T * fs
            v[i] = v0[i] * fv
            a[i] = v0[i] * fa
        return self._ref

    @property
    def done(self) -> bool:
        return self._elapsed >= self.duration

    @property
    def pose(self) -> tuple[float, float, float]:
        return _NAN3
