"""Rest-to-rest blend profiles p(τ), τ ∈ [0, 1], with p(0) = 0, p(1) = 1.

``quintic`` is the minimum-jerk profile 10τ³ − 15τ⁴ + 6τ⁵ (zero velocity and acceleration
at both ends; for rest-to-rest moves minimum-jerk and quintic are the same polynomial).
``septic`` 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷ also has zero jerk at both ends.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt

from server.errors import TrajectoryError

__all__ = ["PEAK_ACCELERATION", "PEAK_VELOCITY", "PROFILES", "Profile", "blend", "profile_name"]

Array = npt.NDArray[np.float64]
Profile = Literal["quintic", "minimum-jerk", "septic"]
PROFILES: tuple[str, ...] = ("quintic", "minimum-jerk", "septic")

PEAK_VELOCITY: dict[str, float] = {"quintic": 15.0 / 8.0, "septic": 35.0 / 16.0}
"""max |p'(τ)|, at τ = 1/2."""
PEAK_ACCELERATION: dict[str, float] = {"quintic": 10.0 / math.sqrt(3.0), "septic": 84.0 / (5.0 * math.sqrt(5.0))}
"""max |p''(τ)|: quintic at τ = (3 − √3)/6, septic at τ = (5 − √5)/10."""


def profile_name(profile: str) -> Literal["quintic", "septic"]:
    """Canonical name (``minimum-jerk`` is ``quintic``); ValueError for an unknown one."""
    if profile in ("quintic", "minimum-jerk"):
        return "quintic"
    if profile == "septic":
        return "septic"
    raise TrajectoryError(f"profile must be one of {', '.join(PROFILES)}, got {profile!r}")


def blend(tau: Array, profile: str = "quintic") -> tuple[Array, Array, Array]:
    """p, dp/dτ, d²p/dτ² of a profile at τ (clipped to [0, 1])."""
    x = np.clip(tau, 0.0, 1.0)
    if profile_name(profile) == "quintic":
        p = x ** 3 * (10.0 + x * (-15.0 + 6.0 * x))
        dp = 30.0 * x ** 2 * (1.0 - x) ** 2
        ddp = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)
    else:
        p = x ** 4 * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x)))
        dp = 140.0 * x ** 3 * (1.0 - x) ** 3
        ddp = 420.0 * x ** 2 * (1.0 - x) ** 2 * (1.0 - 2.0 * x)
    return p, dp, ddp
