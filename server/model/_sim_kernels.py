"""Compiled virtual-robot step (numba): drive chain, stick–slip friction, end stops, RK4.

One call advances one control period: the commanded volts go through the DAC (clip,
quantise), the amplifier (gain, peak-current clip) and the motor and screw to a slider
force held for the period; the forward dynamics in the minimal coordinates s are then
integrated by RK4 substeps. Each derivative evaluation solves the exact FK (warm Newton),
so the loop closure holds to the FK tolerance by construction and cannot drift.

Friction: viscous + Coulomb, with a stick–slip state machine instead of a sign function
(which would chatter). At each substep start a stuck slider is held (ṡ_i = s̈_i = 0, its
friction force the constraint force) until the force needed to hold it exceeds the static
friction; a slipping slider whose velocity reverses within a substep sticks.

End stops at the stroke limits: unilateral spring–dampers on the slider coordinate.

The plant effects of the robot file's [sim] section (current loop, back-EMF, two-mass
transmission with backlash, Stribeck friction with per-slider scale and ripple, cogging) have
their own period kernel, :func:`step_effects` (its equations where it is defined); the kernel
of the ideal plant, :func:`step`, is left as it was (same arithmetic, same speed).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from server.model import _dynamics_kernels as dynamics_kernels
from server.model import _dynamics_terms as terms

__all__: list[str] = []  # implementation module; the public API is server.model.simulator

_JIT: dict[str, Any] = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
_INLINE: dict[str, Any] = dict(_JIT, inline="always")

# -- sim parameter vector sp (the first six entries are the `geo` of solve_state) --------
SP_DAC_LO, SP_DAC_HI, SP_DAC_CODES, SP_AMP_GAIN, SP_I_PEAK, SP_F_PER_A = 6, 7, 8, 9, 10, 11
SP_FS, SP_FRICTION, SP_STROKE_LO, SP_STROKE_HI, SP_K_STOP, SP_C_STOP, SP_STOPS = range(12, 19)
SP_NSUB, SP_NOISE_REL, SP_NOISE_ABS, SP_DIST, SP_QUANTIZE, SP_CPM, SP_ENC_NOISE = 19, 20, 21, 22, 25, 26, 27
# The plant effects (params.sim; read only by the effects kernel, step_effects):
SP_LAG = 28            # current-loop rate 2π f_c [1/s] (0: the current follows at once)
SP_W0 = 29             # no-load motor speed ω_0 [rad/s] (0: no back-EMF limit)
SP_RAD_PER_M = 30      # motor angle per slider metre, 2π/lead [rad/m]
SP_K_T, SP_C_T, SP_HALF_PLAY, SP_M_MOTOR = 31, 32, 33, 34   # [N/m], [N·s/m], [m], [kg]
SP_VS = 35             # Stribeck speed v_s [m/s] (0: Coulomb friction at any speed)
SP_FSCALE = 36         # + i: friction factor of slider i
SP_RIPPLE, SP_RIPPLE_K = 39, 40    # relative ripple [1], its wavenumber 2π/λ [rad/m]
SP_COG_F, SP_COG_N = 41, 42        # cogging force amplitude (2π/lead)·T_c [N], cycles per rev
SP_BRAKE = 43          # holding force of the engaged brakes [N] (part of SP_FS and Φ's fc)
SP_HMAX = 44           # longest substep that resolves the transmission's resonance [s] (0: any)
NSP = 45

# -- state vector x ------------------------------------------------------------------------
X_S, X_SD, X_Q, X_F, X_T, X_STUCK, X_DIR, X_VOUT = 0, 3, 6, 9, 12, 13, 16, 19
X_SM, X_SMD, X_I = 22, 25, 28   # motor side s_m [m], ṡ_m [m/s] (slider metres), current [A]
NX = 31

STEP_OK = 0

# The derivative evaluation is the hot path (12 a period). A call between compiled functions
# passes every array as a multi-word struct and updates its reference count, which costs
# about as much as the arithmetic of these small kernels; so the evaluation uses copies of
# the dynamics kernels that numba inlines here (only here: inlining them everywhere would
# multiply the compile time of every caller). Same source, same arithmetic, same results.
_INLINE_COPY: dict[str, Any] = dict(_INLINE, cache=False)  # never compiled on their own
_fk = njit(**_INLINE_COPY)(dynamics_kernels.fk.py_func)
_kin_fill_joints = njit(**_INLINE_COPY)(dynamics_kernels.kin_fill_joints.py_func)
_vel_fill = njit(**_INLINE_COPY)(dynamics_kernels.vel_fill.py_func)
_inverse_dynamics = njit(**_INLINE_COPY)(dynamics_kernels.inverse_dynamics.py_func)
_mass_matrix = njit(**_INLINE_COPY)(dynamics_kernels.mass_matrix.py_func)


@njit(**_INLINE)
def _solve_state(s: np.ndarray, q: np.ndarray, sp: np.ndarray, kin: np.ndarray) -> int:
    """terms.solve_state: warm FK from q, then the kinematics; the rare cold restart is not inlined."""
    for i in range(3):
        if not (math.isfinite(s[i]) and math.isfinite(q[i])):
            return dynamics_kernels.FK_NONFINITE
    status, _ = _fk(s, q, sp[0], sp[1], sp[2], sp[4], int(sp[5]), kin)
    if status != dynamics_kernels.FK_OK:
        return terms.solve_state(s, q, sp, kin)
    return _kin_fill_joints(s, q, sp[0], sp[1], sp[2], kin)


@njit(**_INLINE)
def drive_force(v: float, sp: np.ndarray) -> tuple[float, float]:
    """(DAC output [V], slider force [N]) for a commanded voltage: clip, quantise, amplify."""
    lo, hi = sp[SP_DAC_LO], sp[SP_DAC_HI]
    if not math.isfinite(v):
        v = 0.0  # a broken command never reaches the amplifier (the card holds 0 V)
    if sp[SP_QUANTIZE] != 0.0:
        codes = sp[SP_DAC_CODES]
        lsb = (hi - lo) / codes
        k = round((v - lo) / lsb)  # half to even, as numpy's round in drive.quantize_dac
        k = min(max(k, 0.0), codes - 1.0)
        out = lo + k * lsb
    else:
        out = min(max(v, lo), hi)
    cur = min(max(out * sp[SP_AMP_GAIN], -sp[SP_I_PEAK]), sp[SP_I_PEAK])
    return out, cur * sp[SP_F_PER_A]


@njit(**_INLINE)
def _stop_force(s: float, sd: float, sp: np.ndarray) -> float:
    if sp[SP_STOPS] == 0.0:
        return 0.0
    if s < sp[SP_STROKE_LO]:
        return max(0.0, sp[SP_K_STOP] * (sp[SP_STROKE_LO] - s) - sp[SP_C_STOP] * sd)
    if s > sp[SP_STROKE_HI]:
        return min(0.0, -sp[SP_K_STOP] * (s - sp[SP_STROKE_HI]) - sp[SP_C_STOP] * sd)
    return 0.0


@njit(**_JIT)
def stop_energy(s: np.ndarray, sp: np.ndarray) -> float:
    """Elastic energy stored in the end stops [J]."""
    e = 0.0
    if sp[SP_STOPS] == 0.0:
        return e
    for i in range(3):
        d = max(0.0, sp[SP_STROKE_LO] - s[i]) + max(0.0, s[i] - sp[SP_STROKE_HI])
        e += 0.5 * sp[SP_K_STOP] * d * d
    return e


@njit(**_INLINE)
def _bias_forces(s: np.ndarray, sd: np.ndarray, q: np.ndarray, sp: np.ndarray, phi: np.ndarray,
                 kin: np.ndarray, vel: np.ndarray, acc: np.ndarray, mm: np.ndarray, same_s: bool) -> int:
    """The state at (s, ṡ) and its bias forces c + G into mm[:, 3] (the mass matrix into mm[:, :3]
    unless ``same_s``); nonzero: the state cannot be assembled."""
    if not same_s:
        # First-order predictor of the rod angles from the previous evaluation, q += J_q·Δs,
        # so that one Newton update reaches the tolerance (J_q is 0 before the first one).
        for i in range(3):
            q[i] += (kin[dynamics_kernels.K_JQ + i, 0] * (s[0] - kin[dynamics_kernels.K_S, 0])
                     + kin[dynamics_kernels.K_JQ + i, 1] * (s[1] - kin[dynamics_kernels.K_S, 1])
                     + kin[dynamics_kernels.K_JQ + i, 2] * (s[2] - kin[dynamics_kernels.K_S, 2]))
        st = _solve_state(s, q, sp, kin)
        if st != 0:
            return st
        _mass_matrix(kin, phi, acc, vel, mm)
    _vel_fill(kin, sd, sp[2], vel)
    zero = acc[3]
    zero[0] = 0.0
    zero[1] = 0.0
    zero[2] = 0.0
    _inverse_dynamics(kin, vel, phi, zero, sp[3], False, acc, mm[:, 3])  # c + G
    return 0


@njit(**_INLINE)
def _held_accel(x: np.ndarray, mm: np.ndarray, rhs: np.ndarray, kin: np.ndarray, out: np.ndarray,
                hold: np.ndarray) -> int:
    """Solve M·s̈ = rhs with the stuck sliders' rows replaced by s̈_i = 0; hold receives their
    friction (constraint) forces [N]."""
    sys = kin[dynamics_kernels.K_SCR + 2:dynamics_kernels.K_SCR + 5]
    b = kin[dynamics_kernels.K_SCR + 5]
    for i in range(3):
        stuck = x[X_STUCK + i] != 0.0
        for j in range(3):
            sys[i, j] = (1.0 if i == j else 0.0) if stuck else mm[i, j]
        b[i] = 0.0 if stuck else rhs[i]
    det = dynamics_kernels._solve3_rows(sys, 0, b, out)
    if det == 0.0 or not math.isfinite(det):
        return dynamics_kernels.KIN_SINGULAR
    for i in range(3):
        if x[X_STUCK + i] != 0.0:
            out[i] = 0.0
            hold[i] = mm[i, 0] * out[0] + mm[i, 1] * out[1] + mm[i, 2] * out[2] - rhs[i]
        else:
            hold[i] = 0.0
    return 0


@njit(**_INLINE)
def accel(s: np.ndarray, sd: np.ndarray, q: np.ndarray, f: np.ndarray, x: np.ndarray,
          sp: np.ndarray, phi: np.ndarray, kin: np.ndarray, vel: np.ndarray, acc: np.ndarray,
          mm: np.ndarray, out: np.ndarray, hold: np.ndarray, same_s: bool) -> int:
    """s̈ with the stuck sliders held; hold receives their friction (constraint) forces [N].

    M·s̈ = F − c − G + stops − friction, friction = fv·ṡ + fc·dir for slipping sliders; for a
    stuck slider the row is replaced by s̈_i = 0 and its friction solved for afterwards.
    same_s: s is the slider set of the previous call, whose kinematics (kin) and mass matrix
    (mm[:, :3]) are still valid: only the velocity-dependent part is evaluated.
    """
    st = _bias_forces(s, sd, q, sp, phi, kin, vel, acc, mm, same_s)
    if st != 0:
        return st
    bias = mm[:, 3]
    rhs = kin[dynamics_kernels.K_SCR + 1]
    for i in range(3):
        r = f[i] - bias[i] + _stop_force(s[i], sd[i], sp)
        if sp[SP_FRICTION] != 0.0 and x[X_STUCK + i] == 0.0:
            r -= phi[dynamics_kernels.DRV0 + 3 * i + 1] * sd[i] + phi[dynamics_kernels.DRV0 + 3 * i + 2] * x[X_DIR + i]
        rhs[i] = r
    return _held_accel(x, mm, rhs, kin, out, hold)


@njit(**_INLINE)
def _release(x: np.ndarray, hold: np.ndarray, limit0: float, limit1: float, limit2: float) -> bool:
    """Release the stuck slider whose holding force most exceeds its static friction
    (``limit0..2`` [N], sliders 1-3), if any."""
    worst = -1
    excess = 0.0
    for i in range(3):
        if x[X_STUCK + i] != 0.0:
            e = abs(hold[i]) - (limit0 if i == 0 else limit1 if i == 1 else limit2)
            if e > excess:
                excess = e
                worst = i
    if worst < 0:
        return False
    x[X_STUCK + worst] = 0.0
    x[X_DIR + worst] = -1.0 if hold[worst] > 0.0 else 1.0
    return True


# The kernels of the period run without numba's reference counting (_nrt=False): every
# array here is owned by the caller and outlives the call, and nothing is allocated, yet
# each slice and each array argument of an inlined helper costs an NRT_incref/NRT_decref
# call pair (an atomic each): measured, that bookkeeping took more than half of a
# derivative evaluation (543 -> 227 ns; the warm FK check alone 116 -> 10 ns). Without the
# runtime, an allocation here would fail to compile rather than leak.
_NO_NRT: dict[str, Any] = dict(_JIT, _nrt=False)

# Fused multiply-adds and reassociation in the substep (the evaluation is inlined into it):
# rounding-level changes only, far below the FK tolerance and the energy budget. No
# nnan/ninf: the non-finite checks of the FK and the solve must keep working.
_FAST: dict[str, Any] = dict(_JIT, fastmath={"contract", "nsz", "reassoc", "arcp"}, _nrt=False)


@njit(**_FAST)
def _rk4(x: np.ndarray, h: float, sp: np.ndarray, phi: np.ndarray, kin: np.ndarray,
         vel: np.ndarray, acc: np.ndarray, mm: np.ndarray, rk: np.ndarray) -> int:
    """One Runge–Kutta–Nyström substep of s̈ = f(s, ṡ), stick/slip modes frozen over it.

    Nyström's fourth-order scheme for second-order systems (the classical RK4 rewritten for
    s̈ = f(s, ṡ), same order, velocity dependence allowed):
        a1 = f(s, v)
        a2 = f(s_m, v + h/2·a1),  a3 = f(s_m, v + h/2·a2),  s_m = s + h/2·v + h²/8·a1
        a4 = f(s + h·v + h²/2·a3, v + h·a3)
        s ← s + h·v + h²/6·(a1 + a2 + a3),  v ← v + h/6·(a1 + 2a2 + 2a3 + a4).
    Stages 2 and 3 share their slider positions, so the kinematics and the mass matrix (the
    bulk of an evaluation) are computed 3 times per substep instead of 4.

    The first stage, at the substep start, also decides the stick/slip modes (breakaway
    when the holding force exceeds static friction). rk (10, 3) scratch rows: 0-1 stage
    state, 2 Σ a1 + a2 + a3, 3 the velocity weights Σ, 4 the last stage's s̈, 8 s̈, 9 holding
    forces.
    """
    s0 = x[X_S:X_S + 3]
    v0 = x[X_SD:X_SD + 3]
    q = x[X_Q:X_Q + 3]
    f = x[X_F:X_F + 3]
    ss, vs, ka, kv, prev = rk[0], rk[1], rk[2], rk[3], rk[4]
    a = rk[8]
    for i in range(3):
        ka[i] = 0.0
        kv[i] = 0.0
    friction = sp[SP_FRICTION] != 0.0
    for stage in range(4):
        for i in range(3):
            if stage == 0:
                ss[i] = s0[i]
                vs[i] = v0[i]
            elif stage == 1:
                ss[i] = s0[i] + 0.5 * h * v0[i] + 0.125 * h * h * prev[i]
                vs[i] = v0[i] + 0.5 * h * prev[i]
            elif stage == 2:
                vs[i] = v0[i] + 0.5 * h * prev[i]   # same positions as stage 2
            else:
                ss[i] = s0[i] + h * v0[i] + 0.5 * h * h * prev[i]
                vs[i] = v0[i] + h * prev[i]
        for it in range(4 if stage == 0 else 1):
            # Repeated stick/slip decisions at the substep start reuse its kinematics.
            st = accel(ss, vs, q, f, x, sp, phi, kin, vel, acc, mm, a, rk[9], stage == 2 or it > 0)
            if st != 0:
                return st
            if stage != 0 or not friction or not _release(x, rk[9], sp[SP_FS], sp[SP_FS], sp[SP_FS]):
                break
        if stage == 0 and friction:
            for i in range(3):
                if x[X_STUCK + i] == 0.0 and v0[i] != 0.0:
                    x[X_DIR + i] = 1.0 if v0[i] > 0.0 else -1.0
        wgt = 1.0 if (stage == 0 or stage == 3) else 2.0
        for i in range(3):
            prev[i] = a[i]
            kv[i] += wgt * a[i]
            if stage < 3:
                ka[i] += a[i]
    for i in range(3):
        if x[X_STUCK + i] != 0.0:
            continue
        s0[i] += h * v0[i] + h * h / 6.0 * ka[i]
        v0[i] += h / 6.0 * kv[i]
    return 0


_CONTACT_SPLIT = 16  # finer RK4 steps around end-stop contacts (two levels)


@njit(**_INLINE)
def _contact_mask(x: np.ndarray, sp: np.ndarray) -> int:
    """Bit i set when slider i is beyond a stroke limit (compressing its end stop)."""
    m = 0
    if sp[SP_STOPS] == 0.0:
        return m
    for i in range(3):
        if x[X_S + i] < sp[SP_STROKE_LO] or x[X_S + i] > sp[SP_STROKE_HI]:
            m |= 1 << i
    return m


@njit(**_INLINE)
def _moving_contact(x: np.ndarray, sp: np.ndarray, m: int) -> bool:
    for i in range(3):
        if (m >> i) & 1 and abs(x[X_SD + i]) > 1e-4:
            return True
    return False


@njit(**_INLINE)
def _substep(x: np.ndarray, h: float, sp: np.ndarray, phi: np.ndarray, kin: np.ndarray,
             vel: np.ndarray, acc: np.ndarray, mm: np.ndarray, rk: np.ndarray) -> int:
    """RK4 over h, then the slip-to-stick transitions of the sliders whose velocity reversed."""
    st = _rk4(x, h, sp, phi, kin, vel, acc, mm, rk)
    if st != 0:
        return st
    if sp[SP_FRICTION] != 0.0:
        for i in range(3):
            if x[X_STUCK + i] == 0.0 and x[X_SD + i] * x[X_DIR + i] <= 0.0:
                # The velocity reversed within the substep: friction stops the slider.
                x[X_SD + i] = 0.0
                x[X_STUCK + i] = 1.0
    x[X_T] += h
    return 0


@njit(**_NO_NRT)
def _refined(x: np.ndarray, h: float, sp: np.ndarray, phi: np.ndarray, kin: np.ndarray,
             vel: np.ndarray, acc: np.ndarray, mm: np.ndarray, rk: np.ndarray,
             saved: np.ndarray) -> int:
    """Substep h in _CONTACT_SPLIT pieces; a piece that makes or breaks a contact is split again."""
    hf = h / _CONTACT_SPLIT
    for _ in range(_CONTACT_SPLIT):
        m0 = _contact_mask(x, sp)
        for i in range(NX):
            saved[1, i] = x[i]
        st = _substep(x, hf, sp, phi, kin, vel, acc, mm, rk)
        if st != 0:
            return st
        if _contact_mask(x, sp) != m0:
            for i in range(NX):
                x[i] = saved[1, i]
            for _k in range(_CONTACT_SPLIT):
                st = _substep(x, hf / _CONTACT_SPLIT, sp, phi, kin, vel, acc, mm, rk)
                if st != 0:
                    return st
    return 0


# int64 block iw of the per-period call: encoder counters, power-up offsets, counter mask.
I_COUNTS, I_OFFSETS, I_MASK = 0, 3, 6
NI = 7


@njit(**_NO_NRT)
def step(x: np.ndarray, sp: np.ndarray, phi: np.ndarray, kin: np.ndarray, vel: np.ndarray,
         acc: np.ndarray, mm: np.ndarray, rk: np.ndarray, saved: np.ndarray, iw: np.ndarray,
         volts: np.ndarray, noise: np.ndarray, dt: float) -> int:
    """One control period (:func:`_period`); on failure x is restored to the period start.

    The work blocks come first so that the Python side binds them once (functools.partial);
    every array argument costs call time, hence the int64 block iw (counts, offsets,
    mask) and the backup of x in saved[2] instead of a copy on the Python side. _period,
    _substep and the encoders are inlined here (a call between compiled functions passes
    each array as a multi-word struct), leaving one compiled call a substep: _rk4, kept
    apart for its fastmath flags, which must not reach the DAC rounding or the encoders.
    """
    for i in range(NX):
        saved[2, i] = x[i]
    st = _period(x, sp, phi, volts, noise, dt, kin, vel, acc, mm, rk, saved,
                 iw[I_COUNTS:I_COUNTS + 3], iw[I_OFFSETS:I_OFFSETS + 3], iw[I_MASK])
    if st != STEP_OK:
        for i in range(NX):
            x[i] = saved[2, i]
    return st


@njit(**_INLINE)
def _period(x: np.ndarray, sp: np.ndarray, phi: np.ndarray, volts: np.ndarray, noise: np.ndarray,
            dt: float, kin: np.ndarray, vel: np.ndarray, acc: np.ndarray, mm: np.ndarray,
            rk: np.ndarray, saved: np.ndarray, counts: np.ndarray, offsets: np.ndarray,
            mask: np.int64) -> int:
    """Advance one control period dt [s] holding the forces of ``volts`` (sample and hold).

    noise: 9 standard normals (relative force, absolute force, encoder) for this period.
    counts receive the raw encoder counters at the end of the period. End stops are stiff
    and their force has a kink at the stroke limit: a substep that makes or breaks a
    contact, or runs while a slider moves against a stop, is redone in finer pieces (and
    the piece containing the kink finer still), which keeps RK4's accuracy and the energy
    balance there; a robot resting on a stop runs at the normal step. saved (≥2, NX) scratch.
    """
    for i in range(3):
        vout, force = drive_force(volts[i], sp)
        x[X_VOUT + i] = vout
        force *= 1.0 + sp[SP_NOISE_REL] * noise[i]
        x[X_F + i] = force + sp[SP_NOISE_ABS] * noise[3 + i] + sp[SP_DIST + i]
    nsub = int(sp[SP_NSUB])
    h = dt / nsub
    for _ in range(nsub):
        m0 = _contact_mask(x, sp)
        if m0 != 0 and _moving_contact(x, sp, m0):
            st = _refined(x, h, sp, phi, kin, vel, acc, mm, rk, saved)
            if st != 0:
                return st
            continue
        for i in range(NX):
            saved[0, i] = x[i]
        st = _substep(x, h, sp, phi, kin, vel, acc, mm, rk)
        if st != 0:
            return st
        m1 = _contact_mask(x, sp)
        if (m1 != m0 and (m1 & ~m0) != 0) or (m0 != 0 and _moving_contact(x, sp, m1)):
            for i in range(NX):
                x[i] = saved[0, i]
            st = _refined(x, h, sp, phi, kin, vel, acc, mm, rk, saved)
            if st != 0:
                return st
    # No FK at the end state: the next period's first evaluation solves it (and a state
    # that cannot be assembled is reported there, before anything is integrated).
    _encoders(x, sp, noise, counts, offsets, mask)
    return STEP_OK


@njit(**_INLINE)
def _encoders(x: np.ndarray, sp: np.ndarray, noise: np.ndarray, counts: np.ndarray,
              offsets: np.ndarray, mask: np.int64, at: int = X_S) -> None:
    """Raw counter values: offset + floor(s·counts_per_metre (+ noise)), wrapped to the counter width;
    s from x[at:at + 3] (the sliders X_S, or the motor sides X_SM of a two-mass screw)."""
    for i in range(3):
        c = math.floor(x[at + i] * sp[SP_CPM] + sp[SP_ENC_NOISE] * noise[6 + i])
        counts[i] = (offsets[i] + np.int64(c)) & mask


@njit(**_JIT)
def encoders(x: np.ndarray, sp: np.ndarray, noise: np.ndarray, counts: np.ndarray,
             offsets: np.ndarray, mask: np.int64) -> None:
    """:func:`_encoders` on its own (power-up reading)."""
    _encoders(x, sp, noise, counts, offsets, mask)


# == The plant effects (params.sim) ===========================================================
# A second period kernel, step_effects, used when any effect of params.sim is on; the ideal
# plant keeps the kernels above (unchanged arithmetic, same speed). Per slider i:
#   current loop    di/dt = 2π f_c·(i_cmd − i), integrated exactly over a substep h:
#                   i(h) = i_cmd + (i₀ − i_cmd)·e^(−a h), mean ī = i_cmd + (i₀ − i_cmd)·(1 − e^(−a h))/(a h)
#   back-EMF        motoring (i_cmd·ω_m > 0): |i_cmd| ≤ I_peak·max(0, 1 − |ω_m|/ω_0), ω_m = 2π ṡ_m/lead
#   drive force     F_d = (2π/lead)·K_t·ī (× (1 + noise)), held over the substep
#   cogging         F_cog = (2π/lead)·T_c·sin(n·θ_m + 2π i/3), θ_m = 2π s_m/lead
#   transmission    rigid (k = 0): s_m ≡ s, the slider takes F_d + F_cog;
#                   two-mass: m_m·s̈_m = F_d + F_cog − F_t, the mechanism (rotor inertia removed
#                   from Φ) takes F_t = k·dz(s_m − s) + c·(ṡ_m − ṡ) outside the play band,
#                   0 inside it (dz: the dead zone of half the play each side)
#   friction        g_i(s) = scale_i·(1 + r·sin(2π s/λ + 2π i/3)) on every friction term;
#                   sliding: g·(f_v·ṡ + (F_c + (F_s − F_c)·exp(−(ṡ/v_s)²))·sign ṡ), breakaway g·F_s
#                   (the stick–slip machine of the ideal plant, threshold per slider).
# Both sides are integrated by the same Runge–Kutta–Nyström substep (6 coordinates); the
# substep is short enough to resolve the transmission's resonance (SP_HMAX).
_TWO_PI_3 = 2.0 * math.pi / 3.0


@njit(**_INLINE)
def transmission_force(dx: float, dv: float, sp: np.ndarray) -> float:
    """F_t [N] on the slider for a stretch dx = s_m − s [m] at rate dv [m/s] (backlash dead band)."""
    b = sp[SP_HALF_PLAY]
    if dx > b:
        return sp[SP_K_T] * (dx - b) + sp[SP_C_T] * dv
    if dx < -b:
        return sp[SP_K_T] * (dx + b) + sp[SP_C_T] * dv
    return 0.0


@njit(**_INLINE)
def cogging_force(s_m: float, i: int, sp: np.ndarray) -> float:
    """Cogging force [N] of motor i at motor-side position s_m [m]: (2π/lead)·T_c·sin(n·θ_m + 2π i/3)."""
    if sp[SP_COG_F] == 0.0:
        return 0.0
    return sp[SP_COG_F] * math.sin(sp[SP_COG_N] * sp[SP_RAD_PER_M] * s_m + _TWO_PI_3 * i)


@njit(**_INLINE)
def friction_factor(s: float, i: int, sp: np.ndarray) -> float:
    """g_i(s) = scale_i·(1 + ripple·sin(2π s/λ + 2π i/3)) [1]."""
    g = sp[SP_FSCALE + i]
    if sp[SP_RIPPLE] != 0.0:
        g *= 1.0 + sp[SP_RIPPLE] * math.sin(sp[SP_RIPPLE_K] * s + _TWO_PI_3 * i)
    return g


@njit(**_INLINE)
def breakaway(g: float, sp: np.ndarray) -> float:
    """Static friction [N] of a slider of friction factor g: g·F_s, the brakes' holding force unscaled."""
    fb = sp[SP_BRAKE]
    return (sp[SP_FS] - fb) * g + fb


