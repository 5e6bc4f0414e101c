"""Homing of the incremental encoders at a known pose: set their offsets before any law runs.

Two procedures (``hardware.homing``):

- ``known_pose``: the operator confirms that the sliders stand at known heights (by default
  the parked pose, every slider resting at the bottom of its stroke) and
  :func:`home_at_known_pose` sets the offsets at once.
- ``hard_stop``: a control law that drives the sliders onto their lower hard stops and
  says when they stand there; the loop runs it like any law and then sets the offsets
  (:class:`server.control.homing.HardStopHoming`, in the control layer because it computes
  forces).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np
import numpy.typing as npt

from server.errors import CommandError
from server.model.params import RobotParams

__all__ = ["Homeable", "home_at_known_pose", "parked_sliders"]

Array = npt.NDArray[np.float64]


class Homeable(Protocol):
    """What homing needs of a hardware interface (``HardwareInterface`` has it)."""

    @property
    def positions(self) -> Array: ...

    def home_to(self, positions: npt.ArrayLike) -> None: ...


def parked_sliders(params: RobotParams) -> tuple[float, float, float]:
    """Slider heights of the parked pose: every slider at the bottom of its stroke [m]."""
    low = params.geometry.stroke[0]
    return low, low, low


def home_at_known_pose(hw: Homeable, sliders: Sequence[float]) -> None:
    """Set the offsets so that the last reading is ``sliders`` [m] (operator-confirmed pose).

    Raises:
        CommandError: not three finite heights (a ``ValueError``).
    """
    if len(sliders) != 3 or not all(math.isfinite(s) for s in sliders):
        raise CommandError(f"known pose must be three finite slider heights [m], got {list(sliders)}")
    hw.home_to(np.asarray(sliders, dtype=np.float64))
