"""A vestibular model to score driving cues: what the occupant feels in the car and on the platform.

Transfer functions (Telban, R. J. & Cardullo, F. M. (2005), *Motion cueing algorithm
development: human-centered linear and nonlinear approaches*, NASA CR-2005-213747, ch. 2;
the otolith form is Young & Meiry's (1968), the canal's the torsion-pendulum model with
adaptation):

- semicircular canals, perceived angular rate per angular rate::

      ω̂/ω = τ_L τ_a s² / ((τ_a s + 1)(τ_L s + 1)(τ_s s + 1)),  τ_L = 5.73 s, τ_s = 0.005 s, τ_a = 80 s

- otoliths, perceived specific force per specific force::

      f̂/f = K (τ_a s + 1) / ((τ_L s + 1)(τ_s s + 1)),  K = 0.4, τ_a = 10 s, τ_L = 5 s, τ_s = 0.016 s

(the values are fields of :class:`VestibularModel`, :data:`TELBAN_CARDULLO` the defaults).

The vehicle's stimulus is its specific force (a_x, a_y, a_z + g) (the car body's small tilt
is neglected) and its roll and pitch rates. The platform's, for an occupant at the platform
origin facing +x (README, Conventions; the parasitic x, y and yaw of the 3-PRS neglected):
f = R(φ, θ)ᵀ·(0, 0, z̈ + g) = (z̈ + g)·(−sin θ, sin φ cos θ, cos φ cos θ) and ω = (φ̇, θ̇ cos φ).
:func:`score` compares the two perceptions channel by channel (rms error) and reports the
motion space the cue used; :func:`compare_profiles` ranks profiles on one log.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import signal
from scipy.interpolate import CubicSpline

from server.errors import ConfigError
from server.model.robot import Robot
from server.scripts._filters import foh
from server.scripts.telemetry import Telemetry

__all__ = ["CueScore", "Perception", "SCORE_CHANNELS", "SCORE_SCALES", "TELBAN_CARDULLO", "VestibularModel",
           "compare_profiles", "perceived", "perception_pair", "score"]

Array = npt.NDArray[np.float64]

SCORE_CHANNELS: tuple[str, ...] = ("specific_force_x", "specific_force_y", "specific_force_z", "roll_rate",
                                   "pitch_rate")
"""Channels of a score: perceived specific force [m/s²] along x, y, z; perceived roll and pitch rate [rad/s]."""
SCORE_SCALES: dict[str, float] = {"specific_force_x": 0.17, "specific_force_y": 0.17, "specific_force_z": 0.28,
                                  "roll_rate": math.radians(3.0), "pitch_rate": math.radians(3.0)}
"""Scale of each channel's error in :attr:`CueScore.total` [m/s², rad/s]: of the order of the
perception thresholds (specific force ~0.17 m/s² horizontal, ~0.28 m/s² vertical; rotation
3°/s, the tilt-rate limit's threshold)."""


@dataclass(frozen=True)
class VestibularModel:
    """Time constants [s] and gain of the canal and otolith models (module docstring)."""

    canal_long_s: float = 5.73
    canal_short_s: float = 0.005
    canal_adaptation_s: float = 80.0
    otolith_gain: float = 0.4
    otolith_lead_s: float = 10.0
    otolith_long_s: float = 5.0
    otolith_short_s: float = 0.016

    def canal(self) -> tuple[list[float], list[float]]:
        """(numerator, denominator) of ω̂/ω, highest power first."""
        tl, ts, ta = self.canal_long_s, self.canal_short_s, self.canal_adaptation_s
        den = np.polymul(np.polymul([ta, 1.0], [tl, 1.0]), [ts, 1.0])
        return [tl * ta, 0.0, 0.0], [float(x) for x in den]

    def otolith(self) -> tuple[list[float], list[float]]:
        """(numerator, denominator) of f̂/f."""
        k, ta, tl, ts = self.otolith_gain, self.otolith_lead_s, self.otolith_long_s, self.otolith_short_s
        return [k * ta, k], [float(x) for x in np.polymul([tl, 1.0], [ts, 1.0])]


TELBAN_CARDULLO = VestibularModel()
"""The published parameters (module docstring)."""


@dataclass(frozen=True)
class Perception:
    """Perceived motion at times ``t`` (N,): ``specific_force`` (N, 3) [m/s²], ``angular_rate`` (N, 2) [rad/s]."""

    t: Array
    specific_force: Array
    angular_rate: Array


def _filter(tf: tuple[list[float], list[float]], u: Array, dt: float) -> Array:
    """Exact response to ``u`` linear between samples, starting at steady state for u[0]."""
    phi, bd, c, dd, _ = foh(tf[0], tf[1], dt)
    b, a = signal.ss2tf(phi, bd, c, dd)
    b = np.atleast_1d(np.squeeze(b))
    zi = signal.lfilter_zi(b, a) * u[0]
    return np.asarray(signal.lfilter(b, a, u, zi=zi)[0], dtype=np.float64)


def perceived(t: npt.ArrayLike, specific_force: npt.ArrayLike, angular_rate: npt.ArrayLike,
              model: VestibularModel = TELBAN_CARDULLO) -> Perception:
    """The perception of a stimulus on a uniform grid ``t`` (N,) [s]: specific force (N, 3) [m/s²], rate (N, 2) [rad/s].

    The models start at steady state for the first sample (the stimulus held before t[0]).
    """
    times = np.asarray(t, dtype=np.float64)
    f = np.asarray(specific_force, dtype=np.float64)
    w = np.asarray(angular_rate, dtype=np.float64)
    n = times.shape[0]
    if n < 2 or f.shape != (n, 3) or w.shape != (n, 2):
        raise ConfigError(f"perceived: t (N >= 2,), specific_force (N, 3) and angular_rate (N, 2), got {times.shape}, "
                          f"{f.shape}, {w.shape}")
    dt = float(times[1] - times[0])
    if not (dt > 0 and np.allclose(np.diff(times), dt, rtol=1e-6, atol=1e-12)):
        raise ConfigError("perceived: t must be a uniform grid [s]")
    oto, scc = model.otolith(), model.canal()
    fp = np.column_stack([_filter(oto, f[:, j], dt) for j in range(3)])
    wp = np.column_stack([_filter(scc, w[:, j], dt) for j in range(2)])
    return Perception(times, fp, wp)


@dataclass(frozen=True)
class CueScore:
    """How well a cue reproduces the vehicle's perceived motion.

    ``rms_error``: per :data:`SCORE_CHANNELS`, rms of perceived(platform) − perceived(vehicle)
    [m/s², rad/s]; ``total``: the mean of those errors divided by :data:`SCORE_SCALES` (lower is
    better); ``motion_space``: per axis (heave, roll, pitch), the largest excursion from neutral
    divided by the workspace reach on that side; ``motion_space_used``: the largest of those.
    """

    name: str
    rms_error: dict[str, float]
    total: float
    motion_space: dict[str, float]
    motion_space_used: float
    duration_s: float

    def to_dict(self) -> dict[str, Any]:
        """JSON form (rates in deg/s: ``roll_rate_dps``, ``pitch_rate_dps``)."""
        err = {(f"{k}_mps2" if k.startswith("specific") else f"{k}_dps"):
               (v if k.startswith("specific") else math.degrees(v)) for k, v in self.rms_error.items()}
        return {"name": self.name, "rms_error": err, "total": self.total, "motion_space": dict(self.motion_space),
                "motion_space_used": self.motion_space_used, "duration_s": self.duration_s}


def _vehicle_stimulus(telemetry: Telemetry, grid: Array, g: float) -> tuple[Array, Array]:
    rel = telemetry.t - telemetry.t[0]
    a = np.column_stack([np.interp(grid, rel, telemetry.accel[:, j]) for j in range(3)])
    w = np.column_stack([np.interp(grid, rel, telemetry.rate[:, j]) for j in range(2)])
    a[:, 2] += g
    return a, w


def _platform_stimulus(t: Array, pose: Array, grid: Array, g: float) -> tuple[Array, Array]:
    spline = CubicSpline(t, pose, axis=0)
    x, v, acc = spline(grid), spline(grid, 1), spline(grid, 2)
    roll, pitch = x[:, 1], x[:, 2]
    lift = acc[:, 0] + g
    f = np.column_stack([-np.sin(pitch) * lift, np.sin(roll) * np.cos(pitch) * lift,
                         np.cos(roll) * np.cos(pitch) * lift])
    w = np.column_stack([v[:, 1], v[:, 2] * np.cos(roll)])
    return f, w


def perception_pair(telemetry: Telemetry, platform_t: npt.ArrayLike, platform_pose: npt.ArrayLike, *,
                    robot: Robot, period: float = 0.01,
                    model: VestibularModel = TELBAN_CARDULLO) -> tuple[Perception, Perception]:
    """(vehicle, platform) perceptions on the grid :func:`score` uses (for plots).

    Same stimuli, grid and models as :func:`score`: ``period`` [s] over the shorter of the log
    and the platform motion (times [s] from the log's start, poses (N, 3)).
    """
    t = np.asarray(platform_t, dtype=np.float64)
    pose = np.asarray(platform_pose, dtype=np.float64)
    if t.ndim != 1 or pose.shape != (t.shape[0], 3) or t.shape[0] < 4:
        raise ConfigError(f"perception_pair: platform_t (N >= 4,) and platform_pose (N, 3), got {t.shape} and "
                          f"{pose.shape}")
    g = float(robot.params.gravity)
    span = min(float(t[-1] - t[0]), telemetry.duration)
    grid = np.arange(math.floor(span / period) + 1, dtype=np.float64) * period
    fv, wv = _vehicle_stimulus(telemetry, grid, g)
    fp, wp = _platform_stimulus(t - t[0], pose, grid, g)
    return perceived(grid, fv, wv, model), perceived(grid, fp, wp, model)


def score(telemetry: Telemetry, platform_t: npt.ArrayLike, platform_pose: npt.ArrayLike, *, robot: Robot,
          neutral: npt.ArrayLike | None = None, name: str = "", period: float = 0.01,
          model: VestibularModel = TELBAN_CARDULLO) -> CueScore:
    """Score a platform motion (times [s] from the log's start, poses (N, 3)) against the vehicle's telemetry.

    Both stimuli are sampled on one grid of ``period`` [s] over the shorter of the two, the
    platform's through a cubic spline of its poses (its z̈ and angular rates from the spline).
    The motion space is measured against the workspace reach about ``neutral`` (default:
    home heave, level; :func:`server.scripts.washout.workspace_limits`).
    """
    from server.scripts.washout import workspace_limits

    t = np.asarray(platform_t, dtype=np.float64)
    pose = np.asarray(platform_pose, dtype=np.float64)
    if t.ndim != 1 or pose.shape != (t.shape[0], 3) or t.shape[0] < 4:
        raise ConfigError(f"score: platform_t (N >= 4,) and platform_pose (N, 3), got {t.shape} and {pose.shape}")
    g = float(robot.params.gravity)
    span = min(float(t[-1] - t[0]), telemetry.duration)
    grid = np.arange(math.floor(span / period) + 1, dtype=np.float64) * period
    fv, wv = _vehicle_stimulus(telemetry, grid, g)
    fp, wp = _platform_stimulus(t - t[0], pose, grid, g)
    pv, pp = perceived(grid, fv, wv, model), perceived(grid, fp, wp, model)
    err = np.column_stack([pp.specific_force - pv.specific_force, pp.angular_rate - pv.angular_rate])
    rms = {k: float(np.sqrt(np.mean(err[:, j] ** 2))) for j, k in enumerate(SCORE_CHANNELS)}
    total = float(np.mean([rms[k] / SCORE_SCALES[k] for k in SCORE_CHANNELS]))
    limits = workspace_limits(robot, neutral=neutral)
    off = pose - limits.neutral
    space = {}
    for i, axis in enumerate(("heave", "roll", "pitch")):
        up = float(np.max(off[:, i])) / limits.reach_upper[i] if limits.reach_upper[i] > 0 else 0.0
        down = float(np.min(off[:, i])) / limits.reach_lower[i] if limits.reach_lower[i] < 0 else 0.0
        space[axis] = max(up, down, 0.0)
    return CueScore(name, rms, total, space, max(space.values()), float(grid[-1]))


def compare_profiles(telemetry: Telemetry, profiles: Mapping[str, Any], robot: Robot, period: float, *,
                     neutral: npt.ArrayLike | None = None, score_period: float = 0.01,
                     model: VestibularModel = TELBAN_CARDULLO) -> list[CueScore]:
    """Cue ``telemetry`` through each named :class:`~server.scripts.washout.DrivingProfile`; scores, best first.

    Ranked by :attr:`CueScore.total`, then by the motion space used (less is better).
    """
    from server.scripts.washout import cue

    if not profiles:
        raise ConfigError("compare_profiles needs at least one profile")
    scores = []
    for name, profile in profiles.items():
        result = cue(telemetry, profile, robot, period, neutral=neutral)
        scores.append(score(telemetry, result.t, result.pose, robot=robot, neutral=result.limits.neutral, name=name,
                            period=score_period, model=model))
    return sorted(scores, key=lambda s: (s.total, s.motion_space_used))
