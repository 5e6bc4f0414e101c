"""Per-cycle limits: each one trips with its name, value, unit, bound and severity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.safety.limits import LIMITS, LimitChecker, Limits
from server.errors import ConfigError
from server.model.params import load_params

P = load_params()
LIM = Limits.from_params(P)
MID = np.array([0.19, 0.19, 0.19])
ZERO = np.zeros(3)


def check(checker=None, *, dt=0.001, sliders=MID, velocity=ZERO, volts=ZERO, step=0, saturated=None, **kw):
    checker = checker or LimitChecker(LIM)
    flags = None if saturated is None else np.asarray(saturated, dtype=bool)
    return checker.check(dt, np.asarray(sliders, float), np.asarray(velocity, float), np.asarray(volts, float), step,
                         saturated=flags, **kw)


def test_limits_follow_from_the_robot():
    """Soft stroke is the stroke narrowed by the margin; speed is max_speed·lead/2π; counts scale with it."""
    assert LIM.hard_stroke == (0.02, 0.36) and LIM.soft_stroke == pytest.approx((0.025, 0.355))
    assert LIM.max_slider_speed == pytest.approx(2000 / 60 * 0.01)
    assert LIM.max_count_rate == pytest.approx(3 * LIM.max_slider_speed * 1e6)
    assert LIM.volt_limits == (-10.0, 10.0) and LIM.severity("hard_stroke") == "estop"


def test_clean_cycle_passes():
    """Values inside every limit give no violation."""
    assert check(reference=MID + 0.001, pose_code=0, step=10) is None


@pytest.mark.parametrize(("kwargs", "limit", "value", "bound", "axis", "severity"), [
    ({"volts": [0.0, math.nan, 0.0]}, "non_finite_output", math.nan, math.inf, 1, "fault"),
    ({"volts": [math.inf, 0.0, 0.0]}, "non_finite_output", math.inf, math.inf, 0, "fault"),
    ({"step": 5000}, "encoder_jump", 5000.0, 3 * 2000 / 60 * 0.01 * 1e6 * 0.001 + 4, -1, "fault"),
    ({"sliders": [0.19, 0.361, 0.19]}, "hard_stroke", 0.361, 0.36, 1, "estop"),
    ({"sliders": [0.019, 0.19, 0.19]}, "hard_stroke", 0.019, 0.02, 0, "estop"),
    ({"sliders": [0.19, 0.19, math.nan]}, "hard_stroke", math.nan, 0.02, 2, "estop"),
    ({"velocity": [0.0, 0.0, -0.5]}, "slider_speed", -0.5, 2000 / 60 * 0.01, 2, "fault"),
    ({"reference": MID + np.array([0.0, 0.02, 0.0])}, "following_error", 0.02, 0.01, 1, "fault"),
])
def test_each_limit_trips_with_its_reason(kwargs, limit, value, bound, axis, severity):
    """A value beyond one limit gives that limit, its value, unit, bound, slider and severity."""
    v = check(**kwargs)
    assert v is not None and v.limit == limit and v.axis == axis and v.severity == severity
    assert v.value == pytest.approx(value, nan_ok=True) and v.bound == pytest.approx(bound)
    assert v.unit == {s.name: s.unit for s in LIMITS}[limit]
    assert limit in v.message and v.unit in v.message and severity in v.message


def test_soft_stroke_trips_after_being_reached():
    """Below the soft stroke from the parked pose is allowed; leaving it once inside is a fault."""
    c = LimitChecker(LIM)
    parked = np.array([0.021, 0.021, 0.021])
    assert check(c, sliders=parked) is None
    assert check(c, sliders=[0.03, 0.021, 0.021]) is None
    v = check(c, sliders=[0.024, 0.021, 0.021])
    assert v.limit == "soft_stroke" and v.axis == 0 and v.bound == pytest.approx(0.025) and v.severity == "fault"
    c.disarm()
    assert check(c, sliders=[0.024, 0.021, 0.021]) is None


def test_workspace_trips_after_being_reached_and_names_the_reason():
    """A measured pose leaving the workspace (after being inside) is a fault naming the workspace reason."""
    c = LimitChecker(LIM)
    assert check(c, pose_code=1) is None
    assert check(c, pose_code=0) is None
    v = check(c, pose_code=7)
    assert v.limit == "workspace" and v.detail == "joint_cone" and "joint_cone" in v.message


def test_saturation_trips_only_after_the_time_bound():
    """A law saturated (its flags) faults after max_saturation_time, not before; a break resets it."""
    c = LimitChecker(LIM)
    sat = [True, False, False]
    for _ in range(499):
        assert check(c, volts=[10.0, 0.0, 0.0], saturated=sat) is None
    assert check(c, saturated=[False, False, False]) is None
    for _ in range(490):
        assert check(c, volts=[10.0, 0.0, 0.0], saturated=sat) is None
    v = next(v for v in (check(c, volts=[10.0, 0.0, 0.0], saturated=sat) for _ in range(20)) if v is not None)
    assert v.limit == "saturation_time" and v.axis == 0 and v.value > 0.5 and v.bound == 0.5


def test_encoder_bound_grows_with_the_measured_period():
    """A long (late) period allows proportionally more counts: no false encoder fault after a stall."""
    steps = int(LIM.max_count_rate * 0.005)
    assert check(step=steps, dt=0.005) is None
    assert check(step=steps, dt=0.001).limit == "encoder_jump"


def test_checks_that_do_not_apply_are_skipped():
    """Without homed positions no stroke check; without active output no output/speed check."""
    assert check(sliders=[0.5, 0.5, 0.5], positions_valid=False) is None
    assert check(volts=[math.nan] * 3, velocity=[9.0] * 3, output_active=False) is None


def test_estop_on_overrides_severity():
    """estop_on makes a limit an e-stop; unknown names are refused."""
    lim = Limits.from_params(P, estop_on=frozenset({"encoder_jump"}))
    assert check(LimitChecker(lim), step=10**6).severity == "estop"
    with pytest.raises(ValueError, match="unknown limits"):
        Limits.from_params(P, estop_on=frozenset({"speed"}))


def test_saturation_time_reads_the_law_flags_not_the_volts():
    """Volts at the range end without the law's flag never trip saturation_time; the flag alone does."""
    c = LimitChecker(LIM)
    for _ in range(1000):
        assert check(c, volts=[10.0, -10.0, 10.0]) is None
    c = LimitChecker(LIM)
    v = next(v for v in (check(c, saturated=[False, False, True]) for _ in range(600)) if v is not None)
    assert v.limit == "saturation_time" and v.axis == 2


def test_soft_margin_must_cover_the_category_1_braking_distance():
    """Soft-stroke margin >= one period + v^2/2a at the speed limit (0.33 + 2.78 mm <= 5 mm by default);
    a weaker braking deceleration is refused with the deceleration that would do."""
    v = LIM.max_slider_speed
    reach = v * P.control.period + v * v / (2 * P.safety.braking_deceleration)
    assert reach == pytest.approx(3.11e-3, abs=1e-5) and reach <= 0.005
    weak = P.replace(safety={"braking_deceleration": 10.0})
    with pytest.raises(ConfigError, match=r"stroke_margin = 0.005 m is shorter than the braking distance 0.005889 m.*"
                                        r"\(>= 11.9 m/s\^2\)"):
        Limits.from_params(weak)
    assert Limits.from_params(weak.replace(safety={"fault_category": 0})).soft_stroke == LIM.soft_stroke
