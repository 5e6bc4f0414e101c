"""Kinematics of the 3-PRS (paper §2.2–2.3, corrected as in the README's Conventions).

Value types for the position, velocity and acceleration problems, and the functions that
solve them for a :class:`~server.model.params.Geometry`. Scalars in SI units; arrays are
read-only float64. Most users call these through :class:`~server.model.robot.Robot`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, TypeVar

import numpy as np
import numpy.typing as npt

from server.errors import ConvergenceError, KinematicsError, SingularityError, UnreachableError
from server.model import _kernels as kernels
from server.model.params import Geometry

__all__ = [
    "COLD_START_ROD_ANGLE",
    "FKSolution",
    "IKBatch",
    "IKSolution",
    "JointSamples",
    "Motion",
    "Pose",
    "forward_kinematics",
    "inverse_kinematics",
    "inverse_kinematics_batch",
    "joint_samples",
    "motion_from_sliders",
    "motion_from_task",
    "velocity_jacobians",
]

Array = npt.NDArray[np.float64]

COLD_START_ROD_ANGLE = -2.0 * math.pi / 5.0
"""The paper's cold-start guess for every rod angle [rad] (§2.2)."""


_Scalar = TypeVar("_Scalar", bound=np.generic)


def _ro(a: npt.NDArray[_Scalar]) -> npt.NDArray[_Scalar]:
    a.setflags(write=False)
    return a


class Pose(NamedTuple):
    """Task-space pose: heave [m], roll [rad], pitch [rad]."""

    heave: float
    roll: float
    pitch: float


@dataclass(frozen=True, slots=True)
class IKSolution:
    """Inverse kinematics of one pose.

    Attributes:
        sliders: slider heights s1, s2, s3 [m] (the paper's q1, q6, q8).
        x, y: parasitic platform-origin translation [m].
        yaw: parasitic rotation about z [rad] (paper eq. 7).
        rod_angles: q2, q7, q9 [rad] (rotation of each rod about −t_i from −e_i).
        joints: spherical-joint positions P_i in the base frame, one row per leg [m].
        pose6: (x, y, heave, roll, pitch, yaw) [m, rad].
    """

    sliders: Array
    x: float
    y: float
    yaw: float
    rod_angles: Array
    joints: Array
    pose6: Array

    @property
    def pose(self) -> Pose:
        return Pose(float(self.pose6[2]), float(self.pose6[3]), float(self.pose6[4]))


@dataclass(frozen=True, slots=True)
class FKSolution:
    """Forward kinematics of one slider set (paper eqs. 1–5).

    Attributes:
        heave [m], roll, pitch [rad]: the task-space pose.
        x, y [m], yaw [rad]: the parasitic motions.
        rod_angles: q2, q7, q9 [rad]; pass the solution as the next call's guess.
        joints: spherical-joint positions, one row per leg [m].
        sliders: the slider heights solved for [m].
        iterations: Newton updates performed (0 when the guess already met the tolerance).
        residual: ||f|| of eq. 4 at the solution [m].
    """

    heave: float
    roll: float
    pitch: float
    x: float
    y: float
    yaw: float
    rod_angles: Array
    joints: Array
    sliders: Array
    iterations: int
    residual: float

    @property
    def pose(self) -> Pose:
        return Pose(self.heave, self.roll, self.pitch)

    @property
    def pose6(self) -> Array:
        """(x, y, heave, roll, pitch, yaw) [m, rad]."""
        return _ro(np.array([self.x, self.y, self.heave, self.roll, self.pitch, self.yaw]))


@dataclass(frozen=True, slots=True)
class IKBatch:
    """Inverse kinematics of N poses; rows where ``assembled`` is False are NaN."""

    sliders: Array      # (N, 3) [m]
    pose6: Array        # (N, 6) x, y, heave, roll, pitch, yaw [m, rad]
    rod_angles: Array   # (N, 3) [rad]
    joints: Array       # (N, 3, 3) [m]
    assembled: npt.NDArray[np.bool_]  # (N,) every rod reaches its joint


@dataclass(frozen=True, slots=True)
class JointSamples:
    """Joint-space samples of a task-space path (see :func:`joint_samples`)."""

    sliders: Array         # (N, 3) s [m]
    velocity: Array        # (N, 3) slider velocity ṡ [m/s]
    acceleration: Array    # (N, 3) slider acceleration s̈ [m/s²]
    pose6: Array           # (N, 6) x, y, heave, roll, pitch, yaw [m, rad]
    valid: npt.NDArray[np.bool_]  # (N,) assembled and not singular