@njit(**_INLINE)
def sliding_friction(g: float, sd: float, direction: float, i: int, sp: np.ndarray, phi: np.ndarray) -> float:
    """Friction force [N] of slipping slider i of friction factor g (opposing ``direction``, Stribeck)."""
    fb = sp[SP_BRAKE]
    fc = phi[dynamics_kernels.DRV0 + 3 * i + 2] - fb
    mag = fc
    if sp[SP_VS] > 0.0:
        u = sd / sp[SP_VS]
        if u * u < 40.0:  # beyond, exp(−u²) < 5e-18: below the rounding of the sum
            mag += (sp[SP_FS] - fb - fc) * math.exp(-u * u)
    return g * (phi[dynamics_kernels.DRV0 + 3 * i + 1] * sd + mag * direction) + fb * direction


@njit(**_INLINE)
def accel_effects(s: np.ndarray, sd: np.ndarray, q: np.ndarray, f: np.ndarray, x: np.ndarray,
                  sp: np.ndarray, phi: np.ndarray, kin: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                  mm: np.ndarray, out: np.ndarray, hold: np.ndarray, same_s: bool, g: np.ndarray) -> int:
    """:func:`accel` with the friction of the effects (:func:`sliding_friction`, factors g)."""
    st = _bias_forces(s, sd, q, sp, phi, kin, vel, acc, mm, same_s)
    if st != 0:
        return st
    bias = mm[:, 3]
    rhs = kin[dynamics_kernels.K_SCR + 1]
    for i in range(3):
        r = f[i] - bias[i] + _stop_force(s[i], sd[i], sp)
        if sp[SP_FRICTION] != 0.0 and x[X_STUCK + i] == 0.0:
            r -= sliding_friction(g[i], sd[i], x[X_DIR + i], i, sp, phi)
        rhs[i] = r
    return _held_accel(x, mm, rhs, kin, out, hold)


