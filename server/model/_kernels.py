"""Compiled kinematic kernels (numba): the fixed-size hot path of FK, IK and velocities.

Conventions (the README's Conventions): rails at θ_i = 0°, 120°, 240°; R = Rz(yaw)·Ry(pitch)·Rx(roll);
legs are the rows of every (3, 3) array of points. The rod angle q_i (the paper's q2, q7,
q9) is the rotation of the rod about −t_i from the inward horizontal −e_i, so that a rod
rising from its slider has q < 0 (−72.5° at the default home, the paper's −2π/5 guess):

    P_i = B_i + l·d_i,  B_i = g·e_i + s_i·z,  d_i = −cos q_i·e_i − sin q_i·z.

Coordinates of the platform: independent X_ind = (heave z, roll γ, pitch β); dependent
(parasitic) X_dep = (x, y, yaw α). Angular velocity ω = γ̇·u + β̇·e_β + α̇·z with u = R·x̂,
e_β = Rz(α)·ŷ.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

__all__: list[str] = []  # implementation module; the public API is server.model.kinematics

COS = np.array([1.0, -0.5, -0.5])
SIN = np.array([0.0, math.sqrt(3.0) / 2.0, -math.sqrt(3.0) / 2.0])

# Reason codes of `reach_code`; `server.model.workspace` turns them into messages.
OK, HEAVE, ROLL, PITCH, ASSEMBLY, STROKE, ROD_ANGLE, JOINT_CONE, SINGULAR, NONFINITE = range(10)

_JIT: dict[str, Any] = dict(cache=True, nogil=True, fastmath=False)


@njit(**_JIT)
def rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll) (paper eq. 6, X-Y-Z fixed angles)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    r = np.empty((3, 3))
    r[0, 0] = cy * cp
    r[0, 1] = cy * sp * sr - sy * cr
    r[0, 2] = cy * sp * cr + sy * sr
    r[1, 0] = sy * cp
    r[1, 1] = sy * sp * sr + cy * cr
    r[1, 2] = sy * sp * cr - cy * sr
    r[2, 0] = -sp
    r[2, 1] = cp * sr
    r[2, 2] = cp * cr
    return r


@njit(**_JIT)
def ik_into(z: float, roll: float, pitch: float, g: float, h: float, l: float,
            pose6: np.ndarray, joints: np.ndarray, s: np.ndarray, q: np.ndarray) -> bool:
    """Closed-form inverse kinematics of one pose; False if a rod cannot reach its joint.

    Fills pose6 = (x, y, z, roll, pitch, yaw), joints P (3, 3), sliders s and rod angles q.
    yaw = atan2(sβ·sγ, cγ + cβ) (paper eq. 7), x = h(u_x − v_y)/2, y = −h·u_y (the README's Conventions),
    s_i = P_iz − sqrt(l² − (ρ_i − g)²) with ρ_i = e_i·P_i.
    """
    yaw = math.atan2(math.sin(pitch) * math.sin(roll), math.cos(roll) + math.cos(pitch))
    r = rotation(roll, pitch, yaw)
    x = 0.5 * h * (r[0, 0] - r[1, 1])
    y = -h * r[1, 0]
    pose6[0] = x
    pose6[1] = y
    pose6[2] = z
    pose6[3] = roll
    pose6[4] = pitch
    pose6[5] = yaw
    ok = True
    for i in range(3):
        ax = h * (r[0, 0] * COS[i] + r[0, 1] * SIN[i])
        ay = h * (r[1, 0] * COS[i] + r[1, 1] * SIN[i])
        az = h * (r[2, 0] * COS[i] + r[2, 1] * SIN[i])
        px, py, pz = x + ax, y + ay, z + az
        joints[i, 0] = px
        joints[i, 1] = py
        joints[i, 2] = pz
        rho = COS[i] * px + SIN[i] * py
        rad = l * l - (rho - g) * (rho - g)
        if not rad > 0.0:
            ok = False
            s[i] = math.nan
            q[i] = math.nan
            continue
        rise = math.sqrt(rad)
        s[i] = pz - rise
        q[i] = math.atan2(-rise, g - rho)
    return ok


@njit(**_JIT)
def ik_batch(poses: np.ndarray, g: float, h: float, l: float, pose6: np.ndarray,
             joints: np.ndarray, s: np.ndarray, q: np.ndarray, ok: np.ndarray) -> None:
    """`ik_into` over an (N, 3) array of (heave, roll, pitch)."""
    for k in range(poses.shape[0]):
        ok[k] = ik_into(poses[k, 0], poses[k, 1], poses[k, 2], g, h, l,
                        pose6[k], joints[k], s[k], q[k])


@njit(**_JIT)
def joints_from_rods(s: np.ndarray, q: np.ndarray, g: float, l: float, joints: np.ndarray) -> None:
    """Spherical-joint positions P_i = (g − l·cos q_i)·e_i + (s_i − l·sin q_i)·z."""
    for i in range(3):
        rho = g - l * math.cos(q[i])
        joints[i, 0] = rho * COS[i]
        joints[i, 1] = rho * SIN[i]
        joints[i, 2] = s[i] - l * math.sin(q[i])


@njit(**_JIT)
def _residual(joints: np.ndarray, lm: float, f: np.ndarray, dist: np.ndarray) -> float:
    """Paper eqs. 1–3: f_k = ||P_i − P_j|| − l_m for the pairs (1,2), (1,3), (2,3)."""
    total = 0.0
    for k in range(3):
        i = 0 if k < 2 else 1
        j = 1 if k == 0 else 2
        dx = joints[i, 0] - joints[j, 0]
        dy = joints[i, 1] - joints[j, 1]
        dz = joints[i, 2] - joints[j, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        dist[k] = d
        f[k] = d - lm
        total += f[k] * f[k]
    return math.sqrt(total)


@njit(**_JIT)
def solve3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> float:
    """Solve a·x = b (3×3) by Cramer's rule; returns det(a) (0 leaves out untouched)."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    if det == 0.0:
        return det
    inv = 1.0 / det
    c10 = a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]
    c11 = a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]
    c12 = a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]
    c20 = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
    c21 = a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]
    c22 = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    b0, b1, b2 = b[0], b[1], b[2]
    out[0] = (c00 * b0 + c10 * b1 + c20 * b2) * inv
    out[1] = (c01 * b0 + c11 * b1 + c21 * b2) * inv
    out[2] = (c02 * b0 + c12 * b1 + c22 * b2) * inv
    return det


