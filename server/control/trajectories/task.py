"""Task-space trajectories: the base class and the values it produces.

A task trajectory gives the platform pose x = (heave [m], roll [rad], pitch [rad]) and its
first two time derivatives over [0, duration]. Before 0 it holds its start pose, after
``duration`` its end pose, both at rest. Segments chain with :meth:`TaskTrajectory.then`
(and the ``then_*`` shortcuts) into a :class:`~server.control.trajectories.sequence.SegmentSequence`.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from server.errors import TrajectoryError

if TYPE_CHECKING:
    from server.control.trajectories.sequence import SegmentSequence

__all__ = ["AXES", "TaskReference", "TaskSamples", "TaskTrajectory", "as_pose"]

Array = npt.NDArray[np.float64]
AXES: tuple[str, str, str] = ("heave", "roll", "pitch")
"""Task coordinates, in the column order of every (N, 3) array."""


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def as_pose(value: npt.ArrayLike, what: str = "pose") -> Array:
    """A finite (heave [m], roll [rad], pitch [rad]) vector, else :class:`TrajectoryError`."""
    try:
        arr = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise TrajectoryError(f"{what} must be (heave [m], roll [rad], pitch [rad]), got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise TrajectoryError(f"{what} must be 3 finite numbers (heave [m], roll [rad], pitch [rad]), "
                              f"got {np.ravel(arr).tolist()}")
    return _ro(arr)


def positive_duration(value: Any, what: str = "duration") -> float:
    """A finite duration > 0 [s], else :class:`TrajectoryError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise TrajectoryError(f"{what} must be a finite number > 0 [s], got {value!r}")
    return float(value)


@dataclass(frozen=True, slots=True)
class TaskReference:
    """Task-space reference at one time: pose, rates, accelerations ([m, rad], /s, /s²)."""

    t: float
    pose: Array
    rate: Array
    accel: Array


@dataclass(frozen=True, slots=True)
class TaskSamples:
    """Task-space reference at N times: ``t`` (N,) [s]; pose, rate, accel (N, 3)."""

    t: Array
    pose: Array
    rate: Array
    accel: Array

    def __len__(self) -> int:
        return int(self.t.shape[0])


class TaskTrajectory(abc.ABC):
    """A task-space reference over [0, ``duration``] (subclasses implement :meth:`_evaluate`)."""

    @property
    @abc.abstractmethod
    def duration(self) -> float:
        """Length of the trajectory [s]."""

    @abc.abstractmethod
    def _evaluate(self, t: Array) -> tuple[Array, Array, Array]:
        """Pose, rate and acceleration (N, 3) at local times ``t`` (N,) within [0, duration]."""

    @property
    def start(self) -> Array:
        """Pose at t = 0 (heave [m], roll [rad], pitch [rad])."""
        return _ro(self._evaluate(np.zeros(1))[0][0].copy())

    @property
    def end(self) -> Array:
        """Pose at t = duration."""
        return _ro(self._evaluate(np.array([self.duration]))[0][0].copy())

    def evaluate(self, t: npt.ArrayLike) -> TaskSamples:
        """The reference at times ``t`` [s] (vectorised); outside [0, duration] it rests."""
        times = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if times.ndim != 1 or not np.all(np.isfinite(times)):
            raise TrajectoryError("sample times must be a finite 1-D array [s]")
        inside = (times >= 0.0) & (times <= self.duration)
        pose, rate, accel = self._evaluate(np.clip(times, 0.0, self.duration))
        if not inside.all():
            rate[~inside] = 0.0
            accel[~inside] = 0.0
        return TaskSamples(_ro(times.copy()), _ro(pose), _ro(rate), _ro(accel))

    def sample(self, t: float) -> TaskReference:
        """The reference at one time ``t`` [s]."""
        s = self.evaluate(np.array([t], dtype=np.float64))
        return TaskReference(float(t), s.pose[0], s.rate[0], s.accel[0])

    # -- chaining ----------------------------------------------------------------------------
    def then(self, *segments: TaskTrajectory) -> SegmentSequence:
        """This trajectory followed by ``segments`` (each must start where the last ends)."""
        from server.control.trajectories.sequence import SegmentSequence

        return SegmentSequence((self, *segments))

    def then_hold(self, duration: float) -> SegmentSequence:
        """Followed by a rest at the end pose for ``duration`` [s]."""
        from server.control.trajectories.hold import Hold

        return self.then(Hold(self.end, duration))

    def then_move(self, goal: npt.ArrayLike, duration: float | None = None, **options: Any) -> SegmentSequence:
        """Followed by a point-to-point move to ``goal`` (options of :class:`PointToPoint`)."""
        from server.control.trajectories.point_to_point import PointToPoint

        return self.then(PointToPoint(self.end, goal, duration, **options))