@njit(**_INLINE)
def current_command(vout: float, w_m: float, sp: np.ndarray) -> float:
    """i_cmd [A] from the DAC output [V] and the motor speed [rad/s]: gain, peak clip, back-EMF."""
    peak = sp[SP_I_PEAK]
    cur = min(max(vout * sp[SP_AMP_GAIN], -peak), peak)
    w0 = sp[SP_W0]
    if w0 > 0.0 and cur * w_m > 0.0:  # motoring: the supply caps the current
        top = peak * max(0.0, 1.0 - abs(w_m) / w0)
        cur = min(max(cur, -top), top)
    return cur


@njit(**_INLINE)
def _drive_forces(x: np.ndarray, h: float, sp: np.ndarray, noise: np.ndarray, fd: np.ndarray,
                  lag: np.ndarray) -> None:
    """Motor forces fd [N] over a substep h from the mean current; x's current advanced to its end.

    lag: (h, e^(−a h), (1 − e^(−a h))/(a h)) of the last substep length, recomputed when h changes.
    """
    a = sp[SP_LAG]
    if a > 0.0 and lag[0] != h:
        ah = a * h
        lag[0] = h
        lag[1] = math.exp(-ah)
        lag[2] = -math.expm1(-ah) / ah
    for i in range(3):
        w_m = sp[SP_RAD_PER_M] * x[X_SMD + i]
        cmd = current_command(x[X_VOUT + i], w_m, sp)
        if a > 0.0:
            gap = x[X_I + i] - cmd
            mean = cmd + gap * lag[2]
            x[X_I + i] = cmd + gap * lag[1]
        else:
            mean = cmd
            x[X_I + i] = cmd
        force = mean * sp[SP_F_PER_A] * (1.0 + sp[SP_NOISE_REL] * noise[i]) + sp[SP_NOISE_ABS] * noise[3 + i]
        fd[i] = force
        x[X_F + i] = force


