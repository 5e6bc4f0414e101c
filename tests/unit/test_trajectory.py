"""Trajectories: profiles, moves, sines, sequences, and their exact joint references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.control.trajectories import (
    Hold,
    MultiSine,
    PointToPoint,
    SegmentSequence,
    Sine,
    SineComponent,
    TrajectorySampler,
    blend,
    minimum_duration,
    plan,
)
from server.control.trajectories.profiles import PEAK_ACCELERATION, PEAK_VELOCITY
from server.errors import TrajectoryError
from server.model import kinematics as kin
from server.model import load_robot

ROBOT = load_robot()
HOME = np.array([ROBOT.params.geometry.home_heave, 0.0, 0.0])
TILT = np.array([0.47, math.radians(6.0), math.radians(-4.0)])


def _fd(traj, t, h=1e-5):
    """Central differences of pose and rate at times t."""
    a, b = traj.evaluate(t - h), traj.evaluate(t + h)
    return (b.pose - a.pose) / (2 * h), (b.rate - a.rate) / (2 * h)


@pytest.mark.parametrize("profile", ["quintic", "septic"])
def test_profile_goes_rest_to_rest_with_the_stated_peaks(profile):
    """p(0)=0, p(1)=1 with zero slope and curvature at both ends; peaks equal PEAK_* constants."""
    tau = np.linspace(0.0, 1.0, 200001)
    p, dp, ddp = blend(tau, profile)
    assert p[0] == 0.0 and p[-1] == 1.0 and dp[0] == dp[-1] == 0.0 and ddp[0] == ddp[-1] == 0.0
    assert abs(dp.max() - PEAK_VELOCITY[profile]) < 1e-9
    assert abs(np.abs(ddp).max() - PEAK_ACCELERATION[profile]) < 1e-6
    np.testing.assert_allclose(np.gradient(p, tau)[1:-1], dp[1:-1], atol=1e-6)


def test_minimum_jerk_is_the_quintic():
    """'minimum-jerk' names the same polynomial as 'quintic'."""
    a = PointToPoint(HOME, TILT, 1.0, profile="minimum-jerk").evaluate(np.linspace(0, 1, 11))
    b = PointToPoint(HOME, TILT, 1.0, profile="quintic").evaluate(np.linspace(0, 1, 11))
    np.testing.assert_array_equal(a.pose, b.pose)


def test_move_duration_from_limits_respects_and_touches_them():
    """With speed/accel limits the chosen duration keeps every axis within them, one of them reached."""
    vmax, amax = np.array([0.05, 0.2, 0.2]), np.array([0.5, 2.0, 2.0])
    move = PointToPoint(HOME, TILT, max_speed=vmax, max_accel=amax)
    s = move.evaluate(np.linspace(0, move.duration, 20001))
    ratio_v, ratio_a = np.abs(s.rate).max(axis=0) / vmax, np.abs(s.accel).max(axis=0) / amax
    assert ratio_v.max() <= 1 + 1e-9 and ratio_a.max() <= 1 + 1e-6
    assert max(ratio_v.max(), ratio_a.max()) > 0.999
    assert move.duration == pytest.approx(minimum_duration(TILT - HOME, max_speed=vmax, max_accel=amax))


def test_move_refuses_missing_or_too_short_durations():
    """No duration and no limits, a duration below the limits' minimum, or a zero move raise TrajectoryError."""
    with pytest.raises(TrajectoryError, match="give a duration"):
        PointToPoint(HOME, TILT)
    with pytest.raises(TrajectoryError, match=r"duration 0.1 s is too short .* needs >= "):
        PointToPoint(HOME, TILT, 0.1, max_speed=0.05)
    with pytest.raises(TrajectoryError, match="same"):
        PointToPoint(HOME, HOME, max_speed=0.1)
    with pytest.raises(TrajectoryError, match=r"max_speed \[m/s, rad/s, rad/s\] must be a number or 3 numbers > 0"):
        PointToPoint(HOME, TILT, max_speed=[0.1, -1.0, 0.1])
    with pytest.raises(TrajectoryError, match="3 finite numbers"):
        PointToPoint(HOME, [0.45, math.nan, 0.0], 1.0)


