"""The plan check (server.control.safety.plan_check): planned samples, target poses, sampled poses."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from server.control.safety.limits import Limits
from server.control.safety.plan_check import (
    check_plan_grid,
    check_plan_samples,
    check_target,
    check_task_samples,
)
from server.control.trajectories import plan
from server.control.trajectories.point_to_point import PointToPoint
from server.control.trajectories.sine import Sine
from server.experiments.references import multisine, sweep_frequencies, sweep_sine
from server.model import load_robot

ROBOT = load_robot()
P = ROBOT.params
LIMITS = Limits.from_params(P)
HOME = np.array([0.45, 0.0, 0.0])
H = ROBOT.geometry.home_heave


def _check(joint, **kw) -> str:
    return check_plan_samples(joint.position, joint.velocity, joint.acceleration, period=joint.period,
                              limits=LIMITS, **kw)


def _quintic(period: float, goal=(0.01, 0.0, 0.0), duration: float = 0.5):
    return plan(ROBOT, PointToPoint((H, 0.0, 0.0), (H + goal[0], goal[1], goal[2]), duration), period=period)


@pytest.mark.parametrize("period", [0.001, 0.01])
def test_planned_trajectories_always_pass(period):
    """Quintic moves (seeded, down to 1 mm in 50 ms), multi-sine, sweeps and a 5 Hz sine pass at 1 and 10 ms."""
    rng = np.random.default_rng(11)
    plans = [multisine(ROBOT, period), multisine(ROBOT, period, duration=5.0, fade=0.5),
             _quintic(period, (0.001, 0.0, 0.0), 0.05), _quintic(period, (0.03, 0.0, 0.0), 0.2),
             plan(ROBOT, Sine((H, 0.0, 0.0), "heave", 0.002, 5.0, cycles=4, fade=0.2), period=period)]
    plans += [sweep_sine(ROBOT, period, f) for f in sweep_frequencies()]
    for _ in range(8):
        goal = (rng.uniform(-0.04, 0.04), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1))
        plans.append(_quintic(period, goal, float(rng.uniform(0.3, 1.5))))
    for joint in plans:
        assert _check(joint) == ""


def test_velocity_twice_its_positions_is_refused_naming_the_sample():
    """Positions kept, velocity doubled: refused at the first sample it shows, with time, slider, value, tolerance."""
    joint = _quintic(0.001)
    why = _check(dataclasses.replace(joint, velocity=joint.velocity * 2.0))
    assert why.startswith("trajectory velocity contradicts its position") and "slider 1" in why
    k = int(why.split("sample ")[1].split(" ")[0])
    assert 0 < k < len(joint) - 1 and f"t = {k * 0.001:.6g} s" in why
    d = abs(joint.velocity[k, 0])
    assert d > 1e-3 and "tolerance" in why and "m/s" in why


def test_acceleration_with_its_sign_flipped_is_refused():
    """Positions and velocities kept, acceleration negated: refused as contradicting the velocity, in m/s^2."""
    joint = _quintic(0.01, (0.02, 0.0, 0.0), 0.5)
    why = _check(dataclasses.replace(joint, acceleration=-joint.acceleration))
    assert why.startswith("trajectory acceleration contradicts its velocity") and "m/s^2" in why


@pytest.mark.parametrize("period", [0.001, 0.01])
def test_a_position_jump_is_refused_at_its_neighbour(period):
    """A 0.1 mm jump of one slider's position at sample k: refused at sample k−1, naming slider 2."""
    joint = _quintic(period, (0.0, 0.05, 0.0), 1.0)
    k = len(joint) // 3
    position = joint.position.copy()
    position[k:, 1] += 1e-4
    why = _check(dataclasses.replace(joint, position=position))
    assert f"sample {k - 1} " in why and "slider 2" in why and "velocity contradicts" in why