@njit(**_FAST)
def _rkn_effects(x: np.ndarray, h: float, sp: np.ndarray, phi: np.ndarray, kin: np.ndarray,
                 vel: np.ndarray, acc: np.ndarray, mm: np.ndarray, rk: np.ndarray, noise: np.ndarray) -> int:
    """One Runge–Kutta–Nyström substep (the scheme of :func:`_rk4`) of the plant with its effects.

    Coordinates: the sliders s and, with a two-mass transmission, the motor sides s_m (6 in
    all; rigid: s_m follows s). The drive force is held over the substep (mean current),
    stick/slip modes and the friction factors g_i(s) (ripple along a stroke of centimetres) are
    frozen over it at their values at its start. rk (21, 3) scratch: rows 0-9 as in
    :func:`_rk4`; 10-11 motor-side stage state, 12-13 its Σ weights, 14 its last stage's s̈_m,
    15 the slider forces of a stage, 16 the motor forces, 17 the breakaway forces, 18 g_i,
    19 the current loop's factors for h (:func:`_drive_forces`), 20 the cogging forces.
    """
    s0 = x[X_S:X_S + 3]
    v0 = x[X_SD:X_SD + 3]
    m0 = x[X_SM:X_SM + 3]
    w0 = x[X_SMD:X_SMD + 3]
    q = x[X_Q:X_Q + 3]
    ss, vs, ka, kv, prev = rk[0], rk[1], rk[2], rk[3], rk[4]
    sm, vm, kam, kvm, prevm = rk[10], rk[11], rk[12], rk[13], rk[14]
    f, fd, limit, g, cog = rk[15], rk[16], rk[17], rk[18], rk[20]
    a = rk[8]
    two = sp[SP_K_T] > 0.0
    for i in range(3):
        ka[i] = 0.0
        kv[i] = 0.0
        kam[i] = 0.0
        kvm[i] = 0.0
    friction = sp[SP_FRICTION] != 0.0
    _drive_forces(x, h, sp, noise, fd, rk[19])
    if friction:
        for i in range(3):
            g[i] = friction_factor(s0[i], i, sp)
            limit[i] = breakaway(g[i], sp)
    for stage in range(4):
        for i in range(3):
            if stage == 0:
                ss[i] = s0[i]
                vs[i] = v0[i]
                sm[i] = m0[i]
                vm[i] = w0[i]
            elif stage == 1:
                ss[i] = s0[i] + 0.5 * h * v0[i] + 0.125 * h * h * prev[i]
                vs[i] = v0[i] + 0.5 * h * prev[i]
                sm[i] = m0[i] + 0.5 * h * w0[i] + 0.125 * h * h * prevm[i]
                vm[i] = w0[i] + 0.5 * h * prevm[i]
            elif stage == 2:
                vs[i] = v0[i] + 0.5 * h * prev[i]
                vm[i] = w0[i] + 0.5 * h * prevm[i]
            else:
                ss[i] = s0[i] + h * v0[i] + 0.5 * h * h * prev[i]
                vs[i] = v0[i] + h * prev[i]
                sm[i] = m0[i] + h * w0[i] + 0.5 * h * h * prevm[i]
                vm[i] = w0[i] + h * prevm[i]
        for i in range(3):
            if stage != 2:  # stage 2 has the positions of stage 1
                cog[i] = cogging_force(sm[i] if two else ss[i], i, sp)
            if two:
                ft = transmission_force(sm[i] - ss[i], vm[i] - vs[i], sp)
                f[i] = ft + sp[SP_DIST + i]
                prevm[i] = (fd[i] + cog[i] - ft) / sp[SP_M_MOTOR]
            else:
                f[i] = fd[i] + cog[i] + sp[SP_DIST + i]
        for it in range(4 if stage == 0 else 1):
            st = accel_effects(ss, vs, q, f, x, sp, phi, kin, vel, acc, mm, a, rk[9], stage == 2 or it > 0, g)
            if st != 0:
                return st
            if stage != 0 or not friction or not _release(x, rk[9], limit[0], limit[1], limit[2]):
                break
        if stage == 0 and friction:
            for i in range(3):
                if x[X_STUCK + i] == 0.0 and v0[i] != 0.0:
                    x[X_DIR + i] = 1.0 if v0[i] > 0.0 else -1.0
        wgt = 1.0 if (stage == 0 or stage == 3) else 2.0
        for i in range(3):
            prev[i] = a[i]
            kv[i] += wgt * a[i]
            kvm[i] += wgt * prevm[i]
            if stage < 3:
                ka[i] += a[i]
                kam[i] += prevm[i]
    for i in range(3):
        if two:
            m0[i] += h * w0[i] + h * h / 6.0 * kam[i]
            w0[i] += h / 6.0 * kvm[i]
        if x[X_STUCK + i] != 0.0:
            continue
        s0[i] += h * v0[i] + h * h / 6.0 * ka[i]
        v0[i] += h / 6.0 * kv[i]
    return 0


