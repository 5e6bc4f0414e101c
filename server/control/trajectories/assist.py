"""Active-assisted exercise: the patient leads within a range (admittance on the estimated moment).

:class:`AssistSource` is the loop's reference source of an active-assisted exercise (issue 12,
"Ankle rehabilitation"). The robot has no force sensor: each period the loop's momentum
observer (:class:`server.control.observer.MomentumObserver`) estimates the external slider
forces τ_ext [N] and hands them over (:meth:`AssistSource.observe`); the source turns them into
the platform wrench w = J⁻ᵀ·τ_ext (heave force [N], roll and pitch moments [N·m]; the
generalized forces conjugate to (ż, γ̇, β̇), as ``MomentumObserver.platform_wrench``, but with
J⁻¹ of the reference pose: no second Jacobian per period; the measured pose differs from it by
the law's tracking error and its compliance under the push, ~1.5° under a 10 N·m push with the
default law, a few per cent on the moment) and runs, per task axis k ∈ {roll, pitch}, the
admittance

    M_k·ẍ_k + D_k·ẋ_k + K_k·x_k = dead_k(w_k),     x_k = pose_k − centre_k,

heave held at the centre's. dead_k(w) = sign(w)·max(|w| − δ_k, 0) is the deadband (below).
A positive moment drives the axis positive (a positive pitch moment pushes the front down,
plantarflexion, and the platform pitches that way). A steady moment w gives the rate
(w − δ)/D with the time constant M/D (no spring), or the offset (w − δ)/K (with one).

Discretisation (each period, measured dt): the trapezoidal rule, A-stable for any dt::

    v₁ = [v₀·(1 − c) + dt/M·(τ − K·x₀)] / (1 + c),   c = dt/M·(D/2 + K·dt/4)
    x₁ = x₀ + dt·(v₀ + v₁)/2

Then, in this order: the acceleration limit |v₁ − v₀| ≤ a_max·dt, the rate limit
|v₁| ≤ max_rate, and the range: moving towards a bound at distance d, v₁ is at most the rate
from which braking at a_max still stops at the bound (the discrete √(2·a_max·d), counting the
step's own travel), and x₁ may not pass it, so the axis decelerates at a_max into the bound and
arrives there at rest: no overshoot, the velocity zero at the bound, where the admittance's own velocity is set
to the clamped one (no wind-up: a push away from the bound moves it at once). The pose
(centre heave, centre roll + x_roll, centre pitch + x_pitch) is then checked against the
workspace (reason code 0) and solved by the exact IK, the slider velocity ṡ = J⁻¹·ẋ and
acceleration s̈ = J⁻¹·ẍ + b (b the velocity-product term; :mod:`server.model._kernels`, the
machine code behind :func:`server.model.kinematics.motion_from_task`, on preallocated
buffers). A step that would leave the workspace is not taken: the reference holds there at
rest (counted, :attr:`AssistSource.blocked`). The handler checks the range box's centre, corners
and edge points first (:func:`survey_range`), so that should not happen inside a checked box.

Deadband. At rest the estimate is off by up to the drives' static friction f_c (15 N per slider
on the default robot: a stuck slider holds any force up to its breakaway force without moving,
which no model tells from a push; while moving the estimate is within ~1.6 N), so the deadband
per axis defaults to δ_k = f_c·max Σ_i |J⁻¹_ik| (:func:`default_deadband`): the largest moment
that slider errors of ±f_c make, at the worst pose of the range box (J⁻¹ grows off the centre).
Default robot at the home heave (0.45 m): level only, δ_roll = 2.86 N·m, δ_pitch = 3.30 N·m;
over ±0.1 rad roll and −0.12..0.15 rad pitch, 2.97 and 3.37 N·m; over ±0.3 rad, 3.01 and 3.40
N·m. A patient's voluntary ankle moment is some 10-40 N·m. Measured on the virtual robot: at
rest after a 10 N·m push the pitch-moment estimate settles at ~3.1 N·m, inside the deadband.

Phases (:data:`PHASES`): ``admitting``; ``returning`` (``duration_s`` over or StopAssist to the
centre): the push is ignored, the admittance coasts to rest (damping raised to at least
M/0.1 s, the range clamp still on), then a quintic (minimum-jerk; it starts from the coast's
offset and rate, at zero acceleration) glides to the centre at half the rate and acceleration
limits; ``stopping`` (StopAssist where it is): coasts to rest; ``done`` at rest (the loop then
holds). "ended" is the status's word for an assist another source replaced.

Cost, measured on the shared 2-core VM: :meth:`observe` + :meth:`step` 22-23 µs median, 27-32 µs
p99 per period (the workspace code 7.8 µs, IK + Jacobians + rates in machine code 4.1 µs, the
admittance and limits in plain Python 4.7 µs, :meth:`observe` 1.7 µs;
``tests/unit/test_assist_source.py`` prints the figure), against ~1.4 µs for a planned
trajectory's playback; the loop's momentum observer adds its own 4.5-9 µs. A whole in-process
period on the sim backend: 72 µs median (p99 119 µs) holding a planned pose, 94 (160) guarded,
130 (198) assisting.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.control.controller import JointReference
from server.control.trajectories.jog import pose_code_function
from server.errors import TrajectoryError
from server.model import _kernels as kernels
from server.model import workspace as ws
from server.model.robot import Robot

__all__ = ["AXES", "AssistSettings", "AssistSource", "PHASES", "RangeSurvey", "check_range", "default_deadband",
           "range_points", "survey_range"]

PHASES = ("admitting", "returning", "stopping", "done", "ended")
"""The phases of an assist (see the module docstring)."""
AXES = ("roll", "pitch")
"""The task axes the patient leads (heave is held at the centre's)."""
ASSIST_DT_CAP = 0.01
"""Longest step integrated at once [s] (after a stall the admittance resumes where it was)."""
_COAST_TAU_S = 0.1
"""Longest time constant of the coast to rest when the exercise ends [s]."""
_COAST_MAX_S = 1.0
"""The coast gives way to the glide after this long at the latest [s]."""
_SETTLED_RADPS = 2e-3
"""Below this rate [rad/s] on both axes the coast counts as at rest."""
_RETURN_FRACTION = 0.5
"""The glide to the centre uses this share of the rate and acceleration limits."""
_RETURN_MIN_S = 0.5
"""Shortest glide to the centre [s]."""
_BOUND_EPS = 1e-9
"""An offset within this of a bound [rad] is at the bound."""
_QUINTIC_V, _QUINTIC_A = 15.0 / 8.0, 10.0 / math.sqrt(3.0)
"""Peak rate and acceleration of a rest-to-rest quintic over Δ in T: c_v·Δ/T, c_a·Δ/T²."""

PoseCode = Callable[[float, float, float], int]


@dataclass(frozen=True)
class AssistSettings:
    """An active-assisted exercise, in SI units (the StartAssist command's values, checked).

    Attributes:
        centre: the pose the range is about (heave [m], roll [rad], pitch [rad]).
        roll_range, pitch_range: (low, high) offsets from the centre's roll and pitch [rad],
            low ≤ 0 ≤ high.
        inertia: virtual inertia M per axis (roll, pitch) [kg·m²] (> 0).
        damping: virtual damping D per axis [N·m·s/rad] (> 0).
        stiffness: spring back to the centre K per axis [N·m/rad] (≥ 0; 0: none).
        deadband: moment below which nothing moves, per axis [N·m] (≥ 0).
        max_rate: rate limit of each axis [rad/s] (the patient's speed limit).
        max_accel: acceleration limit of each axis [rad/s²] (also the braking into a bound).
        duration: the exercise ends after this [s] with the return to the centre (None: until
            StopAssist).
    """

    centre: tuple[float, float, float]
    roll_range: tuple[float, float]
    pitch_range: tuple[float, float]
    inertia: tuple[float, float]
    damping: tuple[float, float]
    stiffness: tuple[float, float] = (0.0, 0.0)
    deadband: tuple[float, float] = (0.0, 0.0)
    max_rate: float = 0.35
    max_accel: float = 2.0
    duration: float | None = None

    def __post_init__(self) -> None:
        def bad(name: str, unit: str, want: str, value: object) -> TrajectoryError:
            return TrajectoryError(f"assist {name} must be {want} [{unit}], got {value!r}")

        if len(self.centre) != 3 or not all(math.isfinite(v) for v in self.centre):
            raise bad("centre", "m, rad, rad", "3 finite values", self.centre)
        for name in ("roll_range", "pitch_range"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= 0.0 <= hi):
                raise bad(name, "rad", "finite (low, high) with low <= 0 <= high", (lo, hi))
        for name, unit, low in (("inertia", "kg*m^2", 0.0), ("damping", "N*m*s/rad", 0.0)):
            if not all(math.isfinite(v) and v > low for v in getattr(self, name)):
                raise bad(name, unit, "2 finite values > 0 (roll, pitch)", getattr(self, name))
        for name, unit in (("stiffness", "N*m/rad"), ("deadband", "N*m")):
            if not all(math.isfinite(v) and v >= 0.0 for v in getattr(self, name)):
                raise bad(name, unit, "2 finite values >= 0 (roll, pitch)", getattr(self, name))
        for name, unit in (("max_rate", "rad/s"), ("max_accel", "rad/s^2")):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise bad(name, unit, "finite and > 0", v)
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0.0):
            raise bad("duration", "s", "finite and > 0 (or None)", self.duration)

    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(low, high) offset of each axis (roll, pitch) [rad]."""
        return self.roll_range, self.pitch_range


def range_points(centre: tuple[float, float, float], roll_range: tuple[float, float],
                 pitch_range: tuple[float, float], *, per_edge: int = 3) -> list[tuple[float, float, float]]:
    """The centre, the four corners and ``per_edge`` points along each edge of the range box (poses
    heave [m], roll, pitch [rad]), corners first."""
    h, r0, p0 = centre
    rl, rh = r0 + roll_range[0], r0 + roll_range[1]
    pl, ph = p0 + pitch_range[0], p0 + pitch_range[1]
    points = [(h, r0, p0), (h, rl, pl), (h, rl, ph), (h, rh, pl), (h, rh, ph)]
    for k in range(1, per_edge + 1):
        u = k / (per_edge + 1)
        r, p = rl + (rh - rl) * u, pl + (ph - pl) * u
        points += [(h, r, pl), (h, r, ph), (h, rl, p), (h, rh, p)]
    return points


@dataclass(frozen=True)
class RangeSurvey:
    """What the range box asks of the robot, over :func:`range_points` (:func:`survey_range`).

    Attributes:
        problem: "" if every point is reachable, else the first that is not, with its limit.
        lever_m: max over the points of Σ_i |J⁻¹_ik| per axis (roll, pitch) [m/rad]: the moment
            [N·m] that slider forces of 1 N (each, worst signs) make (NaN where a point failed).
        speed_per_rate: max over the points and sliders of |J⁻¹_i,roll| + |J⁻¹_i,pitch| [m/rad]:
            the slider speed [m/s] that both axes at 1 rad/s can ask.
    """

    problem: str
    lever_m: tuple[float, float]
    speed_per_rate: float


def survey_range(robot: Robot, code: PoseCode, centre: tuple[float, float, float], roll_range: tuple[float, float],
                 pitch_range: tuple[float, float], *, per_edge: int = 3) -> RangeSurvey:
    """Check the centre, corners and edge points of the range box against the workspace (reason code 0,
    :mod:`server.model.workspace` limits) and take the Jacobian's bounds there (:class:`RangeSurvey`).
    About 17 points, ~0.2 ms: quick enough for a command handler between two periods."""
    kin = _Kinematics(robot)
    roll = pitch = speed = 0.0
    for h, r, p in range_points(centre, roll_range, pitch_range, per_edge=per_edge):
        c = code(h, r, p)
        if c != 0 or kin.solve(h, r, p, 0.0, 0.0, 0.0, 0.0) is None:
            why = ws.REASONS.get(c, c) if c != 0 else "no kinematic solution"
            return RangeSurvey(f"the assist range reaches pose (heave {h:.4g} m, roll {math.degrees(r):.4g} deg, "
                               f"pitch {math.degrees(p):.4g} deg), outside the workspace: {why}",
                               (math.nan, math.nan), math.nan)
        j = kin.jinv
        a0, a1, a2 = abs(j[0, 1]), abs(j[1, 1]), abs(j[2, 1])
        b0, b1, b2 = abs(j[0, 2]), abs(j[1, 2]), abs(j[2, 2])
        roll, pitch = max(roll, a0 + a1 + a2), max(pitch, b0 + b1 + b2)
        speed = max(speed, a0 + b0, a1 + b1, a2 + b2)
    return RangeSurvey("", (roll, pitch), speed)


def check_range(robot: Robot, code: PoseCode, centre: tuple[float, float, float], roll_range: tuple[float, float],
                pitch_range: tuple[float, float]) -> str:
    """"" if the centre and the corners and edge points of the range box are reachable, else the first
    that is not, with its limit (:func:`survey_range`)."""
    return survey_range(robot, code, centre, roll_range, pitch_range).problem


def default_deadband(robot: Robot, centre: tuple[float, float, float], roll_range: tuple[float, float] = (0.0, 0.0),
                     pitch_range: tuple[float, float] = (0.0, 0.0), *, code: PoseCode | None = None
                     ) -> tuple[float, float]:
    """δ_k = f_c·max Σ_i |J⁻¹_ik| over the range box (roll, pitch) [N·m]: the largest moment that
    errors of the drives' static friction f_c = ``drive.coulomb_friction`` [N] per slider make
    anywhere in the range (module docstring).

    Raises:
        TrajectoryError: a point of the box is outside the workspace.
    """
    survey = survey_range(robot, code or pose_code_function(robot.params), centre, roll_range, pitch_range)
    if survey.problem:
        raise TrajectoryError(survey.problem)
    fc = float(robot.params.drive.coulomb_friction)
    return fc * survey.lever_m[0], fc * survey.lever_m[1]


def _arrival_cap(room: float, v0: float, amax: float, h: float) -> float:
    """The fastest v₁ ≥ 0 towards a bound ``room`` away [rad] (v₀ [rad/s] the rate now, positive
    towards it) from which braking at ``amax`` still stops at the bound: the step's own travel
    h·(v₀ + v₁)/2 plus the braking distance v₁²/(2·a_max) fit in the room, i.e. the positive root of
    v₁² + a·h·v₁ − 2a·(room − h·v₀/2) = 0 (the discrete √(2·a·d): it arrives at rest, decelerating
    by a·h a period)."""
    rem = room - 0.5 * h * v0
    if rem <= 0.0:
        return max(0.0, 2.0 * room / h - v0)
    ah = amax * h
    return 0.5 * (math.sqrt(ah * ah + 8.0 * amax * rem) - ah)


class _Kinematics:
    """Exact IK, Jacobians and slider rates of one pose on preallocated buffers (machine code)."""

    def __init__(self, robot: Robot) -> None:
        g = robot.geometry
        self.g, self.h, self.rod = float(g.base_radius), float(g.platform_radius), float(g.rod_length)
        self.pose6, self.joints, self.s, self.q = np.empty(6), np.empty((3, 3)), np.empty(3), np.empty(3)
        self.jinv, self.dmap, self.cinv, self.jdep = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), \
            np.empty((3, 3))
        self.cols = np.empty((3, 6, 3))
        self.xd, self.xdd = np.zeros(6), np.zeros(6)
        self.sd, self.sdd, self.sb = np.zeros(3), np.zeros(3), np.zeros(3)
        self.pd, self.pdd = np.empty((3, 3)), np.empty((3, 3))
        self.rate, self.accel = np.zeros(3), np.zeros(3)

    def solve(self, heave: float, roll: float, pitch: float, roll_rate: float, pitch_rate: float,
              roll_accel: float, pitch_accel: float) -> _Kinematics | None:
        """Fill s, ṡ, s̈ and J⁻¹ at the pose; None if it cannot be assembled or is singular."""
        g, h, rod = self.g, self.h, self.rod
        if not kernels.ik_into(heave, roll, pitch, g, h, rod, self.pose6, self.joints, self.s, self.q):
            return None
        det = kernels.jacobians(self.pose6, self.s, g, h, rod, self.jinv, self.dmap, self.cinv, self.jdep, self.cols)
        if det == 0.0 or not math.isfinite(det):
            return None
        r, a = self.rate, self.accel
        r[1], r[2], a[1], a[2] = roll_rate, pitch_rate, roll_accel, pitch_accel
        kernels.motion(self.pose6, self.s, r, a, g, h, rod, self.jinv, self.dmap, self.cinv, self.jdep, self.cols,
                       self.xd, self.xdd, self.sd, self.sdd, self.sb, self.pd, self.pdd)
        return self


class AssistSource:
    """Reference source (:class:`~server.control.trajectories.sources.ReferenceSource`) of an
    active-assisted exercise: admittance on the estimated moments, inside a range box.

    Args:
        robot: the kinematics.
        code: fast workspace check ``code(heave, roll, pitch) -> int`` (0: reachable;
            :func:`~server.control.trajectories.jog.pose_code_function`).
        settings: the exercise (:class:`AssistSettings`).
        t0: loop time of the start [s]. The reference starts at the centre, at rest.

    Raises:
        TrajectoryError: the centre cannot be solved or is outside the workspace.
    """

    name = "assist"

    def __init__(self, robot: Robot, code: PoseCode, settings: AssistSettings, t0: float) -> None:
        self.robot, self._code, self.settings = robot, code, settings
        h, r, p = settings.centre
        c = code(h, r, p)
        if c != 0:
            raise TrajectoryError(f"assist centre ({h:.4g} m, {math.degrees(r):.4g} deg, {math.degrees(p):.4g} deg) "
                                  f"is outside the workspace: {ws.REASONS.get(c, c)}")
        self._kin = _Kinematics(robot)
        if self._kin.solve(h, r, p, 0.0, 0.0, 0.0, 0.0) is None:
            raise TrajectoryError(f"assist centre ({h:.4g} m, {r:.4g} rad, {p:.4g} rad) cannot be solved")
        self._position, self._velocity, self._acceleration = self._kin.s.copy(), np.zeros(3), np.zeros(3)
        self._ref = JointReference(self._position, self._velocity, self._acceleration)
        self._m, self._d, self._k = settings.inertia, settings.damping, settings.stiffness
        self._bounds = settings.bounds
        self._x, self._v, self._a = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        self._pose = (h, r, p)
        self.t0 = float(t0)
        self.elapsed = 0.0
        """Time since the start [s]."""
        self.phase = "admitting"
        """One of :data:`PHASES`."""
        self.reason = ""
        """Why the exercise ended or is ending ("" while it admits)."""
        self.blocked = 0
        """Periods the reference held because its next step would have left the workspace."""
        self.moment = (0.0, 0.0)
        """The estimated moments about roll and pitch [N·m] (before the deadband)."""
        self.heave_force = 0.0
        """The estimated heave force [N] (not admitted: heave is held)."""
        self._glide: tuple[float, float, list[list[float]]] | None = None  # t0, T, coefficients per axis
        self._coast_t = math.inf
        self._to_centre = False

    # -- between periods ------------------------------------------------------------------------
    def observe(self, external: Sequence[float] | npt.NDArray[np.float64]) -> None:
        """The observer's external slider forces τ_ext (3,) [N] of this period: the wrench
        w = J⁻ᵀ·τ_ext (J⁻¹ of the reference pose) drives the next step."""
        t0, t1, t2 = float(external[0]), float(external[1]), float(external[2])
        j = self._kin.jinv  # w_k = Σ_i J⁻¹_ik·τ_i
        self.heave_force = j[0, 0] * t0 + j[1, 0] * t1 + j[2, 0] * t2
        self.moment = (j[0, 1] * t0 + j[1, 1] * t1 + j[2, 1] * t2, j[0, 2] * t0 + j[1, 2] * t1 + j[2, 2] * t2)

    def stop(self, t: float, *, to_centre: bool) -> None:
        """End the exercise: coast to rest, then glide to the centre (``to_centre``) or stay there."""
        if self.phase != "admitting":
            return
        self._end(t, "returning" if to_centre else "stopping",
                  "stopped by the front end" + (", back to the centre" if to_centre else ", where it is"))

    def _end(self, t: float, phase: str, reason: str) -> None:
        self.phase, self.reason = phase, reason
        self._coast_t = t
        self._to_centre = phase == "returning"

    # -- every period ---------------------------------------------------------------------------
    def step(self, t: float, dt: float) -> JointReference:
        """The reference at loop time ``t`` [s] after the measured period ``dt`` [s] (arrays in place)."""
        self.elapsed = e = t - self.t0
        st = self.settings
        if self.phase == "admitting" and st.duration is not None and e >= st.duration:
            self._end(t, "returning", f"duration_s {st.duration:g} s over: back to the centre")
        h = min(max(dt, 0.0), ASSIST_DT_CAP)
        if h <= 0.0 or self.phase == "done":
            return self._ref
        if self._glide is not None:
            x, v, a = self._glide_at(t)
        else:
            x, v, a = self._admit(h, coasting=self.phase != "admitting")
            if self.phase != "admitting" and (max(abs(v[0]), abs(v[1])) <= _SETTLED_RADPS
                                              or t - self._coast_t >= _COAST_MAX_S):
                if self._to_centre:
                    self._start_glide(t, x, v)
                else:
                    v, a = [0.0, 0.0], [0.0, 0.0]
                    self.phase = "done"
        hc, rc, pc = st.centre
        pose = (hc, rc + x[0], pc + x[1])
        if self._code(*pose) != 0 or self._kin.solve(*pose, v[0], v[1], a[0], a[1]) is None:
            self.blocked += 1  # the step would leave the workspace: hold where it is, at rest
            x, v, a = list(self._x), [0.0, 0.0], [0.0, 0.0]
            pose = self._pose
            self._kin.solve(*pose, 0.0, 0.0, 0.0, 0.0)
        self._x, self._v, self._a, self._pose = x, v, a, pose
        k = self._kin
        p, vel, acc = self._position, self._velocity, self._acceleration
        p[0], p[1], p[2] = k.s[0], k.s[1], k.s[2]
        vel[0], vel[1], vel[2] = k.sd[0], k.sd[1], k.sd[2]
        acc[0], acc[1], acc[2] = k.sdd[0], k.sdd[1], k.sdd[2]
        return self._ref

    def _admit(self, h: float, *, coasting: bool) -> tuple[list[float], list[float], list[float]]:
        """One trapezoidal step of the admittance per axis, then the acceleration, rate and range limits."""
        st = self.settings
        vmax, amax = st.max_rate, st.max_accel
        dv_max = amax * h
        x_new, v_new, a_new = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        for i in range(2):
            m, d, k = self._m[i], self._d[i], self._k[i]
            x0, v0 = self._x[i], self._v[i]
            if coasting:  # the push ignored, no spring: damped to rest within _COAST_TAU_S
                tau, k, d = 0.0, 0.0, max(d, m / _COAST_TAU_S)
            else:
                w, band = self.moment[i], st.deadband[i]
                tau = w - band if w > band else (w + band if w < -band else 0.0)
            c = h / m * (0.5 * d + 0.25 * k * h)
            v1 = (v0 * (1.0 - c) + h / m * (tau - k * x0)) / (1.0 + c)
            v1 = max(v0 - dv_max, min(v0 + dv_max, v1))
            v1 = max(-vmax, min(vmax, v1))
            lo, hi = self._bounds[i]
            if v1 > 0.0:
                v1 = min(v1, _arrival_cap(hi - x0, v0, amax, h))
            elif v1 < 0.0:
                v1 = -min(-v1, _arrival_cap(x0 - lo, -v0, amax, h))
            x1 = min(hi, max(lo, x0 + 0.5 * h * (v0 + v1)))
            if (x1 >= hi - _BOUND_EPS and v1 > 0.0) or (x1 <= lo + _BOUND_EPS and v1 < 0.0):
                v1 = 0.0
            x_new[i], v_new[i], a_new[i] = x1, v1, (v1 - v0) / h
        return x_new, v_new, a_new

    def _start_glide(self, t: float, x: list[float], v: list[float]) -> None:
        """The quintic from (x, v) to the centre at rest (the general boundary-value form; it starts
        with zero acceleration: the coast ends at rest or braked into a bound, and matching that
        braking would bend the glide past the centre)."""
        st = self.settings
        travel = max(abs(x[0]), abs(x[1]))
        vr, ar = _RETURN_FRACTION * st.max_rate, _RETURN_FRACTION * st.max_accel
        T = max(_RETURN_MIN_S, _QUINTIC_V * travel / vr, math.sqrt(_QUINTIC_A * travel / ar))
        coeffs = []
        for i in range(2):
            x0, v0, a0 = x[i], v[i], 0.0  # zero start acceleration (docstring)
            coeffs.append([x0, v0, 0.5 * a0,
                           (-20.0 * x0 - 12.0 * v0 * T - 3.0 * a0 * T * T) / (2.0 * T ** 3),
                           (30.0 * x0 + 16.0 * v0 * T + 3.0 * a0 * T * T) / (2.0 * T ** 4),
                           (-12.0 * x0 - 6.0 * v0 * T - a0 * T * T) / (2.0 * T ** 5)])
        self._glide = (t, T, coeffs)

    def _glide_at(self, t: float) -> tuple[list[float], list[float], list[float]]:
        assert self._glide is not None
        g0, T, coeffs = self._glide
        tau = min(max(t - g0, 0.0), T)
        x, v, a = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        if tau < T:
            for i in range(2):
                c0, c1, c2, c3, c4, c5 = coeffs[i]
                lo, hi = self._bounds[i]
                x[i] = min(hi, max(lo, c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))))
                v[i] = c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5)))
                a[i] = 2.0 * c2 + tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5))
        else:
            self.phase = "done"
        return x, v, a

    # -- what the loop reads ----------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """At rest after the exercise ended (the loop then holds)."""
        return self.phase == "done"

    @property
    def pose(self) -> tuple[float, float, float]:
        """The pose reference (heave [m], roll [rad], pitch [rad])."""
        return self._pose

    @property
    def offset(self) -> tuple[float, float]:
        """The present offset from the centre (roll, pitch) [rad]."""
        return self._x[0], self._x[1]

    @property
    def rate(self) -> tuple[float, float]:
        """The present rate of the offset (roll, pitch) [rad/s]."""
        return self._v[0], self._v[1]

    @property
    def at_bound(self) -> str:
        """Which range bounds the offset rests on ("pitch high", "roll low, pitch high"; "" none)."""
        hits = []
        for i, axis in enumerate(AXES):
            lo, hi = self._bounds[i]
            if hi > 0.0 and self._x[i] >= hi - _BOUND_EPS:
                hits.append(f"{axis} high")
            elif lo < 0.0 and self._x[i] <= lo + _BOUND_EPS:
                hits.append(f"{axis} low")
        return ", ".join(hits)