def test_each_bound_is_named_with_value_and_bound():
    """Non-finite, soft stroke, slider speed and acceleration each refuse naming sample, slider, value and bound."""
    joint = _quintic(0.001)
    n = len(joint) // 2
    q = joint.position.copy()
    q[n, 2] = math.nan
    assert "non-finite" in _check(dataclasses.replace(joint, position=q)) and f"sample {n} " in _check(
        dataclasses.replace(joint, position=q))
    q = joint.position.copy()
    q[n, 0] = 0.5
    why = _check(dataclasses.replace(joint, position=q))
    assert "soft stroke" in why and "position 0.5 m" in why and f"sample {n} " in why and "slider 1" in why
    v = joint.velocity.copy()
    v[n, 1] = 1.0
    why = _check(dataclasses.replace(joint, velocity=v))
    assert "slider speed 1 m/s" in why and f"exceeds {LIMITS.max_slider_speed:.6g} m/s" in why and "slider 2" in why
    a = joint.acceleration.copy()
    a[n, 0] = 2e3
    why = _check(dataclasses.replace(joint, acceleration=a))
    assert "slider acceleration 2000 m/s^2" in why and f"exceeds {LIMITS.max_slider_accel:.6g} m/s^2" in why
    assert LIMITS.max_slider_accel == pytest.approx(3330.088 / (1.2 + 0.6 + 4.0 / 3.0), rel=1e-4)


def test_grid_and_shapes_are_checked():
    """A plan on another grid, a bad period or bad shapes are refused naming what is wrong."""
    assert check_plan_grid(0.01, 0.001).startswith("trajectory planned at period 0.01 s")
    assert check_plan_grid(0.001, 0.001) == ""
    joint = _quintic(0.001)
    assert "finite number > 0" in check_plan_samples(joint.position, joint.velocity, joint.acceleration,
                                                     period=0.0, limits=LIMITS)
    assert "shape (N, 3)" in check_plan_samples(joint.position[:, :2], joint.velocity, joint.acceleration,
                                                period=0.001, limits=LIMITS)


def test_overlapping_chunks_find_what_the_whole_check_finds():
    """Chunks overlapping by two samples, each checked with its offset, report the whole plan's first fault."""
    joint = _quintic(0.001, (0.0, 0.05, 0.0), 1.0)
    position = joint.position.copy()
    position[613:, 1] += 1e-4
    whole = check_plan_samples(position, joint.velocity, joint.acceleration, period=0.001, limits=LIMITS)
    assert "sample 612 " in whole
    size = 100
    found = ""
    for start in range(0, len(joint), size - 2):
        sl = slice(start, start + size)
        found = check_plan_samples(position[sl], joint.velocity[sl], joint.acceleration[sl], period=0.001,
                                   limits=LIMITS, offset=start)
        if found:
            break
    assert found == whole


def test_loop_check_plan_uses_the_one_check():
    """ControlLoop.check_plan refuses the doubled-velocity plan with the plan check's reason."""
    from server.control.link.options import LoopOptions
    from server.control.runtime.loop import ControlLoop
    from server.io.sim import SimHardware

    loop = ControlLoop(ROBOT, SimHardware(P, seed=1, start=ROBOT.home.sliders), LoopOptions(heartbeat_timeout=math.inf))
    joint = _quintic(loop.period)
    assert loop.check_plan(joint) == ""
    bad = dataclasses.replace(joint, velocity=joint.velocity * 2.0)
    assert loop.check_plan(bad) == _check(bad) != ""
    assert loop.check_plan(_quintic(loop.period * 10)).startswith("trajectory planned at period")


def test_target_check():
    """A target inside the workspace passes; one outside is refused naming the limit."""
    assert check_target(P, HOME) == ""
    why = check_target(P, [0.45, math.radians(40), 0.0])
    assert why and "roll" in why
    assert check_target(P, [0.45, 0.0])


def test_task_samples_check():
    """A slow sine passes; a fast one, a non-finite one or one leaving the workspace is refused with the reason."""
    t = np.linspace(0.0, 2.0, 2001)
    slow = np.column_stack([0.45 + 0.01 * np.sin(2 * np.pi * t), 0 * t, 0 * t])
    assert check_task_samples(P, t, slow) == ""
    fast = np.column_stack([0.45 + 0.01 * np.sin(2 * np.pi * 20 * t), 0 * t, 0 * t])
    why = check_task_samples(P, t, fast)
    assert why and "heave speed" in why
    out = slow.copy()
    out[1500, 0] = 0.7
    assert "sample 1500" in check_task_samples(P, t, out)
    bad = slow.copy()
    bad[3, 2] = math.nan
    assert "non-finite" in check_task_samples(P, t, bad)
    assert "increase strictly" in check_task_samples(P, t[::-1], slow)
    with pytest.raises(ValueError, match="max_speed"):
        check_task_samples(P, t, slow, max_speed=(0.0, 1.0, 1.0))
