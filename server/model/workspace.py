"""Workspace: is a pose reachable, and if not, which limit stops it; roll–pitch maps.

Limits, in the order they are checked: finite input, task ranges (heave, roll, pitch),
assembly (each rod reaches its joint), slider stroke, rod angle, spherical-joint cone,
and nearness to a singularity (1/cond of the scaled Jacobians; angles are scaled by the
platform radius h so that J is dimensionless).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

from server.errors import ConfigError
from server.model import _kernels as kernels
from server.model.params import RobotParams

__all__ = ["REASONS", "Reachability", "WorkspaceMap", "check_pose", "reach_codes", "workspace_map"]

REASONS: dict[int, str] = {
    kernels.OK: "ok", kernels.HEAVE: "heave_range", kernels.ROLL: "roll_range", kernels.PITCH: "pitch_range",
    kernels.ASSEMBLY: "assembly", kernels.STROKE: "stroke", kernels.ROD_ANGLE: "rod_angle",
    kernels.JOINT_CONE: "joint_cone", kernels.SINGULAR: "singularity", kernels.NONFINITE: "non_finite",
}
"""Reason code -> short name of the limit that stops a pose."""


@dataclass(frozen=True, slots=True)
class Reachability:
    """Answer of :func:`check_pose`: ``reachable``, the limit's short name and a message."""

    reachable: bool
    reason: str
    message: str
    inverse_condition: float

    def __bool__(self) -> bool:
        return self.reachable


@dataclass(frozen=True, slots=True)
class WorkspaceMap:
    """Reachable roll–pitch region at one heave: ``codes[i, j]`` for (roll[i], pitch[j])."""

    heave: float
    roll: npt.NDArray[np.float64]
    pitch: npt.NDArray[np.float64]
    codes: npt.NDArray[np.int8]

    @property
    def reachable(self) -> npt.NDArray[np.bool_]:
        return self.codes == kernels.OK

    def fraction(self) -> float:
        """Share of the grid that is reachable."""
        return float(self.reachable.mean())


def _limits(p: RobotParams, *, task_ranges: bool = True) -> np.ndarray:
    w, g = p.workspace, p.geometry
    home_rise = math.sqrt(g.rod_length ** 2 - (g.platform_radius - g.base_radius) ** 2)
    inf = math.inf
    ranges = (*w.heave_range, *w.roll_range, *w.pitch_range) if task_ranges else (-inf, inf) * 3
    return np.array([g.base_radius, g.platform_radius, g.rod_length, *ranges, *g.stroke,
                     *w.rod_angle_range, math.cos(w.joint_cone), w.min_inverse_condition,
                     (g.platform_radius - g.base_radius) / g.rod_length, home_rise / g.rod_length])


@njit(cache=True, nogil=True)
def _inverse_condition(m: np.ndarray) -> float:
    _, sv, _ = np.linalg.svd(m)
    return sv[-1] / sv[0] if sv[0] > 0.0 else 0.0


@njit(cache=True, nogil=True)
def _reach(z: float, roll: float, pitch: float, lim: np.ndarray, detail: np.ndarray) -> int:
    """Reason code of one pose; detail = (value, leg, 1/cond) of the first broken limit."""
    g, h, rod = lim[0], lim[1], lim[2]
    detail[0], detail[1], detail[2] = math.nan, -1.0, math.nan
    if not (math.isfinite(z) and math.isfinite(roll) and math.isfinite(pitch)):
        return kernels.NONFINITE
    if not lim[3] <= z <= lim[4]:
        detail[0] = z
        return kernels.HEAVE
    if not lim[5] <= roll <= lim[6]:
        detail[0] = roll
        return kernels.ROLL
    if not lim[7] <= pitch <= lim[8]:
        detail[0] = pitch
        return kernels.PITCH
    pose6, joints, s, q = np.empty(6), np.empty((3, 3)), np.empty(3), np.empty(3)
    if not kernels.ik_into(z, roll, pitch, g, h, rod, pose6, joints, s, q):
        for i in range(3):
            if math.isnan(s[i]):
                detail[1] = i
                break
        return kernels.ASSEMBLY
    for i in range(3):
        if not lim[9] <= s[i] <= lim[10]:
            detail[0], detail[1] = s[i], i
            return kernels.STROKE
    for i in range(3):
        if not lim[11] <= q[i] <= lim[12]:
            detail[0], detail[1] = q[i], i
            return kernels.ROD_ANGLE
    r = kernels.rotation(roll, pitch, pose6[5])
    for i in range(3):
        # Rod direction in platform axes against the home direction ((h−g)/rod·e_i, rise/rod).
        dx = (joints[i, 0] - g * kernels.COS[i]) / rod
        dy = (joints[i, 1] - g * kernels.SIN[i]) / rod
        dz = (joints[i, 2] - s[i]) / rod
        px = r[0, 0] * dx + r[1, 0] * dy + r[2, 0] * dz
        py = r[0, 1] * dx + r[1, 1] * dy + r[2, 1] * dz
        pz = r[0, 2] * dx + r[1, 2] * dy + r[2, 2] * dz
        c = lim[15] * (kernels.COS[i] * px + kernels.SIN[i] * py) + lim[16] * pz
        if c < lim[13]:
            detail[0], detail[1] = math.acos(min(1.0, max(-1.0, c))), i
            return kernels.JOINT_CONE
    jinv, dmap, cinv, jdep, cols = (np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)),
                                    np.empty((3, 3)), np.empty((3, 6, 3)))
    det = kernels.jacobians(pose6, s, g, h, rod, jinv, dmap, cinv, jdep, cols)
    if det == 0.0:
        detail[2] = 0.0
        return kernels.SINGULAR
    cdep = np.linalg.inv(cinv)
    for i in range(3):
        jinv[i, 1] /= h
        jinv[i, 2] /= h
        cdep[i, 2] /= h
    ic = min(_inverse_condition(jinv), _inverse_condition(cdep))
    detail[2] = ic
    if ic < lim[14]:
        return kernels.SINGULAR
    return kernels.OK


