"""Vestibular model: otolith and canal responses, the cue score and the profile comparison."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from server.errors import ConfigError
from server.model import load_robot
from server.scripts.telemetry import synthetic_drive
from server.scripts.vestibular import (
    SCORE_CHANNELS,
    TELBAN_CARDULLO,
    compare_profiles,
    perceived,
    score,
)
from server.scripts.washout import DEFAULT_PROFILE, cue

DT = 0.01


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _grid(duration):
    return np.arange(round(duration / DT) + 1) * DT


def test_otolith_step_is_the_closed_form():
    """f step F at t0: K·F·(1 + (τa−τL)/(τL−τs)·e^{−t/τL} − (τa−τs)/(τL−τs)·e^{−t/τs}) (partial fractions)."""
    m = TELBAN_CARDULLO
    t = _grid(30.0)
    F, t0 = 2.0, 1.0
    f = np.zeros((t.size, 3))
    f[:, 0] = np.where(t >= t0 - 1e-9, F, 0.0)  # sampled: a ramp over the one sample before t0
    out = perceived(t, f, np.zeros((t.size, 2))).specific_force[:, 0]
    ka, kl, ks, k = m.otolith_lead_s, m.otolith_long_s, m.otolith_short_s, m.otolith_gain
    s = np.clip(t - t0, 0.0, None)
    ref = k * F * (1 + (ka - kl) / (kl - ks) * np.exp(-s / kl) - (ka - ks) / (kl - ks) * np.exp(-s / ks))
    late = t > t0 + 0.2  # past the one-sample ramp's effect through the 16 ms pole
    np.testing.assert_allclose(out[late], ref[late], rtol=2e-3)
    assert out[-1] == pytest.approx(k * F * (1 + (ka - kl) / (kl - ks) * math.exp(-29 / kl)), rel=1e-3)


def test_otolith_and_canal_match_lsim_and_sine_gain():
    """Ramp and sine stimuli equal lsim of the transfer functions; a canal sine's amplitude is |H(jΩ)|."""
    t = _grid(60.0)
    u_ramp = np.clip(t - 2.0, 0.0, 3.0) * 0.5
    omega = 2 * math.pi * 0.5
    u_sine = np.radians(10.0) * np.sin(omega * t)
    p = perceived(t, np.column_stack([u_ramp, np.zeros_like(t), u_sine]), np.column_stack([u_sine, u_ramp]))
    num, den = TELBAN_CARDULLO.otolith()
    np.testing.assert_allclose(p.specific_force[:, 0], signal.lsim((num, den), u_ramp, t)[1], atol=1e-9)
    np.testing.assert_allclose(p.specific_force[:, 2], signal.lsim((num, den), u_sine, t)[1], atol=1e-9)
    num, den = TELBAN_CARDULLO.canal()
    np.testing.assert_allclose(p.angular_rate[:, 1], signal.lsim((num, den), u_ramp, t)[1], atol=1e-9)
    tl, ts, ta = TELBAN_CARDULLO.canal_long_s, TELBAN_CARDULLO.canal_short_s, TELBAN_CARDULLO.canal_adaptation_s
    jw = 1j * omega
    gain = abs(tl * ta * jw**2 / ((ta * jw + 1) * (tl * jw + 1) * (ts * jw + 1)))
    late = t > 40.0  # the adaptation (80 s) transient still decays: check the last cycles' amplitude
    amp = 0.5 * (p.angular_rate[late, 0].max() - p.angular_rate[late, 0].min())
    assert amp == pytest.approx(gain * math.radians(10.0), rel=2e-3)


def test_rest_is_steady():
    """Gravity alone (f = (0, 0, g)) is perceived as the otolith's steady K·g from the first sample on."""
    t = _grid(5.0)
    f = np.tile([0.0, 0.0, 9.81], (t.size, 1))
    p = perceived(t, f, np.zeros((t.size, 2)))
    np.testing.assert_allclose(p.specific_force[:, 2], TELBAN_CARDULLO.otolith_gain * 9.81, rtol=1e-9)
    with pytest.raises(ConfigError, match="uniform"):
        perceived(t ** 2, f, np.zeros((t.size, 2)))


def test_score_prefers_the_cue_to_no_motion(robot):
    """On a cornering drive the washout's tilt reproduces the lateral force: a lower y error than a still platform."""
    log = synthetic_drive("cornering", 20.0, 0, lateral_mps2=1.5)
    res = cue(log, DEFAULT_PROFILE, robot, DT)
    moving = score(log, res.t, res.pose, robot=robot, name="cue")
    still = score(log, res.t, np.tile(res.limits.neutral, (len(res.t), 1)), robot=robot, name="still")
    assert set(moving.rms_error) == set(SCORE_CHANNELS)
    assert moving.rms_error["specific_force_y"] < 0.5 * still.rms_error["specific_force_y"]
    assert moving.total < still.total
    assert still.motion_space_used == 0.0 and 0.2 < moving.motion_space["roll"] < 1.0
    assert moving.motion_space_used == max(moving.motion_space.values())
    d = moving.to_dict()
    assert d["name"] == "cue" and "roll_rate_dps" in d["rms_error"]


def test_compare_profiles_ranks_best_first(robot):
    """A profile with every gain at 0 (no motion) ranks below the default on a braking drive."""
    log = synthetic_drive("launch_braking", 16.0, 0)
    off = replace(DEFAULT_PROFILE, heave_gain=0.0, roll_gain=0.0, pitch_gain=0.0)
    ranked = compare_profiles(log, {"off": off, "default": DEFAULT_PROFILE}, robot, DT)
    assert [s.name for s in ranked] == ["default", "off"]
    assert ranked[0].total < ranked[1].total and ranked[1].motion_space_used == 0.0
    with pytest.raises(ConfigError):
        compare_profiles(log, {}, robot, DT)


@pytest.mark.parametrize("log", ["city_drive.csv", "lane_change", "cornering"])
def test_the_default_profile_feels_closer_to_the_car_than_no_motion(robot, log):
    """The defaults were tuned so that the cue beats a still platform on the shipped logs (full
    scale tilt did worse than nothing on the city drive and the lane change: its false cues)."""
    from server.scripts.script import EXAMPLES_DIR
    from server.scripts.telemetry import read_telemetry_csv
    from server.scripts.washout import DEFAULT_PROFILE

    tel = read_telemetry_csv(EXAMPLES_DIR / log) if log.endswith(".csv") else synthetic_drive(log, seed=1)
    still = replace(DEFAULT_PROFILE, heave_gain=0.0, roll_gain=0.0, pitch_gain=0.0)
    scores = {s.name: s for s in compare_profiles(tel, {"default": DEFAULT_PROFILE, "still": still}, robot, 0.01)}
    assert scores["default"].total < scores["still"].total, (scores["default"].total, scores["still"].total)
    assert scores["default"].motion_space_used > 0.05 and scores["still"].motion_space_used == 0.0