@dataclass(frozen=True, slots=True)
class Motion:
    """Velocities and accelerations of every coordinate at one state.

    Attributes:
        jacobian: J with (ż, γ̇, β̇) = J·ṡ [m/m, rad/m].
        inverse_jacobian: J⁻¹ with ṡ = J⁻¹·(ż, γ̇, β̇).
        dependent_map: D with (ẋ, ẏ, α̇) = D·(ż, γ̇, β̇).
        slider_bias: velocity-product term b with s̈ = J⁻¹·(z̈, γ̈, β̈) + b [m/s²].
        velocity, acceleration: slider velocity ṡ [m/s] and acceleration s̈ [m/s²].
        pose_dot, pose_ddot: rates of (x, y, heave, roll, pitch, yaw) [m/s, rad/s, ...].
        omega, omega_dot: platform angular velocity and acceleration, base frame [rad/s, rad/s²].
        rod_rates, rod_accels: q̇, q̈ of the rod angles [rad/s, rad/s²].
        joint_velocities, joint_accels: Ṗ_i, P̈_i, one row per leg [m/s, m/s²].
    """

    jacobian: Array
    inverse_jacobian: Array
    dependent_map: Array
    slider_bias: Array
    velocity: Array
    acceleration: Array
    pose_dot: Array
    pose_ddot: Array
    omega: Array
    omega_dot: Array
    rod_rates: Array
    rod_accels: Array
    joint_velocities: Array
    joint_accels: Array


def inverse_kinematics(geometry: Geometry, heave: float, roll: float, pitch: float) -> IKSolution:
    """Closed-form IK of one pose (the README's Conventions, "Kinematics").

    Args:
        geometry: robot dimensions.
        heave: platform-origin height [m]. roll, pitch: [rad].

    Raises:
        UnreachableError: a rod cannot reach its joint (the pose cannot be assembled).
        KinematicsError: a non-finite input.
    """
    heave, roll, pitch = float(heave), float(roll), float(pitch)
    # math.isfinite on three floats: a numpy check here would cost more than the IK itself.
    if not (math.isfinite(heave) and math.isfinite(roll) and math.isfinite(pitch)):
        raise KinematicsError(f"pose (heave, roll, pitch) must be finite [m, rad], got {[heave, roll, pitch]}")
    pose6, joints, s, q = np.empty(6), np.empty((3, 3)), np.empty(3), np.empty(3)
    g, h, rod = geometry.base_radius, geometry.platform_radius, geometry.rod_length
    if not kernels.ik_into(heave, roll, pitch, g, h, rod, pose6, joints, s, q):
        leg = int(np.flatnonzero(np.isnan(s))[0]) + 1
        raise UnreachableError(
            f"pose heave={heave:.6g} m, roll={math.degrees(roll):.4g} deg, pitch={math.degrees(pitch):.4g} deg "
            f"cannot be assembled: rod {leg} (length {rod:g} m) cannot reach its spherical joint",
            reason="assembly")
    return IKSolution(_ro(s), float(pose6[0]), float(pose6[1]), float(pose6[5]), _ro(q), _ro(joints), _ro(pose6))


