"""What a motion must stay inside before it runs: the workspace and the sliders' speed and acceleration.

:func:`measure_motion` samples a task trajectory on the control period's grid and returns the
first violation of each kind (:class:`Violation`: time, axis, value, bound, unit) and the peak
slider speed and acceleration; :func:`check_motion` returns the violations only. A script that
has any is refused before motion (:mod:`server.scripts.runner`, the console).

The slider limits (:func:`slider_limits`):

- speed: the motors' ``drive.max_speed`` through the screw lead, v = ω_max·lead/2π [m/s] (the
  bound :func:`server.control.trajectories.plan` checks);
- acceleration: ``safety.braking_deceleration`` [m/s²], the deceleration the supervisor's
  controlled stop uses. A reference that accelerates no harder than that can always be
  braked to rest from any point by the stop the supervisor would command, and the laws track
  it without saturating the drives on this robot.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from server.control.trajectories import TaskTrajectory
from server.errors import TrajectoryError
from server.model import kinematics as kin
from server.model.robot import Robot
from server.model.workspace import REASONS, check_pose, reach_codes

__all__ = ["MotionCheck", "SliderLimits", "Violation", "check_motion", "measure_motion", "slider_limits"]

Array = npt.NDArray[np.float64]

MAX_CHECK_SAMPLES = 2_000_000
"""Most grid samples one check evaluates (33 min at 1 kHz); a longer motion is refused as too long."""


@dataclass(frozen=True)
class SliderLimits:
    """Bounds on every slider's motion: ``speed_mps`` [m/s], ``accel_mps2`` [m/s²]."""

    speed_mps: float
    accel_mps2: float

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def slider_limits(robot: Robot) -> SliderLimits:
    """The robot's slider speed (drive.max_speed·lead/2π) and acceleration (safety.braking_deceleration) bounds."""
    d = robot.params.drive
    return SliderLimits(d.max_speed * d.screw_lead / (2.0 * math.pi), float(robot.params.safety.braking_deceleration))


@dataclass(frozen=True)
class Violation:
    """The first sample of a motion that breaks one limit.

    Attributes:
        t_s: its time from the start of the motion [s].
        axis: what breaks: ``"heave"``, ``"roll"``, ``"pitch"`` (task ranges), ``"slider 2 height"``
            (stroke), ``"slider 2 speed"``, ``"slider 1 acceleration"``, or ``"workspace (<limit>)"``
            for the mechanism's other limits (rod angle, joint cone, singularity, assembly).
        value: the value there, in ``unit`` (NaN where the limit has no single value).
        bound: the bound it passes, in ``unit`` (NaN likewise).
        unit: ``"m"``, ``"deg"``, ``"m/s"``, ``"m/s^2"`` or ``""``.
        message: all of it in words.
    """

    t_s: float
    axis: str
    value: float
    bound: float
    unit: str
    message: str

    def to_dict(self) -> dict[str, object]:
        """JSON-able (NaN as None)."""
        out: dict[str, object] = asdict(self)
        for key in ("value", "bound"):
            v = out[key]
            if isinstance(v, float) and not math.isfinite(v):
                out[key] = None
        return out


@dataclass(frozen=True, eq=False)
class MotionCheck:
    """A motion sampled and checked.

    Attributes:
        t: sample times (N,) [s]. pose: task samples (N, 3) [m, rad, rad].
        violations: the first violation of each kind (workspace, slider speed, slider
            acceleration), in time order.
        peak_speed_mps: max |ṡ| over the reachable samples [m/s].
        peak_accel_mps2: max |s̈| over the reachable samples [m/s²].
        limits: the slider limits checked.
    """

    t: Array
    pose: Array
    violations: list[Violation]
    peak_speed_mps: float
    peak_accel_mps2: float
    limits: SliderLimits

    @property
    def ok(self) -> bool:
        return not self.violations


