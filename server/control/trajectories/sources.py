"""The loop's active reference source: hold, jog, planned trajectory, slider move (park).

Exactly one source feeds the controller at a time; the loop switches sources between
cycles. Each one answers ``step(t, dt) -> JointReference`` in real time (no planning, no
allocation beyond a few 3-vectors) and says when it is ``done``; ``pose`` is the task-space
reference (heave [m], roll [rad], pitch [rad]) for the record, NaN where there is none.

:class:`PlannedTrajectory` carries a trajectory that was already sampled and checked by
:func:`~server.control.trajectories.plan` — on the front end, because planning a long
trajectory takes far longer than one control period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from server.control.controller import JointReference
from server.control.trajectories import JointTrajectory
from server.control.trajectories.jog import JogLimiter
from server.control.trajectories.profiles import PEAK_ACCELERATION, PEAK_VELOCITY
from server.errors import TrajectoryError
from server.model.robot import Robot

__all__ = ["HoldSource", "JogSource", "PlannedTrajectory", "PlaybackSource", "ReferenceSource", "SliderGoal",
           "SliderMove"]

Array = npt.NDArray[np.float64]
_NAN3 = (math.nan, math.nan, math.nan)


def _ro(a: Array) -> Array:
    a.setflags(write=False)
    return a


class ReferenceSource(Protocol):
    """What the loop asks of a reference source each cycle."""

    name: str

    def step(self, t: float, dt: float) -> JointReference: ...

    @property
    def done(self) -> bool: ...

    @property
    def pose(self) -> tuple[float, float, float]: ...


class HoldSource:
    """Hold fixed slider heights [m] (q̇_d = q̈_d = 0)."""

    name = "hold"

    def __init__(self, sliders: npt.ArrayLike, pose: tuple[float, float, float] = _NAN3) -> None:
        self.reference = JointReference.hold(sliders)
        self._pose = pose

    def step(self, t: float, dt: float) -> JointReference:
        return self.reference

    @property
    def done(self) -> bool:
        return False

    @property
    def pose(self) -> tuple[float, float, float]:
        return self._pose


@dataclass(frozen=True)
class PlannedTrajectory:
    """A trajectory sampled and checked on the control grid (picklable, for RunTrajectory).

    Attributes:
        joint: the planned joint references (:func:`server.control.trajectories.plan`).
        description: short text for the console.
    """

    joint: JointTrajectory
    description: str = ""

    @property
    def duration(self) -> float:
        """[s]"""
        return self.joint.duration

    def evaluate(self, times: Any) -> Any:
        """Task samples on the grid (the planned ones; ``times`` is ignored)."""
        return self.joint.task


@dataclass(frozen=True)
class SliderGoal:
    """Move every slider to ``goal`` [m] in slider space from wherever the reference is (for
    RunTrajectory): how the platform leaves the parked pose, which lies below the task
    workspace, for a pose inside it. The loop resolves the start and plays a :class:`SliderMove`.

    Attributes:
        goal: slider heights [m] (inside the soft stroke).
        duration: at least this long [s] (longer if the speed limits need it).
        max_speed: [m/s]. max_accel: [m/s²].
    """

    goal: tuple[float, float, float]
    duration: float = 1.0
    max_speed: float = 0.05
    max_accel: float = 0.2

    def evaluate(self, times: Any) -> Any:
        raise TrajectoryError("a SliderGoal is resolved by the loop from the current reference")


class PlaybackSource:
    """Play a :class:`JointTrajectory` back from loop time ``t0`` [s], by elapsed time.

    The sample is chosen by elapsed time, not by cycle count, so a late cycle skips ahead
    instead of stretching the motion; past the end the last position is held at rest.
    """

    name = "trajectory"

    def __init__(self, trajectory: JointTrajectory, t0: float) -> None:
        self.trajectory = trajectory
        self.t0 = float(t0)
        self._inv = 1.0 / trajectory.period
        self._n = len(trajectory)
        self._k = 0

    def step(self, t: float, dt: float) -> JointReference:
        k = int((t - self.t0) * self._inv + 0.5)
        self._k = k
        return self.trajectory.at(k)

    @property
    def done(self) -> bool:
        return self._k >= self._n - 1

    @property
    def pose(self) -> tuple[float, float, float]:
        p = self.trajectory.task.pose[min(max(self._k, 0), self._n - 1)]
        return float(p[0]), float(p[1]), float(p[2])


class SliderMove:
    """Rest-to-rest quintic move in slider space from ``start`` to ``goal`` [m].

    s(t) = s0 + (s1 − s0)·p(t/T) with the minimum-jerk profile p; T is the shortest duration
    that keeps every slider within ``max_speed`` [m/s] and ``max_accel`` [m/s²]
    (T = max(c_v·Δ/v, √(c_a·Δ/a)), c_v = 15/8, c_a = 10/√3), at least ``min_duration`` [s].
    Used for parking, whose goal (sliders on their lower stops) lies outside the task workspace.
    """

    name = "slider-move"

    def __init__(self, start: npt.ArrayLike, goal: npt.ArrayLike, t0: float, *, max_speed: float,
                 max_accel: float, min_duration: float = 0.1) -> None:
        if not (max_speed > 0.0 and max_accel > 0.0):
            raise TrajectoryError(f"max_speed [m/s] and max_accel [m/s^2] must be > 0, "
                                  f"got {max_speed!r}, {max_accel!r}")
        self.start = np.array(start, dtype=np.float64).reshape(3)
        self.goal = np.array(goal, dtype=np.float64).reshape(3)
        self.t0 = float(t0)
        travel = float(np.max(np.abs(self.goal - self.start)))
        self.duration = max(min_duration, PEAK_VELOCITY["quintic"] * travel / max_speed,
                            math.sqrt(PEAK_ACCELERATION["quintic"] * travel / max_accel))
        self._delta = self.goal - self.start
        self._elapsed = 0.0
        self._end = JointReference.hold(self.goal)

    def step(self, t: float, dt: float) -> JointReference:
        T = self.duration
        e = t - self.t0
        self._elapsed = e
        if e >= T:
            return self._end
        u = max(e, 0.0) / T
        p = u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
        dp = 30.0 * u * u * (1.0 - u) ** 2 / T
        ddp = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T)
        d = self._delta
        return JointReference(_ro(self.start + d * p), _ro(d * dp), _ro(d * ddp))

    @property
    def done(self) -> bool:
        return self._elapsed >= self.duration

    @property
    def pose(self) -> tuple[float, float, float]:
        return _NAN3


class JogSource:
    """Rate-limited jog (:class:`JogLimiter`) converted to slider references by exact IK.

    ``done`` once the jog has come to rest after its requests stopped (dead-man timeout).
    """

    name = "jog"

    def __init__(self, robot: Robot, limiter: JogLimiter, pose: npt.ArrayLike) -> None:
        self.robot = robot
        self.limiter = limiter
        limiter.start(pose)
        self._last_request = -math.inf
        self._t = -math.inf

    def request(self, rates: npt.ArrayLike, t: float) -> None:
        """Jog at ``rates`` (heave [m/s], roll, pitch [rad/s]) from loop time ``t`` [s]."""
        self.limiter.command(rates, t)
        self._last_request = t

    def step(self, t: float, dt: float) -> JointReference:
        self._t = t
        p = self.limiter.step(t, dt)
        r = self.limiter.rate
        h, ro, pi = float(p[0]), float(p[1]), float(p[2])
        ik = self.robot.inverse_kinematics(h, ro, pi)
        motion = self.robot.motion_from_task(h, ro, pi, r)
        return JointReference(_ro(np.array(ik.sliders)), _ro(np.array(motion.velocity)), _ro(np.zeros(3)))

    @property
    def done(self) -> bool:
        r = self.limiter.rate
        at_rest = r[0] == 0.0 and r[1] == 0.0 and r[2] == 0.0
        return at_rest and self._t - self._last_request > self.limiter.timeout

    @property
    def pose(self) -> tuple[float, float, float]:
        p = self.limiter.pose
        return float(p[0]), float(p[1]), float(p[2])
