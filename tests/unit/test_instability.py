"""The instability detector: trips on a destabilised loop before any stroke limit, never on a tuned one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control import PDG, JointReference, stability
from server.control.runtime.runner import run_closed_loop
from server.control.safety.instability import InstabilityDetector
from server.control.safety.limits import LIMITS, LimitChecker, Limits
from server.errors import ConfigError
from server.experiments.conditions import Conditions, prepare
from server.experiments.references import multisine
from server.experiments.runs import build_controller, gain_choices, run_law
from server.io.sim import SimHardware
from server.model import load_robot

ROBOT = load_robot()
PARAMS = ROBOT.params
HOME = np.array(ROBOT.home.sliders)
VOLTS = (-10.0, 10.0)
ZERO = (0.0, 0.0, 0.0)


def _first_trip(log) -> int | None:
    """Period at which a fresh detector fed the log's commands and errors trips (None: never)."""
    det = InstabilityDetector(VOLTS)
    for k in range(len(log.t)):
        if det.update(log.period, log.volts[k].tolist(), (log.reference[k] - log.sliders[k]).tolist()):
            return k
    return None


def _first_soft_stroke(log) -> int | None:
    lo, hi = Limits.from_params(PARAMS).soft_stroke
    out = np.flatnonzero(((log.sliders < lo) | (log.sliders > hi)).any(axis=1))
    return int(out[0]) if out.size else None


def test_instability_is_a_fault_limit_checked_before_saturation_time():
    """'instability' is in LIMITS with severity fault, after following_error and before saturation_time."""
    names = [s.name for s in LIMITS]
    assert names.index("following_error") < names.index("instability") < names.index("saturation_time")
    assert Limits.from_params(PARAMS).severity("instability") == "fault"


def test_kp_1e8_on_pdg_trips_instability_before_the_speed_and_stroke_limits():
    """The reproduced defect (PD+G, kp = 1e8, 1 kHz, friction on): the first limit broken is instability."""
    law = PDG(ROBOT.dynamics, PARAMS, {"kp": 1e8})  # built directly: past the stability bound
    hw = SimHardware(PARAMS, seed=1, force_noise=0.5)
    ref = JointReference.hold(HOME + 2e-4)
    log = run_closed_loop(ROBOT, hw, law, lambda k, t: ref, 200, period=1e-3, start=HOME, on_violation="record")
    first = log.violations[0]
    assert first.violation.limit == "instability" and first.violation.severity == "fault"
    assert first.step <= 10 and "saturated with alternating sign" in first.violation.detail
    others = [v.step for v in log.violations if v.violation.limit in ("slider_speed", "soft_stroke", "hard_stroke")]
    assert all(step > first.step for step in others)


@pytest.mark.parametrize("gain", ["kp", "kd"])
@pytest.mark.parametrize("period", [1e-3, 1e-2])
def test_law_past_its_stability_bound_trips_before_the_soft_stroke(gain, period):
    """1.2x the margin-0 bound on the frictionless virtual robot: a growing oscillation, caught before the stroke."""
    plant = stability.joint_plant(PARAMS)
    law = PDG(ROBOT.dynamics, PARAMS, {gain: 1.2 * stability.largest_safe(PDG, gain, None, period, plant, margin=0.0)})
    hw = SimHardware(PARAMS, seed=2, force_noise=0.5, friction=False)
    ref = JointReference.hold(HOME + 2e-4)
    log = run_closed_loop(ROBOT, hw, law, lambda k, t: ref, int(0.4 / period), period=period, start=HOME,
                          on_violation="record")
    trip, stroke = _first_trip(log), _first_soft_stroke(log)
    assert trip is not None and (stroke is None or trip < stroke)
    assert np.abs(log.error[: trip + 1]).max() < 3e-3  # caught while the platform has moved millimetres at most


@pytest.mark.parametrize("period", [1e-3, 1e-2])
def test_tuned_tracking_laws_never_trip_over_the_papers_20_s_trajectory(period):
    """Paden-Panja and inverse dynamics on the multi-sine, 20 s with force noise (seeded): no trip, no limit."""
    setup = prepare(ROBOT, Conditions(model="nominal", period=period, seed=5))
    traj = multisine(ROBOT, period, duration=20.0)
    choices = gain_choices(setup, ("paden-panja", "inverse-dynamics-tracking"))
    for i, choice in enumerate(choices.values()):
        log = run_law(setup, build_controller(setup, choice), lambda k, t: traj.at(k), len(traj),
                      traj.position[0], run=i)  # raises SafetyError on any broken limit
        assert _first_trip(log) is None


def test_saturated_braking_does_not_trip():
    """Full command one way then the other, with a shrinking error (a hard stop), is not an oscillation."""
    det = InstabilityDetector(VOLTS)
    e = 0.02
    for k in range(400):
        v = 10.0 if k < 50 else -10.0 if k < 100 else 0.0
        e *= 0.97
        assert det.update(1e-3, (v, 0.0, 0.0), (e, 0.0, 0.0)) is None