def inverse_kinematics_batch(geometry: Geometry, poses: npt.ArrayLike) -> IKBatch:
    """Vectorised IK of an (N, 3) array of (heave [m], roll [rad], pitch [rad])."""
    arr = np.ascontiguousarray(poses, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise KinematicsError(f"poses must have shape (N, 3) of (heave, roll, pitch), got {arr.shape}")
    n = arr.shape[0]
    pose6, joints, s, q = np.empty((n, 6)), np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    ok = np.empty(n, dtype=np.bool_)
    kernels.ik_batch(arr, geometry.base_radius, geometry.platform_radius, geometry.rod_length,
                     pose6, joints, s, q, ok)
    ok &= np.isfinite(arr).all(axis=1)
    return IKBatch(_ro(s), _ro(pose6), _ro(q), _ro(joints), _ro(ok))


def joint_samples(geometry: Geometry, poses: npt.ArrayLike, rates: npt.ArrayLike,
                  accels: npt.ArrayLike) -> JointSamples:
    """Exact s, ṡ, s̈ of N task-space samples (heave, roll, pitch), their rates and accelerations.

    The batched form of IK plus :func:`motion_from_task`; rows that cannot be assembled (or
    sit on a constraint singularity) are NaN with ``valid`` False.
    """
    p = np.ascontiguousarray(poses, dtype=np.float64)
    v = np.ascontiguousarray(rates, dtype=np.float64)
    a = np.ascontiguousarray(accels, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or v.shape != p.shape or a.shape != p.shape:
        raise KinematicsError(f"poses, rates and accels must all have shape (N, 3), "
                              f"got {p.shape}, {v.shape}, {a.shape}")
    n = p.shape[0]
    pose6, s, sd, sdd = np.empty((n, 6)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    ok = np.empty(n, dtype=np.bool_)
    kernels.task_to_joint_batch(p, v, a, geometry.base_radius, geometry.platform_radius, geometry.rod_length,
                                pose6, s, sd, sdd, ok)
    return JointSamples(_ro(s), _ro(sd), _ro(sdd), _ro(pose6), _ro(ok))


def forward_kinematics(geometry: Geometry, sliders: npt.ArrayLike,
                       guess: FKSolution | npt.ArrayLike | None = None, *,
                       tol: float = 1e-12, max_iter: int = 50) -> FKSolution:
    """Forward kinematics by Newton–Raphson on the rod angles (paper eqs. 1–5).

    Args:
        geometry: robot dimensions.
        sliders: s1, s2, s3 [m].
        guess: previous solution (warm start) or rod angles [rad]; ``None`` starts from the
            paper's −2π/5 for every rod.
        tol: ε of the stop criterion ||f|| < ε (eq. 4) [m].
        max_iter: most Newton updates before giving up.

    Raises:
        ConvergenceError: the tolerance was not met in ``max_iter`` updates.
        SingularityError: the Newton Jacobian is singular (or near it).
        KinematicsError: non-finite input or bad tolerance.
    """
    s = np.array(sliders, dtype=np.float64).reshape(-1)
    if s.shape != (3,):
        raise KinematicsError(f"sliders must be 3 heights [m], got shape {s.shape}")
    if not (math.isfinite(s[0]) and math.isfinite(s[1]) and math.isfinite(s[2])):
        raise KinematicsError(f"sliders must be finite [m], got {s.tolist()}")
    if not (tol > 0.0 and math.isfinite(tol)):
        raise KinematicsError(f"tol must be a positive finite number [m], got {tol!r}")
    if guess is None:
        q = np.full(3, COLD_START_ROD_ANGLE)
    elif isinstance(guess, FKSolution):
        q = np.array(guess.rod_angles, dtype=np.float64)
    else:
        q = np.array(guess, dtype=np.float64).reshape(3)
    joints, f = np.empty((3, 3)), np.empty(3)
    g, h, rod = geometry.base_radius, geometry.platform_radius, geometry.rod_length
    it, res, status = kernels.fk_newton(s, q, g, h, rod, tol, max_iter, joints, f)
    if status == 1 or status == 3:
        raise ConvergenceError(
            f"forward kinematics of sliders {s.tolist()} m did not converge: ||f|| = {res:.3g} m "
            f"after {it} iterations (tolerance {tol:g} m); the slider set is likely outside the "
            f"assembly region", iterations=int(it), residual=float(res))
    if status == 2:
        raise SingularityError(
            f"forward kinematics of sliders {s.tolist()} m hit a singular configuration "
            f"(Newton Jacobian determinant below 1e-10*l^3) after {it} iterations")
    pose6 = np.empty(6)
    kernels.pose_from_joints(joints, pose6)
    return FKSolution(float(pose6[2]), float(pose6[3]), float(pose6[4]), float(pose6[0]),
                      float(pose6[1]), float(pose6[5]), _ro(q), _ro(joints), _ro(s), int(it), float(res))


def velocity_jacobians(geometry: Geometry, pose6: npt.ArrayLike, sliders: npt.ArrayLike
                       ) -> tuple[Array, Array, Array]:
    """(J, J⁻¹, D) at a pose: (ż, γ̇, β̇) = J·ṡ, ṡ = J⁻¹·(ż, γ̇, β̇), (ẋ, ẏ, α̇) = D·(ż, γ̇, β̇).

    Raises:
        SingularityError: a constraint or actuation singularity (no unique J).
    """
    out = _jacobian_work(geometry, pose6, sliders)
    return out[0], out[1], out[2]


def _jacobian_work(geometry: Geometry, pose6: npt.ArrayLike, sliders: npt.ArrayLike):
    p6 = np.ascontiguousarray(pose6, dtype=np.float64)
    s = np.ascontiguousarray(sliders, dtype=np.float64)
    jinv, dmap, cinv, jdep, cols = (np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)),
                                    np.empty((3, 3)), np.empty((3, 6, 3)))
    det = kernels.jacobians(p6, s, geometry.base_radius, geometry.platform_radius, geometry.rod_length,
                            jinv, dmap, cinv, jdep, cols)
    if det == 0.0 or not math.isfinite(det):
        raise SingularityError("constraint singularity: the leg-plane constraints do not fix x, y, yaw")
    jac = np.empty((3, 3))
    if kernels.inverse3(jinv, jac) == 0.0:
        raise SingularityError("actuation singularity: slider rates do not fix heave, roll, pitch rates")
    return _ro(jac), _ro(jinv), _ro(dmap), cinv, jdep, cols, p6, s


def _motion(geometry: Geometry, work, xd_ind: Array, xdd_ind: Array) -> Motion:
    jac, jinv, dmap, cinv, jdep, cols, p6, s = work
    xd, xdd, sd, sdd, sb = np.empty(6), np.empty(6), np.empty(3), np.empty(3), np.empty(3)
    pd, pdd = np.empty((3, 3)), np.empty((3, 3))
    g, h, rod = geometry.base_radius, geometry.platform_radius, geometry.rod_length
    kernels.motion(p6, s, xd_ind, xdd_ind, g, h, rod, jinv, dmap, cinv, jdep, cols,
                   xd, xdd, sd, sdd, sb, pd, pdd)
    roll, pitch, yaw = p6[3], p6[4], p6[5]
    u = kernels.rotation(roll, pitch, yaw)[:, 0]
    eb = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    ez = np.array([0.0, 0.0, 1.0])
    omega = xd[3] * u + xd[4] * eb + xd[5] * ez
    edot = xd[3] * np.cross(xd[4] * eb + xd[5] * ez, u) + xd[4] * xd[5] * np.cross(ez, eb)
    omega_dot = xdd[3] * u + xdd[4] * eb + xdd[5] * ez + edot
    # Rod angle rates: with d' = (sin q·e, −cos q), q̇ = d'·(Ṗ − ṡ z)/l, q̈ = d'·(P̈ − s̈ z)/l.
    rel = _joints(p6, h) - np.column_stack([g * kernels.COS, g * kernels.SIN, s])
    q = np.arctan2(-rel[:, 2], -(rel[:, 0] * kernels.COS + rel[:, 1] * kernels.SIN))
    dprime = np.column_stack([np.sin(q) * kernels.COS, np.sin(q) * kernels.SIN, -np.cos(q)])
    qd = np.einsum("ij,ij->i", dprime, pd - np.outer(sd, ez)) / rod
    qdd = np.einsum("ij,ij->i", dprime, pdd - np.outer(sdd, ez)) / rod
    return Motion(jac, jinv, dmap, _ro(sb), _ro(sd), _ro(sdd), _ro(xd), _ro(xdd), _ro(omega),
                  _ro(omega_dot), _ro(qd), _ro(qdd), _ro(pd), _ro(pdd))


def _joints(p6: Array, h: float) -> Array:
    r = kernels.rotation(p6[3], p6[4], p6[5])
    local = h * np.column_stack([kernels.COS, kernels.SIN, np.zeros(3)])
    return p6[:3] + local @ r.T


def motion_from_task(geometry: Geometry, pose6: npt.ArrayLike, sliders: npt.ArrayLike,
                     task_rates: npt.ArrayLike, task_accels: npt.ArrayLike = (0.0, 0.0, 0.0)) -> Motion:
    """Every rate from (ż, γ̇, β̇) and (z̈, γ̈, β̈) at a pose (the IK velocity problem)."""
    work = _jacobian_work(geometry, pose6, sliders)
    xd = np.ascontiguousarray(task_rates, dtype=np.float64)
    xdd = np.ascontiguousarray(task_accels, dtype=np.float64)
    return _motion(geometry, work, xd, xdd)


def motion_from_sliders(geometry: Geometry, pose6: npt.ArrayLike, sliders: npt.ArrayLike,
                        velocity: npt.ArrayLike, acceleration: npt.ArrayLike = (0.0, 0.0, 0.0)) -> Motion:
    """Every rate from ṡ and s̈ at a pose (the FK velocity problem).

    (ż, γ̇, β̇) = J·ṡ and (z̈, γ̈, β̈) = J·(s̈ − b), b the velocity-product term, which depends
    on the task rates only, so one pass finds it.
    """
    work = _jacobian_work(geometry, pose6, sliders)
    jac = work[0]
    xd = jac @ np.asarray(velocity, dtype=np.float64)
    first = _motion(geometry, work, xd, np.zeros(3))
    xdd = jac @ (np.asarray(acceleration, dtype=np.float64) - first.slider_bias)
    return _motion(geometry, work, np.ascontiguousarray(xd), np.ascontiguousarray(xdd))
