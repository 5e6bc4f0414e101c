"""A task trajectory through pose samples (a driving cue, a recorded motion).

The samples are interpolated by a quintic B-spline (``scipy.interpolate.make_interp_spline``,
k = 5) rather than a cubic spline: with two end conditions at each end, the rate and the
acceleration are zero at t = 0 and at t = duration (``rest_ends=True``, the default), so the
trajectory leaves and reaches rest with a continuous acceleration where it joins a hold or a
point-to-point move (a cubic can only clamp the rate, leaving an acceleration step at each
join); inside, the spline is C⁴, so the acceleration the feed-forward uses is smooth and the
jerk continuous. Rates and accelerations are the spline's exact derivatives. With
``rest_ends=False`` the ends are free (not-a-knot), for samples that do not start or end at rest.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from server.control.trajectories.task import Array, TaskTrajectory
from server.errors import TrajectoryError

__all__ = ["SampledTrajectory"]

_K = 5
"""Spline degree (quintic)."""


class SampledTrajectory(TaskTrajectory):
    """The C⁴ quintic spline through pose samples ``pose[i]`` at times ``t[i]``.

    Args:
        t: sample times (N,) [s], N ≥ 2 (≥ 6 with free ends), strictly increasing from exactly 0, finite.
        pose: samples (N, 3) of (heave [m], roll [rad], pitch [rad]), finite.
        label: a name for displays and ``repr``.
        rest_ends: zero rate and acceleration at both ends (see the module docstring).

    Raises:
        TrajectoryError: shapes, non-finite values, or times not strictly increasing from 0.
    """

    def __init__(self, t: npt.ArrayLike, pose: npt.ArrayLike, *, label: str = "", rest_ends: bool = True) -> None:
        try:
            times = np.array(t, dtype=np.float64).reshape(-1)
            poses = np.array(pose, dtype=np.float64)
        except (TypeError, ValueError):
            raise TrajectoryError("sampled trajectory: t [s] and pose [m, rad, rad] must be numeric arrays") from None
        if times.shape[0] < 2:
            raise TrajectoryError(f"sampled trajectory needs at least 2 samples, got {times.shape[0]}")
        if poses.shape != (times.shape[0], 3):
            raise TrajectoryError(f"sampled trajectory: pose must be ({times.shape[0]}, 3) (heave [m], roll [rad], "
                                  f"pitch [rad]) to match t, got shape {poses.shape}")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(poses))):
            raise TrajectoryError("sampled trajectory: t [s] and pose must be finite")
        if times[0] != 0.0:
            raise TrajectoryError(f"sampled trajectory: t must start at 0 s, got {times[0]:g} s")
        steps = np.diff(times)
        if np.any(steps <= 0.0):
            i = int(np.argmax(steps <= 0.0)) + 1
            raise TrajectoryError(f"sampled trajectory: t must be strictly increasing, sample {i} at "
                                  f"{times[i]:g} s is not after {times[i - 1]:g} s")
        self.label = str(label)
        self.rest_ends = bool(rest_ends)
        zero = np.zeros(3)
        bc = ([(1, zero), (2, zero)], [(1, zero), (2, zero)]) if self.rest_ends else None
        if not self.rest_ends and times.shape[0] <= _K:
            raise TrajectoryError(f"sampled trajectory with free ends needs at least {_K + 1} samples, "
                                  f"got {times.shape[0]}")
        # imported here: the loop process imports the trajectories package and never builds one
        # (scipy.interpolate would add its libraries to the loop's resident memory)
        from scipy.interpolate import make_interp_spline

        self._spline = make_interp_spline(times, poses, k=_K, bc_type=bc, axis=0)
        self._rate = self._spline.derivative(1)
        self._accel = self._spline.derivative(2)
        times.setflags(write=False)
        poses.setflags(write=False)
        self.t = times
        """Sample times (N,) [s] (read-only)."""
        self.samples = poses
        """Pose samples (N, 3) (read-only)."""

    def __repr__(self) -> str:
        name = f" {self.label!r}" if self.label else ""
        return f"<SampledTrajectory{name}: {self.t.shape[0]} samples over {self.duration:g} s>"

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def _evaluate(self, t: Array) -> tuple[Array, Array, Array]:
        return (np.asarray(self._spline(t), dtype=np.float64), np.asarray(self._rate(t), dtype=np.float64),
                np.asarray(self._accel(t), dtype=np.float64))
