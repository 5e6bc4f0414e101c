"""Compiled dynamics kernels (numba): kinematics at a state, Newton–Euler, regressor.

Everything here is allocation-free fixed-size arithmetic on caller-owned work arrays, so
that the simulator can run a whole control period (FK Newton, M, bias, integration) in one
compiled call. The public API is :mod:`server.model.dynamics`.

Work arrays:

* ``kin`` (NK, 6): the position-dependent quantities at one slider set (rows below); filled
  by :func:`kin_fill` after :func:`fk` has solved the rod angles.
* ``vel`` (NV, 3): the velocity-dependent quantities at one ṡ; filled by :func:`vel_fill`.

Twist of the platform: with a_i = P_i − p (p the platform origin) the leg-plane constraints
t_i·Ṗ_i = 0 and the rod-length constraints r_i·(Ṗ_i − ṡ_i z) = 0 (r_i = P_i − B_i) read
A·(ṗ, ω) = B·ṡ, A's rows (n, a_i × n) for n = t_i, r_i and B[3+i, i] = r_iz. Differentiating
once more gives A·(p̈, ω̇) = B·s̈ + β with β_i = −t_i·(ω×(ω×a_i)) and
β_{3+i} = −|Ṗ_i − ṡ_i z|² − r_i·(ω×(ω×a_i)). Rod angle rates follow from
Ṗ_i − ṡ_i z = l·q̇_i·d'_i (d'_i = ∂d_i/∂q_i = sin q_i·e_i − cos q_i·z).

Standard parameter vector Φ (see ``dynamics.STANDARD_PARAMETER_NAMES``): platform
(m, m·c [3], inertia about the platform origin in platform axes [6]); per leg slider mass,
rod mass, rod first moments along d and d', rod inertia about its revolute axis; per drive
reflected inertia, viscous and Coulomb friction.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from server.model._kernels import COS, SIN

__all__: list[str] = []  # implementation module

_JIT: dict[str, Any] = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
# Small helpers are inlined at numba-IR level: no call overhead or array refcounting.
_INLINE: dict[str, Any] = dict(_JIT, inline="always")

# -- parameter layout -------------------------------------------------------------------
P_M, P_MX, P_MY, P_MZ, P_IXX, P_IXY, P_IXZ, P_IYY, P_IYZ, P_IZZ = range(10)
LEG0 = 10      # + 5*i: slider.m, rod.m, rod.mx, rod.my, rod.Izz
DRV0 = 25      # + 3*i: drive.Ja, drive.fv, drive.fc
NPAR = 34

# -- rows of kin (NK, 6) ----------------------------------------------------------------
K_P = 0        # joints P_i (rows 0-2, cols 0-2)
K_A = 3        # a_i = P_i - p
K_D = 6        # rod directions d_i
K_DP = 9       # d'_i
K_R = 12       # rotation R (3 rows)
K_JV = 15      # J_v: p_dot = J_v s_dot
K_JW = 18      # J_w: omega = J_w s_dot
K_JQ = 21      # J_q: q_dot = J_q s_dot
K_ORG = 24     # platform origin p
K_CQ = 25      # cos q_i
K_SQ = 26      # sin q_i
K_Q = 27       # q_i
K_S = 28       # s_i
K_SCR = 29     # scratch rows 29-37
K_LU = 38      # block factors of A: A21⁻¹ | S⁻¹ (rows 38-40), P | Q (rows 41-43)
NK = 44

# -- rows of vel (NV, 3) ----------------------------------------------------------------
V_SD = 0       # s_dot
V_V = 1        # p_dot
V_W = 2        # omega
V_PD = 3       # P_i dot (rows 3-5)
V_QD = 6       # q_dot
V_AB = 7       # p_ddot at s_ddot = 0
V_WB = 8       # omega_dot at s_ddot = 0
V_QB = 9       # q_ddot at s_ddot = 0
V_SCR = 10     # scratch rows 10-11 (6 values)
NV = 12

# FK status codes (as in _kernels.fk_newton) plus a singular twist system.
FK_OK, FK_MAXITER, FK_SINGULAR, FK_NONFINITE, KIN_SINGULAR = 0, 1, 2, 3, 4


@njit(**_INLINE)
def _cross(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float
           ) -> tuple[float, float, float]:
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


_TRIG_REFRESH = 64  # incremental trig updates before an exact recomputation


@njit(**_JIT)
def init_kin(kin: np.ndarray) -> None:
    """Mark a fresh kin block: its stored cos/sin correspond to no angle yet."""
    for c in range(6):
        kin[K_Q, c] = math.nan
    kin[K_Q, 3] = 0.0


@njit(**_INLINE)
def _sync_trig(q: np.ndarray, kin: np.ndarray) -> None:
    """Bring the stored cos q_i, sin q_i to q.

    Trigonometry is the costliest part of an FK solve; Newton updates and predictor steps
    change q by δ < 1e-3 rad, for which the angle-addition formulas with 5th-order series of
    cos δ, sin δ are exact to rounding. After a bounded number of such updates the values
    are recomputed exactly, so rounding cannot accumulate.
    """
    n = kin[K_Q, 3]
    exact = n >= _TRIG_REFRESH
    changed = False
    for i in range(3):
        d = q[i] - kin[K_Q, i]
        if d == 0.0:
            continue
        changed = True
        if exact or not abs(d) < 1e-3:
            kin[K_CQ, i] = math.cos(q[i])
            kin[K_SQ, i] = math.sin(q[i])
        else:
            d2 = d * d
            cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 / 720.0))
            sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 / 120.0))
            c, s_ = kin[K_CQ, i], kin[K_SQ, i]
            kin[K_CQ, i] = c * cd - s_ * sd
            kin[K_SQ, i] = s_ * cd + c * sd
        kin[K_Q, i] = q[i]
    if changed:
        kin[K_Q, 3] = 0.0 if exact else n + 1.0


@njit(**_INLINE)
def _joints(s: np.ndarray, q: np.ndarray, g: float, l: float, kin: np.ndarray) -> None:
    """Joints P_i = (g − l·cos q_i)·e_i + (s_i − l·sin q_i)·z; stores cos q_i, sin q_i."""
    _sync_trig(q, kin)
    for i in range(3):
        rho = g - l * kin[K_CQ, i]
        kin[K_P + i, 0] = rho * COS[i]
        kin[K_P + i, 1] = rho * SIN[i]
        kin[K_P + i, 2] = s[i] - l * kin[K_SQ, i]


@njit(**_JIT)
def fk(s: np.ndarray, q: np.ndarray, g: float, h: float, l: float, tol: float,
       max_iter: int, kin: np.ndarray) -> tuple[int, int]:
    """Newton–Raphson on the rod angles (paper eqs. 1–4), q updated in place.

    The iteration of ``_kernels.fk_newton`` without heap allocation, square roots or (mostly)
    trigonometry: f_k = (|P_i − P_j|² − l_m²)/(2·l_m), which equals |P_i − P_j| − l_m to first
    order (same tolerance [m]). Returns (status, iterations); status as FK_* (0 converged).
    kin must have been through :func:`init_kin`.
    """
    lm = math.sqrt(3.0) * h
    lm2 = lm * lm
    inv = 0.5 / lm
    f = kin[K_SCR]
    step = kin[K_SCR + 2]
    for it in range(max_iter + 1):
        _joints(s, q, g, l, kin)
        total = 0.0
        for k in range(3):
            i = 0 if k < 2 else 1
            j = 1 if k == 0 else 2
            dx = kin[K_P + i, 0] - kin[K_P + j, 0]
            dy = kin[K_P + i, 1] - kin[K_P + j, 1]
            dz = kin[K_P + i, 2] - kin[K_P + j, 2]
            f[k] = (dx * dx + dy * dy + dz * dz - lm2) * inv
            total += f[k] * f[k]
        if not math.isfinite(total):
            return FK_NONFINITE, it
        if total < tol * tol:
            return FK_OK, it
        if it == max_iter:
            return FK_MAXITER, it
        # Newton Jacobian (rows 32-34), joint derivatives dP_i/dq_i (rows 35-37).
        for i in range(3):
            sq, cq = kin[K_SQ, i], kin[K_CQ, i]
            kin[K_SCR + 6 + i, 0] = l * sq * COS[i]
            kin[K_SCR + 6 + i, 1] = l * sq * SIN[i]
            kin[K_SCR + 6 + i, 2] = -l * cq
        for k in range(3):
            i = 0 if k < 2 else 1
            j = 1 if k == 0 else 2
            for m in range(3):
                kin[K_SCR + 3 + k, m] = 0.0
            di = 0.0
            dj = 0.0
            for c in range(3):
                diff = kin[K_P + i, c] - kin[K_P + j, c]
                di += diff * kin[K_SCR + 6 + i, c]
                dj -= diff * kin[K_SCR + 6 + j, c]
            kin[K_SCR + 3 + k, i] = di / lm
            kin[K_SCR + 3 + k, j] = dj / lm
        det = _solve3_rows(kin, K_SCR + 3, f, step)
        # Same singularity threshold as the kinematics module (entries are O(l) [m/rad]).
        if abs(det) < 1e-10 * l * l * l or not math.isfinite(det):
            return FK_SINGULAR, it
        for i in range(3):
            q[i] -= step[i]
    return FK_MAXITER, max_iter


@njit(**_INLINE)
def _solve3_rows(m: np.ndarray, r0: int, b: np.ndarray, out: np.ndarray) -> float:
    """Solve m[r0:r0+3, 0:3]·x = b by Cramer's rule; returns the determinant."""
    a00, a01, a02 = m[r0, 0], m[r0, 1], m[r0, 2]
    a10, a11, a12 = m[r0 + 1, 0], m[r0 + 1, 1], m[r0 + 1, 2]
    a20, a21, a22 = m[r0 + 2, 0], m[r0 + 2, 1], m[r0 + 2, 2]
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0:
        return det
    inv = 1.0 / det
    c10 = a02 * a21 - a01 * a22
    c11 = a00 * a22 - a02 * a20
    c12 = a01 * a20 - a00 * a21
    c20 = a01 * a12 - a02 * a11
    c21 = a02 * a10 - a00 * a12
    c22 = a00 * a11 - a01 * a10
    b0, b1, b2 = b[0], b[1], b[2]
    out[0] = (c00 * b0 + c10 * b1 + c20 * b2) * inv
    out[1] = (c01 * b0 + c11 * b1 + c21 * b2) * inv
    out[2] = (c02 * b0 + c12 * b1 + c22 * b2) * inv
    return det


