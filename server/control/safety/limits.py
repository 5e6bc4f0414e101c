"""Limits the safety supervisor checks every cycle, and the first one a cycle breaks.

:data:`LIMITS` lists them in the order they are checked (the first broken one is reported:
an encoder glitch also throws the position out of the stroke, but its cause is the glitch).
Comparisons are written so that NaN breaks a limit. The per-cycle check is plain float
arithmetic on the cycle's 3-vectors (no allocation unless a limit is broken).

Soft limits (stroke inside the hard one, pose workspace) are *armed* per slider / for the
pose once the measured value is inside them: the parked pose rests on the lower hard stops,
below the soft stroke and the workspace's heave range, and the robot must be able to rise
from there. Once inside, leaving trips the limit. :meth:`LimitChecker.disarm` resets this.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from server.control.safety.instability import InstabilityDetector
from server.errors import ConfigError
from server.model.drive import force_limit, volt_limits
from server.model.params import RobotParams
from server.model.workspace import REASONS

__all__ = ["LIMITS", "LimitChecker", "LimitSpec", "Limits", "Severity", "Violation"]

Array = npt.NDArray[np.float64]
Severity = Literal["fault", "estop"]


@dataclass(frozen=True, slots=True)
class LimitSpec:
    """One limit: name, unit of its value and bound, default severity, what it guards."""

    name: str
    unit: str
    severity: Severity
    description: str


LIMITS: tuple[LimitSpec, ...] = (
    LimitSpec("non_finite_output", "V", "fault", "controller output is NaN or infinite"),
    LimitSpec("encoder_jump", "count", "fault", "a count step no motion can make in one period"),
    LimitSpec("hard_stroke", "m", "estop", "slider beyond its mechanical stroke (geometry.stroke)"),
    LimitSpec("soft_stroke", "m", "fault", "slider outside the soft stroke (stroke narrowed by a margin)"),
    LimitSpec("slider_speed", "m/s", "fault", "slider faster than the motor's drive.max_speed allows"),
    LimitSpec("workspace", "", "fault", "measured pose outside the workspace (server.model.workspace)"),
    LimitSpec("following_error", "m", "fault", "|reference − measured| of a slider too large"),
    LimitSpec("instability", "", "fault",
              "the loop oscillates with a growing amplitude (server.control.safety.instability)"),
    LimitSpec("saturation_time", "s", "fault", "control law's output held at the drive's limit too long"),
)
"""Every limit, in the order of checking."""

_SPECS = {spec.name: spec for spec in LIMITS}
_DEFAULT_ESTOP: frozenset[str] = frozenset({"hard_stroke"})


@dataclass(frozen=True, slots=True)
class Violation:
    """The first limit a cycle broke."""

    limit: str
    value: float
    unit: str
    bound: float
    severity: Severity
    axis: int = -1
    """Slider index 0..2, or -1 for a limit of the whole robot."""
    detail: str = ""

    @property
    def message(self) -> str:
        """One line naming the limit, the value, the bound and the slider."""
        where = f" on slider {self.axis + 1}" if self.axis >= 0 else ""
        unit = f" {self.unit}" if self.unit else ""
        extra = f" ({self.detail})" if self.detail else ""
        return (f"{self.limit}{where}: {self.value:.6g}{unit} beyond bound {self.bound:.6g}{unit}"
                f"{extra} -> {self.severity}")


@dataclass(frozen=True)
class Limits:
    """Bounds of every limit (SI units); :meth:`from_params` derives them from a robot."""

    hard_stroke: tuple[float, float]
    """Mechanical stroke of each slider [m]."""
    soft_stroke: tuple[float, float]
    """Allowed slider heights in operation [m]."""
    max_slider_speed: float
    """Bound on every slider's speed |ṡᵢ| [m/s]: a "speed" is a magnitude or a limit, the signed
    quantity ṡ is a "velocity" (the README's Conventions)."""
    max_following_error: float
    """[m]"""
    max_saturation_time: float
    """[s]"""
    max_count_rate: float
    """Fastest possible count rate of an encoder (max speed × resolution × margin) [count/s]."""
    volt_limits: tuple[float, float]
    """Range of the command to the drive [V] (what the law's force limit maps to; the
    saturation-time limit reads the law's saturation flags, not this range)."""
    period: float
    """Nominal control period; the encoder bound uses max(dt, period) [s]."""
    count_slack: int = 4
    """Counts allowed above max_count_rate·dt (quantisation, jitter) [count]."""
    estop_on: frozenset[str] = field(default_factory=lambda: _DEFAULT_ESTOP)
    """Names of the limits whose violation is an e-stop; the others fault."""
    max_slider_accel: float = math.inf
    """Largest slider acceleration a plan may ask for [m/s²] (the plan check's bound,
    :func:`server.control.safety.plan_check.check_plan_samples`; not checked per cycle)."""

    def __post_init__(self) -> None:
        unknown = set(self.estop_on) - set(_SPECS)
        if unknown:
            raise ConfigError(f"estop_on names unknown limits {sorted(unknown)} (valid: {', '.join(_SPECS)})")
        lo, hi = self.soft_stroke
        if not self.hard_stroke[0] <= lo < hi <= self.hard_stroke[1]:
            raise ConfigError(f"soft_stroke {self.soft_stroke} [m] must lie inside hard_stroke {self.hard_stroke} [m]")
        for name in ("max_slider_speed", "max_following_error", "max_saturation_time", "max_count_rate", "period"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")

    @classmethod
    def from_params(cls, params: RobotParams, *, stroke_margin: float = 0.005, speed_margin: float = 1.0,
                    max_following_error: float = 0.01, max_saturation_time: float = 0.5,
                    encoder_margin: float = 3.0, estop_on: frozenset[str] | None = None,
                    max_slider_accel: float | None = None) -> Limits:
        """Limits of a robot.

        Args:
            params: the robot.
            stroke_margin: soft stroke = geometry.stroke narrowed by this at each end [m].
            speed_margin: slider speed limit = margin × drive.max_speed·lead/2π [-].
            max_following_error: [m].
            max_saturation_time: [s].
            encoder_margin: count-rate bound = margin × the count rate at the speed limit [-].
            estop_on: limits that e-stop (default: hard_stroke only).
            max_slider_accel: a declared bound of planned slider accelerations [m/s²]; default
                the drive's force limit over the mass one slider moves at least (its own, its
                rod's and a third of the platform and payload): F_max / (m_s + m_r + (m_p + m_l)/3).
        """
        d = params.drive
        lo, hi = params.geometry.stroke
        speed = speed_margin * d.max_speed * d.screw_lead / (2.0 * math.pi)
        safety = params.safety
        if safety.fault_category == 1:
            # A soft-stroke fault brakes (category 1): from the speed limit, one period to see
            # the crossing plus v²/2a to rest must fit in the margin, so the hard stroke is
            # never reached (default robot: 0.33 mm + 2.77 mm <= 5 mm).
            reach = speed * params.control.period + speed * speed / (2.0 * safety.braking_deceleration)
            if reach > stroke_margin:
                room = stroke_margin - speed * params.control.period
                need = speed * speed / (2.0 * room) if room > 0.0 else math.inf
                raise ConfigError(f"stroke_margin = {stroke_margin:g} m is shorter than the braking distance "
                                  f"{reach:.4g} m from the slider speed limit {speed:.4g} m/s at "
                                  f"safety.braking_deceleration = {safety.braking_deceleration:g} m/s^2: raise "
                                  f"the deceleration (>= {need:.4g} m/s^2) "
                                  f"or the margin")
        return cls(hard_stroke=(lo, hi), soft_stroke=(lo + stroke_margin, hi - stroke_margin),
                   max_slider_speed=speed, max_following_error=max_following_error,
                   max_saturation_time=max_saturation_time,
                   max_count_rate=encoder_margin * speed * d.counts_per_metre, volt_limits=volt_limits(d),
                   period=params.control.period, max_slider_accel=_accel_bound(params, max_slider_accel),
                   estop_on=_DEFAULT_ESTOP if estop_on is None else frozenset(estop_on))

    def severity(self, limit: str) -> Severity:
        """Severity of a limit's violation under these limits."""
        return "estop" if limit in self.estop_on else "fault"


def _accel_bound(params: RobotParams, declared: float | None) -> float:
    if declared is not None:
        if not (math.isfinite(declared) and declared > 0.0):
            raise ConfigError(f"max_slider_accel must be a finite number > 0 [m/s^2], got {declared!r}")
        return float(declared)
    m = params.inertia
    moved = m.slider_mass + m.rod_mass + (m.platform_mass + m.payload_mass) / 3.0
    return force_limit(params.drive)[1] / moved


class LimitChecker:
    """Checks one cycle's measured values against :class:`Limits` (keeps saturation timers)."""

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self._sat_time = [0.0, 0.0, 0.0]
        self._stroke_armed = [False, False, False]
        self._pose_armed = False
        self.instability = InstabilityDetector(limits.volt_limits)
        self._watching = False

    def disarm(self) -> None:
        """Forget that the soft limits were reached, and the saturation timers."""
        self._stroke_armed[0] = self._stroke_armed[1] = self._stroke_armed[2] = False
        self._pose_armed = False
        self._sat_time[0] = self._sat_time[1] = self._sat_time[2] = 0.0
        self.instability.reset()

    def check(self, dt: float, sliders: Array, velocity: Array, volts: Array, count_step: int, *,
              saturated: npt.NDArray[np.bool_] | None = None, positions_valid: bool = True, soft: bool = True,
              output_active: bool = True, reference: Array | None = None,
              pose_code: int | None = None) -> Violation | None:
        """The first limit broken this cycle, or None.

        Args:
            dt: measured period [s].
            sliders: measured slider heights [m].
            velocity: estimated slider velocity ṡ [m/s].
            volts: command before it reaches the hardware [V] (checked to be finite).
            count_step: largest |count change| of an encoder this cycle [count].
            saturated: the law's saturation flag per slider this cycle
                (:attr:`server.control.controller.LawOutput.saturated`); None: none saturated.
            positions_valid: the encoders are homed (stroke limits mean something).
            soft: check (and arm) the soft stroke and the workspace.
            output_active: the output reaches the amplifiers (output, speed, saturation checks).
            reference: slider references [m] for the following error; None skips it.
            pose_code: workspace reason code of the measured pose (0 reachable; see
                :func:`server.model.workspace.reach_codes`); None skips it.
        """
        lim = self.limits
        bound = lim.max_count_rate * (dt if dt > lim.period else lim.period) + lim.count_slack
        out = volts.tolist() if output_active else None
        if out is not None:
            for i in range(3):
                if not math.isfinite(out[i]):
                    return self._violation("non_finite_output", out[i], math.inf, i)
        if count_step > bound:
            return self._violation("encoder_jump", float(count_step), bound, -1)
        s = sliders.tolist()
        if positions_valid:
            lo, hi = lim.hard_stroke
            for i in range(3):
                if not lo <= s[i] <= hi:
                    return self._violation("hard_stroke", s[i], lo if not s[i] >= lo else hi, i)
            if soft:
                v = self._soft(s)
                if v is not None:
                    return v
        if output_active:
            vmax = lim.max_slider_speed
            for i, v in enumerate(velocity.tolist()):
                if not -vmax <= v <= vmax:
                    return self._violation("slider_speed", v, vmax, i)
        if positions_valid and soft and pose_code is not None:
            if pose_code == 0:
                self._pose_armed = True
            elif self._pose_armed:
                return self._violation("workspace", float(pose_code), 0.0, -1,
                                       REASONS.get(pose_code, f"code {pose_code}"))
        if reference is not None:
            emax = lim.max_following_error
            for i, r in enumerate(reference.tolist()):
                if not -emax <= r - s[i] <= emax:
                    return self._violation("following_error", r - s[i], emax, i)
        if out is not None:
            return self._oscillation(dt, out, s, reference) or self._saturation(dt, saturated)
        if self._watching:
            self._watching = False
            self.instability.reset()
        return None

    def _oscillation(self, dt: float, out: list[float], s: list[float], reference: Array | None) -> Violation | None:
        self._watching = True
        if reference is None:
            reason = self.instability.update(dt, out)
        else:
            r = reference.tolist()
            reason = self.instability.update(dt, out, (r[0] - s[0], r[1] - s[1], r[2] - s[2]), r)
        if reason is None:
            return None
        det = self.instability
        spec = _SPECS["instability"]
        return Violation("instability", det.amplitude, det.unit, det.bound, self.limits.severity(spec.name),
                         det.axis, reason)

    def _soft(self, s: list[float]) -> Violation | None:
        lo, hi = self.limits.soft_stroke
        armed = self._stroke_armed
        for i in range(3):
            inside = lo <= s[i] <= hi
            if inside:
                armed[i] = True
            elif armed[i]:
                return self._violation("soft_stroke", s[i], lo if not s[i] >= lo else hi, i)
        return None

    def _saturation(self, dt: float, saturated: npt.NDArray[np.bool_] | None) -> Violation | None:
        sat, tmax = self._sat_time, self.limits.max_saturation_time
        if saturated is None:
            sat[0] = sat[1] = sat[2] = 0.0
            return None
        flags = saturated.tolist()
        for i in range(3):
            if flags[i]:
                sat[i] += dt
                if sat[i] > tmax:
                    return self._violation("saturation_time", sat[i], tmax, i)
            else:
                sat[i] = 0.0
        return None

    def _violation(self, name: str, value: float, bound: float, axis: int, detail: str = "") -> Violation:
        spec = _SPECS[name]
        return Violation(name, value, spec.unit, bound, self.limits.severity(name), axis, detail)
