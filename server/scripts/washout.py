"""Classical washout (Reid & Nahon): vehicle telemetry → platform pose (heave, roll, pitch).

Reid, L. D. & Nahon, M. A. (1985), *Flight simulation motion-base drive algorithms: Part 1 —
developing and testing the equations*, UTIAS Report 296; the 3-PRS has no surge, sway or yaw,
so its channels are (frame and signs: README, Conventions; the occupant faces +x):

- **heave**: the vertical specific force (a_z, gravity removed) through a 2nd-order high-pass
  s²/(s² + 2ζω_h s + ω_h²), a 1st-order return-to-neutral high-pass s/(s + ω_b) and the double
  integration: z/a_z = s / ((s² + 2ζω_h s + ω_h²)(s + ω_b)) (3rd order: a sustained or ramped
  acceleration washes out and the platform returns to neutral);
- **tilt coordination**: the sustained longitudinal and lateral specific force (a_x, a_y)
  through a 2nd-order low-pass ω_t²/(s² + 2ζ_t ω_t s + ω_t²), then the tilt whose gravity
  component reproduces it (platform-frame specific force at rest g·(−sin θ, sin φ cos θ, ·)):
  θ = −asin(f_x/g) (braking, a_x < 0: pitch > 0, front down), φ = asin(f_y/g) (left turn,
  a_y > 0: roll > 0, left side up); the tilt follows that demand at most at the tilt-rate
  limit (``tilt_rate_limit_dps``, 3°/s: below the rotation perception threshold), exactly
  (no lag) while the demand is slower;
- **onset**: the vehicle's roll and pitch rates through a 1st-order high-pass s/(s + ω_o),
  integrated to an angle added to the tilt;
- per axis: ``gain``, ``limit``, ``invert`` and ``isolate`` (cue only the isolated axes);
- **limits from the workspace** (:func:`workspace_limits`): the reach about the neutral pose
  along each axis is searched on the 3-PRS workspace (:mod:`server.model.workspace`, every
  limit it checks), capped by the profile's limits, and the box of the three is shrunk by
  one common factor until every combination inside it is reachable: the stroke is shared
  by the mechanism, not by fixed percentages;
- **smooth saturation** of each axis into its limits (linear up to ``saturation_knee`` of
  the limit, then a tanh approach, continuous slope; :func:`~server.scripts._filters.soft_saturate`):
  of the heave washout; of the tilt demand in the specific-force domain (so the tilt stays
  inside its limits and reproduces a steady specific force exactly below the knee); and of
  the onset cue into the room the tilt leaves: the output approaches its limits and is never
  clipped;
- a **false-cue guard** on the heave washout (a decreasing but still positive stimulus would
  move the platform below neutral: the guard keeps it within ``false_cue_heave_m``; the onset
  cue is a first-order lag of its stimulus and cannot cross), and a **spike filter** on the
  input (crashes, respawns: :class:`~server.scripts._filters.SpikeFilter`).

Discretisation: the linear filters are exact for an input linear between samples
(:mod:`server.scripts._filters`); the offline :func:`cue` interpolates the telemetry linearly
onto the period grid and runs the very recursion the streaming :meth:`ClassicalWashout.step`
runs, so both give the same poses.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.trajectories.sampled import SampledTrajectory
from server.errors import ConfigError
from server.model.robot import Robot
from server.model.workspace import check_pose, reach_codes
from server.scripts._filters import FalseCueGuard, FilterBank, SpikeFilter, soft_saturate
from server.scripts.driving_profile import DEFAULT_PROFILE, DrivingProfile
from server.scripts.telemetry import Telemetry, TelemetrySample

__all__ = ["CHANNELS", "ClassicalWashout", "CueLimits", "CueResult", "DEFAULT_PROFILE", "DrivingProfile", "cue",
           "cue_trajectory", "workspace_limits"]

Array = npt.NDArray[np.float64]

CHANNELS: tuple[str, ...] = (
    "heave", "roll", "pitch",                       # the cue: offsets from neutral [m, rad, rad]
    "heave_washout", "heave_guarded",               # heave high-pass output, after the false-cue guard [m]
    "specific_force_x_lp", "specific_force_y_lp",   # tilt low-pass outputs [m/s²] (times the axis gain)
    "pitch_tilt_demand", "roll_tilt_demand",        # tilt that reproduces them [rad]
    "pitch_tilt", "roll_tilt",                      # the tilt after the rate limit [rad]
    "pitch_onset", "roll_onset",                    # onset angles [rad]
    "spike",                                        # 1 where the sample was rejected as a spike
)
"""Channels of :attr:`CueResult.channels` (and :attr:`ClassicalWashout.channels`), with their units."""
_GUARD_RELEASE_S = 0.2
"""Time constant [s] with which the false-cue guard engages and lets go."""
_AXES = ("heave", "roll", "pitch")
_SETTLED = 1e-4
"""Offset [m, rad] and rate [m/s, rad/s] below which the settling tail ends."""


@dataclass(frozen=True)
class CueLimits:
    """Where the cue may go about ``neutral`` (heave [m], roll [rad], pitch [rad]).

    ``reach_lower``/``reach_upper``: the workspace's reach along each axis alone (negative,
    positive offsets); ``lower``/``upper``: the limits the cue uses (capped by the profile,
    times ``share`` so that the whole box is reachable, times the profile's margin; an axis
    not cued has 0). ``active``: the axes cued.
    """

    neutral: Array
    lower: Array
    upper: Array
    reach_lower: Array
    reach_upper: Array
    share: float
    active: tuple[bool, bool, bool]

    def to_dict(self) -> dict[str, Any]:
        """Limits in the file units (``heave_m``, ``roll_deg``, ``pitch_deg``)."""
        def axes(v: Array) -> dict[str, float]:
            return {"heave_m": float(v[0]), "roll_deg": math.degrees(v[1]), "pitch_deg": math.degrees(v[2])}

        return {"neutral": axes(self.neutral), "lower": axes(self.lower), "upper": axes(self.upper),
                "reach_lower": axes(self.reach_lower), "reach_upper": axes(self.reach_upper),
                "share": self.share, "active": dict(zip(_AXES, self.active, strict=True))}


def _neutral(robot: Robot, neutral: npt.ArrayLike | None) -> Array:
    if neutral is None:
        return np.array([robot.params.geometry.home_heave, 0.0, 0.0])
    n = np.array(neutral, dtype=np.float64).reshape(-1)
    if n.shape != (3,) or not np.all(np.isfinite(n)):
        raise ConfigError(f"neutral pose must be 3 finite numbers (heave [m], roll [rad], pitch [rad]), "
                          f"got {neutral!r}")
    return n


def _reach(robot: Robot, neutral: Array, axis: int, sign: float, top: float) -> float:
    """Distance from ``neutral`` along ``axis`` (direction ``sign``) to the first unreachable pose, ≤ top."""
    d = np.linspace(0.0, top, 257)
    poses = np.tile(neutral, (d.size, 1))
    poses[:, axis] += sign * d
    bad = np.nonzero(reach_codes(robot.params, poses))[0]
    if bad.size == 0:
        return top
    lo, hi = float(d[bad[0] - 1]), float(d[bad[0]])
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        p = neutral.copy()
        p[axis] += sign * mid
        if check_pose(robot.params, *p).reachable:
            lo = mid
        else:
            hi = mid
    return lo


def _box_reachable(robot: Robot, neutral: Array, lower: Array, upper: Array) -> bool:
    grids = [np.linspace(lo, hi, 5) if hi > lo else np.zeros(1) for lo, hi in zip(lower, upper, strict=True)]
    poses = np.array(list(itertools.product(*grids))) + neutral
    return bool(np.all(reach_codes(robot.params, poses) == 0))


def workspace_limits(robot: Robot, profile: DrivingProfile = DEFAULT_PROFILE,
                     neutral: npt.ArrayLike | None = None) -> CueLimits:
    """The cue's limits about ``neutral`` (default: home heave, level) from the robot's workspace.

    1. Reach along each cued axis and direction alone: the first pose that
       :func:`server.model.workspace.reach_codes` refuses (scan, then bisection to ~1e-12).
    2. Cap each by the profile's ``*_limit_*``.
    3. Share: the largest factor κ ≤ 1 such that the box κ·[lower, upper] is reachable on a
       5-point grid per axis (corners, faces and inside): every combination of the three.
    4. Times the profile's ``workspace_margin``.

    Raises:
        ConfigError: the neutral pose is not reachable.
    """
    n = _neutral(robot, neutral)
    ok = check_pose(robot.params, *n)
    if not ok.reachable:
        raise ConfigError(f"the driving cue's neutral pose is not reachable: {ok.message}")
    p = profile
    isolated = (p.heave_isolate, p.roll_isolate, p.pitch_isolate)
    active: tuple[bool, bool, bool] = (bool(isolated[0]), bool(isolated[1]), bool(isolated[2])) \
        if any(isolated) else (True, True, True)
    caps = np.array([p.heave_limit_m, math.radians(p.roll_limit_deg), math.radians(p.pitch_limit_deg)])
    tops = (1.0, 0.5 * math.pi, 0.5 * math.pi)
    reach_lo, reach_hi = np.zeros(3), np.zeros(3)
    for i in range(3):
        reach_lo[i] = -_reach(robot, n, i, -1.0, tops[i])
        reach_hi[i] = _reach(robot, n, i, 1.0, tops[i])
    on = np.array(active, dtype=bool)
    lower = np.where(on, np.maximum(reach_lo, -caps), 0.0)
    upper = np.where(on, np.minimum(reach_hi, caps), 0.0)
    share = 1.0
    if not _box_reachable(robot, n, lower, upper):
        lo_k, hi_k = 0.0, 1.0
        for _ in range(30):
            mid = 0.5 * (lo_k + hi_k)
            lo_k, hi_k = (mid, hi_k) if _box_reachable(robot, n, mid * lower, mid * upper) else (lo_k, mid)
        share = lo_k
    scale = share * p.workspace_margin
    for a in (n, reach_lo, reach_hi):
        a.setflags(write=False)
    lo_out, hi_out = scale * lower, scale * upper
    lo_out.setflags(write=False)
    hi_out.setflags(write=False)
    return CueLimits(n, lo_out, hi_out, reach_lo, reach_hi, share, active)


@dataclass(frozen=True)
class CueResult:
    """An offline cue: times ``t`` (N,) [s] from 0, ``pose`` (N, 3) absolute, ``channels`` (:data:`CHANNELS`)."""

    t: Array
    pose: Array
    channels: dict[str, Array]
    limits: CueLimits
    profile: DrivingProfile
    spikes: int = 0
    """Samples the spike filter rejected."""
    log_duration: float = 0.0
    """Length of the telemetry [s] (the rest is the settling tail)."""
    period: float = field(default=0.0)

    def trajectory(self, *, max_sample_period: float = 0.01, label: str = "") -> SampledTrajectory:
        """The cue as a :class:`SampledTrajectory` through every k-th sample, k·period ≤ ``max_sample_period`` [s]."""
        k = max(1, math.floor(max_sample_period / self.period + 1e-9)) if self.period > 0 else 1
        idx = np.arange(0, len(self.t), k)
        if idx[-1] != len(self.t) - 1:
            idx = np.append(idx, len(self.t) - 1)
        return SampledTrajectory(self.t[idx], self.pose[idx], label=label)


class ClassicalWashout:
    """The classical washout of one profile on one robot at one period (see the module docstring).

    Args:
        profile: the parameters.
        robot: the robot (its workspace gives the limits, its gravity the tilt).
        period: sample period [s]: one :meth:`step` per period.
        neutral: pose the cue is about (default: home heave, level).

    Streaming: :meth:`reset`, then :meth:`step` once a period with the latest telemetry
    sample (hold the last one if none came); offline: :meth:`cue`.
    """

    def __init__(self, profile: DrivingProfile, robot: Robot, period: float, *,
                 neutral: npt.ArrayLike | None = None) -> None:
        if not (isinstance(period, (int, float)) and math.isfinite(period) and 0.0 < period <= 0.1):
            raise ConfigError(f"washout period must be a finite number in (0, 0.1] s, got {period!r}")
        self.g = float(robot.params.gravity)
        if self.g < 1.0:
            raise ConfigError(f"tilt coordination needs gravity >= 1 m/s^2, the robot's is {self.g:g} m/s^2")
        self.profile = profile
        self.robot = robot
        self.period = float(period)
        p = profile
        wh, wb = 2 * math.pi * p.heave_hp_hz, 2 * math.pi * p.heave_return_hz
        wt, wo = 2 * math.pi * p.tilt_lp_hz, 2 * math.pi * p.onset_hp_hz
        zh, zt = p.heave_hp_damping, p.tilt_lp_damping
        self._bank = FilterBank([
            ([1.0, 0.0], list(np.polymul([1.0, 2 * zh * wh, wh * wh], [1.0, wb]))),  # heave z / a_z
            ([wt * wt], [1.0, 2 * zt * wt, wt * wt]),                                # tilt LP, x
            ([wt * wt], [1.0, 2 * zt * wt, wt * wt]),                                # tilt LP, y
            ([1.0], [1.0, wo]),                                                      # roll onset / rate
            ([1.0], [1.0, wo]),                                                      # pitch onset / rate
        ], self.period)
        self._spikes = SpikeFilter(p.spike_accel_mps2, p.spike_jerk_mps3, math.radians(p.spike_rate_dps),
                                   self.period)
        self._guard = FalseCueGuard(p.false_cue_threshold_mps2, p.false_cue_heave_m, _GUARD_RELEASE_S, self.period)
        self._max_tilt_step = math.radians(p.tilt_rate_limit_dps) * self.period
        self._sign = np.array([-1.0 if inv else 1.0 for inv in (p.heave_invert, p.roll_invert, p.pitch_invert)])
        self._gain = np.array([p.heave_gain, p.roll_gain, p.pitch_gain])
        self._values = np.zeros(len(CHANNELS))
        self.limits = workspace_limits(robot, profile, neutral)
        self.reset()

    def reset(self, neutral_pose: npt.ArrayLike | None = None) -> None:
        """Back to rest (filters, tilt, guard, spike filter); a new ``neutral_pose`` recomputes the limits."""
        if neutral_pose is not None:
            n = _neutral(self.robot, neutral_pose)
            if not np.array_equal(n, self.limits.neutral):
                self.limits = workspace_limits(self.robot, self.profile, n)
        self._bank.reset()
        self._spikes.reset()
        self._guard.reset()
        self._tilt = [0.0, 0.0]  # pitch, roll [rad]
        self._values[:] = 0.0
        lim = self.limits
        # each axis's limits before its inversion (the output is sign·y, y in (lo, hi))
        self._pre = [(lo, hi) if s > 0 else (-hi, -lo) for lo, hi, s in zip(lim.lower, lim.upper, self._sign,
                                                                               strict=True)]
        self._active = lim.active

    @property
    def neutral(self) -> Array:
        """The pose the cue is about."""
        return self.limits.neutral

    @property
    def spikes(self) -> int:
        """Samples rejected as spikes since the reset."""
        return self._spikes.rejected

    @property
    def channels(self) -> dict[str, float]:
        """The last step's :data:`CHANNELS`."""
        return dict(zip(CHANNELS, self._values.tolist(), strict=True))

    def step(self, sample: TelemetrySample) -> Array:
        """The pose (heave [m], roll [rad], pitch [rad]) for this period's telemetry ``sample``."""
        p, v, knee = self.profile, self._values, self.profile.saturation_knee
        accel, rate, spike = self._spikes.step(np.asarray(sample.accel, dtype=np.float64),
                                               np.asarray(sample.rate, dtype=np.float64))
        gh, gr, gp = self._gain
        u = np.array([gh * accel[2], gp * accel[0], gr * accel[1], p.onset_gain * gr * rate[0],
                      p.onset_gain * gp * rate[1]])
        z, fx, fy, onset_roll, onset_pitch = self._bank.step(u)
        zg = self._guard.step(u[0], z) if p.false_cue_guard else z
        (h_lo, h_hi), (r_lo, r_hi), (p_lo, p_hi) = self._pre
        heave = soft_saturate(zg, h_lo, h_hi, knee) if self._active[0] else 0.0
        g = self.g
        # tilt demand: saturate the specific force the tilt must reproduce, then invert g·sin
        pitch_demand = -math.asin(soft_saturate(fx / g, -math.sin(p_hi), -math.sin(p_lo), knee)) \
            if self._active[2] else 0.0
        roll_demand = math.asin(soft_saturate(fy / g, math.sin(r_lo), math.sin(r_hi), knee)) \
            if self._active[1] else 0.0
        step_max = self._max_tilt_step
        tilt = self._tilt
        tilt[0] += min(step_max, max(-step_max, pitch_demand - tilt[0]))
        tilt[1] += min(step_max, max(-step_max, roll_demand - tilt[1]))
        # the onset cue shares the room the tilt leaves (the tilt is already inside its limits)
        roll = tilt[1] + soft_saturate(onset_roll, r_lo - tilt[1], r_hi - tilt[1], knee) if self._active[1] else 0.0
        pitch = tilt[0] + soft_saturate(onset_pitch, p_lo - tilt[0], p_hi - tilt[0], knee) if self._active[2] else 0.0
        s = self._sign
        v[:] = (s[0] * heave, s[1] * roll, s[2] * pitch, z, zg, fx, fy, pitch_demand, roll_demand, tilt[0], tilt[1],
                onset_pitch, onset_roll, 1.0 if spike else 0.0)
        return np.asarray(self.limits.neutral + v[:3], dtype=np.float64)

    def cue(self, telemetry: Telemetry, *, settle_s: float = 0.0) -> CueResult:
        """The cue of a whole log (reset first), on the grid k·period from its first sample.

        The log is interpolated linearly onto the grid. ``settle_s`` > 0 appends up to that
        long of a vehicle at rest (the last sample faded to zero over 1 s, then zeros) until
        the platform is back at neutral (within 1e-4 m and 1e-4 rad) and still (below 1e-4 m/s
        and rad/s).
        """
        self.reset()
        grid = telemetry.resample(self.period)
        n_log = len(grid)
        n_tail = math.ceil(settle_s / self.period) if settle_s > 0 else 0
        poses = np.empty((n_log + n_tail, 3))
        values = np.empty((n_log + n_tail, len(CHANNELS)))
        for i in range(n_log):
            poses[i] = self.step(TelemetrySample(0.0, grid.accel[i], grid.rate[i]))
            values[i] = self._values
        n = n_log
        if n_tail:
            last_a, last_r = grid.accel[-1], grid.rate[-1]
            fade = max(1, round(1.0 / self.period))
            for j in range(n_tail):
                w = 0.5 + 0.5 * math.cos(math.pi * min(1.0, (j + 1) / fade))
                poses[n] = self.step(TelemetrySample(0.0, w * last_a, w * last_r))
                values[n] = self._values
                n += 1
                if j >= fade and float(np.max(np.abs(values[n - 1, :3]))) < _SETTLED \
                        and float(np.max(np.abs(poses[n - 1] - poses[n - 2]))) < _SETTLED * self.period:
                    break
        t = np.arange(n, dtype=np.float64) * self.period
        chans = {name: values[:n, k].copy() for k, name in enumerate(CHANNELS)}
        for a in (t, *chans.values()):
            a.setflags(write=False)
        pose = poses[:n].copy()
        pose.setflags(write=False)
        return CueResult(t, pose, chans, self.limits, self.profile, self._spikes.rejected,
                         float(grid.t[-1] - grid.t[0]), self.period)


def cue(telemetry: Telemetry, profile: DrivingProfile, robot: Robot, period: float, *,
        neutral: npt.ArrayLike | None = None, settle_s: float = 0.0) -> CueResult:
    """The offline cue of ``telemetry`` (:meth:`ClassicalWashout.cue`)."""
    return ClassicalWashout(profile, robot, period, neutral=neutral).cue(telemetry, settle_s=settle_s)


def cue_trajectory(telemetry: Telemetry, profile: DrivingProfile, robot: Robot, period: float, *,
                   neutral: npt.ArrayLike | None = None, settle_s: float = 10.0, max_sample_period: float = 0.01,
                   label: str = "driving cue") -> SampledTrajectory:
    """The cue as a task trajectory: filters at ``period``, then a quintic spline through samples ≤ 0.01 s apart.

    It starts at the neutral pose at rest and, after the log, lets the platform settle back
    to neutral (at most ``settle_s`` [s]) so that it also ends at rest.
    """
    result = cue(telemetry, profile, robot, period, neutral=neutral, settle_s=settle_s)
    return result.trajectory(max_sample_period=max_sample_period, label=label)
