"""A rest at one pose."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from server.control.trajectories.task import Array, TaskTrajectory, as_pose, positive_duration

__all__ = ["Hold"]


class Hold(TaskTrajectory):
    """Stay at ``pose`` (heave [m], roll [rad], pitch [rad]) for ``duration`` [s]."""

    def __init__(self, pose: npt.ArrayLike, duration: float) -> None:
        self.pose = as_pose(pose)
        self._duration = positive_duration(duration)

    def __repr__(self) -> str:
        return f"Hold({self.pose.tolist()}, {self._duration:g})"

    @property
    def duration(self) -> float:
        return self._duration

    def _evaluate(self, t: Array) -> tuple[Array, Array, Array]:
        n = t.shape[0]
        return np.tile(self.pose, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))
