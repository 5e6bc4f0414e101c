"""The jog limiter and the per-cycle workspace code (server.control.trajectories.jog)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.trajectories.jog import JogLimiter, pose_code_function
from server.model.params import load_params
from server.model.workspace import check_pose

P = load_params()
HOME = np.array([0.45, 0.0, 0.0])
DT = 0.001


def test_pose_code_function_agrees_with_check_pose():
    """The per-cycle pose check gives the same verdict as check_pose on random poses (seeded)."""
    code = pose_code_function(P)
    rng = np.random.default_rng(3)
    poses = zip(rng.uniform(0.3, 0.6, 200), rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.5, 0.5, 200), strict=True)
    for z, r, p in poses:
        assert (code(z, r, p) == 0) == check_pose(P, z, r, p).reachable


def test_jog_respects_speed_and_acceleration_limits():
    """The reference rate never exceeds max_speed and changes by at most max_accel·dt per cycle."""
    jog = JogLimiter(P)
    jog.start(HOME)
    rates = []
    for k in range(400):
        jog.command([1.0, -1.0, 0.05], k * DT)  # far above the limits
        jog.step(k * DT, DT)
        rates.append(jog.rate.copy())
    rates = np.array(rates)
    assert np.all(np.abs(rates) <= np.array(jog.max_speed) + 1e-12)
    assert np.all(np.abs(np.diff(rates, axis=0)) <= np.array(jog.max_accel) * DT + 1e-12)
    assert rates[-1] == pytest.approx([jog.max_speed[0], -jog.max_speed[1], 0.05])


def test_jog_stops_by_itself_without_new_commands():
    """A front end that stops sending jog requests: the jog decelerates to rest after the timeout."""
    jog = JogLimiter(P, timeout=0.1)
    jog.start(HOME)
    jog.command([0.02, 0.0, 0.0], 0.0)
    for k in range(1000):
        jog.step(k * DT, DT)
    assert jog.rate[0] == 0.0 and jog.pose[0] < HOME[0] + 0.02 * 0.2


def test_jog_never_leaves_the_workspace():
    """Jogging roll into the boundary brakes and stops inside; every reference pose is reachable."""
    jog = JogLimiter(P, max_speed=(0.02, math.radians(30), math.radians(30)))
    jog.start(HOME)
    for k in range(3000):
        jog.command([0.0, math.radians(30), 0.0], k * DT)
        pose = jog.step(k * DT, DT)
        assert check_pose(P, *pose).reachable
    assert jog.rate[1] == 0.0 and jog.blocked
    assert jog.pose[1] == pytest.approx(P.workspace.roll_range[1], abs=math.radians(0.5))


def test_nan_jog_request_is_treated_as_stop():
    """A non-finite jog rate is taken as 0: the reference stays finite."""
    jog = JogLimiter(P)
    jog.start(HOME)
    jog.command([math.nan, math.inf, 0.0], 0.0)
    for k in range(10):
        assert np.all(np.isfinite(jog.step(k * DT, DT)))
    np.testing.assert_array_equal(jog.pose, HOME)