@njit(**_INLINE)
def _inv3(m: np.ndarray, r0: int, c0: int, out: np.ndarray, o0: int, oc: int) -> float:
    """out[o0:o0+3, oc:oc+3] = m[r0:r0+3, c0:c0+3]⁻¹ (adjugate); returns the determinant."""
    a00, a01, a02 = m[r0, c0], m[r0, c0 + 1], m[r0, c0 + 2]
    a10, a11, a12 = m[r0 + 1, c0], m[r0 + 1, c0 + 1], m[r0 + 1, c0 + 2]
    a20, a21, a22 = m[r0 + 2, c0], m[r0 + 2, c0 + 1], m[r0 + 2, c0 + 2]
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        return 0.0
    inv = 1.0 / det
    out[o0, oc], out[o0 + 1, oc], out[o0 + 2, oc] = c00 * inv, c01 * inv, c02 * inv
    out[o0, oc + 1] = (a02 * a21 - a01 * a22) * inv
    out[o0 + 1, oc + 1] = (a00 * a22 - a02 * a20) * inv
    out[o0 + 2, oc + 1] = (a01 * a20 - a00 * a21) * inv
    out[o0, oc + 2] = (a01 * a12 - a02 * a11) * inv
    out[o0 + 1, oc + 2] = (a02 * a10 - a00 * a12) * inv
    out[o0 + 2, oc + 2] = (a00 * a11 - a01 * a10) * inv
    return det


