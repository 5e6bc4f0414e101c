"""The active-assisted source (server.control.trajectories.assist), stepped alone: the admittance
against the analytic second-order response to a constant moment, the range clamp (no overshoot, at
rest at the bound), the rate and acceleration limits, the deadband, the glide back to the centre,
the wrench against the observer's platform_wrench, and the StartAssist messages (field, unit, bound)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from server.control.link import commands
from server.control.observer import MomentumObserver
from server.control.trajectories.assist import (
    AssistSettings,
    AssistSource,
    check_range,
    default_deadband,
    range_points,
    survey_range,
)
from server.control.trajectories.jog import pose_code_function
from server.errors import CommandError, TrajectoryError
from server.model import load_robot

ROBOT = load_robot()
Z = ROBOT.params.geometry.home_heave
CENTRE = (Z, 0.0, 0.0)
T = ROBOT.params.control.period
CODE = pose_code_function(ROBOT.params)


def settings(**over) -> AssistSettings:
    values = {"centre": CENTRE, "roll_range": (-0.2, 0.2), "pitch_range": (-0.2, 0.2), "inertia": (0.5, 0.5),
              "damping": (10.0, 10.0), "stiffness": (0.0, 0.0), "deadband": (0.0, 0.0), "max_rate": 1.0,
              "max_accel": 20.0, **over}
    return AssistSettings(**values)


def push(src: AssistSource, moment: tuple[float, float]) -> None:
    """Feed the slider forces that make the platform wrench (0 N, roll, pitch moment) at the source's pose:
    τ = Jᵀ·w, J from the robot's own Jacobian (an independent path from the source's J⁻¹)."""
    jac = ROBOT.jacobian(*src.pose)
    src.observe(jac.T @ np.array([0.0, moment[0], moment[1]]))


def run(src: AssistSource, moment: tuple[float, float], seconds: float, t0: float = 0.0):
    """Step ``src`` under a constant moment: end time, (N,) times, (N, 2) offsets, rates, and (N, 3) poses."""
    n = round(seconds / T)
    ts, x, v, poses = np.empty(n), np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 3))
    t = t0
    for k in range(n):
        push(src, moment)
        t += T
        src.step(t, T)
        ts[k], x[k], v[k], poses[k] = t - t0, src.offset, src.rate, src.pose
    return t, ts, x, v, poses


@pytest.mark.parametrize(("stiffness", "label"), [(0.0, "mass-damper"), (40.0, "underdamped"), (30.0, "overdamped")])
def test_step_response_matches_the_analytic_second_order_response(stiffness, label):
    """M·ẍ + D·ẋ + K·x = w from rest: the pitch offset follows the closed form; roll stays 0, heave held."""
    m, d, w = 0.5, 10.0, 3.0
    if label == "underdamped":
        m = 2.0  # ζ = D/(2√(KM)) = 0.56
    src = AssistSource(ROBOT, CODE, settings(inertia=(m, m), damping=(d, d), stiffness=(stiffness, stiffness)), 0.0)
    _, ts, x, _, poses = run(src, (0.0, w), 1.0 if stiffness else 0.6)  # inside the ±0.2 rad range
    if stiffness == 0.0:
        tau = m / d
        expected = w / d * (ts - tau * (1.0 - np.exp(-ts / tau)))
    else:
        wn, zeta = math.sqrt(stiffness / m), d / (2.0 * math.sqrt(stiffness * m))
        if zeta < 1.0:
            wd = wn * math.sqrt(1.0 - zeta ** 2)
            expected = w / stiffness * (1.0 - np.exp(-zeta * wn * ts) * (np.cos(wd * ts)
                                                                        + zeta / math.sqrt(1 - zeta ** 2)
                                                                        * np.sin(wd * ts)))
        else:
            r1, r2 = -wn * (zeta - math.sqrt(zeta ** 2 - 1)), -wn * (zeta + math.sqrt(zeta ** 2 - 1))
            expected = w / stiffness * (1.0 + (r2 * np.exp(r1 * ts) - r1 * np.exp(r2 * ts)) / (r1 - r2))
    assert np.max(np.abs(x[:, 1] - expected)) < 1e-3 * np.max(np.abs(expected))
    assert np.max(np.abs(x[:, 0])) < 1e-9 and np.all(poses[:, 0] == Z)
    if label == "underdamped":
        assert x[:, 1].max() > 1.05 * w / stiffness  # it does overshoot its rest offset, as the closed form says


def test_a_positive_moment_moves_the_axis_positive_and_sliders_follow_the_exact_ik():
    """A pitch moment > 0 pitches the platform > 0 (front down); the slider reference is the IK of the pose,
    its velocity J⁻¹·ẋ (the robot's Jacobian)."""
    src = AssistSource(ROBOT, CODE, settings(), 0.0)
    run(src, (0.0, 5.0), 0.3)
    ref = src.step(0.3 + T, T)
    h, r, p = src.pose
    assert p > 0.0 and abs(r) < 1e-9 and h == Z
    np.testing.assert_allclose(ref.position, ROBOT.inverse_kinematics(h, r, p).sliders, atol=1e-12)
    rate = np.array([0.0, *src.rate])
    np.testing.assert_allclose(ref.velocity, np.linalg.solve(ROBOT.jacobian(h, r, p), rate), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_clamp_at_the_range_bound_no_overshoot_and_at_rest_there(sign):
    """A strong push: the offset decelerates into the bound at most at max_accel, reaches it at rest, never
    passes it, and stays; a push the other way moves it off at once."""
    amax = 4.0
    src = AssistSource(ROBOT, CODE, settings(roll_range=(-0.05, 0.1), pitch_range=(-0.08, 0.12), max_rate=0.5,
                                             max_accel=amax), 0.0)
    t, _, x, v, _ = run(src, (sign * 30.0, sign * 30.0), 1.5)
    bounds = (0.1, 0.12) if sign > 0 else (-0.05, -0.08)
    for i in range(2):
        assert np.all(sign * x[:, i] <= sign * bounds[i] + 1e-12)  # never beyond the bound
        assert x[-1, i] == pytest.approx(bounds[i], abs=1e-12) and v[-1, i] == 0.0
        assert np.all(np.abs(np.diff(v[:, i])) <= amax * T * (1.0 + 1e-9))  # braking at max_accel at most
    assert src.at_bound == ("roll high, pitch high" if sign > 0 else "roll low, pitch low")
    _, _, x2, _, _ = run(src, (-sign * 30.0, -sign * 30.0), 0.05, t)
    assert sign * x2[-1, 1] < sign * bounds[1] and src.at_bound == ""


def test_rate_and_acceleration_limits():
    """Unlimited by the range, a big moment drives the rate up at max_accel to max_rate and no further."""
    vmax, amax = 0.3, 3.0
    src = AssistSource(ROBOT, CODE, settings(max_rate=vmax, max_accel=amax, damping=(1.0, 1.0)), 0.0)
    _, _, _, v, _ = run(src, (50.0, -50.0), 0.25)
    assert np.all(np.abs(v) <= vmax + 1e-15)
    assert np.all(np.abs(np.diff(v, axis=0)) <= amax * T + 1e-12)
    assert v[-1, 0] == pytest.approx(vmax) and v[-1, 1] == pytest.approx(-vmax)
    assert abs(v[int(0.05 / T), 0] - amax * 0.05) < amax * T * 2  # ramps at max_accel while below the limit


def test_deadband():
    """A moment inside the deadband moves nothing; beyond it the steady rate is (w − δ)/D."""
    band, d = 3.0, 10.0
    src = AssistSource(ROBOT, CODE, settings(deadband=(band, band), damping=(d, d), inertia=(0.1, 0.1)), 0.0)
    _, _, x, v, _ = run(src, (2.9, -2.9), 1.0)
    assert np.all(x == 0.0) and np.all(v == 0.0)
    _, _, _, v, _ = run(src, (5.0, -7.0), 0.5, 1.0)
    assert v[-1, 0] == pytest.approx((5.0 - band) / d, rel=1e-6)
    assert v[-1, 1] == pytest.approx(-(7.0 - band) / d, rel=1e-6)


def test_default_deadband_is_the_static_friction_as_a_moment():
    """δ_k = f_c·max Σ_i |J⁻¹_ik| over the box: 15 N per slider on the default robot, ~2.9 and ~3.3 N·m level at
    the home heave, a little more over a box (J⁻¹ from the robot's own Jacobian at the corners)."""
    fc = ROBOT.params.drive.coulomb_friction
    roll, pitch = default_deadband(ROBOT, CENTRE)
    jinv = np.linalg.inv(ROBOT.jacobian(*CENTRE))
    assert (roll, pitch) == pytest.approx((fc * np.abs(jinv[:, 1]).sum(), fc * np.abs(jinv[:, 2]).sum()))
    assert 2.5 < roll < 3.2 and 3.0 < pitch < 3.6
    box = default_deadband(ROBOT, CENTRE, (-0.3, 0.3), (-0.3, 0.3))
    corners = [np.linalg.inv(ROBOT.jacobian(Z, r, p)) for r in (-0.3, 0.3) for p in (-0.3, 0.3)]
    assert box[0] >= max(fc * np.abs(j[:, 1]).sum() for j in corners) - 1e-12 and box[0] > roll
    assert box[1] >= max(fc * np.abs(j[:, 2]).sum() for j in corners) - 1e-12 and box[1] > pitch


def test_moment_equals_the_observer_platform_wrench():
    """observe() gives MomentumObserver.platform_wrench's roll and pitch moments and heave force at the pose."""
    src = AssistSource(ROBOT, CODE, settings(), 0.0)
    run(src, (4.0, -6.0), 0.2)
    observer = MomentumObserver(ROBOT.dynamics, T)
    tau = np.array([20.0, -35.0, 12.0])
    src.observe(tau)
    sliders = ROBOT.inverse_kinematics(*src.pose).sliders
    w = observer.platform_wrench(sliders, tau)
    assert src.heave_force == pytest.approx(w[0], abs=1e-9)
    assert src.moment == pytest.approx((w[1], w[2]), abs=1e-9)


def test_duration_ends_with_a_smooth_return_to_the_centre():
    """After duration_s the push is ignored: it coasts to rest, glides to the centre (rate continuous, inside
    the range), and is done there at rest."""
    src = AssistSource(ROBOT, CODE, settings(duration=0.5, max_rate=0.4, max_accel=4.0), 0.0)
    t, _, x, v, _ = run(src, (0.0, 6.0), 0.5)
    assert src.phase == "returning" and x[-1, 1] > 0.05 and "duration_s 0.5 s" in src.reason
    _, _, x2, v2, _ = run(src, (0.0, 6.0), 3.0, t)
    assert src.done and src.offset == (0.0, 0.0) and src.rate == (0.0, 0.0)
    assert np.max(np.abs(np.diff(np.vstack([v, v2]), axis=0))) <= 4.0 * T * 1.01  # no step in the rate
    assert np.all(x2[:, 1] >= -1e-12) and np.all(x2[:, 1] <= 0.2)


def test_stop_where_it_is_comes_to_rest_without_returning():
    src = AssistSource(ROBOT, CODE, settings(max_rate=0.3, max_accel=3.0), 0.0)
    t, _, x, _, _ = run(src, (0.0, 6.0), 0.3)
    src.stop(t, to_centre=False)
    assert src.phase == "stopping"
    run(src, (0.0, 6.0), 1.5, t)
    assert src.done and src.rate == (0.0, 0.0) and src.offset[1] >= x[-1, 1] > 0.02


def test_check_range_names_the_first_pose_outside_the_workspace():
    assert check_range(ROBOT, CODE, CENTRE, (-0.2, 0.2), (-0.2, 0.2)) == ""
    assert len(range_points(CENTRE, (-0.1, 0.1), (-0.1, 0.1), per_edge=9)) == 5 + 4 * 9
    why = check_range(ROBOT, CODE, CENTRE, (-0.1, 0.1), (-0.1, 0.45))
    assert "outside the workspace: pitch_range" in why and "pitch 25.78 deg" in why
    with pytest.raises(TrajectoryError, match="outside the workspace: roll_range"):
        default_deadband(ROBOT, CENTRE, (-0.5, 0.1), (0.0, 0.0))


def test_survey_speed_per_rate_is_the_worst_slider_speed_at_unit_rates():
    """speed_per_rate = max over the points of max_i (|J⁻¹_i,roll| + |J⁻¹_i,pitch|): at least what the corners
    ask (the robot's own Jacobian there)."""
    survey = survey_range(ROBOT, CODE, CENTRE, (-0.2, 0.2), (-0.1, 0.25))
    corners = [np.linalg.inv(ROBOT.jacobian(Z, r, p)) for r in (-0.2, 0.2) for p in (-0.1, 0.25)]
    worst = max(float(np.max(np.abs(j[:, 1]) + np.abs(j[:, 2]))) for j in corners)
    assert survey.problem == "" and worst <= survey.speed_per_rate < worst * 1.2


def test_cost_per_period():
    """Benchmark (printed, not asserted): observe() + step() per period, µs median and 99th percentile."""
    src = AssistSource(ROBOT, CODE, settings(roll_range=(-0.3, 0.3), pitch_range=(-0.3, 0.3), max_rate=0.2), 0.0)
    tau = np.array([-40.0, 20.0, 25.0])
    samples = np.empty(3000)
    t = 0.0
    for k in range(samples.size + 200):
        t += T
        c0 = time.perf_counter_ns()
        src.observe(tau)
        src.step(t, T)
        if k >= 200:
            samples[k - 200] = (time.perf_counter_ns() - c0) * 1e-3
    print(f"\nassist observe+step: median {np.median(samples):.1f} us, p99 {np.percentile(samples, 99):.1f} us")
    assert src.offset[1] != 0.0


def test_settings_and_command_messages_name_field_unit_and_bound():
    with pytest.raises(TrajectoryError, match=r"assist pitch_range must be finite \(low, high\) .*\[rad\]"):
        settings(pitch_range=(0.1, 0.2))
    with pytest.raises(TrajectoryError, match=r"assist inertia must be 2 finite values > 0 .*\[kg\*m\^2\]"):
        settings(inertia=(0.0, 1.0))
    ok = {"centre": CENTRE, "roll_range_rad": (-0.1, 0.1), "pitch_range_rad": (-0.1, 0.1)}
    for over, pattern in [
        ({"roll_range_rad": (0.1, 0.2)}, r"assist.roll_range_rad must be \(low, high\) with -0.6 <= low <= 0 <= high"
                                         r" <= 0.6 \[rad\]"),
        ({"pitch_range_rad": (-0.1,)}, r"assist.pitch_range_rad must be 2 finite numbers \(low, high\) \[rad\]"),
        ({"inertia_kgm2": (0.0, 1.0)}, r"assist.inertia_kgm2 must be in \[0.001, 100\] \[kg\*m\^2\]"),
        ({"damping_nms_per_rad": (1.0, math.nan)}, r"assist.damping_nms_per_rad must be a finite number "
                                                   r"\[N\*m\*s/rad\]"),
        ({"stiffness_nm_per_rad": (-1.0, 0.0)}, r"assist.stiffness_nm_per_rad must be in \[0, 10000\] \[N\*m/rad\]"),
        ({"deadband_nm": (1.0, 200.0)}, r"assist.deadband_nm must be in \[0, 100\] \[N\*m\]"),
        ({"max_rate_radps": 2.0}, r"assist.max_rate_radps must be in \(0, 1\] \[rad/s\]"),
        ({"max_accel_radps2": 0.0}, r"assist.max_accel_radps2 must be in \(0, 20\] \[rad/s\^2\]"),
        ({"force_limit_n": -5.0}, r"assist.force_limit_n must be in \(0, 10000\] \[N\]"),
        ({"duration_s": 0.01}, r"assist.duration_s must be in \[0.1, 3600\] \[s\]"),
        ({"centre": (Z, 0.0, "up")}, r"assist.centre must be a finite number \[m, rad, rad\]"),
    ]:
        with pytest.raises(CommandError, match=pattern):
            commands.StartAssist(**{**ok, **over})
    with pytest.raises(CommandError, match=r"assist_stop.to_centre must be True or False"):
        commands.StopAssist(to_centre=1)  # type: ignore[arg-type]
    assert commands.StartAssist(**ok).kind == "assist"
