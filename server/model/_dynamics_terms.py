"""Compiled model-level dynamics: FK + M, C, G, friction in one call, by either route.

Routes (``ROUTE_*``): the direct Newton–Euler pass with the parameter vector Φ, or the
regressor route of the paper (eqs. 13–18): G = K(s, 0, 0)·Φ, M_i = K(s, 0, e_i)·Φ − G,
c(s, v) = K(s, v, 0)·Φ − G − friction(v). Both are exact; the tests check they agree.

The Christoffel form of C comes from polarising the velocity-product term c(s, v), a
quadratic form in v: B(x, y) = ½[c(x + y) − c(x) − c(y)] is the symmetric bilinear form
Σ_jk Γ_ijk·x_j·y_k of the Christoffel symbols Γ_ijk = ½(∂_k M_ij + ∂_j M_ik − ∂_i M_jk), so
C[:, j] = Σ_k ṡ_k·B(e_j, e_k) gives C·ṡ = c and Ṁ − 2C skew-symmetric.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from server.model import _dynamics_kernels as dynamics_kernels

__all__: list[str] = []  # implementation module

_JIT: dict[str, Any] = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")

ROUTE_DIRECT, ROUTE_REGRESSOR = 0, 1
BAD_INPUT = 5  # a non-finite velocity, acceleration or force (FK/KIN codes are 0-4)
COLD_Q = -2.0 * math.pi / 5.0

# Columns of the packed output of `terms`: M (0-2), C (3-5), G (6), friction (7), c = C·ṡ (8).
T_M, T_C, T_G, T_F, T_CV = 0, 3, 6, 7, 8
NT = 9


@njit(**dynamics_kernels._JIT)
def solve_state(s: np.ndarray, q: np.ndarray, geo: np.ndarray, kin: np.ndarray) -> int:
    """FK warm-started from q (cold −2π/5 if that fails), then every position quantity.

    geo = (g, h, l, gravity, tol, max_iter). Returns 0 or the FK / KIN status code.
    """
    g, h, l = geo[0], geo[1], geo[2]
    for i in range(3):
        if not (math.isfinite(s[i]) and math.isfinite(q[i])):
            return dynamics_kernels.FK_NONFINITE
    status, _ = dynamics_kernels.fk(s, q, g, h, l, geo[4], int(geo[5]), kin)
    if status != dynamics_kernels.FK_OK:
        for i in range(3):
            q[i] = COLD_Q
        status, _ = dynamics_kernels.fk(s, q, g, h, l, geo[4], int(geo[5]), kin)
        if status != dynamics_kernels.FK_OK:
            return status
    return dynamics_kernels.kin_fill_joints(s, q, g, h, l, kin)


@njit(**_JIT)
def _finite3(x: np.ndarray) -> bool:
    return math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2])


@njit(**_JIT)
def force(route: int, kin: np.ndarray, vel: np.ndarray, phi: np.ndarray, sdd: np.ndarray,
          grav: float, friction: bool, acc: np.ndarray, kbuf: np.ndarray, out: np.ndarray) -> None:
    """F(s, ṡ, s̈) by the chosen route into out (3,)."""
    if route == ROUTE_DIRECT:
        dynamics_kernels.inverse_dynamics(kin, vel, phi, sdd, grav, friction, acc, out)
        return
    dynamics_kernels.regressor(kin, vel, sdd, grav, acc, kbuf, 0)
    last = dynamics_kernels.NPAR if friction else dynamics_kernels.DRV0
    for r in range(3):
        acc_r = 0.0
        for c in range(last):
            acc_r += kbuf[r, c] * phi[c]
        if not friction:
            # Reflected inertias sit between the friction columns: keep them.
            for i in range(3):
                acc_r += kbuf[r, dynamics_kernels.DRV0 + 3 * i] * phi[dynamics_kernels.DRV0 + 3 * i]
        out[r] = acc_r


@njit(**_JIT)
def friction_force(phi: np.ndarray, sd: np.ndarray, out: np.ndarray) -> None:
    """Viscous + Coulomb friction at each slider, fv·ṡ + fc·sign(ṡ) [N]."""
    for i in range(3):
        v = sd[i]
        sign = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
        out[i] = phi[dynamics_kernels.DRV0 + 3 * i + 1] * v + phi[dynamics_kernels.DRV0 + 3 * i + 2] * sign


@njit(**_JIT)
def _velocity_products(route: int, kin: np.ndarray, vel: np.ndarray, phi: np.ndarray,
                       v: np.ndarray, l: float, acc: np.ndarray, kbuf: np.ndarray,
                       zero: np.ndarray, out: np.ndarray) -> None:
    """c(s, v) = F(s, v, 0) without gravity and friction (eq. 18)."""
    dynamics_kernels.vel_fill(kin, v, l, vel)
    force(route, kin, vel, phi, zero, 0.0, False, acc, kbuf, out)


@njit(**_JIT)
def terms(s: np.ndarray, q: np.ndarray, sd: np.ndarray, geo: np.ndarray, phi: np.ndarray,
          route: int, kin: np.ndarray, vel: np.ndarray, acc: np.ndarray, kbuf: np.ndarray,
          out: np.ndarray) -> int:
    """FK, then M, Christoffel C, G, friction and c = C·ṡ packed into out (3, NT)."""
    if not _finite3(sd):
        return BAD_INPUT
    status = solve_state(s, q, geo, kin)
    if status != 0:
        return status
    l, grav = geo[2], geo[3]
    zero = acc[3]
    tmp = kbuf[0, dynamics_kernels.NPAR:dynamics_kernels.NPAR + 3]
    for c in range(3):
        zero[c] = 0.0
    dynamics_kernels.vel_zero(vel)
    force(route, kin, vel, phi, zero, grav, False, acc, kbuf, tmp)
    for r in range(3):
        out[r, T_G] = tmp[r]
    mm = kbuf[:, dynamics_kernels.NPAR + 27:dynamics_kernels.NPAR + 30]
    _mass(route, kin, vel, phi, acc, kbuf, mm)
    for r in range(3):
        for c in range(3):
            # Symmetric to the last bit: controllers may rely on Mᵀ = M exactly.
            out[r, T_M + c] = 0.5 * (mm[r, c] + mm[c, r])
    e = kbuf[1, dynamics_kernels.NPAR:dynamics_kernels.NPAR + 3]
    # Polarisation: bil[j][k] = B(e_j, e_k) (3 diagonal + 3 mixed evaluations of c).
    bil = kbuf[2, dynamics_kernels.NPAR:dynamics_kernels.NPAR + 27]
    for j in range(3):
        for c in range(3):
            e[c] = 1.0 if c == j else 0.0
        _velocity_products(route, kin, vel, phi, e, l, acc, kbuf, zero, tmp)
        for r in range(3):
            bil[9 * j + 3 * j + r] = tmp[r]
    for j in range(3):
        for k in range(j + 1, 3):
            for c in range(3):
                e[c] = 1.0 if (c == j or c == k) else 0.0
            _velocity_products(route, kin, vel, phi, e, l, acc, kbuf, zero, tmp)
            for r in range(3):
                b = 0.5 * (tmp[r] - bil[9 * j + 3 * j + r] - bil[9 * k + 3 * k + r])
                bil[9 * j + 3 * k + r] = b
                bil[9 * k + 3 * j + r] = b
    for r in range(3):
        for j in range(3):
            acc_c = 0.0
            for k in range(3):
                acc_c += bil[9 * j + 3 * k + r] * sd[k]
            out[r, T_C + j] = acc_c
    for r in range(3):
        out[r, T_CV] = out[r, T_C] * sd[0] + out[r, T_C + 1] * sd[1] + out[r, T_C + 2] * sd[2]
    friction_force(phi, sd, tmp)
    for r in range(3):
        out[r, T_F] = tmp[r]
    return 0


@njit(**_JIT)
def inverse(s: np.ndarray, q: np.ndarray, sd: np.ndarray, sdd: np.ndarray, geo: np.ndarray,
            phi: np.ndarray, route: int, friction: bool, kin: np.ndarray, vel: np.ndarray,
            acc: np.ndarray, kbuf: np.ndarray, out: np.ndarray) -> int:
    """FK, then F = M·s̈ + c + G (+ friction) into out (3,) (eq. 11)."""
    if not (_finite3(sd) and _finite3(sdd)):
        return BAD_INPUT
    status = solve_state(s, q, geo, kin)
    if status != 0:
        return status
    dynamics_kernels.vel_fill(kin, sd, geo[2], vel)
    force(route, kin, vel, phi, sdd, geo[3], friction, acc, kbuf, out)
    return 0


@njit(**_JIT)
def forward(s: np.ndarray, q: np.ndarray, sd: np.ndarray, f: np.ndarray, geo: np.ndarray,
            phi: np.ndarray, route: int, friction: bool, kin: np.ndarray, vel: np.ndarray,
            acc: np.ndarray, kbuf: np.ndarray, mm: np.ndarray, out: np.ndarray) -> int:
    """FK, then s̈ = M⁻¹·(F − c − G − friction) into out (3,); mm (3, 4) scratch."""
    if not (_finite3(sd) and _finite3(f)):
        return BAD_INPUT
    status = solve_state(s, q, geo, kin)
    if status != 0:
        return status
    rhs = mm[:, 3]
    zero = acc[3]
    tmp = kbuf[1, dynamics_kernels.NPAR:dynamics_kernels.NPAR + 3]
    for c in range(3):
        zero[c] = 0.0
    dynamics_kernels.vel_fill(kin, sd, geo[2], vel)
    force(route, kin, vel, phi, zero, geo[3], friction, acc, kbuf, tmp)
    for r in range(3):
        rhs[r] = f[r] - tmp[r]
    _mass(route, kin, vel, phi, acc, kbuf, mm)
    det = dynamics_kernels._solve3_rows(mm, 0, rhs, out)
    if det == 0.0 or not math.isfinite(det):
        return dynamics_kernels.KIN_SINGULAR
    return 0


@njit(**_JIT)
def _mass(route: int, kin: np.ndarray, vel: np.ndarray, phi: np.ndarray, acc: np.ndarray,
          kbuf: np.ndarray, mm: np.ndarray) -> None:
    """M into mm[:, :3] by the route (eq. 14: M_k = K(s, 0, e_k)·Φ − G)."""
    dynamics_kernels.vel_zero(vel)
    if route == ROUTE_DIRECT:
        dynamics_kernels.mass_matrix(kin, phi, acc, vel, mm)
        return
    zero = acc[3]
    e = kbuf[0, dynamics_kernels.NPAR:dynamics_kernels.NPAR + 3]
    g0 = kbuf[1, dynamics_kernels.NPAR:dynamics_kernels.NPAR + 3]
    tmp = kbuf[2, dynamics_kernels.NPAR:dynamics_kernels.NPAR + 3]
    for c in range(3):
        zero[c] = 0.0
    force(route, kin, vel, phi, zero, 0.0, False, acc, kbuf, g0)
    for k in range(3):
        for c in range(3):
            e[c] = 1.0 if c == k else 0.0
        force(route, kin, vel, phi, e, 0.0, False, acc, kbuf, tmp)
        for r in range(3):
            mm[r, k] = tmp[r] - g0[r]


@njit(**_JIT)
def mass(s: np.ndarray, q: np.ndarray, geo: np.ndarray, phi: np.ndarray, route: int,
         kin: np.ndarray, vel: np.ndarray, acc: np.ndarray, kbuf: np.ndarray,
         out: np.ndarray) -> int:
    """FK, then M(s) into out (3, 3)."""
    status = solve_state(s, q, geo, kin)
    if status != 0:
        return status
    _mass(route, kin, vel, phi, acc, kbuf, out)
    for r in range(3):
        for c in range(r + 1, 3):
            m = 0.5 * (out[r, c] + out[c, r])
            out[r, c] = m
            out[c, r] = m
    return 0


@njit(**_JIT)
def energy(s: np.ndarray, q: np.ndarray, sd: np.ndarray, geo: np.ndarray, phi: np.ndarray,
           kin: np.ndarray, vel: np.ndarray, acc: np.ndarray, mm: np.ndarray,
           out: np.ndarray) -> int:
    """out = (kinetic ½ṡᵀMṡ, potential) [J]."""
    if not _finite3(sd):
        return BAD_INPUT
    status = solve_state(s, q, geo, kin)
    if status != 0:
        return status
    dynamics_kernels.vel_zero(vel)
    dynamics_kernels.mass_matrix(kin, phi, acc, vel, mm)
    t = 0.0
    for r in range(3):
        for c in range(3):
            t += sd[r] * mm[r, c] * sd[c]
    out[0] = 0.5 * t
    out[1] = dynamics_kernels.potential(kin, phi, geo[3])
    return 0


@njit(**_JIT)
def regressor_batch(s: np.ndarray, sd: np.ndarray, sdd: np.ndarray, geo: np.ndarray,
                    out: np.ndarray, status: np.ndarray) -> None:
    """Stacked K for N states (rows 3k..3k+2); FK warm-started from the previous row.

    geo = (g, h, l, gravity, tol, max_iter[, q1, q2, q3 first guess]).
    """
    kin = np.zeros((dynamics_kernels.NK, 6))
    dynamics_kernels.init_kin(kin)
    vel = np.zeros((dynamics_kernels.NV, 3))
    acc = np.zeros((4, 3))
    q = np.full(3, COLD_Q)
    if geo.shape[0] >= 9:
        for i in range(3):
            q[i] = geo[6 + i]
    for n in range(s.shape[0]):
        st = solve_state(s[n], q, geo, kin)
        if st == 0 and not (_finite3(sd[n]) and _finite3(sdd[n])):
            st = BAD_INPUT
        status[n] = st
        if st != 0:
            for r in range(3):
                for c in range(dynamics_kernels.NPAR):
                    out[3 * n + r, c] = math.nan
            for i in range(3):
                q[i] = COLD_Q
            continue
        dynamics_kernels.vel_fill(kin, sd[n], geo[2], vel)
        dynamics_kernels.regressor(kin, vel, sdd[n], geo[3], acc, out, 3 * n)