@njit(**_INLINE)
def _twist_solve(kin: np.ndarray, x: np.ndarray) -> None:
    """x <- A⁻¹·x (x = (b1, b2), 6 values; the result is (v, ω)) by the block factors.

    ω = S⁻¹·(b1 − P·b2), v = A21⁻¹·b2 − Q·ω with P = A11·A21⁻¹, Q = A21⁻¹·A22,
    S = A12 − A11·Q (kin_fill stores A21⁻¹, S⁻¹, P, Q in the K_LU rows).
    """
    lu = K_LU
    b20, b21, b22 = x[3], x[4], x[5]
    y0 = x[0] - (kin[lu + 3, 0] * b20 + kin[lu + 3, 1] * b21 + kin[lu + 3, 2] * b22)
    y1 = x[1] - (kin[lu + 4, 0] * b20 + kin[lu + 4, 1] * b21 + kin[lu + 4, 2] * b22)
    y2 = x[2] - (kin[lu + 5, 0] * b20 + kin[lu + 5, 1] * b21 + kin[lu + 5, 2] * b22)
    w0 = kin[lu, 3] * y0 + kin[lu, 4] * y1 + kin[lu, 5] * y2
    w1 = kin[lu + 1, 3] * y0 + kin[lu + 1, 4] * y1 + kin[lu + 1, 5] * y2
    w2 = kin[lu + 2, 3] * y0 + kin[lu + 2, 4] * y1 + kin[lu + 2, 5] * y2
    for r in range(3):
        x[r] = (kin[lu + r, 0] * b20 + kin[lu + r, 1] * b21 + kin[lu + r, 2] * b22
                - (kin[lu + 3 + r, 3] * w0 + kin[lu + 3 + r, 4] * w1 + kin[lu + 3 + r, 5] * w2))
    x[3], x[4], x[5] = w0, w1, w2


@njit(**_JIT)
def kin_fill(s: np.ndarray, q: np.ndarray, g: float, h: float, l: float, kin: np.ndarray) -> int:
    """Every position-dependent quantity at (s, q); q must satisfy the closure (after fk).

    Returns 0, or KIN_SINGULAR when the twist system A is singular (constraint or
    actuation singularity).
    """
    _joints(s, q, g, l, kin)
    return kin_fill_joints(s, q, g, h, l, kin)


