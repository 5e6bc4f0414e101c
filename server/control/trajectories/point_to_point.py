"""Rest-to-rest moves in task space along a straight line in (heave, roll, pitch).

x(t) = x0 + (x1 − x0)·p(t/T), with p a blend profile (quintic = minimum jerk, or septic).
The duration T is given, or chosen as the shortest one that keeps every axis within its
speed and acceleration limits: with Δ the axis travel, |ẋ| peaks at c_v·Δ/T and |ẍ| at
c_a·Δ/T² (c_v = 15/8, c_a = 10/√3 for the quintic), so T = max(c_v·Δ/v_max, √(c_a·Δ/a_max)).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from server.control.trajectories.profiles import PEAK_ACCELERATION, PEAK_VELOCITY, Profile, blend, profile_name
from server.control.trajectories.task import Array, TaskTrajectory, as_pose, positive_duration
from server.errors import TrajectoryError

__all__ = ["PointToPoint", "minimum_duration"]

_LIMIT_UNITS = {"max_speed": "m/s, rad/s, rad/s", "max_accel": "m/s^2, rad/s^2, rad/s^2"}


def _limits(value: npt.ArrayLike | None, name: str) -> Array | None:
    if value is None:
        return None
    arr = np.array(value, dtype=np.float64).reshape(-1)
    if arr.size == 1:
        arr = np.full(3, arr[0])
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise TrajectoryError(f"{name} [{_LIMIT_UNITS[name]}] must be a number or 3 numbers > 0 "
                              f"(heave, roll, pitch), got {np.ravel(arr).tolist()}")
    return arr


def minimum_duration(travel: npt.ArrayLike, *, max_speed: npt.ArrayLike | None = None,
                     max_accel: npt.ArrayLike | None = None, profile: Profile = "quintic") -> float:
    """Shortest duration [s] of a move of ``travel`` per axis within the limits."""
    name = profile_name(profile)
    delta = np.abs(np.asarray(travel, dtype=np.float64))
    v, a = _limits(max_speed, "max_speed"), _limits(max_accel, "max_accel")
    if v is None and a is None:
        raise TrajectoryError("give a duration [s] or max_speed / max_accel to choose one")
    need = 0.0
    if v is not None:
        need = max(need, float(np.max(PEAK_VELOCITY[name] * delta / v)))
    if a is not None:
        need = max(need, float(np.max(np.sqrt(PEAK_ACCELERATION[name] * delta / a))))
    return need


class PointToPoint(TaskTrajectory):
    """Straight rest-to-rest move from ``start`` to ``goal``.

    Args:
        start, goal: poses (heave [m], roll [rad], pitch [rad]).
        duration: move time [s]; ``None`` chooses the shortest within the limits.
        max_speed: per-axis speed limit [m/s, rad/s, rad/s] (scalar: the same for all).
        max_accel: per-axis acceleration limit [m/s², rad/s², rad/s²].
        profile: ``"quintic"`` (= ``"minimum-jerk"``) or ``"septic"``.

    Raises:
        TrajectoryError: no duration and no limits, a given duration too short for the
            limits, or a zero move without a duration.
    """

    def __init__(self, start: npt.ArrayLike, goal: npt.ArrayLike, duration: float | None = None, *,
                 max_speed: npt.ArrayLike | None = None, max_accel: npt.ArrayLike | None = None,
                 profile: Profile = "quintic") -> None:
        try:
            self.profile = profile_name(profile)
        except ValueError as exc:
            raise TrajectoryError(str(exc)) from None
        self.start_pose = as_pose(start, "start pose")
        self.goal = as_pose(goal, "goal pose")
        travel = self.goal - self.start_pose
        limited = max_speed is not None or max_accel is not None
        need = minimum_duration(travel, max_speed=max_speed, max_accel=max_accel,
                                profile=self.profile) if limited else 0.0
        if duration is None:
            if not limited:
                raise TrajectoryError("give a duration [s] or max_speed / max_accel to choose one")
            if need == 0.0:
                raise TrajectoryError("start and goal poses are the same: give a duration (or use Hold)")
            duration = need
        self._duration = positive_duration(duration)
        if self._duration < need * (1.0 - 1e-12):
            raise TrajectoryError(f"duration {self._duration:g} s is too short for the limits "
                                  f"(max_speed={max_speed!s}, max_accel={max_accel!s}): needs >= {need:.6g} s")
        self._travel = travel

    def __repr__(self) -> str:
        return (f"PointToPoint({self.start_pose.tolist()}, {self.goal.tolist()}, "
                f"{self._duration:g}, profile={self.profile!r})")

    @property
    def duration(self) -> float:
        return self._duration

    def _evaluate(self, t: Array) -> tuple[Array, Array, Array]:
        T = self._duration
        p, dp, ddp = blend(t / T, self.profile)
        d = self._travel
        return (self.start_pose + np.outer(p, d), np.outer(dp / T, d), np.outer(ddp / (T * T), d))


