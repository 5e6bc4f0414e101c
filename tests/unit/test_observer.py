"""The momentum observer, the force guard and the admittance, against the virtual robot."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from server.control.controller import JointReference
from server.control.observer import Admittance, ForceGuard, MomentumObserver, resistance
from server.control.registry import create_controller
from server.control.runtime.runner import RunLog, run_closed_loop
from server.control.trajectories import Sine, plan
from server.errors import ConfigError
from server.model import load_robot
from server.model.kinematics import velocity_jacobians
from server.model.robot import Robot
from server.twin.job import plant_hardware

DISTURBANCE = np.array([30.0, -20.0, 10.0])  # [N] on sliders 1..3
STEP_AT = 200  # period at which the disturbance is switched on


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load_robot(None)


@pytest.fixture(scope="module")
def frictionless(robot: Robot) -> Robot:
    """The default robot without friction: plant and model agree exactly (no stiction)."""
    return Robot(robot.params.replace(drive={"viscous_friction": 0.0, "coulomb_friction": 0.0}))


def _hold_run(robot: Robot, steps: int, on: dict[int, np.ndarray]) -> RunLog:
    """PD+G holding the home sliders; at period k the disturbance becomes on[k] [N]."""
    T = robot.params.control.period
    home = np.array(robot.home.sliders)
    law = create_controller("pd-g", robot.dynamics, robot.params, period=T)
    hardware = plant_hardware(robot, home)
    hold = JointReference.hold(home)

    def on_step(k: int, t: float) -> None:
        if k in on:
            hardware.plant.set_disturbance(on[k])

    return run_closed_loop(robot, hardware, law, lambda k, t: hold, steps, period=T, start=home, on_step=on_step,
                           on_violation="record")


def _estimates(observer: MomentumObserver, log: RunLog) -> np.ndarray:
    return np.array([observer.update(log.sliders[k], log.velocity[k], log.forces[k]) for k in range(len(log.t))])


@pytest.fixture(scope="module")
def step_log(frictionless: Robot) -> RunLog:
    return _hold_run(frictionless, 700, {STEP_AT: DISTURBANCE})


@pytest.mark.parametrize("gain", [20.0, 50.0])
def test_estimate_is_a_first_order_response_with_time_constant_one_over_gain(frictionless, step_log, gain):
    """A disturbance step is estimated as D·(1 − e^{−K t}): the 63 % time is 1/K, the final value D."""
    T = frictionless.params.control.period
    r = _estimates(MomentumObserver(frictionless.dynamics, T, gain), step_log)
    # The disturbance acts from the period before STEP_AT (the plant step that read STEP_AT shows).
    t = step_log.t - (STEP_AT - 1) * T
    after = t > 0
    for i in range(3):
        frac = r[after, i] / DISTURBANCE[i]
        t63 = float(t[after][np.argmax(frac >= 1.0 - math.exp(-1.0))])
        assert t63 == pytest.approx(1.0 / gain, rel=0.15), f"slider {i + 1}"
        analytic = DISTURBANCE[i] * (1.0 - np.exp(-gain * t[after]))
        assert np.max(np.abs(r[after, i] - analytic)) < 0.2 * abs(DISTURBANCE[i]), f"slider {i + 1}"
    np.testing.assert_allclose(r[-1], DISTURBANCE, atol=1.5)


def test_estimate_is_near_zero_without_disturbance(frictionless, step_log):
    """Before the disturbance the estimate stays within the DAC's quantisation (~1 N)."""
    r = _estimates(MomentumObserver(frictionless.dynamics, frictionless.params.control.period), step_log)
    assert np.max(np.abs(r[:STEP_AT])) < 1.5
    assert np.max(np.abs(r[STEP_AT:])) > 25.0  # and the same run does see the disturbance