@njit(**_JIT)
def kin_fill_joints(s: np.ndarray, q: np.ndarray, g: float, h: float, l: float, kin: np.ndarray) -> int:
    """`kin_fill` when kin already holds P_i, cos q_i, sin q_i of q (right after `fk`)."""
    for c in range(3):
        kin[K_ORG, c] = (kin[K_P, c] + kin[K_P + 1, c] + kin[K_P + 2, c]) / 3.0
        kin[K_S, c] = s[c]
        kin[K_Q, c] = q[c]
    # Platform frame from its joints (pose_from_joints): x to joint 1, z normal to the plane.
    ux = kin[K_P, 0] - kin[K_ORG, 0]
    uy = kin[K_P, 1] - kin[K_ORG, 1]
    uz = kin[K_P, 2] - kin[K_ORG, 2]
    nu = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / nu, uy / nu, uz / nu
    wx, wy, wz = _cross(kin[K_P + 1, 0] - kin[K_P, 0], kin[K_P + 1, 1] - kin[K_P, 1],
                        kin[K_P + 1, 2] - kin[K_P, 2], kin[K_P + 2, 0] - kin[K_P, 0],
                        kin[K_P + 2, 1] - kin[K_P, 1], kin[K_P + 2, 2] - kin[K_P, 2])
    nw = math.sqrt(wx * wx + wy * wy + wz * wz)
    wx, wy, wz = wx / nw, wy / nw, wz / nw
    vx, vy, vz = _cross(wx, wy, wz, ux, uy, uz)
    kin[K_R, 0], kin[K_R + 1, 0], kin[K_R + 2, 0] = ux, uy, uz
    kin[K_R, 1], kin[K_R + 1, 1], kin[K_R + 2, 1] = vx, vy, vz
    kin[K_R, 2], kin[K_R + 1, 2], kin[K_R + 2, 2] = wx, wy, wz
    # Blocks of A in the scratch rows: A11 = (t_i) and A12 = (a_i × t_i) in rows 29-31,
    # A21 = (r_i) and A22 = (a_i × r_i) in rows 32-34 (columns 0-2 and 3-5).
    sc = K_SCR
    for i in range(3):
        cq, sq = kin[K_CQ, i], kin[K_SQ, i]
        for c in range(3):
            kin[K_A + i, c] = kin[K_P + i, c] - kin[K_ORG, c]
        kin[K_D + i, 0] = -cq * COS[i]
        kin[K_D + i, 1] = -cq * SIN[i]
        kin[K_D + i, 2] = -sq
        kin[K_DP + i, 0] = sq * COS[i]
        kin[K_DP + i, 1] = sq * SIN[i]
        kin[K_DP + i, 2] = -cq
        ax, ay, az = kin[K_A + i, 0], kin[K_A + i, 1], kin[K_A + i, 2]
        tx, ty = -SIN[i], COS[i]
        kin[sc + i, 0], kin[sc + i, 1], kin[sc + i, 2] = tx, ty, 0.0
        c0, c1, c2 = _cross(ax, ay, az, tx, ty, 0.0)
        kin[sc + i, 3], kin[sc + i, 4], kin[sc + i, 5] = c0, c1, c2
        rx, ry, rz = l * kin[K_D + i, 0], l * kin[K_D + i, 1], l * kin[K_D + i, 2]
        kin[sc + 3 + i, 0], kin[sc + 3 + i, 1], kin[sc + 3 + i, 2] = rx, ry, rz
        c0, c1, c2 = _cross(ax, ay, az, rx, ry, rz)
        kin[sc + 3 + i, 3], kin[sc + 3 + i, 4], kin[sc + 3 + i, 5] = c0, c1, c2
    # Block elimination on A21 (the rod vectors: invertible while the rods are neither all
    # horizontal nor all vertical, which the rod-angle range excludes) — branch-free and
    # cheaper than a pivoted 6×6 LU in the hot path.
    lu = K_LU
    det21 = _inv3(kin, sc + 3, 0, kin, lu, 0)
    if abs(det21) < 1e-12 * l * l * l:
        return KIN_SINGULAR
    for r in range(3):
        for c in range(3):
            p_rc = 0.0
            q_rc = 0.0
            for m in range(3):
                p_rc += kin[sc + r, m] * kin[lu + m, c]          # P = A11·A21⁻¹
                q_rc += kin[lu + r, m] * kin[sc + 3 + m, 3 + c]  # Q = A21⁻¹·A22
            kin[lu + 3 + r, c] = p_rc
            kin[lu + 3 + r, 3 + c] = q_rc
    for r in range(3):
        for c in range(3):
            acc = kin[sc + r, 3 + c]
            for m in range(3):
                acc -= kin[sc + r, m] * kin[lu + 3 + m, 3 + c]
            kin[sc + 6 + r, c] = acc                                 # S = A12 − A11·Q
    dets = _inv3(kin, sc + 6, 0, kin, lu, 3)
    if abs(dets) < 1e-12 * h * h * h:
        return KIN_SINGULAR
    # Twist Jacobian columns: A·x = B·e_k, B[3+k, k] = r_kz.
    x = kin[K_SCR]  # 6 values
    for k in range(3):
        for i in range(6):
            x[i] = 0.0
        x[3 + k] = l * kin[K_D + k, 2]
        _twist_solve(kin, x)
        for c in range(3):
            kin[K_JV + c, k] = x[c]
            kin[K_JW + c, k] = x[3 + c]
    # Rod rates: q̇_i = d'_i·(ṗ + ω × a_i − ṡ_i z)/l.
    for i in range(3):
        ax, ay, az = kin[K_A + i, 0], kin[K_A + i, 1], kin[K_A + i, 2]
        for k in range(3):
            wa = _cross(kin[K_JW, k], kin[K_JW + 1, k], kin[K_JW + 2, k], ax, ay, az)
            px = kin[K_JV, k] + wa[0]
            py = kin[K_JV + 1, k] + wa[1]
            pz = kin[K_JV + 2, k] + wa[2] - (1.0 if i == k else 0.0)
            kin[K_JQ + i, k] = (kin[K_DP + i, 0] * px + kin[K_DP + i, 1] * py
                                + kin[K_DP + i, 2] * pz) / l
    return 0