@njit(**_INLINE)
def _substep_effects(x: np.ndarray, h: float, sp: np.ndarray, phi: np.ndarray, kin: np.ndarray,
                     vel: np.ndarray, acc: np.ndarray, mm: np.ndarray, rk: np.ndarray, noise: np.ndarray) -> int:
    """:func:`_substep` of the plant with its effects (a rigid motor side follows its slider)."""
    st = _rkn_effects(x, h, sp, phi, kin, vel, acc, mm, rk, noise)
    if st != 0:
        return st
    if sp[SP_FRICTION] != 0.0:
        for i in range(3):
            if x[X_STUCK + i] == 0.0 and x[X_SD + i] * x[X_DIR + i] <= 0.0:
                x[X_SD + i] = 0.0
                x[X_STUCK + i] = 1.0
    if sp[SP_K_T] == 0.0:
        for i in range(3):
            x[X_SM + i] = x[X_S + i]
            x[X_SMD + i] = x[X_SD + i]
    x[X_T] += h
    return 0


@njit(**_INLINE)
def _refined_effects(x: np.ndarray, h: float, sp: np.ndarray, phi: np.ndarray, kin: np.ndarray,
                     vel: np.ndarray, acc: np.ndarray, mm: np.ndarray, rk: np.ndarray,
                     saved: np.ndarray, noise: np.ndarray) -> int:
    """:func:`_refined` of the plant with its effects."""
    hf = h / _CONTACT_SPLIT
    for _ in range(_CONTACT_SPLIT):
        m0 = _contact_mask(x, sp)
        for i in range(NX):
            saved[1, i] = x[i]
        st = _substep_effects(x, hf, sp, phi, kin, vel, acc, mm, rk, noise)
        if st != 0:
            return st
        if _contact_mask(x, sp) != m0:
            for i in range(NX):
                x[i] = saved[1, i]
            for _k in range(_CONTACT_SPLIT):
                st = _substep_effects(x, hf / _CONTACT_SPLIT, sp, phi, kin, vel, acc, mm, rk, noise)
                if st != 0:
                    return st
    return 0