def _workspace_violation(robot: Robot, t: float, pose: Array, code: int) -> Violation:
    reason = REASONS[int(code)]
    r = check_pose(robot.params, float(pose[0]), float(pose[1]), float(pose[2]))
    where = f"t = {t:.6g} s"
    ws = robot.params.workspace
    for i, (axis, rng) in enumerate((("heave", ws.heave_range), ("roll", ws.roll_range), ("pitch", ws.pitch_range))):
        if reason == f"{axis}_range":
            value = float(pose[i])
            bound = rng[0] if value < rng[0] else rng[1]
            unit, scale = ("m", 1.0) if i == 0 else ("deg", 180.0 / math.pi)
            return Violation(t, axis, value * scale, bound * scale, unit,
                             f"{where}: {axis} {value * scale:.6g} {unit} beyond its bound {bound * scale:.6g} "
                             f"{unit} (workspace.{axis}_range): {r.message}")
    if reason == "stroke":
        s = kin.joint_samples(robot.geometry, pose[None, :], np.zeros((1, 3)), np.zeros((1, 3))).sliders[0]
        lo, hi = robot.params.geometry.stroke
        for j in range(3):
            if np.isfinite(s[j]) and not lo <= s[j] <= hi:
                bound = lo if s[j] < lo else hi
                return Violation(t, f"slider {j + 1} height", float(s[j]), float(bound), "m",
                                 f"{where}: slider {j + 1} height {s[j]:.6g} m beyond its bound {bound:g} m "
                                 f"(geometry.stroke): {r.message}")
    return Violation(t, f"workspace ({reason})", math.nan, math.nan, "", f"{where}: leaves the workspace: {r.message}")


def _first_over(t: Array, values: Array, bound: float, what: str, unit: str) -> Violation | None:
    over = np.abs(values) > bound
    if not over.any():
        return None
    k, j = (int(i) for i in np.argwhere(over)[0])
    v = abs(float(values[k, j]))
    axis = f"slider {j + 1} {what}"
    return Violation(float(t[k]), axis, v, bound, unit,
                     f"t = {t[k]:.6g} s: {axis} {v:.4g} {unit} exceeds its bound {bound:.4g} {unit}")


def measure_motion(robot: Robot, trajectory: TaskTrajectory, period: float) -> MotionCheck:
    """Sample ``trajectory`` every ``period`` [s] (the end included) and check every sample.

    Checks, each reporting its first offending sample: the workspace
    (:func:`server.model.workspace.reach_codes`: task ranges, stroke, rod angles, joint
    cones, singularity), the slider speed and the slider acceleration (:func:`slider_limits`;
    from the exact IK rates of the reachable samples).

    Raises:
        TrajectoryError: a period that is not a finite number > 0 [s], or a motion of more than
            :data:`MAX_CHECK_SAMPLES` samples.
    """
    if isinstance(period, bool) or not isinstance(period, (int, float)) or not (math.isfinite(period) and period > 0):
        raise TrajectoryError(f"period must be a finite number > 0 [s], got {period!r}")
    n = math.ceil(trajectory.duration / period - 1e-9) + 1
    if n > MAX_CHECK_SAMPLES:
        raise TrajectoryError(f"motion of {trajectory.duration:g} s has {n} samples at {period:g} s, more than "
                              f"{MAX_CHECK_SAMPLES}: shorten it or check it at a longer period")
    t = np.minimum(np.arange(n) * period, trajectory.duration)
    samples = trajectory.evaluate(t)
    limits = slider_limits(robot)
    codes = reach_codes(robot.params, samples.pose)
    violations: list[Violation] = []
    bad = np.flatnonzero(codes != 0)
    if bad.size:
        k = int(bad[0])
        violations.append(_workspace_violation(robot, float(t[k]), samples.pose[k], int(codes[k])))
    ok = codes == 0
    peak_v = peak_a = 0.0
    if ok.any():
        joints = kin.joint_samples(robot.geometry, samples.pose[ok], samples.rate[ok], samples.accel[ok])
        valid = joints.valid
        tv = t[ok][valid]
        vel, acc = joints.velocity[valid], joints.acceleration[valid]
        if len(tv):
            peak_v, peak_a = float(np.abs(vel).max()), float(np.abs(acc).max())
        for found in (_first_over(tv, vel, limits.speed_mps, "speed", "m/s"),
                      _first_over(tv, acc, limits.accel_mps2, "acceleration", "m/s^2")):
            if found is not None:
                violations.append(found)
    violations.sort(key=lambda v: v.t_s)
    return MotionCheck(t, np.asarray(samples.pose), violations, peak_v, peak_a, limits)


def check_motion(robot: Robot, trajectory: TaskTrajectory, period: float) -> list[Violation]:
    """The first violation of each kind of ``trajectory`` sampled every ``period`` [s] (empty: it may run).

    See :func:`measure_motion`.
    """
    return measure_motion(robot, trajectory, period).violations
