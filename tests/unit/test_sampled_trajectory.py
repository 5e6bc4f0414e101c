"""SampledTrajectory: a quintic spline through pose samples, at rest at both ends."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.trajectories import Hold, SampledTrajectory, TaskTrajectory
from server.errors import TrajectoryError


def _min_jerk(t, T, a, b):
    """Minimum-jerk (quintic) move from a to b over T: pose, rate, accel (closed form)."""
    s = t / T
    pos = a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    vel = (b - a) * (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    acc = (b - a) * (60 * s - 180 * s**2 + 120 * s**3) / T**2
    return pos, vel, acc


def test_reproduces_a_quintic_at_rest_exactly():
    """Samples of a minimum-jerk move (a quintic at rest at both ends) give back its pose, rate and accel."""
    T = 2.0
    a, b = np.array([0.40, -0.1, 0.05]), np.array([0.48, 0.2, -0.1])
    ts = np.linspace(0.0, T, 41)
    pose = np.column_stack([_min_jerk(ts, T, a[i], b[i])[0] for i in range(3)])
    traj = SampledTrajectory(ts, pose, label="mj")
    probe = np.linspace(0.0, T, 333)
    got = traj.evaluate(probe)
    for i in range(3):
        p, v, acc = _min_jerk(probe, T, a[i], b[i])
        np.testing.assert_allclose(got.pose[:, i], p, atol=1e-12)
        np.testing.assert_allclose(got.rate[:, i], v, atol=1e-10)
        np.testing.assert_allclose(got.accel[:, i], acc, atol=1e-8)
    assert isinstance(traj, TaskTrajectory) and traj.duration == T and "mj" in repr(traj)


def test_passes_through_samples_and_rests_at_the_ends():
    """Through every sample; rate and accel zero at t = 0 and t = duration (rest_ends)."""
    rng = np.random.default_rng(3)
    ts = np.concatenate([[0.0], np.cumsum(rng.uniform(0.005, 0.02, 199))])
    pose = np.column_stack([0.45 + 0.01 * np.sin(3 * ts), 0.1 * np.sin(ts), 0.05 * np.cos(2 * ts)])
    traj = SampledTrajectory(ts, pose)
    np.testing.assert_allclose(traj.evaluate(ts).pose, pose, atol=1e-12)
    ends = traj.evaluate([0.0, traj.duration])
    np.testing.assert_allclose(ends.rate[:, :], 0.0, atol=1e-9)
    np.testing.assert_allclose(ends.accel[:, :], 0.0, atol=1e-6)


def test_rate_and_accel_are_the_derivatives():
    """Rate and accel match central differences of the pose (free ends)."""
    ts = np.linspace(0.0, 3.0, 61)
    pose = np.column_stack([0.45 + 0.02 * np.sin(ts), 0.1 * ts**2 / 9, np.sin(2 * ts) * 0.05])
    traj = SampledTrajectory(ts, pose, rest_ends=False)
    t, h = np.linspace(0.1, 2.9, 50), 1e-5
    mid, up, down = traj.evaluate(t), traj.evaluate(t + h), traj.evaluate(t - h)
    np.testing.assert_allclose(mid.rate, (up.pose - down.pose) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(mid.accel, (up.rate - down.rate) / (2 * h), atol=1e-4)


def test_chains_with_other_segments():
    """It joins a hold at its end pose (a TaskTrajectory like any other)."""
    traj = SampledTrajectory([0.0, 1.0, 2.0], [[0.45, 0, 0], [0.46, 0.1, 0], [0.45, 0, 0]])
    seq = traj.then(Hold(traj.end, 1.0))
    assert seq.duration == pytest.approx(3.0)
    np.testing.assert_allclose(seq.sample(2.5).pose, [0.45, 0, 0], atol=1e-12)


@pytest.mark.parametrize(("t", "pose", "words"), [
    ([0.0], [[0.45, 0, 0]], "at least 2"),
    ([0.1, 1.0], [[0.45, 0, 0]] * 2, "start at 0"),
    ([0.0, 1.0, 1.0], [[0.45, 0, 0]] * 3, "strictly increasing"),
    ([0.0, 1.0], [[0.45, 0]] * 2, "(2, 3)"),
    ([0.0, np.nan], [[0.45, 0, 0]] * 2, "finite"),
])
def test_bad_samples_are_refused(t, pose, words):
    """Too few samples, a late start, repeated times, a wrong shape, NaN: TrajectoryError naming the problem."""
    with pytest.raises(TrajectoryError, match=None) as info:
        SampledTrajectory(t, pose)
    assert words in str(info.value)