@njit(cache=True, nogil=True)
def _reach_batch(poses: np.ndarray, lim: np.ndarray, codes: np.ndarray) -> None:
    detail = np.empty(3)
    for k in range(poses.shape[0]):
        codes[k] = _reach(poses[k, 0], poses[k, 1], poses[k, 2], lim, detail)


def reach_codes(params: RobotParams, poses: npt.ArrayLike, *, task_ranges: bool = True
                ) -> npt.NDArray[np.int8]:
    """Reason code (keys of :data:`REASONS`) of every row of an (N, 3) pose array [m, rad].

    ``task_ranges=False`` skips the heave/roll/pitch ranges and checks the mechanism only.
    """
    arr = np.ascontiguousarray(poses, dtype=np.float64).reshape(-1, 3)
    codes = np.empty(arr.shape[0], dtype=np.int8)
    _reach_batch(arr, _limits(params, task_ranges=task_ranges), codes)
    return codes


def check_pose(params: RobotParams, heave: float, roll: float, pitch: float) -> Reachability:
    """Whether (heave [m], roll [rad], pitch [rad]) is reachable, and which limit if not."""
    detail = np.empty(3)
    code = _reach(float(heave), float(roll), float(pitch), _limits(params), detail)
    return Reachability(code == kernels.OK, REASONS[code], _message(params, code, detail,
                        (heave, roll, pitch)), float(detail[2]))


def _message(p: RobotParams, code: int, detail: np.ndarray, pose: tuple[float, float, float]) -> str:
    w, g = p.workspace, p.geometry
    leg = int(detail[1]) + 1
    deg = math.degrees
    where = f"pose heave={pose[0]:.6g} m, roll={deg(pose[1]):.4g} deg, pitch={deg(pose[2]):.4g} deg"
    if code == kernels.OK:
        return f"{where} is reachable (1/cond {detail[2]:.3g})"
    if code == kernels.NONFINITE:
        return f"{where}: heave [m], roll and pitch [deg] must be finite"
    if code == kernels.HEAVE:
        return (f"{where}: heave {pose[0]:.6g} m outside workspace.heave_range "
                f"[{w.heave_range[0]:g}, {w.heave_range[1]:g}] m")
    if code == kernels.ROLL:
        return (f"{where}: roll {deg(pose[1]):.4g} deg outside workspace.roll_range "
                f"[{deg(w.roll_range[0]):.4g}, {deg(w.roll_range[1]):.4g}] deg")
    if code == kernels.PITCH:
        return (f"{where}: pitch {deg(pose[2]):.4g} deg outside workspace.pitch_range "
                f"[{deg(w.pitch_range[0]):.4g}, {deg(w.pitch_range[1]):.4g}] deg")
    if code == kernels.ASSEMBLY:
        return f"{where}: rod {leg} (length {g.rod_length:g} m) cannot reach its spherical joint"
    if code == kernels.STROKE:
        return (f"{where}: slider {leg} height {detail[0]:.6g} m outside geometry.stroke "
                f"[{g.stroke[0]:g}, {g.stroke[1]:g}] m")
    if code == kernels.ROD_ANGLE:
        return (f"{where}: rod {leg} angle {deg(detail[0]):.4g} deg outside workspace.rod_angle_range "
                f"[{deg(w.rod_angle_range[0]):.4g}, {deg(w.rod_angle_range[1]):.4g}] deg")
    if code == kernels.JOINT_CONE:
        return (f"{where}: spherical joint {leg} at {deg(detail[0]):.4g} deg from its home direction, "
                f"beyond workspace.joint_cone {deg(w.joint_cone):.4g} deg")
    return (f"{where}: too near a singularity, 1/cond of the scaled Jacobians {detail[2]:.3g} "
            f"< workspace.min_inverse_condition {w.min_inverse_condition:g}")


def workspace_map(params: RobotParams, heave: float, *, roll_range: tuple[float, float] | None = None,
                  pitch_range: tuple[float, float] | None = None, steps: int = 81,
                  task_ranges: bool = True) -> WorkspaceMap:
    """Reachable roll–pitch region at one heave [m], on a steps×steps grid [rad].

    The grid spans ``roll_range`` × ``pitch_range`` (default: 1.5× the workspace ranges).
    ``task_ranges=False`` maps the mechanism's own region (stroke, rods, joints,
    singularities), which shows how much room the configured ranges leave.
    """
    if steps < 2:
        raise ConfigError(f"steps must be >= 2, got {steps}")
    w = params.workspace
    rr = roll_range or (1.5 * w.roll_range[0], 1.5 * w.roll_range[1])
    pr = pitch_range or (1.5 * w.pitch_range[0], 1.5 * w.pitch_range[1])
    roll = np.linspace(rr[0], rr[1], steps)
    pitch = np.linspace(pr[0], pr[1], steps)
    rg, pg = np.meshgrid(roll, pitch, indexing="ij")
    poses = np.column_stack([np.full(rg.size, float(heave)), rg.ravel(), pg.ravel()])
    codes = reach_codes(params, poses, task_ranges=task_ranges).reshape(steps, steps)
    for a in (roll, pitch, codes):
        a.setflags(write=False)
    return WorkspaceMap(float(heave), roll, pitch, codes)
