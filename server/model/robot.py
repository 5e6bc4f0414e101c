"""The robot object: parameters plus the kinematics and dynamics bound to them."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt

from server.errors import UnreachableError
from server.model import kinematics as kin
from server.model.dynamics import DynamicModel
from server.model.params import RobotParams, load_params
from server.model.workspace import Reachability, WorkspaceMap, check_pose, workspace_map

__all__ = ["Robot", "load_robot"]


class Robot:
    """A 3-PRS robot: validated parameters and the methods that use them.

    Args:
        params: the robot's parameters (see :func:`load_robot` to read them from TOML).
    """

    def __init__(self, params: RobotParams) -> None:
        self.params = params
        self.geometry = params.geometry
        home = kin.inverse_kinematics(self.geometry, params.geometry.home_heave, 0.0, 0.0)
        self.home = home
        self.dynamics = DynamicModel.from_params(params)
        """Nominal dynamic model of the robot file (M, C, G, friction; paper eqs. 11–18)."""

    def __repr__(self) -> str:
        return f"Robot({self.params.name!r})"

    # -- position problem ---------------------------------------------------------------
    def inverse_kinematics(self, heave: float, roll: float, pitch: float, *,
                           check: bool = False) -> kin.IKSolution:
        """IK of (heave [m], roll [rad], pitch [rad]); ``check`` also enforces the workspace."""
        if check:
            self.require_reachable(heave, roll, pitch)
        return kin.inverse_kinematics(self.geometry, heave, roll, pitch)

    def inverse_kinematics_batch(self, poses: npt.ArrayLike) -> kin.IKBatch:
        """Vectorised IK of an (N, 3) array of (heave [m], roll [rad], pitch [rad])."""
        return kin.inverse_kinematics_batch(self.geometry, poses)

    def forward_kinematics(self, sliders: npt.ArrayLike,
                           guess: kin.FKSolution | npt.ArrayLike | None = None, *,
                           tol: float = 1e-12, max_iter: int = 50) -> kin.FKSolution:
        """FK of slider heights [m] by Newton–Raphson (paper eqs. 1–5); see kinematics."""
        return kin.forward_kinematics(self.geometry, sliders, guess, tol=tol, max_iter=max_iter)

    # -- velocity and acceleration problems ---------------------------------------------------
    def motion_from_task(self, heave: float, roll: float, pitch: float, rates: npt.ArrayLike,
                         accels: npt.ArrayLike = (0.0, 0.0, 0.0)) -> kin.Motion:
        """All rates at a pose from (ż, γ̇, β̇) [m/s, rad/s] and (z̈, γ̈, β̈)."""
        ik = kin.inverse_kinematics(self.geometry, heave, roll, pitch)
        return kin.motion_from_task(self.geometry, ik.pose6, ik.sliders, rates, accels)

    def motion_from_sliders(self, fk: kin.FKSolution, velocity: npt.ArrayLike,
                            acceleration: npt.ArrayLike = (0.0, 0.0, 0.0)) -> kin.Motion:
        """All rates at an FK solution from the slider velocity ṡ [m/s] and acceleration s̈ [m/s²]."""
        return kin.motion_from_sliders(self.geometry, fk.pose6, fk.sliders, velocity, acceleration)

    def jacobian(self, heave: float, roll: float, pitch: float) -> np.ndarray:
        """J with (ż, γ̇, β̇) = J·ṡ at a pose."""
        ik = kin.inverse_kinematics(self.geometry, heave, roll, pitch)
        return kin.velocity_jacobians(self.geometry, ik.pose6, ik.sliders)[0]

    # -- dynamics ----------------------------------------------------------------------------
    def inverse_dynamics(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, acceleration: npt.ArrayLike,
                         *, pose: kin.FKSolution | None = None, friction: bool = True) -> np.ndarray:
        """Slider forces F [N] for heights s [m], velocity ṡ [m/s], acceleration s̈ [m/s²] (eq. 11, nominal model)."""
        return self.dynamics.inverse_dynamics(sliders, velocity, acceleration, pose=pose, friction=friction)

    def forward_dynamics(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike, forces: npt.ArrayLike, *,
                         pose: kin.FKSolution | None = None, friction: bool = True) -> np.ndarray:
        """Slider acceleration s̈ [m/s²] under forces F [N] (eq. 11, nominal model)."""
        return self.dynamics.forward_dynamics(sliders, velocity, forces, pose=pose, friction=friction)

    # -- workspace -------------------------------------------------------------------------
    def reachable(self, heave: float, roll: float, pitch: float) -> Reachability:
        """Reachability of a pose with the reason when not (truthy when reachable)."""
        return check_pose(self.params, heave, roll, pitch)

    def require_reachable(self, heave: float, roll: float, pitch: float) -> None:
        """Raise :class:`UnreachableError` naming the limit if the pose is not reachable."""
        r = check_pose(self.params, heave, roll, pitch)
        if not r.reachable:
            raise UnreachableError(r.message, reason=r.reason)

    def sliders_reachable(self, fk: kin.FKSolution) -> Reachability:
        """Reachability of an FK solution: stroke of the sliders, then the pose's limits."""
        lo, hi = self.geometry.stroke
        for i, s in enumerate(fk.sliders):
            if not lo <= s <= hi:
                return Reachability(False, "stroke", f"slider {i + 1} height {s:.6g} m outside "
                                    f"geometry.stroke [{lo:g}, {hi:g}] m", math.nan)
        return self.reachable(fk.heave, fk.roll, fk.pitch)

    def workspace_map(self, heave: float, *, roll_range: tuple[float, float] | None = None,
                      pitch_range: tuple[float, float] | None = None, steps: int = 81,
                      task_ranges: bool = True) -> WorkspaceMap:
        """Reachable roll–pitch grid at one heave [m]; see :func:`workspace_map`."""
        return workspace_map(self.params, heave, roll_range=roll_range, pitch_range=pitch_range, steps=steps,
                             task_ranges=task_ranges)


def load_robot(path: str | Path | None = None) -> Robot:
    """Load a robot file (TOML; ``None``: the default robot) and build its :class:`Robot`."""
    return Robot(load_params(path))