def test_task_rates_match_finite_differences():
    """Rates and accelerations of a move, a faded multi-sine and a sequence equal finite differences."""
    trajs = [PointToPoint(HOME, TILT, 1.3, profile="septic"),
             MultiSine(HOME, [SineComponent("heave", 0.01, 1.5), SineComponent("roll", 0.05, 0.7, 0.3),
                              SineComponent("pitch", 0.04, 2.0)], 3.0, fade=0.8),
             PointToPoint(HOME, TILT, 1.0).then_hold(0.5).then_move(HOME, 0.8)]
    for traj in trajs:
        t = np.linspace(0.01, traj.duration - 0.01, 97)
        d1, d2 = _fd(traj, t)
        s = traj.evaluate(t)
        np.testing.assert_allclose(s.rate, d1, atol=1e-7)
        np.testing.assert_allclose(s.accel, d2, atol=5e-5)


def test_faded_sine_starts_and_ends_at_rest_at_its_centre():
    """A sine with a fade begins and ends at its centre with zero rate and acceleration."""
    sine = Sine(HOME, "heave", 0.02, 1.0, cycles=4, fade=1.0)
    s = sine.evaluate([0.0, sine.duration])
    np.testing.assert_allclose(s.pose, [HOME, HOME], atol=1e-15)
    assert not s.rate.any() and not s.accel.any()
    assert sine.duration == 4.0


@settings(max_examples=40, deadline=None)
@given(amp=st.floats(0.001, 0.03), freq=st.floats(0.2, 3.0), phase=st.floats(-3.0, 3.0), t=st.floats(0.0, 2.0))
def test_unfaded_sine_is_the_closed_form(amp, freq, phase, t):
    """A single sine equals c + A·sin(2πft + φ) with its exact derivatives."""
    s = Sine(HOME, "pitch", amp, freq, 2.0, phase=phase).sample(t)
    w = 2 * math.pi * freq
    np.testing.assert_allclose(s.pose, HOME + np.array([0, 0, amp * math.sin(w * t + phase)]), atol=1e-14)
    np.testing.assert_allclose(s.rate, [0, 0, amp * w * math.cos(w * t + phase)], atol=1e-12)
    np.testing.assert_allclose(s.accel, [0, 0, -amp * w * w * math.sin(w * t + phase)], atol=1e-10)


def test_trajectory_rests_outside_its_time_span():
    """Before 0 and after the end a trajectory holds its end poses with zero rates."""
    move = PointToPoint(HOME, TILT, 1.0)
    s = move.evaluate([-1.0, 5.0])
    np.testing.assert_allclose(s.pose, [HOME, TILT])
    assert not s.rate.any() and not s.accel.any()


def test_sequence_refuses_a_position_jump():
    """Segments that do not join raise TrajectoryError naming both poses."""
    with pytest.raises(TrajectoryError,
                       match=r"segment 2 \(Hold\) starts at .* but segment 1 \(PointToPoint\) ends at"):
        SegmentSequence([PointToPoint(HOME, TILT, 1.0), Hold(HOME, 1.0)])
    seq = PointToPoint(HOME, TILT, 1.0).then(Hold(TILT, 0.5), PointToPoint(TILT, HOME, 1.0))
    assert seq.duration == 2.5 and len(seq.segments) == 3
    np.testing.assert_allclose(seq.sample(1.2).pose, TILT)


