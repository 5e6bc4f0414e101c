"""Joint-space references from task trajectories, through the exact kinematics.

:func:`plan` samples a task trajectory on the control period's grid, checks every sample
against the workspace (:func:`server.model.workspace.reach_codes`; the first unreachable
sample is reported with its time, pose and limit) and the motors' speed, and converts it to
slider positions, rates and accelerations with the exact IK and velocity/acceleration
problems (:func:`server.model.kinematics.joint_samples`, the batched
``motion_from_task``). The result, :class:`JointTrajectory`, is what the loop plays back
(``at(k)`` per tick, or ``sample(t)`` between grid points). :class:`TrajectorySampler`
computes the same reference exactly at any time, one tick at a time, without a plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from server.control.controller import JointReference
from server.control.trajectories.task import Array, TaskSamples, TaskTrajectory
from server.errors import KinematicsError, TrajectoryError
from server.model import kinematics as kin
from server.model.robot import Robot
from server.model.workspace import REASONS, check_pose, reach_codes

__all__ = ["JointTrajectory", "TrajectorySampler", "check_workspace", "plan"]


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def check_workspace(robot: Robot, samples: TaskSamples) -> None:
    """Raise :class:`TrajectoryError` at the first sample outside the workspace.

    The message gives the time [s], the pose (heave [m], roll and pitch [deg]) and the limit
    that stops it (heave/roll/pitch range, assembly, stroke, rod angle, joint cone,
    singularity); the error carries ``time``, ``pose`` and ``reason``.
    """
    codes = reach_codes(robot.params, samples.pose)
    bad = np.flatnonzero(codes != 0)
    if bad.size == 0:
        return
    k = int(bad[0])
    pose = tuple(float(v) for v in samples.pose[k])
    r = check_pose(robot.params, *pose)
    raise TrajectoryError(f"trajectory leaves the workspace at t = {samples.t[k]:.6g} s "
                          f"(sample {k + 1} of {len(samples)}, {bad.size} unreachable): {r.message}",
                          time=float(samples.t[k]), pose=pose, reason=REASONS[int(codes[k])])  # type: ignore[arg-type]


def _slider_speed_limit(robot: Robot) -> float:
    d = robot.params.drive
    return d.max_speed * d.screw_lead / (2.0 * math.pi)


@dataclass(frozen=True)
class JointTrajectory:
    """A planned reference on a uniform time grid (read-only arrays).

    Attributes:
        period: grid step [s].
        t: sample times k·period (N,) [s].
        position, velocity, acceleration: q_d [m], q̇_d [m/s], q̈_d [m/s²], (N, 3).
        task: the task-space samples they come from.
    """

    period: float
    t: Array
    position: Array
    velocity: Array
    acceleration: Array
    task: TaskSamples

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Time of the last sample [s]."""
        return float(self.t[-1])

    def at(self, k: int) -> JointReference:
        """Sample ``k`` (clamped to the grid; past the end the last position, at rest)."""
        n = self.t.shape[0]
        if k >= n:
            return JointReference.hold(self.position[n - 1])
        k = max(k, 0)
        return JointReference(self.position[k], self.velocity[k], self.acceleration[k])

    def sample(self, t: float) -> JointReference:
        """Reference at time ``t`` [s]: the grid sample if ``t`` is on the grid, else a cubic
        Hermite interpolation of q_d, q̇_d (and linear in q̈_d) between the two neighbours."""
        x = t / self.period
        k = math.floor(x + 1e-9)
        frac = x - k
        if frac <= 1e-9 or k < 0 or k >= self.t.shape[0] - 1:
            return self.at(k if k < self.t.shape[0] - 1 or frac <= 1e-9 else k + 1)
        h = self.period
        p0, p1 = self.position[k], self.position[k + 1]
        v0, v1 = self.velocity[k], self.velocity[k + 1]
        a0, a1 = self.acceleration[k], self.acceleration[k + 1]
        u = frac
        h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
        d00, d10, d01, d11 = 6 * u**2 - 6 * u, 3 * u**2 - 4 * u + 1, -6 * u**2 + 6 * u, 3 * u**2 - 2 * u
        position = h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1
        velocity = (d00 * p0 + d01 * p1) / h + d10 * v0 + d11 * v1
        return JointReference(_ro(position), _ro(velocity), _ro(a0 + u * (a1 - a0)))


def plan(robot: Robot, trajectory: TaskTrajectory, *, period: float | None = None,
         check_speed: bool = True) -> JointTrajectory:
    """Sample, check and convert a task trajectory to joint references.

    Args:
        robot: the robot (geometry, workspace limits, drive).
        trajectory: what to follow.
        period: grid step [s]; default the robot's control period.
        check_speed: also refuse slider speeds above the motor's ``max_speed`` (through the
            screw lead).

    Raises:
        TrajectoryError: a sample outside the workspace, or too fast for the motors (the
            message names the first such time and pose and the limit).
    """
    step = robot.params.control.period if period is None else period
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0.0):
        raise TrajectoryError(f"period must be a finite number > 0 [s], got {period!r}")
    n = math.ceil(trajectory.duration / step - 1e-9) + 1
    samples = trajectory.evaluate(np.arange(n) * step)
    check_workspace(robot, samples)
    try:
        joints = kin.joint_samples(robot.geometry, samples.pose, samples.rate, samples.accel)
    except KinematicsError as exc:  # pragma: no cover - the workspace check catches these first
        raise TrajectoryError(f"joint conversion failed: {exc}") from exc
    if check_speed:
        _check_speed(robot, samples, joints.velocity)
    return JointTrajectory(float(step), samples.t, joints.sliders, joints.velocity,
                           joints.acceleration, samples)


def _check_speed(robot: Robot, samples: TaskSamples, velocity: Array) -> None:
    limit = _slider_speed_limit(robot)
    over = np.abs(velocity) > limit
    if over.any():
        k, j = np.argwhere(over)[0]
        p = samples.pose[k]
        raise TrajectoryError(
            f"trajectory too fast at t = {samples.t[k]:.6g} s (pose heave={p[0]:.6g} m, "
            f"roll={math.degrees(p[1]):.4g} deg, pitch={math.degrees(p[2]):.4g} deg): slider {j + 1} "
            f"speed {abs(velocity[k, j]):.4g} m/s exceeds {limit:.4g} m/s (drive.max_speed through the screw lead)",
            time=float(samples.t[k]), pose=(float(p[0]), float(p[1]), float(p[2])), reason="max_speed")


class TrajectorySampler:
    """Exact joint reference of a task trajectory at any time, one tick at a time.

    Args:
        robot: the robot.
        trajectory: what to follow.
        check_period: grid step of the workspace check done once here [s] (``None``: no
            check; the caller then owns reachability).
    """

    def __init__(self, robot: Robot, trajectory: TaskTrajectory, *, check_period: float | None = 0.001) -> None:
        self.robot = robot
        self.trajectory = trajectory
        if check_period is not None:
            plan(robot, trajectory, period=check_period)

    def sample(self, t: float) -> JointReference:
        """q_d, q̇_d, q̈_d at ``t`` [s] from IK and ``motion_from_task``."""
        ref = self.trajectory.sample(t)
        out = kin.joint_samples(self.robot.geometry, ref.pose[None, :], ref.rate[None, :], ref.accel[None, :])
        if not out.valid[0]:
            raise TrajectoryError(f"pose {ref.pose.tolist()} at t = {t:.6g} s cannot be assembled",
                                  time=float(t), pose=tuple(ref.pose.tolist()), reason="assembly")
        return JointReference(out.sliders[0], out.velocity[0], out.acceleration[0])