def test_growing_nyquist_oscillation_of_the_command_trips_and_a_steady_one_does_not():
    """A command flipping sign every period trips once it has grown past the floor; constant amplitude never."""
    grow, steady = InstabilityDetector(VOLTS), InstabilityDetector(VOLTS)
    tripped = None
    for k in range(300):
        sign = 1.0 if k % 2 else -1.0
        if tripped is None and grow.update(1e-3, (0.0, 1.5 + sign * 0.01 * 1.05**k, 1.5), ZERO):
            tripped = k
        assert steady.update(1e-3, (0.0, 1.5 + sign * 1.0, 1.5), ZERO) is None
    assert tripped is not None and grow.axis == 1 and grow.unit == "V"
    assert 0.2 <= grow.amplitude < 0.3  # tripped as soon as the oscillation passed the 0.2 V floor


def test_limit_checker_reports_instability_with_slider_and_disarm_resets_it():
    """Through LimitChecker.check: a violation 'instability' on the oscillating slider; disarm forgets it."""
    lim = Limits.from_params(PARAMS)
    checker = LimitChecker(lim)
    s = np.full(3, 0.2)
    seen = None
    for k in range(200):
        volts = np.array([0.0, 0.0, (1.0 if k % 2 else -1.0) * 0.02 * 1.05**k])
        seen = checker.check(1e-3, s, np.zeros(3), volts, 0, reference=s)
        if seen is not None:
            break
        if k == 60:
            checker.disarm()  # a fresh start: the growth must be seen again
    assert seen is not None and seen.limit == "instability" and seen.axis == 2 and k > 60 + 4
    assert "command oscillation grew" in seen.message and seen.severity == "fault"


def test_detector_options_are_checked():
    """A non-positive floor or a range not straddling 0 V raises ConfigError naming it."""
    with pytest.raises(ConfigError, match="command_floor"):
        InstabilityDetector(VOLTS, command_floor=0.0)
    with pytest.raises(ConfigError, match="volt_limits"):
        InstabilityDetector((0.0, 10.0))
    with pytest.raises(ConfigError, match="highpass"):
        InstabilityDetector(VOLTS, highpass=math.nan)


def _feed(det: InstabilityDetector, reference: np.ndarray, error: np.ndarray, dt: float = 1e-3) -> int | None:
    """First period at which the detector trips on (q_d, e) per slider (quiet commands), or None."""
    for k in range(len(reference)):
        if det.update(dt, ZERO, error[k].tolist(), reference[k].tolist()):
            return k
    return None


def test_an_error_that_grows_with_a_growing_reference_is_a_driven_response_not_instability():
    """A 6 Hz road cue whose envelope grows 30x: a stable loop's error follows it as |S|·q_d
    (|S| = 1.3, a phase lag), growing half-cycle after half-cycle. It once tripped PD+G on the
    shipped bumpy-road script; judged against the reference it must not. The same error without
    the reference (the old rule) does trip, so the case is one the rule sees."""
    t = np.arange(0, 2.0, 1e-3)
    envelope = 5e-5 * np.exp(np.log(30.0) * np.clip(t - 0.5, 0.0, 1.0))  # 0.05 mm -> 1.5 mm over 1 s
    w = 2 * math.pi * 6.0
    reference = (0.45 + envelope * np.sin(w * t))[:, None] * np.ones(3)
    error = (1.3 * envelope * np.sin(w * t - 0.8))[:, None] * np.ones(3)
    assert _feed(InstabilityDetector(VOLTS), reference, error) is None
    alone = InstabilityDetector(VOLTS)
    assert any(alone.update(1e-3, ZERO, e.tolist()) for e in error)


def test_an_error_that_outgrows_the_reference_trips_while_a_reference_moves():
    """An unstable 20 Hz mode growing 10x a second under a steady 1 mm, 2 Hz sine: it trips once
    its peak passes twice the reference's oscillation as the detector sees it (through its 5 Hz
    first-order high-pass, |H| = 2/√(2² + 5²) = 0.371: 0.371 mm), well before a 10 mm excursion."""
    t = np.arange(0, 3.0, 1e-3)
    reference = (0.45 + 1e-3 * np.sin(2 * math.pi * 2.0 * t))[:, None] * np.ones(3)
    mode = 1e-5 * np.exp(np.log(10.0) * t) * np.sin(2 * math.pi * 20.0 * t)
    error = np.column_stack([mode, np.zeros_like(t), np.zeros_like(t)])
    k = _feed(InstabilityDetector(VOLTS), reference, error)
    assert k is not None
    peak = np.abs(mode[:k + 1]).max()
    seen = 1e-3 * 2.0 / math.hypot(2.0, 5.0)
    assert 2.0 * seen <= peak < 2.0 * seen * 1.5, peak  # just past 2x the reference's high-passed peak