@njit(**_JIT)
def inverse3(a: np.ndarray, out: np.ndarray) -> float:
    """out = a⁻¹ (3×3, adjugate); returns det(a)."""
    det = (a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
           - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
           + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))
    if det == 0.0:
        return det
    inv = 1.0 / det
    out[0, 0] = (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]) * inv
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv
    out[1, 0] = (a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]) * inv
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv
    out[2, 0] = (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]) * inv
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv
    return det


@njit(**_JIT)
def fk_newton(s: np.ndarray, q: np.ndarray, g: float, h: float, l: float, tol: float,
              max_iter: int, joints: np.ndarray, f: np.ndarray) -> tuple[int, float, int]:
    """Newton–Raphson on the rod angles (paper eq. 4), q updated in place from its guess.

    Returns (iterations, residual ||f|| [m], status) with status 0 converged,
    1 not converged in max_iter, 2 singular Newton Jacobian, 3 non-finite.
    """
    lm = math.sqrt(3.0) * h
    jac = np.empty((3, 3))
    dist = np.empty(3)
    step = np.empty(3)
    dp = np.empty((3, 3))
    for it in range(max_iter + 1):
        joints_from_rods(s, q, g, l, joints)
        res = _residual(joints, lm, f, dist)
        if not math.isfinite(res):
            return it, res, 3
        if res < tol:
            return it, res, 0
        if it == max_iter:
            return it, res, 1
        for i in range(3):
            sq, cq = math.sin(q[i]), math.cos(q[i])
            dp[i, 0] = l * sq * COS[i]
            dp[i, 1] = l * sq * SIN[i]
            dp[i, 2] = -l * cq
        for k in range(3):
            i = 0 if k < 2 else 1
            j = 1 if k == 0 else 2
            for m in range(3):
                jac[k, m] = 0.0
            di = 0.0
            dj = 0.0
            for c in range(3):
                diff = joints[i, c] - joints[j, c]
                di += diff * dp[i, c]
                dj -= diff * dp[j, c]
            jac[k, i] = di / dist[k]
            jac[k, j] = dj / dist[k]
        det = solve3(jac, f, step)
        # The Jacobian's entries are O(l) [m/rad]; a determinant below 1e-10·l³ means the
        # mechanism is at a singular configuration, where Newton would return garbage.
        if abs(det) < 1e-10 * l * l * l or not math.isfinite(det):
            return it, res, 2
        for i in range(3):
            q[i] -= step[i]
    return max_iter, math.nan, 1


