"""The references of the paper's experiments (§5): set points, the Fig. 7 multi-sine, heave sines.

Every reference is given in task space (heave [m], roll [rad], pitch [rad]) and converted to
joint space through the exact kinematics, checked against the workspace first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.control.controller import JointReference
from server.control.trajectories import (
    JointTrajectory,
    MultiSine,
    Sine,
    SineComponent,
    plan,
)
from server.model.robot import Robot

__all__ = ["SetPoints", "multisine", "set_points", "sweep_frequencies", "sweep_sine"]

Array = npt.NDArray[np.float64]

SWEEP_LOW_HZ = 1.0 / 1.3
SWEEP_HIGH_HZ = 2.0
SWEEP_POINTS = 10


@dataclass(frozen=True)
class SetPoints:
    """A schedule of joint-space set points (the point-to-point problem, Fig. 8).

    Attributes:
        poses: task-space targets, (K, 3) [m, rad].
        sliders: their joint-space set points q_d, (K, 3) [m].
        holds: how long each is held [s].
        period: control period [s].
    """

    poses: Array
    sliders: Array
    holds: tuple[float, ...]
    period: float

    @property
    def steps(self) -> int:
        """Control periods in the whole schedule."""
        return round(sum(self.holds) / self.period)

    def _index(self) -> npt.NDArray[np.int64]:
        ends = np.round(np.cumsum(self.holds) / self.period).astype(np.int64)
        return np.searchsorted(ends, np.arange(self.steps), side="right")

    def references(self) -> list[JointReference]:
        """The reference of every period (set points: q̇_d = q̈_d = 0)."""
        held = [JointReference.hold(q) for q in self.sliders]
        return [held[min(i, len(held) - 1)] for i in self._index()]

    def task(self) -> Array:
        """The task-space target of every period, (steps, 3) [m, rad]."""
        return self.poses[np.minimum(self._index(), len(self.poses) - 1)]


def set_points(robot: Robot, period: float, *, hold: float = 2.0, lead: float = 0.5) -> SetPoints:
    """Home, then a heave/roll/pitch target, then home again, each held ``hold`` [s].

    The target (+25 mm heave, 6° roll, −4° pitch) moves every slider by 2–4 cm, as the
    paper's Fig. 8 steps do. ``lead`` [s] at home comes first, so every run starts at rest.
    """
    z0 = robot.geometry.home_heave
    poses = np.array([[z0, 0.0, 0.0], [z0 + 0.025, math.radians(6.0), math.radians(-4.0)], [z0, 0.0, 0.0]])
    for p in poses:
        robot.require_reachable(*p)
    sliders = robot.inverse_kinematics_batch(poses).sliders
    return SetPoints(poses, np.array(sliders), (lead, hold, hold), float(period))


def multisine(robot: Robot, period: float, *, duration: float = 20.0, fade: float = 2.0) -> JointTrajectory:
    """The tracking reference (like the paper's Fig. 7): heave, roll and pitch sines, faded in and out.

    Heave ±30 mm at 0.4 Hz, roll ±6° at 0.25 Hz, pitch ±6° at 0.3 Hz (phase 1 rad), about home.
    """
    home = (robot.geometry.home_heave, 0.0, 0.0)
    sines = (SineComponent("heave", 0.030, 0.4), SineComponent("roll", math.radians(6.0), 0.25),
             SineComponent("pitch", math.radians(6.0), 0.3, 1.0))
    return plan(robot, MultiSine(home, sines, duration, fade=min(fade, duration / 2)), period=period)


def sweep_frequencies(n: int = SWEEP_POINTS) -> Array:
    """The sweep's frequencies: ``n`` evenly spaced from 1/1.3 Hz to 2 Hz (paper: 10) [Hz]."""
    return np.linspace(SWEEP_LOW_HZ, SWEEP_HIGH_HZ, n)


def sweep_sine(robot: Robot, period: float, frequency: float, *, amplitude: float = 0.015,
               cycles: float = 6.0, fade_cycles: float = 1.0) -> JointTrajectory:
    """A heave sine about home (Fig. 10's reference): ``amplitude`` [m] at ``frequency`` [Hz].

    ``cycles`` whole periods, the first and last ``fade_cycles`` faded in and out (so the
    reference starts and ends at rest); 15 mm at 2 Hz stays below the sliders' speed limit.
    """
    home = (robot.geometry.home_heave, 0.0, 0.0)
    fade = fade_cycles / frequency
    return plan(robot, Sine(home, "heave", amplitude, frequency, cycles=cycles, fade=fade), period=period)