@njit(**_JIT)
def vel_fill(kin: np.ndarray, sd: np.ndarray, l: float, vel: np.ndarray) -> None:
    """Velocities at ṡ and the accelerations of every body at s̈ = 0 (velocity products)."""
    for c in range(3):
        vel[V_SD, c] = sd[c]
    for r in range(3):
        vel[V_V, r] = kin[K_JV + r, 0] * sd[0] + kin[K_JV + r, 1] * sd[1] + kin[K_JV + r, 2] * sd[2]
        vel[V_W, r] = kin[K_JW + r, 0] * sd[0] + kin[K_JW + r, 1] * sd[1] + kin[K_JW + r, 2] * sd[2]
        vel[V_QD, r] = kin[K_JQ + r, 0] * sd[0] + kin[K_JQ + r, 1] * sd[1] + kin[K_JQ + r, 2] * sd[2]
    wx, wy, wz = vel[V_W, 0], vel[V_W, 1], vel[V_W, 2]
    beta = kin[K_SCR]
    for i in range(3):
        ax, ay, az = kin[K_A + i, 0], kin[K_A + i, 1], kin[K_A + i, 2]
        wa = _cross(wx, wy, wz, ax, ay, az)
        vel[V_PD + i, 0] = vel[V_V, 0] + wa[0]
        vel[V_PD + i, 1] = vel[V_V, 1] + wa[1]
        vel[V_PD + i, 2] = vel[V_V, 2] + wa[2]
        cx, cy, cz = _cross(wx, wy, wz, wa[0], wa[1], wa[2])
        beta[i] = -(-SIN[i] * cx + COS[i] * cy)
        rdx, rdy, rdz = vel[V_PD + i, 0], vel[V_PD + i, 1], vel[V_PD + i, 2] - sd[i]
        beta[3 + i] = -(rdx * rdx + rdy * rdy + rdz * rdz) - l * (
            kin[K_D + i, 0] * cx + kin[K_D + i, 1] * cy + kin[K_D + i, 2] * cz)
    _twist_solve(kin, beta)
    for c in range(3):
        vel[V_AB, c] = beta[c]
        vel[V_WB, c] = beta[3 + c]
    for i in range(3):
        ax, ay, az = kin[K_A + i, 0], kin[K_A + i, 1], kin[K_A + i, 2]
        t1 = _cross(vel[V_WB, 0], vel[V_WB, 1], vel[V_WB, 2], ax, ay, az)
        wa = _cross(wx, wy, wz, ax, ay, az)
        t2 = _cross(wx, wy, wz, wa[0], wa[1], wa[2])
        acc = 0.0
        for c in range(3):
            acc += kin[K_DP + i, c] * (vel[V_AB, c] + t1[c] + t2[c])
        vel[V_QB, i] = acc / l


@njit(**_JIT)
def vel_zero(vel: np.ndarray) -> None:
    """The velocity block of a state at rest."""
    for r in range(NV):
        for c in range(3):
            vel[r, c] = 0.0


@njit(**_INLINE)
def _accels(kin: np.ndarray, vel: np.ndarray, sdd: np.ndarray, grav: float, out: np.ndarray) -> None:
    """Rows of out (4, 3): p̈ + g·z, ω̇, q̈, (unused) at the accelerations s̈."""
    for r in range(3):
        out[0, r] = (kin[K_JV + r, 0] * sdd[0] + kin[K_JV + r, 1] * sdd[1]
                     + kin[K_JV + r, 2] * sdd[2] + vel[V_AB, r])
        out[1, r] = (kin[K_JW + r, 0] * sdd[0] + kin[K_JW + r, 1] * sdd[1]
                     + kin[K_JW + r, 2] * sdd[2] + vel[V_WB, r])
        out[2, r] = (kin[K_JQ + r, 0] * sdd[0] + kin[K_JQ + r, 1] * sdd[1]
                     + kin[K_JQ + r, 2] * sdd[2] + vel[V_QB, r])
    out[0, 2] += grav