def test_compiled_and_generic_paths_agree(frictionless, step_log):
    """The machine-code update and the ModelTerms (numpy) path give the same residual."""

    class Terms:  # the model behind the protocol only: takes the generic path
        def __init__(self, model):
            self.model = model

        def terms(self, sliders, velocity, *, pose=None):
            return self.model.terms(sliders, velocity, pose=pose)

        def gravity(self, sliders, *, pose=None):
            return self.model.gravity(sliders, pose=pose)

        def friction(self, velocity):
            return self.model.friction(velocity)

    robot = load_robot(None)  # friction in the model, so the Coulomb ramp is exercised too
    T = robot.params.control.period
    fast, slow = MomentumObserver(robot.dynamics, T), MomentumObserver(Terms(robot.dynamics), T)
    assert fast._kernel is not None and slow._kernel is None
    np.testing.assert_allclose(_estimates(fast, step_log), _estimates(slow, step_log), atol=1e-8)


def test_estimate_with_friction_while_moving_and_at_rest(robot):
    """Default robot (friction, stiction): the estimate tracks D within 3 N while the sliders move;
    at rest it is off by at most the static friction."""
    T = robot.params.control.period
    h = robot.params.geometry.home_heave
    joint = plan(robot, Sine((h, 0.0, 0.0), "pitch", math.radians(8.0), 0.5, 4.0), period=T)
    law = create_controller("paden-panja", robot.dynamics, robot.params, period=T)
    hardware = plant_hardware(robot, joint.position[0])
    k_on = 2000

    def on_step(k: int, t: float) -> None:
        if k == k_on:
            hardware.plant.set_disturbance(DISTURBANCE)

    n = len(joint) + 800  # then 0.8 s at rest
    log = run_closed_loop(robot, hardware, law, lambda k, t: joint.at(min(k, len(joint) - 1)), n, period=T,
                          on_step=on_step, on_violation="record")
    observer = MomentumObserver(robot.dynamics, T)
    r = _estimates(observer, log)
    moving = np.all(np.abs(log.velocity) > 0.01, axis=1)
    settled = np.arange(n) > 300
    quiet, pushed = moving & settled & (np.arange(n) < k_on), moving & (np.arange(n) > k_on + 200)
    assert quiet.sum() > 200 and pushed.sum() > 200
    assert np.max(np.abs(r[quiet])) < 3.0
    assert np.max(np.abs(r[pushed] - DISTURBANCE)) < 3.0
    static = robot.params.drive.coulomb_friction  # the plant's breakaway force by default
    assert np.max(np.abs(r[-100:] - DISTURBANCE)) <= static + 2.0


def test_force_guard_latches_when_the_estimate_reaches_the_threshold(frictionless):
    """The guard trips at the period where max|r| first reaches the threshold, which the first-order
    response predicts, and stays latched after the push is gone until reset."""
    T = frictionless.params.control.period
    gain, threshold = 50.0, 20.0
    log = _hold_run(frictionless, 600, {STEP_AT: DISTURBANCE, 450: np.zeros(3)})
    observer, guard = MomentumObserver(frictionless.dynamics, T, gain), ForceGuard(threshold)
    trips = []
    for k in range(len(log.t)):
        est = observer.update(log.sliders[k], log.velocity[k], log.forces[k])
        if guard.check(observer.resistance(), log.t[k]):
            trips.append(k)
    assert guard.latched and trips[-1] == len(log.t) - 1  # still latched at the end, push long gone
    assert observer.resistance() < 2.0 and resistance(est) == observer.resistance()
    predicted = (STEP_AT - 1) * T - math.log(1.0 - threshold / np.max(np.abs(DISTURBANCE))) / gain
    assert guard.tripped_t == pytest.approx(predicted, abs=0.005)
    assert guard.tripped_value_n is not None and guard.tripped_value_n >= threshold
    assert "force limit" in guard.cause
    guard.reset()
    assert not guard.latched and guard.cause == ""


