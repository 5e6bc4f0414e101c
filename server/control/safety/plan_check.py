"""Checks of targets and sampled trajectories before they reach the controller.

:class:`ReferenceGuard`: a new target pose or a sampled trajectory must be finite, inside the
workspace and within speed and acceleration limits.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from server.control.safety.supervisor import Decision
from server.model import workspace as ws
from server.model.params import RobotParams

__all__ = ["ReferenceGuard"]

Array = npt.NDArray[np.float64]
_AXES = ("heave", "roll", "pitch")
_UNITS = ("m", "rad", "rad")


def _vector(value: npt.ArrayLike, name: str) -> tuple[float, float, float]:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,))
    if not np.all(np.isfinite(arr)) or not np.all(arr > 0.0):
        raise ValueError(f"{name} must be 3 finite values > 0 (heave [m..], roll, pitch [rad..]), got {value!r}")
    return float(arr[0]), float(arr[1]), float(arr[2])


class ReferenceGuard:
    """Checks targets and sampled trajectories before they reach the controller.

    Args:
        params: the robot.
        max_speed: task-space rate limits (heave [m/s], roll, pitch [rad/s]).
        max_accel: task-space acceleration limits [m/s², rad/s², rad/s²].
    """

    def __init__(self, params: RobotParams, *, max_speed: npt.ArrayLike = (0.5, math.radians(120), math.radians(120)),
                 max_accel: npt.ArrayLike = (10.0, math.radians(2000), math.radians(2000))) -> None:
        self.params = params
        self.max_speed = np.array(_vector(max_speed, "max_speed"))
        self.max_accel = np.array(_vector(max_accel, "max_accel"))

    def check_target(self, pose: npt.ArrayLike) -> Decision:
        """Whether a target pose (heave [m], roll [rad], pitch [rad]) may be commanded."""
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        if p.shape != (3,):
            return Decision(False, f"target must be (heave [m], roll [rad], pitch [rad]), got shape {p.shape}")
        r = ws.check_pose(self.params, float(p[0]), float(p[1]), float(p[2]))
        return Decision(True) if r.reachable else Decision(False, f"target outside the workspace: {r.message}")

    def check_samples(self, times: npt.ArrayLike, poses: npt.ArrayLike) -> Decision:
        """Whether a sampled trajectory is finite, inside the workspace and within rate limits.

        Args:
            times: strictly increasing sample times (N,) [s].
            poses: (N, 3) poses (heave [m], roll [rad], pitch [rad]).
        """
        t = np.asarray(times, dtype=np.float64)
        p = np.asarray(poses, dtype=np.float64)
        if t.ndim != 1 or p.shape != (t.size, 3) or t.size == 0:
            return Decision(False, f"need times (N,) and poses (N, 3), got {t.shape} and {p.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            return Decision(False, "trajectory has non-finite times or poses")
        if t.size > 1 and not np.all(np.diff(t) > 0.0):
            return Decision(False, "sample times must increase strictly [s]")
        codes = ws.reach_codes(self.params, p)
        bad = np.flatnonzero(codes)
        if bad.size:
            k = int(bad[0])
            r = ws.check_pose(self.params, *p[k])
            return Decision(False, f"sample {k} at t = {t[k]:.6g} s leaves the workspace: {r.message}")
        if t.size > 1:
            rate = np.diff(p, axis=0) / np.diff(t)[:, None]
            verdict = self._bounded(rate, self.max_speed, t[1:], "speed", "/s")
            if verdict is not None:
                return verdict
            if t.size > 2:
                accel = np.diff(rate, axis=0) / (0.5 * (t[2:] - t[:-2]))[:, None]
                verdict = self._bounded(accel, self.max_accel, t[1:-1], "acceleration", "/s^2")
                if verdict is not None:
                    return verdict
        return Decision(True)

    @staticmethod
    def _bounded(values: Array, bound: Array, times: Array, what: str, suffix: str) -> Decision | None:
        over = np.abs(values) > bound * (1.0 + 1e-9)
        if not over.any():
            return None
        k, axis = np.argwhere(over)[0]
        return Decision(False, f"{_AXES[axis]} {what} {values[k, axis]:.6g} {_UNITS[axis]}{suffix} at "
                               f"t = {times[k]:.6g} s exceeds {bound[axis]:.6g} {_UNITS[axis]}{suffix}")
