"""Workspace limits and maps (server.model.workspace)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.errors import UnreachableError
from server.model import Robot, load_robot
from server.model.workspace import REASONS, reach_codes

ROBOT = load_robot()


def _robot(**sections) -> Robot:
    return Robot(ROBOT.params.replace(**sections))


def test_home_is_reachable_and_well_conditioned():
    """Home is reachable, far from singular."""
    r = ROBOT.reachable(0.45, 0.0, 0.0)
    assert r and r.reason == "ok" and r.inverse_condition > 0.5


@pytest.mark.parametrize(("pose", "reason", "words"), [
    ((0.30, 0.0, 0.0), "heave_range", ["heave 0.3 m", "workspace.heave_range [0.36, 0.54] m"]),
    ((0.45, math.radians(25), 0.0), "roll_range", ["roll 25 deg", "[-20, 20] deg"]),
    ((0.45, 0.0, math.radians(-21)), "pitch_range", ["pitch -21 deg", "workspace.pitch_range"]),
    ((0.45, float("nan"), 0.0), "non_finite", ["must be finite"]),
])
def test_task_range_limits_name_value_and_bound(pose, reason, words):
    """A pose outside a task range says which range, the value and the bound with units."""
    r = ROBOT.reachable(*pose)
    assert not r and r.reason == reason
    for w in words:
        assert w in r.message


def test_stroke_limit():
    """Below the stroke the slider and its bound are named."""
    wide = _robot(workspace={"heave_range": [0.1, 0.8]})
    r = wide.reachable(0.15, 0.0, 0.0)
    assert r.reason == "stroke" and "slider 1 height" in r.message and "geometry.stroke [0.02, 0.36] m" in r.message
    assert wide.reachable(0.70, 0.0, 0.0).reason == "stroke"


def test_rod_angle_limit():
    """A rod steeper than the allowed range is named with its angle in degrees."""
    tight = _robot(workspace={"rod_angle_range_deg": [-72.0, -35.0]})
    r = tight.reachable(0.45, 0.0, 0.0)
    assert r.reason == "rod_angle" and "-72.54 deg" in r.message


def test_joint_cone_limit():
    """Tilting beyond the ball joints' cone is refused as joint_cone."""
    wide = _robot(workspace={"roll_range_deg": [-60, 60], "pitch_range_deg": [-60, 60]})
    r = wide.reachable(0.45, math.radians(40), 0.0)
    assert r.reason == "joint_cone" and "workspace.joint_cone 35 deg" in r.message


def test_singularity_limit():
    """A high enough 1/cond threshold turns a pose into 'too near a singularity'."""
    strict = _robot(workspace={"min_inverse_condition": 0.9})
    r = strict.reachable(0.45, 0.1, 0.1)
    assert r.reason == "singularity" and "1/cond" in r.message
    with pytest.raises(UnreachableError, match="singularity") as exc:
        strict.require_reachable(0.45, 0.1, 0.1)
    assert exc.value.reason == "singularity"


def test_conditioning_falls_towards_flat_rods():
    """1/cond falls as the rods flatten (rod length toward the rail-to-joint offset)."""
    conds = []
    for length in (0.30, 0.15, 0.10, 0.0905):
        r = _robot(geometry={"rod_length": length, "stroke": [0.0, 0.6]}, inertia={"rod_com": length / 2},
                   workspace={"rod_angle_range_deg": [-89.9, -0.1], "joint_cone_deg": 90})
        conds.append(r.reachable(0.45, 0.02, 0.02).inverse_condition)
    assert conds == sorted(conds, reverse=True) and conds[-1] < 0.75 * conds[0]


def test_batch_codes_match_single_checks():
    """reach_codes on a grid gives the same reason as check_pose one by one."""
    rng = np.random.default_rng(7)
    poses = np.column_stack([rng.uniform(0.3, 0.6, 300), rng.uniform(-0.6, 0.6, 300), rng.uniform(-0.6, 0.6, 300)])
    codes = reach_codes(ROBOT.params, poses)
    for p, c in zip(poses, codes, strict=True):
        assert REASONS[int(c)] == ROBOT.reachable(*p).reason
    assert {REASONS[int(c)] for c in codes} >= {"ok", "roll_range", "pitch_range"}


def test_workspace_map_is_symmetric_in_roll_and_shows_mechanism():
    """The map at home heave is symmetric under roll -> -roll and the mechanism region is wider than the task box."""
    task = ROBOT.workspace_map(0.45, steps=41)
    mech = ROBOT.workspace_map(0.45, steps=41, task_ranges=False)
    assert np.array_equal(task.reachable, task.reachable[::-1, :])
    assert np.array_equal(mech.reachable, mech.reachable[::-1, :])
    assert mech.fraction() > task.fraction() > 0.3
    assert (task.reachable <= mech.reachable).all()
    assert not task.codes.flags.writeable