def test_planned_joint_reference_is_exact_kinematics():
    """q_d is the IK of each pose, and q̇_d, q̈_d match motion_from_task and finite differences of q_d."""
    traj = PointToPoint(HOME, TILT, 0.6).then(Sine(TILT, "roll", 0.05, 1.5, 0.6))
    ref = plan(ROBOT, traj, period=1e-3)
    for k in (10, 150, 420, 700, 1100):
        ik = ROBOT.inverse_kinematics(*ref.task.pose[k])
        m = kin.motion_from_task(ROBOT.geometry, ik.pose6, ik.sliders, ref.task.rate[k], ref.task.accel[k])
        np.testing.assert_allclose(ref.position[k], ik.sliders, atol=1e-14)
        np.testing.assert_allclose(ref.velocity[k], m.velocity, atol=1e-12)
        np.testing.assert_allclose(ref.acceleration[k], m.acceleration, atol=1e-10)
    h = 1e-6
    t = np.array([0.1, 0.3, 0.45, 0.8, 1.0])
    a, b = traj.evaluate(t - h), traj.evaluate(t + h)
    ja = kin.joint_samples(ROBOT.geometry, a.pose, a.rate, a.accel)
    jb = kin.joint_samples(ROBOT.geometry, b.pose, b.rate, b.accel)
    k = np.round(t / 1e-3).astype(int)
    np.testing.assert_allclose(ref.velocity[k], (jb.sliders - ja.sliders) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(ref.acceleration[k], (jb.velocity - ja.velocity) / (2 * h), atol=1e-4)


def test_unreachable_trajectory_names_first_time_pose_and_limit():
    """A move past the roll range fails before it starts, naming the first bad time, the pose and the limit."""
    far = np.array([0.45, math.radians(30.0), 0.0])
    move = PointToPoint(HOME, far, 2.0)
    with pytest.raises(TrajectoryError) as info:
        plan(ROBOT, move, period=0.01)
    err = info.value
    assert err.reason == "roll_range"
    assert "trajectory leaves the workspace at t = " in str(err) and "workspace.roll_range [-20, 20] deg" in str(err)
    # first sample with roll > 20° on the 10 ms grid
    t = np.arange(201) * 0.01
    first = t[move.evaluate(t).pose[:, 1] > math.radians(20.0)][0]
    assert err.time == pytest.approx(first) and err.pose[1] > math.radians(20.0)


def test_too_fast_trajectory_is_refused_naming_the_slider():
    """A heave sine faster than the motors can turn raises TrajectoryError naming slider and speed limit."""
    sine = Sine(HOME, "heave", 0.02, 4.0, 1.0)  # peak 0.5 m/s > 0.333 m/s at 2000 rpm, 10 mm lead
    with pytest.raises(TrajectoryError, match=r"slider 1 speed .* exceeds 0.3333 m/s"):
        plan(ROBOT, sine, period=1e-3)
    plan(ROBOT, sine, period=1e-3, check_speed=False)


def test_sample_between_grid_points_interpolates_closely():
    """sample(t) off the grid is within 1e-9 m of the exact reference (Hermite on a 1 ms grid)."""
    traj = Sine(HOME, "heave", 0.02, 1.0, 2.0)
    ref = plan(ROBOT, traj, period=1e-3)
    exact = TrajectorySampler(ROBOT, traj, check_period=None)
    rng = np.random.default_rng(3)
    for t in rng.uniform(0.0, 1.99, 25):
        a, b = ref.sample(t), exact.sample(t)
        np.testing.assert_allclose(a.position, b.position, atol=1e-9)
        np.testing.assert_allclose(a.velocity, b.velocity, atol=1e-5)
        np.testing.assert_allclose(a.acceleration, b.acceleration, atol=2e-3)
    on_grid = ref.sample(0.5)
    np.testing.assert_array_equal(on_grid.position, ref.position[500])


def test_plan_ends_at_rest_at_the_goal():
    """After the last sample the planned reference holds the goal's sliders with zero rates."""
    ref = plan(ROBOT, PointToPoint(HOME, TILT, 0.5), period=0.01)
    end = ref.at(10_000)
    np.testing.assert_allclose(end.position, ROBOT.inverse_kinematics(*TILT).sliders, atol=1e-14)
    assert not end.velocity.any() and len(ref) == 51
