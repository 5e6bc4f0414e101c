"""Segments one after the other: each starts where the previous one ends."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from server.control.trajectories.task import Array, TaskTrajectory
from server.errors import TrajectoryError

__all__ = ["SegmentSequence"]

_TOLERANCE = 1e-9  # [m, rad]: poses closer than this join without a jump


class SegmentSequence(TaskTrajectory):
    """A chain of task trajectories played back to back.

    Positions must be continuous at each joint (within 1e-9 m / rad). Rates may jump (for
    example into a sine without a fade); tracking laws then see a step in q̇_d.

    Raises:
        TrajectoryError: no segments, or a segment that does not start where the previous
            one ends (the message names both poses).
    """

    def __init__(self, segments: Iterable[TaskTrajectory]) -> None:
        flat: list[TaskTrajectory] = []
        for seg in segments:
            if not isinstance(seg, TaskTrajectory):
                raise TrajectoryError(f"a sequence takes TaskTrajectory segments, got {type(seg).__name__}")
            flat.extend(seg.segments if isinstance(seg, SegmentSequence) else (seg,))
        if not flat:
            raise TrajectoryError("a sequence needs at least one segment")
        for i in range(1, len(flat)):
            end, start = flat[i - 1].end, flat[i].start
            if np.max(np.abs(end - start)) > _TOLERANCE:
                raise TrajectoryError(
                    f"segment {i + 1} ({type(flat[i]).__name__}) starts at {start.tolist()} but segment {i} "
                    f"({type(flat[i - 1]).__name__}) ends at {end.tolist()} (heave [m], roll [rad], pitch [rad])")
        self.segments: tuple[TaskTrajectory, ...] = tuple(flat)
        self.starts = np.cumsum([0.0] + [s.duration for s in flat[:-1]])
        self._duration = float(self.starts[-1] + flat[-1].duration)

    def __repr__(self) -> str:
        return f"SegmentSequence({list(self.segments)})"

    @property
    def duration(self) -> float:
        return self._duration

    def _evaluate(self, t: Array) -> tuple[Array, Array, Array]:
        n = t.shape[0]
        pose, rate, accel = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        index = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.segments) - 1)
        for k, seg in enumerate(self.segments):
            mask = index == k
            if mask.any():
                local = np.clip(t[mask] - self.starts[k], 0.0, seg.duration)
                pose[mask], rate[mask], accel[mask] = seg._evaluate(local)
        return pose, rate, accel