@njit(**_JIT)
def pose_from_joints(joints: np.ndarray, pose6: np.ndarray) -> None:
    """Platform pose (x, y, z, roll, pitch, yaw) from its three joint points (paper eq. 5).

    The origin is the joints' centroid; x_p points to joint 1, z_p is the normal of the
    joints' plane, y_p = z_p × x_p.
    """
    cx = (joints[0, 0] + joints[1, 0] + joints[2, 0]) / 3.0
    cy = (joints[0, 1] + joints[1, 1] + joints[2, 1]) / 3.0
    cz = (joints[0, 2] + joints[1, 2] + joints[2, 2]) / 3.0
    ux, uy, uz = joints[0, 0] - cx, joints[0, 1] - cy, joints[0, 2] - cz
    nu = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / nu, uy / nu, uz / nu
    ax, ay, az = joints[1, 0] - joints[0, 0], joints[1, 1] - joints[0, 1], joints[1, 2] - joints[0, 2]
    bx, by, bz = joints[2, 0] - joints[0, 0], joints[2, 1] - joints[0, 1], joints[2, 2] - joints[0, 2]
    wx, wy, wz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    nw = math.sqrt(wx * wx + wy * wy + wz * wz)
    wx, wy, wz = wx / nw, wy / nw, wz / nw
    vz = wx * uy - wy * ux  # z component of y_p = z_p × x_p (R21); roll needs only it
    pose6[0] = cx
    pose6[1] = cy
    pose6[2] = cz
    pose6[3] = math.atan2(vz, wz)                           # roll  = atan2(R21, R22)
    pose6[4] = math.atan2(-uz, math.sqrt(ux * ux + uy * uy))  # pitch = −asin(R20)
    pose6[5] = math.atan2(uy, ux)                           # yaw   = atan2(R10, R00)