def substeps(dt: float, sp: np.ndarray) -> int:
    """Substeps of a period dt [s]: the configured count, more if the resonance needs it."""
    n = int(sp[SP_NSUB])
    if sp[SP_HMAX] > 0.0:
        n = max(n, math.ceil(dt / sp[SP_HMAX]))
    return n


_substeps = njit(**_INLINE)(substeps)


@njit(**_NO_NRT)
def step_effects(x: np.ndarray, sp: np.ndarray, phi: np.ndarray, kin: np.ndarray, vel: np.ndarray,
                 acc: np.ndarray, mm: np.ndarray, rk: np.ndarray, saved: np.ndarray, iw: np.ndarray,
                 volts: np.ndarray, noise: np.ndarray, dt: float) -> int:
    """:func:`step` of the plant with its effects (same arguments; rk has 21 rows)."""
    for i in range(NX):
        saved[2, i] = x[i]
    st = _period_effects(x, sp, phi, volts, noise, dt, kin, vel, acc, mm, rk, saved,
                         iw[I_COUNTS:I_COUNTS + 3], iw[I_OFFSETS:I_OFFSETS + 3], iw[I_MASK])
    if st != STEP_OK:
        for i in range(NX):
            x[i] = saved[2, i]
    return st


@njit(**_INLINE)
def _period_effects(x: np.ndarray, sp: np.ndarray, phi: np.ndarray, volts: np.ndarray, noise: np.ndarray,
                    dt: float, kin: np.ndarray, vel: np.ndarray, acc: np.ndarray, mm: np.ndarray,
                    rk: np.ndarray, saved: np.ndarray, counts: np.ndarray, offsets: np.ndarray,
                    mask: np.int64) -> int:
    """:func:`_period` of the plant with its effects; the encoders read the motor side."""
    for i in range(3):
        vout, _ = drive_force(volts[i], sp)
        x[X_VOUT + i] = vout
    nsub = _substeps(dt, sp)
    h = dt / nsub
    for _ in range(nsub):
        m0 = _contact_mask(x, sp)
        if m0 != 0 and _moving_contact(x, sp, m0):
            st = _refined_effects(x, h, sp, phi, kin, vel, acc, mm, rk, saved, noise)
            if st != 0:
                return st
            continue
        for i in range(NX):
            saved[0, i] = x[i]
        st = _substep_effects(x, h, sp, phi, kin, vel, acc, mm, rk, noise)
        if st != 0:
            return st
        m1 = _contact_mask(x, sp)
        if (m1 != m0 and (m1 & ~m0) != 0) or (m0 != 0 and _moving_contact(x, sp, m1)):
            for i in range(NX):
                x[i] = saved[0, i]
            st = _refined_effects(x, h, sp, phi, kin, vel, acc, mm, rk, saved, noise)
            if st != 0:
                return st
    _encoders(x, sp, noise, counts, offsets, mask, X_SM)  # the encoders sit on the motors
    return STEP_OK


@njit(**_JIT)
def motor_encoders(x: np.ndarray, sp: np.ndarray, noise: np.ndarray, counts: np.ndarray,
                   offsets: np.ndarray, mask: np.int64) -> None:
    """:func:`_encoders` of the motor side s_m on its own (power-up reading; the encoders sit on the motors)."""
    _encoders(x, sp, noise, counts, offsets, mask, X_SM)
