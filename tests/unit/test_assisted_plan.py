"""How an active-assisted ankle script maps to one assist session (server/scripts/assisted.py): the range
box from the segments with the foot's signs (README Conventions), the duration from the plan, the rate,
the refusals naming the key, and the offline refusal of ``prs3 script run``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.errors import ScriptError
from server.model import load_robot
from server.scripts import load_script, run_script
from server.scripts.assisted import assist_plan, is_active_assisted

ROBOT = load_robot()
NEUTRAL = np.array([ROBOT.params.geometry.home_heave, 0.0, 0.0])
HEAD = """name = "aa"
application = "ankle"

[parameters]
foot = "{foot}"
mode = "active_assisted"
force_threshold_n = 90.0
"""
BLOCK = """
[[segments]]
type = "rest"
rest_s = 0.5

[[segments]]
type = "dorsi_plantar"
dorsi_deg = 8.0
plantar_deg = 10.0
speed_dps = 15.0

[[segments]]
type = "inversion_eversion"
inversion_deg = 5.0
eversion_deg = 4.0
speed_dps = 12.0

[[segments]]
type = "rest"
rest_s = 1.0
"""


def plan(foot: str, extra: str = "", start=NEUTRAL):
    script = load_script("aa.toml", text=HEAD.format(foot=foot) + BLOCK + extra)
    return assist_plan(script, ROBOT, start, 0.001)


@pytest.mark.parametrize("foot", ["right", "left"])
def test_the_range_box_takes_the_foot_signs(foot: str) -> None:
    """Dorsiflexion is pitch < 0 (−8°..+10°); inversion is roll > 0 on the right foot, < 0 on the left."""
    p = plan(foot)
    r = math.radians
    assert p.pitch_range_rad == pytest.approx((-r(8.0), r(10.0)))
    assert p.roll_range_rad == pytest.approx((-r(4.0), r(5.0)) if foot == "right" else (-r(5.0), r(4.0)))
    assert p.centre == pytest.approx(tuple(NEUTRAL))
    assert p.max_rate_radps == pytest.approx(r(15.0)) and p.force_limit_n == 90.0


def test_duration_is_the_blocks_planned_time_and_the_prefix_is_played() -> None:
    """The session lasts the passive plan of segments 2-4 (moves at 15/8·Δ/v, the rest); the leading rest is
    the trajectory (at the neutral pose: no approach), the end is the centre (no end move)."""
    p = plan("right")
    moves = 15.0 / 8.0 * ((8.0 + 18.0 + 10.0) / 15.0 + (5.0 + 9.0 + 4.0) / 12.0)
    assert p.duration_s == pytest.approx(moves + 1.0)
    assert p.trajectory is not None and p.trajectory_s == pytest.approx(0.5) and p.end is None
    assert [s["label"] for s in p.segments] == ["1 rest 0.5 s", "2-4 active-assisted"]
    away = plan("right", start=NEUTRAL + np.array([0.0, 0.02, 0.0]))   # an approach first
    assert away.trajectory_s > 0.5 and away.segments[0]["label"] == "approach"
    np.testing.assert_allclose(away.trajectory.end, NEUTRAL, atol=1e-12)


def test_what_cannot_be_mapped_is_refused_naming_the_key() -> None:
    with pytest.raises(ScriptError, match=r"segments\[5\]\.type.*cannot be mapped to the assist session"):
        plan("right", '\n[[segments]]\ntype = "hold"\nhold_s = 1.0\n')
    only = load_script("aa.toml", text=HEAD.format(foot="right") + '\n[[segments]]\ntype = "rest"\nrest_s = 1.0\n')
    with pytest.raises(ScriptError, match=r"parameters\.mode.*needs at least one"):
        assist_plan(only, ROBOT, NEUTRAL, 0.001)


def test_offline_run_is_refused() -> None:
    script = load_script("aa.toml", text=HEAD.format(foot="right") + BLOCK)
    assert is_active_assisted(script)
    with pytest.raises(ScriptError, match="active-assisted exercises run on the loop: use the console"):
        run_script(script, ROBOT)


def test_an_end_pose_is_the_end_move_after_the_session() -> None:
    p = plan("right", "\n[end]\nheave_m = 0.45\nroll_deg = 2.0\npitch_deg = 0.0\n")
    assert p.end is not None and p.segments[-1]["label"] == "end"
    np.testing.assert_allclose(p.end.start, p.centre, atol=1e-12)
    np.testing.assert_allclose(p.end.end, (0.45, math.radians(2.0), 0.0), atol=1e-12)
    assert p.duration == pytest.approx(p.trajectory_s + p.duration_s + p.end_s)