@njit(**_JIT)
def _cross(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> tuple[float, float, float]:
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(**_JIT)
def jacobians(pose6: np.ndarray, s: np.ndarray, g: float, h: float, l: float,
              jinv: np.ndarray, dmap: np.ndarray, cdep_inv: np.ndarray,
              jdep: np.ndarray, cols: np.ndarray) -> float:
    """Velocity problem at a pose: ṡ = jinv·Ẋ_ind and Ẋ_dep = dmap·Ẋ_ind.

    With a_i = R·h·e_i and Ṗ_i = ṗ + ω × a_i, the leg-plane constraints t_i·Ṗ_i = 0 and the
    rod-length condition r_i·(Ṗ_i − ṡ_i·z) = 0 (r_i = P_i − B_i, w_i = r_i·z) give
    C_ind·Ẋ_ind + C_dep·Ẋ_dep = 0 and ṡ_i = (r_i·Ṗ_i)/w_i. Also fills C_dep⁻¹, the
    actuation rows for the dependent coordinates (jdep) and the six velocity columns
    of each leg's joint (cols[i, k, :] = ∂Ṗ_i/∂Ẋ_k, k over z, γ, β, x, y, α), which the
    acceleration bias reuses. Returns det(C_dep) (0: constraint singularity).
    """
    r = rotation(pose6[3], pose6[4], pose6[5])
    sa, ca = math.sin(pose6[5]), math.cos(pose6[5])
    ux, uy, uz = r[0, 0], r[1, 0], r[2, 0]
    ebx, eby = -sa, ca
    cind = np.empty((3, 3))
    cdep = np.empty((3, 3))
    jind = np.empty((3, 3))
    for i in range(3):
        ax = h * (r[0, 0] * COS[i] + r[0, 1] * SIN[i])
        ay = h * (r[1, 0] * COS[i] + r[1, 1] * SIN[i])
        az = h * (r[2, 0] * COS[i] + r[2, 1] * SIN[i])
        rx = pose6[0] + ax - g * COS[i]
        ry = pose6[1] + ay - g * SIN[i]
        rz = pose6[2] + az - s[i]
        c = _cross(ux, uy, uz, ax, ay, az)
        cols[i, 1, 0], cols[i, 1, 1], cols[i, 1, 2] = c[0], c[1], c[2]
        c = _cross(ebx, eby, 0.0, ax, ay, az)
        cols[i, 2, 0], cols[i, 2, 1], cols[i, 2, 2] = c[0], c[1], c[2]
        c = _cross(0.0, 0.0, 1.0, ax, ay, az)
        cols[i, 5, 0], cols[i, 5, 1], cols[i, 5, 2] = c[0], c[1], c[2]
        for k in (0, 3, 4):
            cols[i, k, 0] = 0.0
            cols[i, k, 1] = 0.0
            cols[i, k, 2] = 0.0
        cols[i, 0, 2] = 1.0
        cols[i, 3, 0] = 1.0
        cols[i, 4, 1] = 1.0
        tx, ty = -SIN[i], COS[i]
        for k in range(3):
            cind[i, k] = tx * cols[i, k, 0] + ty * cols[i, k, 1]
            cdep[i, k] = tx * cols[i, 3 + k, 0] + ty * cols[i, 3 + k, 1]
            jind[i, k] = (rx * cols[i, k, 0] + ry * cols[i, k, 1] + rz * cols[i, k, 2]) / rz
            jdep[i, k] = (rx * cols[i, 3 + k, 0] + ry * cols[i, 3 + k, 1] + rz * cols[i, 3 + k, 2]) / rz
    det = inverse3(cdep, cdep_inv)
    if det == 0.0:
        return det
    for a in range(3):
        for b in range(3):
            acc = 0.0
            for m in range(3):
                acc -= cdep_inv[a, m] * cind[m, b]
            dmap[a, b] = acc
    for a in range(3):
        for b in range(3):
            acc = jind[a, b]
            for m in range(3):
                acc += jdep[a, m] * dmap[m, b]
            jinv[a, b] = acc
    return det


@njit(**_JIT)
def motion(pose6: np.ndarray, s: np.ndarray, xd_ind: np.ndarray, xdd_ind: np.ndarray,
           g: float, h: float, l: float, jinv: np.ndarray, dmap: np.ndarray,
           cdep_inv: np.ndarray, jdep: np.ndarray, cols: np.ndarray,
           xd: np.ndarray, xdd: np.ndarray, sd: np.ndarray, sdd: np.ndarray,
           sbias: np.ndarray, pd: np.ndarray, pdd: np.ndarray) -> None:
    """Velocities and accelerations of every coordinate from the task-space rates.

    Call after `jacobians` at the same pose. From Ẋ_ind, Ẍ_ind fills the full rates
    Ẋ, Ẍ (x, y, z, roll, pitch, yaw order), slider rates ṡ, s̈, the slider
    velocity-product term sbias (s̈ = jinv·Ẍ_ind + sbias), and each joint's
    velocity Ṗ_i and acceleration P̈_i (rows of pd, pdd).

    P̈_i = p̈ + ω̇ × a_i + ω × (ω × a_i), ω̇ = E·Θ̈ + Ė·Θ̇; differentiating
    t_i·Ṗ_i = 0 and r_i·(Ṗ_i − ṡ_i z) = 0 once more gives
    s̈_i = (r_i·P̈_i + |Ṗ_i − ṡ_i z|²)/w_i.
    """
    r = rotation(pose6[3], pose6[4], pose6[5])
    sa, ca = math.sin(pose6[5]), math.cos(pose6[5])
    ux, uy, uz = r[0, 0], r[1, 0], r[2, 0]
    ebx, eby = -sa, ca
    # Ẋ in the order of `cols`: (z, γ, β, x, y, α).
    v6 = np.empty(6)
    for k in range(3):
        v6[k] = xd_ind[k]
        v6[3 + k] = dmap[k, 0] * xd_ind[0] + dmap[k, 1] * xd_ind[1] + dmap[k, 2] * xd_ind[2]
    gd, bd, ad = v6[1], v6[2], v6[5]
    wx = gd * ux + bd * ebx
    wy = gd * uy + bd * eby
    wz = gd * uz + ad
    # Ė·Θ̇ = γ̇ (α̇ z + β̇ e_β) × u + β̇ α̇ (z × e_β)
    ox, oy, oz = bd * ebx, bd * eby, ad
    c1 = _cross(ox, oy, oz, ux, uy, uz)
    c2 = _cross(0.0, 0.0, 1.0, ebx, eby, 0.0)
    edx = gd * c1[0] + bd * ad * c2[0]
    edy = gd * c1[1] + bd * ad * c2[1]
    edz = gd * c1[2] + bd * ad * c2[2]
    bias = np.empty((3, 3))
    cb = np.empty(3)
    for i in range(3):
        ax = h * (r[0, 0] * COS[i] + r[0, 1] * SIN[i])
        ay = h * (r[1, 0] * COS[i] + r[1, 1] * SIN[i])
        az = h * (r[2, 0] * COS[i] + r[2, 1] * SIN[i])
        t1 = _cross(edx, edy, edz, ax, ay, az)
        wa = _cross(wx, wy, wz, ax, ay, az)
        t2 = _cross(wx, wy, wz, wa[0], wa[1], wa[2])
        for c in range(3):
            bias[i, c] = (t1[0] + t2[0]) if c == 0 else ((t1[1] + t2[1]) if c == 1 else (t1[2] + t2[2]))
        for c in range(3):
            acc = 0.0
            for k in range(6):
                acc += cols[i, k, c] * v6[k]
            pd[i, c] = acc
        cb[i] = -SIN[i] * bias[i, 0] + COS[i] * bias[i, 1]
    # Ẍ_dep = dmap·Ẍ_ind − C_dep⁻¹·(t·b)
    a6 = np.empty(6)
    for k in range(3):
        a6[k] = xdd_ind[k]
    for k in range(3):
        acc = dmap[k, 0] * xdd_ind[0] + dmap[k, 1] * xdd_ind[1] + dmap[k, 2] * xdd_ind[2]
        dep = 0.0
        for m in range(3):
            dep += cdep_inv[k, m] * cb[m]
        a6[3 + k] = acc - dep
    for i in range(3):
        sd[i] = jinv[i, 0] * xd_ind[0] + jinv[i, 1] * xd_ind[1] + jinv[i, 2] * xd_ind[2]
    for i in range(3):
        rx = pose6[0] + h * (r[0, 0] * COS[i] + r[0, 1] * SIN[i]) - g * COS[i]
        ry = pose6[1] + h * (r[1, 0] * COS[i] + r[1, 1] * SIN[i]) - g * SIN[i]
        rz = pose6[2] + h * (r[2, 0] * COS[i] + r[2, 1] * SIN[i]) - s[i]
        rdx, rdy, rdz = pd[i, 0], pd[i, 1], pd[i, 2] - sd[i]
        dep_bias = 0.0
        for m in range(3):
            dep_bias -= jdep[i, m] * (a6[3 + m] - (dmap[m, 0] * xdd_ind[0] + dmap[m, 1] * xdd_ind[1]
                                                     + dmap[m, 2] * xdd_ind[2]))
        sbias[i] = -dep_bias + (rx * bias[i, 0] + ry * bias[i, 1] + rz * bias[i, 2]
                                + rdx * rdx + rdy * rdy + rdz * rdz) / rz
        sdd[i] = jinv[i, 0] * xdd_ind[0] + jinv[i, 1] * xdd_ind[1] + jinv[i, 2] * xdd_ind[2] + sbias[i]
        for c in range(3):
            acc = bias[i, c]
            for k in range(6):
                acc += cols[i, k, c] * a6[k]
            pdd[i, c] = acc
    # Reorder to (x, y, z, roll, pitch, yaw).
    xd[0], xd[1], xd[2], xd[3], xd[4], xd[5] = v6[3], v6[4], v6[0], v6[1], v6[2], v6[5]
    xdd[0], xdd[1], xdd[2], xdd[3], xdd[4], xdd[5] = a6[3], a6[4], a6[0], a6[1], a6[2], a6[5]


@njit(**_JIT)
def task_to_joint_batch(poses: np.ndarray, rates: np.ndarray, accels: np.ndarray, g: float,
                        h: float, l: float, pose6: np.ndarray, s: np.ndarray, sd: np.ndarray,
                        sdd: np.ndarray, ok: np.ndarray) -> None:
    """IK plus the exact velocity and acceleration problems over N task-space samples.

    Row k: (heave, roll, pitch), their rates and accelerations -> pose6, s, ṡ, s̈.
    ok[k] is False where the pose cannot be assembled or is singular (rows left NaN).
    """
    joints, q = np.empty((3, 3)), np.empty(3)
    jinv, dmap, cinv, jdep, cols = (np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)),
                                    np.empty((3, 3)), np.empty((3, 6, 3)))
    xd, xdd, sb = np.empty(6), np.empty(6), np.empty(3)
    pd, pdd = np.empty((3, 3)), np.empty((3, 3))
    for k in range(poses.shape[0]):
        good = ik_into(poses[k, 0], poses[k, 1], poses[k, 2], g, h, l, pose6[k], joints, s[k], q)
        if good:
            good = jacobians(pose6[k], s[k], g, h, l, jinv, dmap, cinv, jdep, cols) != 0.0
        if good:
            motion(pose6[k], s[k], rates[k], accels[k], g, h, l, jinv, dmap, cinv, jdep, cols,
                   xd, xdd, sd[k], sdd[k], sb, pd, pdd)
        else:
            for i in range(3):
                s[k, i] = math.nan
                sd[k, i] = math.nan
                sdd[k, i] = math.nan
        ok[k] = good