@njit(**_INLINE)
def _to_local(kin: np.ndarray, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Rᵀ·(x, y, z): a base-frame vector in platform axes."""
    return (kin[K_R, 0] * x + kin[K_R + 1, 0] * y + kin[K_R + 2, 0] * z,
            kin[K_R, 1] * x + kin[K_R + 1, 1] * y + kin[K_R + 2, 1] * z,
            kin[K_R, 2] * x + kin[K_R + 1, 2] * y + kin[K_R + 2, 2] * z)


@njit(**_INLINE)
def _project(kin: np.ndarray, f0: float, f1: float, f2: float, n0: float, n1: float,
             n2: float) -> tuple[float, float, float]:
    """J_vᵀ·R·f' + J_ωᵀ·R·n': slider forces of a platform wrench (f', n') in platform axes."""
    fx = kin[K_R, 0] * f0 + kin[K_R, 1] * f1 + kin[K_R, 2] * f2
    fy = kin[K_R + 1, 0] * f0 + kin[K_R + 1, 1] * f1 + kin[K_R + 1, 2] * f2
    fz = kin[K_R + 2, 0] * f0 + kin[K_R + 2, 1] * f1 + kin[K_R + 2, 2] * f2
    nx = kin[K_R, 0] * n0 + kin[K_R, 1] * n1 + kin[K_R, 2] * n2
    ny = kin[K_R + 1, 0] * n0 + kin[K_R + 1, 1] * n1 + kin[K_R + 1, 2] * n2
    nz = kin[K_R + 2, 0] * n0 + kin[K_R + 2, 1] * n1 + kin[K_R + 2, 2] * n2
    out0 = (kin[K_JV, 0] * fx + kin[K_JV + 1, 0] * fy + kin[K_JV + 2, 0] * fz
            + kin[K_JW, 0] * nx + kin[K_JW + 1, 0] * ny + kin[K_JW + 2, 0] * nz)
    out1 = (kin[K_JV, 1] * fx + kin[K_JV + 1, 1] * fy + kin[K_JV + 2, 1] * fz
            + kin[K_JW, 1] * nx + kin[K_JW + 1, 1] * ny + kin[K_JW + 2, 1] * nz)
    out2 = (kin[K_JV, 2] * fx + kin[K_JV + 1, 2] * fy + kin[K_JV + 2, 2] * fz
            + kin[K_JW, 2] * nx + kin[K_JW + 1, 2] * ny + kin[K_JW + 2, 2] * nz)
    return out0, out1, out2


@njit(**_INLINE)
def _put(out: np.ndarray, row0: int, col: int, v: tuple[float, float, float]) -> None:
    out[row0, col] += v[0]
    out[row0 + 1, col] += v[1]
    out[row0 + 2, col] += v[2]


@njit(**_JIT)
def inverse_dynamics(kin: np.ndarray, vel: np.ndarray, phi: np.ndarray, sdd: np.ndarray,
                     grav: float, friction: bool, acc: np.ndarray, out: np.ndarray) -> None:
    """F = M·s̈ + c + G (+ friction) by Newton–Euler with the parameters Φ (eqs. 11–12).

    Platform: f' = m·a' + ω̇'×mc + ω'×(ω'×mc), n' = I_o·ω̇' + ω'×(I_o·ω') + mc×a' in
    platform axes (a' = Rᵀ(p̈ + g z)), projected by the twist Jacobian. Rod i from its
    Lagrangian T = ½m·ṡ² + k(q)·ṡ·q̇ + ½I_zz·q̇², k = −mx·cos q + my·sin q:
    Q_s = m·s̈ + k·q̈ + k'·q̇² + g·m, Q_q = k·(s̈ + g) + I_zz·q̈, projected by J_q.
    ``out`` (3,) receives F; ``acc`` (4, 3) is scratch (rows 0-2 used).
    """
    _accels(kin, vel, sdd, grav, acc)
    a0, a1, a2 = _to_local(kin, acc[0, 0], acc[0, 1], acc[0, 2])
    d0, d1, d2 = _to_local(kin, acc[1, 0], acc[1, 1], acc[1, 2])
    w0, w1, w2 = _to_local(kin, vel[V_W, 0], vel[V_W, 1], vel[V_W, 2])
    m = phi[P_M]
    cx, cy, cz = phi[P_MX], phi[P_MY], phi[P_MZ]
    ixx, ixy, ixz, iyy, iyz, izz = (phi[P_IXX], phi[P_IXY], phi[P_IXZ], phi[P_IYY],
                                    phi[P_IYZ], phi[P_IZZ])
    t1 = _cross(d0, d1, d2, cx, cy, cz)
    wc = _cross(w0, w1, w2, cx, cy, cz)
    t2 = _cross(w0, w1, w2, wc[0], wc[1], wc[2])
    iw0 = ixx * w0 + ixy * w1 + ixz * w2
    iw1 = ixy * w0 + iyy * w1 + iyz * w2
    iw2 = ixz * w0 + iyz * w1 + izz * w2
    gy = _cross(w0, w1, w2, iw0, iw1, iw2)
    ca = _cross(cx, cy, cz, a0, a1, a2)
    fp = _project(kin, m * a0 + t1[0] + t2[0], m * a1 + t1[1] + t2[1], m * a2 + t1[2] + t2[2],
                  ixx * d0 + ixy * d1 + ixz * d2 + gy[0] + ca[0],
                  ixy * d0 + iyy * d1 + iyz * d2 + gy[1] + ca[1],
                  ixz * d0 + iyz * d1 + izz * d2 + gy[2] + ca[2])
    out[0], out[1], out[2] = fp[0], fp[1], fp[2]
    for i in range(3):
        b = LEG0 + 5 * i
        mass = phi[b] + phi[b + 1]
        mx, my, jzz = phi[b + 2], phi[b + 3], phi[b + 4]
        cq, sq = kin[K_CQ, i], kin[K_SQ, i]
        kq = -mx * cq + my * sq
        kp = mx * sq + my * cq
        qd, qdd = vel[V_QD, i], acc[2, i]
        out[i] += (mass + phi[DRV0 + 3 * i]) * sdd[i] + kq * qdd + kp * qd * qd + grav * mass
        qq = kq * (sdd[i] + grav) + jzz * qdd
        for k in range(3):
            out[k] += kin[K_JQ + i, k] * qq
        if friction:
            v = vel[V_SD, i]
            sign = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
            out[i] += phi[DRV0 + 3 * i + 1] * v + phi[DRV0 + 3 * i + 2] * sign


@njit(**_JIT)
def regressor(kin: np.ndarray, vel: np.ndarray, sdd: np.ndarray, grav: float,
              acc: np.ndarray, out: np.ndarray, row0: int) -> None:
    """K(s, ṡ, s̈) with K·Φ = F (eq. 12) into out[row0:row0+3, :NPAR]; friction included.

    Column j is the Newton–Euler force of a body whose only nonzero parameter is Φ_j = 1.
    """
    _accels(kin, vel, sdd, grav, acc)
    for r in range(3):
        for c in range(NPAR):
            out[row0 + r, c] = 0.0
    a0, a1, a2 = _to_local(kin, acc[0, 0], acc[0, 1], acc[0, 2])
    d0, d1, d2 = _to_local(kin, acc[1, 0], acc[1, 1], acc[1, 2])
    w0, w1, w2 = _to_local(kin, vel[V_W, 0], vel[V_W, 1], vel[V_W, 2])
    _put(out, row0, P_M, _project(kin, a0, a1, a2, 0.0, 0.0, 0.0))
    for j in range(3):
        ex = 1.0 if j == 0 else 0.0
        ey = 1.0 if j == 1 else 0.0
        ez = 1.0 if j == 2 else 0.0
        t1 = _cross(d0, d1, d2, ex, ey, ez)
        wc = _cross(w0, w1, w2, ex, ey, ez)
        t2 = _cross(w0, w1, w2, wc[0], wc[1], wc[2])
        ca = _cross(ex, ey, ez, a0, a1, a2)
        _put(out, row0, P_MX + j, _project(kin, t1[0] + t2[0], t1[1] + t2[1], t1[2] + t2[2],
                                           ca[0], ca[1], ca[2]))
    # Inertia columns: n' = E·ω̇' + ω'×(E·ω') for the unit symmetric tensors E of
    # Ixx, Ixy, Ixz, Iyy, Iyz, Izz.
    _inertia_column(kin, out, row0, P_IXX, d0, 0.0, 0.0, w0, 0.0, 0.0, w0, w1, w2)
    _inertia_column(kin, out, row0, P_IXY, d1, d0, 0.0, w1, w0, 0.0, w0, w1, w2)
    _inertia_column(kin, out, row0, P_IXZ, d2, 0.0, d0, w2, 0.0, w0, w0, w1, w2)
    _inertia_column(kin, out, row0, P_IYY, 0.0, d1, 0.0, 0.0, w1, 0.0, w0, w1, w2)
    _inertia_column(kin, out, row0, P_IYZ, 0.0, d2, d1, 0.0, w2, w1, w0, w1, w2)
    _inertia_column(kin, out, row0, P_IZZ, 0.0, 0.0, d2, 0.0, 0.0, w2, w0, w1, w2)
    for i in range(3):
        b = LEG0 + 5 * i
        cq, sq = kin[K_CQ, i], kin[K_SQ, i]
        qd, qdd = vel[V_QD, i], acc[2, i]
        lift = sdd[i] + grav
        out[row0 + i, b] = lift
        out[row0 + i, b + 1] = lift
        # mx: k = −cos q, k' = sin q;  my: k = sin q, k' = cos q;  Izz: Q_q = q̈.
        out[row0 + i, b + 2] += -cq * qdd + sq * qd * qd
        out[row0 + i, b + 3] += sq * qdd + cq * qd * qd
        for k in range(3):
            jq = kin[K_JQ + i, k]
            out[row0 + k, b + 2] += jq * (-cq * lift)
            out[row0 + k, b + 3] += jq * (sq * lift)
            out[row0 + k, b + 4] += jq * qdd
        v = vel[V_SD, i]
        d = DRV0 + 3 * i
        out[row0 + i, d] = sdd[i]
        out[row0 + i, d + 1] = v
        out[row0 + i, d + 2] = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@njit(**_JIT)
def _inertia_column(kin: np.ndarray, out: np.ndarray, row0: int, col: int, ed0: float,
                    ed1: float, ed2: float, ew0: float, ew1: float, ew2: float, w0: float,
                    w1: float, w2: float) -> None:
    """Column of one inertia entry: n' = E·ω̇' + ω'×(E·ω') with E·ω̇' = ed, E·ω' = ew."""
    gy = _cross(w0, w1, w2, ew0, ew1, ew2)
    _put(out, row0, col, _project(kin, 0.0, 0.0, 0.0, ed0 + gy[0], ed1 + gy[1], ed2 + gy[2]))


@njit(**_JIT)
def mass_matrix(kin: np.ndarray, phi: np.ndarray, acc: np.ndarray, vel0: np.ndarray,
                out: np.ndarray) -> None:
    """M(s) (eqs. 14–17) from the kinetic energy T = ½ṡᵀMṡ of every body.

    Platform, with the local twist Jacobians J'_v = RᵀJ_v, J'_ω = RᵀJ_ω and H = [m·c]×:
    M_p = m·J'_vᵀJ'_v + J'_ωᵀ·H·J'_v − J'_vᵀ·H·J'_ω + J'_ωᵀ·I_o·J'_ω. Rod i:
    (m_s + m_r + Ja)·e_i e_iᵀ + k(q_i)·(e_i j_iᵀ + j_i e_iᵀ) + I_zz·j_i j_iᵀ, j_i = J_q[i].
    Equal to the columns of the Newton–Euler pass at s̈ = e_k (tested); ``acc`` and
    ``vel0`` are unused (kept for a uniform signature). out is (3, ≥3).
    """
    jv = kin[K_SCR + 2:K_SCR + 5]  # J'_v rows (scratch)
    jw = kin[K_SCR + 5:K_SCR + 8]  # J'_ω rows
    for r in range(3):
        for k in range(3):
            jv[r, k] = (kin[K_R, r] * kin[K_JV, k] + kin[K_R + 1, r] * kin[K_JV + 1, k]
                        + kin[K_R + 2, r] * kin[K_JV + 2, k])
            jw[r, k] = (kin[K_R, r] * kin[K_JW, k] + kin[K_R + 1, r] * kin[K_JW + 1, k]
                        + kin[K_R + 2, r] * kin[K_JW + 2, k])
    m = phi[P_M]
    hx, hy, hz = phi[P_MX], phi[P_MY], phi[P_MZ]
    ixx, ixy, ixz, iyy, iyz, izz = (phi[P_IXX], phi[P_IXY], phi[P_IXZ], phi[P_IYY],
                                    phi[P_IYZ], phi[P_IZZ])
    for k in range(3):
        # H·J'_v[:, k] = h × v_k and I·J'_ω[:, k]
        hv = _cross(hx, hy, hz, jv[0, k], jv[1, k], jv[2, k])
        hw = _cross(hx, hy, hz, jw[0, k], jw[1, k], jw[2, k])
        iw0 = ixx * jw[0, k] + ixy * jw[1, k] + ixz * jw[2, k]
        iw1 = ixy * jw[0, k] + iyy * jw[1, k] + iyz * jw[2, k]
        iw2 = ixz * jw[0, k] + iyz * jw[1, k] + izz * jw[2, k]
        for j in range(k + 1):
            v = m * (jv[0, j] * jv[0, k] + jv[1, j] * jv[1, k] + jv[2, j] * jv[2, k])
            v += jw[0, j] * hv[0] + jw[1, j] * hv[1] + jw[2, j] * hv[2]
            v -= jv[0, j] * hw[0] + jv[1, j] * hw[1] + jv[2, j] * hw[2]
            v += jw[0, j] * iw0 + jw[1, j] * iw1 + jw[2, j] * iw2
            out[j, k] = v
    for i in range(3):
        b = LEG0 + 5 * i
        kq = -phi[b + 2] * kin[K_CQ, i] + phi[b + 3] * kin[K_SQ, i]
        jzz = phi[b + 4]
        for k in range(3):
            jk = kin[K_JQ + i, k]
            for j in range(k + 1):
                out[j, k] += jzz * kin[K_JQ + i, j] * jk
            if i <= k:
                out[i, k] += kq * jk
            if k <= i:
                out[k, i] += kq * jk
        out[i, i] += phi[b] + phi[b + 1] + phi[DRV0 + 3 * i]
    for k in range(3):
        for j in range(k):
            out[k, j] = out[j, k]


@njit(**_JIT)
def potential(kin: np.ndarray, phi: np.ndarray, grav: float) -> float:
    """Gravitational potential energy V = g·Σ m_b·z_b [J] (reference: z = 0)."""
    cz = kin[K_R + 2, 0] * phi[P_MX] + kin[K_R + 2, 1] * phi[P_MY] + kin[K_R + 2, 2] * phi[P_MZ]
    v = phi[P_M] * kin[K_ORG, 2] + cz
    for i in range(3):
        b = LEG0 + 5 * i
        v += ((phi[b] + phi[b + 1]) * kin[K_S, i] - phi[b + 2] * kin[K_SQ, i]
              - phi[b + 3] * kin[K_CQ, i])
    return grav * v