def test_force_guard_threshold_is_inclusive_and_latching():
    """Below the threshold nothing happens; at it the guard latches; a NaN estimate trips it too."""
    guard = ForceGuard(25.0)
    assert not guard.check(24.999, 0.0)
    assert guard.check(25.0, 0.1) and guard.tripped_t == 0.1
    assert guard.check(0.0, 0.2) and guard.tripped_value_n == 25.0
    assert guard.peak_n == 25.0
    other = ForceGuard(10.0)
    assert other.check(math.nan)
    with pytest.raises(ConfigError, match="threshold_n"):
        ForceGuard(0.0)


def test_platform_wrench_does_the_same_virtual_work_and_has_the_foot_signs(robot):
    """w = J⁻ᵀ·τ: wᵀ·(ż, γ̇, β̇) = τᵀ·ṡ for any ṡ; a push up on slider 1 (+x, the toes) is a heave
    force up and a pitch moment towards dorsiflexion (pitch < 0)."""
    T = robot.params.control.period
    observer = MomentumObserver(robot.dynamics, T)
    ik = robot.inverse_kinematics(robot.params.geometry.home_heave, 0.05, -0.03)
    fk = robot.forward_kinematics(ik.sliders)
    jac, _, _ = velocity_jacobians(robot.geometry, fk.pose6, fk.sliders)
    rng = np.random.default_rng(3)
    for _ in range(5):
        tau, sd = rng.normal(0, 20, 3), rng.normal(0, 0.05, 3)
        w = observer.platform_wrench(fk.sliders, tau, pose=fk)
        assert float(w @ (jac @ sd)) == pytest.approx(float(tau @ sd), rel=1e-9, abs=1e-12)
    w = observer.platform_wrench(robot.home.sliders, (10.0, 0.0, 0.0))
    assert w[0] > 0.0 and w[2] < 0.0 and abs(w[1]) < 1e-9


def test_admittance_moves_at_force_over_damping_and_stops_at_its_bounds():
    """A steady push f moves the offset at f/b (time constant m/b), never past the bound; a force
    within the deadband does nothing; pushing back leaves the bound."""
    T, m, b = 0.001, 2.0, 400.0
    adm = Admittance(m, b, period=T, lower_m=-0.005, upper_m=0.01, deadband_n=2.0)
    f = np.array([12.0, -6.0, 1.5])
    for _ in range(int(10 * m / b / T)):
        adm.step(f)
    np.testing.assert_allclose(adm.velocity, [(12.0 - 2.0) / b, (-6.0 + 2.0) / b, 0.0], rtol=0.02, atol=1e-12)
    assert adm.offset[2] == 0.0
    for _ in range(3000):
        x = adm.step(f)
    assert x[0] == pytest.approx(0.01) and x[1] == pytest.approx(-0.005) and adm.velocity[0] == 0.0
    assert adm.step(-f)[0] < 0.01
    with pytest.raises(ConfigError, match="lower_m"):
        Admittance(m, b, period=T, lower_m=0.001)


def test_observer_rejects_gains_beyond_half_the_sampling_rate(robot):
    """K ≤ 1/(2T): the message names the gain, its unit and the bound."""
    with pytest.raises(ConfigError, match=r"gain_per_s.*1/s.*500"):
        MomentumObserver(robot.dynamics, 0.001, 600.0)


def test_update_cost_is_reported(robot, step_log, capsys):
    """Cost of one update [µs], median and 99th percentile over 20 000 calls (printed, not asserted)."""
    observer = MomentumObserver(robot.dynamics, robot.params.control.period)
    s, v, f = step_log.sliders, step_log.velocity, step_log.forces
    n, cost = 20_000, np.empty(20_000)
    for k in range(n):
        j = k % len(s)
        t0 = time.perf_counter_ns()
        observer.update(s[j], v[j], f[j])
        cost[k] = (time.perf_counter_ns() - t0) / 1e3
    with capsys.disabled():
        print(f"\nMomentumObserver.update: median {np.median(cost):.2f} us, p99 {np.percentile(cost, 99):.2f} us")
    assert np.all(np.isfinite(observer.estimate))
