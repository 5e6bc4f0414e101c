"""Classical washout: each filter against its analytic response, tilt-rate limit, signs, limits, guards."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from server.control.trajectories import SampledTrajectory
from server.errors import ConfigError, NotFoundError, ScriptError
from server.model import load_robot
from server.model.workspace import check_pose, reach_codes
from server.scripts._filters import soft_saturate, soft_saturate_array
from server.scripts.driving_profile import (
    DEFAULT_PROFILE,
    PROFILE_KEYS,
    DrivingProfile,
    list_profiles,
    load_profile,
    save_profile,
)
from server.scripts.telemetry import Telemetry, synthetic_drive
from server.scripts.washout import ClassicalWashout, cue, cue_trajectory, workspace_limits

T = 0.01  # filter period of most tests [s]

UNIT = replace(DEFAULT_PROFILE, roll_gain=1.0, pitch_gain=1.0)
"""The default profile at unit scale: the filters' analytic responses are stated for it."""


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _log(duration, *, ax=0.0, ay=0.0, az=0.0, roll_rate=0.0, pitch_rate=0.0, period=T):
    """A telemetry log on the grid k·period; each input a number or a function of t."""
    t = np.arange(round(duration / period) + 1) * period

    def col(x):
        return np.asarray(x(t), float) if callable(x) else np.full(t.shape, float(x))

    return Telemetry(t, np.column_stack([col(ax), col(ay), col(az)]), np.column_stack([col(roll_rate),
                                                                                       col(pitch_rate)]))


def _lsim(num, den, u, t):
    return signal.lsim((num, den), u, t)[1]


# -- the linear filters against their analytic responses -------------------------------------------------
def test_heave_step_is_the_closed_form(robot):
    """a_z step A: z = A·(α e^{−ω_b t} − α e^{−ωt} + β t e^{−ωt}), 3rd-order washout at ζ = 1 (partial fractions)."""
    A = 0.2
    res = cue(_log(15.0, az=A), DEFAULT_PROFILE, robot, T)
    w, wb = 2 * math.pi * DEFAULT_PROFILE.heave_hp_hz, 2 * math.pi * DEFAULT_PROFILE.heave_return_hz
    alpha, beta = 1 / (w - wb) ** 2, 1 / (wb - w)
    t = res.t
    z = A * (alpha * np.exp(-wb * t) - alpha * np.exp(-w * t) + beta * t * np.exp(-w * t))
    np.testing.assert_allclose(res.channels["heave_washout"], z, atol=1e-12)
    np.testing.assert_allclose(res.pose[:, 0] - res.limits.neutral[0], z, atol=1e-12)  # below the knee: linear
    assert z.max() > 1e-3


@pytest.mark.parametrize("shape", ["ramp", "sine"])
def test_heave_ramp_and_sine_match_lsim(robot, shape):
    """Ramp and sine a_z through the heave washout equal lsim of s/((s²+2ζωs+ω²)(s+ω_b)) (ζ = 0.5)."""
    profile = replace(DEFAULT_PROFILE, heave_hp_damping=0.5, false_cue_guard=False)
    u = (lambda t: 0.05 * t) if shape == "ramp" else (lambda t: 0.8 * np.sin(2 * math.pi * 0.7 * t))
    res = cue(_log(12.0, az=u), profile, robot, T)
    w, wb = 2 * math.pi * profile.heave_hp_hz, 2 * math.pi * profile.heave_return_hz
    ref = _lsim([1, 0], np.polymul([1, 2 * 0.5 * w, w * w], [1, wb]), u(res.t), res.t)
    np.testing.assert_allclose(res.channels["heave_washout"], ref, atol=1e-10)
    if shape == "ramp":  # with the return stage a ramp settles at a constant offset 0.05/(ω² ω_b)
        assert res.channels["heave_washout"][-1] == pytest.approx(0.05 / (w * w * wb), rel=0.05)


def test_tilt_lowpass_step_ramp_sine(robot):
    """Tilt LP (ζ = 1): step A(1 − (1 + ωt)e^{−ωt}), ramp a(t − 2/ω + (t + 2/ω)e^{−ωt}), sine gain ω²/(ω² + Ω²)."""
    w = 2 * math.pi * UNIT.tilt_lp_hz
    step = cue(_log(6.0, ax=-0.5), UNIT, robot, T)
    t = step.t
    np.testing.assert_allclose(step.channels["specific_force_x_lp"], -0.5 * (1 - (1 + w * t) * np.exp(-w * t)),
                               atol=1e-12)
    ramp = cue(_log(4.0, ay=lambda t: 0.1 * t), UNIT, robot, T)
    t = ramp.t
    np.testing.assert_allclose(ramp.channels["specific_force_y_lp"],
                               0.1 * (t - 2 / w + (t + 2 / w) * np.exp(-w * t)), atol=1e-12)
    big_w = 2 * math.pi * 0.4
    sine = cue(_log(30.0, ax=lambda t: 0.3 * np.sin(big_w * t)), UNIT, robot, T)
    late = sine.t > 15.0
    t = sine.t[late]
    steady = 0.3 * w * w / (w * w + big_w**2) * np.sin(big_w * t - 2 * math.atan(big_w / w))
    # the filter sees the sine linearly interpolated between samples: (ΩT)²/8 of its amplitude
    np.testing.assert_allclose(sine.channels["specific_force_x_lp"][late], steady, atol=0.3 * (big_w * T) ** 2 / 8)


def test_onset_highpass_of_rates(robot):
    """Onset angle of a rate step R: R(1 − e^{−ω_o t})/ω_o (high-pass s/(s+ω_o), integrated); sine: lsim."""
    wo = 2 * math.pi * UNIT.onset_hp_hz
    R = math.radians(1.0)
    res = cue(_log(5.0, pitch_rate=R), UNIT, robot, T)
    np.testing.assert_allclose(res.channels["pitch_onset"], R * (1 - np.exp(-wo * res.t)) / wo, atol=1e-12)
    u = lambda t: math.radians(2.0) * np.sin(3.0 * t)  # noqa: E731
    res = cue(_log(5.0, roll_rate=u), UNIT, robot, T)
    np.testing.assert_allclose(res.channels["roll_onset"], _lsim([1], [1, wo], u(res.t), res.t), atol=1e-12)


def test_tilt_equals_its_demand_below_the_rate_limit(robot):
    """A slow specific force: the tilt is exactly −asin(f_LP/g), no lag from the rate limiter."""
    res = cue(_log(10.0, ax=lambda t: -0.02 * t), DEFAULT_PROFILE, robot, T)
    g = robot.params.gravity
    np.testing.assert_allclose(res.channels["pitch_tilt"], -np.arcsin(res.channels["specific_force_x_lp"] / g),
                               atol=1e-12)


# -- nonlinear stages ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_tilt_rate_never_above_its_limit(robot, seed):
    """Random steps of a_x and a_y up to ±8 m/s²: |Δtilt|/T never exceeds tilt_rate_limit_dps (and reaches it)."""
    rng = np.random.default_rng(seed)
    limit = rng.uniform(1.0, 6.0)
    profile = replace(DEFAULT_PROFILE, tilt_rate_limit_dps=limit, tilt_lp_hz=rng.uniform(0.2, 3.0))
    steps = rng.uniform(-8, 8, (12, 2))
    times = np.arange(12) * 2.0
    log = _log(24.0, ax=lambda t: steps[np.searchsorted(times, t, side="right") - 1, 0],
               ay=lambda t: steps[np.searchsorted(times, t, side="right") - 1, 1])
    res = cue(log, profile, robot, T)
    for ch in ("pitch_tilt", "roll_tilt"):
        rate = np.abs(np.diff(res.channels[ch])) / T
        assert rate.max() <= math.radians(limit) * (1 + 1e-9)
        assert rate.max() >= math.radians(limit) * 0.999


@pytest.mark.parametrize(("ax", "ay", "axis", "sign"), [
    (-2.0, 0.0, 2, +1),   # braking: pitch > 0 (front down)
    (+2.0, 0.0, 2, -1),   # acceleration: pitch < 0
    (0.0, +2.0, 1, +1),   # left turn: roll > 0 (left side up)
    (0.0, -2.0, 1, -1),   # right turn: roll < 0
])
def test_signs(robot, ax, ay, axis, sign):
    """Braking: pitch > 0, acceleration: pitch < 0, left turn: roll > 0, right turn: roll < 0, never the other way."""
    res = cue(_log(8.0, ax=ax, ay=ay), DEFAULT_PROFILE, robot, T)
    off = (res.pose[:, axis] - res.limits.neutral[axis]) * sign
    assert off[-1] > math.radians(5) and off.min() >= 0.0
    assert np.all(np.abs(res.pose[:, 3 - axis] - res.limits.neutral[3 - axis]) < 1e-12)  # the other tilt stays


@pytest.mark.parametrize("unit_gain", [True, False])
@pytest.mark.parametrize(("ax", "ay"), [(-1.2, 0.0), (0.0, 0.9), (1.0, -0.7)])
def test_steady_specific_force_is_reproduced_by_tilt(robot, ax, ay, unit_gain):
    """At steady state g·(−sin θ, sin φ cos θ) equals (a_x, a_y) scaled by the pitch and roll
    gains (1, and the defaults' 0.5) (within 1 %: the roll neglects cos θ)."""
    profile = UNIT if unit_gain else DEFAULT_PROFILE
    res = cue(_log(40.0, ax=ax, ay=ay), profile, robot, T)
    g = robot.params.gravity
    roll, pitch = res.pose[-1, 1], res.pose[-1, 2]
    assert -g * math.sin(pitch) == pytest.approx(profile.pitch_gain * ax, rel=1e-6, abs=1e-9)
    assert g * math.sin(roll) * math.cos(pitch) == pytest.approx(profile.roll_gain * ay, rel=0.01, abs=1e-9)


def test_soft_saturation_is_smooth_and_inside():
    """Inside (low, high) for any input, identity below the knee, slope in (0, 1] and continuous across the knee."""
    lo, hi, knee = -0.3, 0.5, 0.7
    x = np.linspace(-50, 50, 400001)
    y = soft_saturate_array(x, lo, hi, knee)
    assert np.all(y >= lo) and np.all(y <= hi)
    near = np.abs(x) < 1.0  # strictly inside until tanh rounds to 1 in floating point
    assert np.all(y[near] > lo) and np.all(y[near] < hi)
    inside = (x >= knee * lo) & (x <= knee * hi)
    np.testing.assert_array_equal(y[inside], x[inside])
    slope = np.diff(y) / np.diff(x)
    assert slope.min() >= 0 and slope.max() <= 1 + 1e-9
    assert np.max(np.abs(np.diff(slope))) < 0.01  # no kink anywhere (a clip would jump by 1)
    assert soft_saturate(1e6, lo, hi, knee) <= hi and soft_saturate(-1e6, lo, hi, knee) >= lo
    assert lo < soft_saturate(-0.8, lo, hi, knee) < soft_saturate(0.8, lo, hi, knee) < hi
    np.testing.assert_allclose([soft_saturate(v, lo, hi, knee) for v in x[::997]], y[::997], atol=0)


def test_hard_input_saturates_smoothly_inside_the_limits(robot):
    """A 2 g brake and a 20 m/s² vertical step: every pose stays inside the limits, approaching them smoothly."""
    profile = replace(DEFAULT_PROFILE, tilt_rate_limit_dps=30.0, heave_gain=5.0)
    res = cue(_log(20.0, ax=-19.0, az=lambda t: 20.0 * (t > 1)), profile, robot, T)
    off = res.pose - res.limits.neutral
    assert np.all(off <= res.limits.upper) and np.all(off >= res.limits.lower)
    assert off[:, 2].max() > 0.95 * res.limits.upper[2] and off[:, 0].max() > 0.9 * res.limits.upper[0]
    second = np.diff(off[:, 2], 2) / T**2
    assert np.abs(second).max() < 50.0  # no step in the rate


def test_spike_filter_rejects_a_crash_spike(robot):
    """One sample of −150 m/s² (a crash in a game) hardly changes the cue; without the filter it would."""
    base = synthetic_drive("launch_braking", 10.0, 2, noise_mps2=0.0)
    accel = base.accel.copy()
    accel[400, 0] = -150.0
    accel[401, 2] = 90.0
    spiked = Telemetry(base.t, accel, base.rate)
    clean = cue(base, DEFAULT_PROFILE, robot, T)
    filtered = cue(spiked, DEFAULT_PROFILE, robot, T)
    unfiltered = cue(spiked, replace(DEFAULT_PROFILE, spike_accel_mps2=1e4, spike_jerk_mps3=1e7), robot, T)
    assert filtered.spikes >= 2 and unfiltered.spikes == 0
    assert np.abs(filtered.pose - clean.pose).max() < 2e-4
    assert np.abs(unfiltered.pose - clean.pose).max() > 20 * np.abs(filtered.pose - clean.pose).max()


def test_false_cue_guard(robot):
    """a_z easing from 2 to 1 m/s² (still up): unguarded heave dips below neutral, guarded within the tolerance;
    a real reversal (a_z < 0) still goes down."""
    profile = replace(DEFAULT_PROFILE, heave_hp_damping=0.7)
    tol = profile.false_cue_heave_m
    ease = _log(12.0, az=lambda t: np.where(t < 2.0, 2.0, 1.0))
    unguarded = cue(ease, replace(profile, false_cue_guard=False), robot, T)
    guarded = cue(ease, profile, robot, T)
    assert unguarded.channels["heave_guarded"].min() < -3 * tol
    assert guarded.channels["heave_guarded"].min() > -tol
    np.testing.assert_array_equal(guarded.channels["heave_washout"], unguarded.channels["heave_washout"])
    jumps = np.abs(np.diff(guarded.channels["heave_guarded"]))
    assert jumps.max() < 0.01  # no jump where it engages
    reverse = cue(_log(12.0, az=lambda t: np.where(t < 2.0, 2.0, -1.0)), profile, robot, T)
    assert reverse.channels["heave_guarded"].min() < -3 * tol


def test_streaming_step_equals_offline_cue(robot):
    """ClassicalWashout.step fed the log sample by sample gives exactly the offline cue."""
    log = synthetic_drive("bumpy_road", 6.0, 5)
    offline = cue(log, DEFAULT_PROFILE, robot, T)
    wash = ClassicalWashout(DEFAULT_PROFILE, robot, T)
    wash.reset(offline.limits.neutral)
    grid = log.resample(T)
    stream = np.array([wash.step(s) for s in grid.samples()])
    np.testing.assert_array_equal(stream, offline.pose)
    assert wash.channels["heave"] == offline.channels["heave"][-1]


def test_gain_invert_isolate(robot):
    """invert flips the axis; isolate cues only that axis; gain scales it (below the knee)."""
    log = _log(6.0, ax=-1.0, ay=0.5, az=lambda t: 0.3 * (t > 0.5))
    base = cue(log, DEFAULT_PROFILE, robot, T)
    n = base.limits.neutral
    inv = cue(log, replace(DEFAULT_PROFILE, pitch_invert=True), robot, T)
    np.testing.assert_allclose(inv.pose[:, 2] - n[2], -(base.pose[:, 2] - n[2]), atol=1e-15)
    iso = cue(log, replace(DEFAULT_PROFILE, roll_isolate=True), robot, T)
    assert np.all(iso.pose[:, [0, 2]] == n[[0, 2]]) and np.abs(iso.pose[:, 1] - n[1]).max() > 0.01
    assert iso.limits.active == (False, True, False)
    half = cue(log, replace(DEFAULT_PROFILE, heave_gain=0.5), robot, T)
    np.testing.assert_allclose(half.pose[:, 0] - n[0], 0.5 * (base.pose[:, 0] - n[0]), atol=1e-12)


# -- limits from the workspace ---------------------------------------------------------------------
def test_workspace_limits_are_the_reach(robot):
    """Each axis's reach ends at the workspace boundary; the limits' box is reachable; off-centre neutral shrinks it."""
    lim = workspace_limits(robot)
    p = robot.params
    for i in range(3):
        for reach in (lim.reach_lower[i], lim.reach_upper[i]):
            inside, outside = lim.neutral.copy(), lim.neutral.copy()
            inside[i] += reach * (1 - 1e-6)
            outside[i] += reach * (1 + 1e-6) + math.copysign(1e-9, reach)
            assert check_pose(p, *inside).reachable and not check_pose(p, *outside).reachable
    corners = np.array([[a, b, c] for a in (lim.lower[0], lim.upper[0]) for b in (lim.lower[1], lim.upper[1])
                        for c in (lim.lower[2], lim.upper[2])]) + lim.neutral
    assert np.all(reach_codes(p, corners) == 0)
    high = workspace_limits(robot, neutral=(p.workspace.heave_range[1] - 0.01, 0.0, 0.0))
    assert high.upper[0] < 0.5 * lim.upper[0] and high.lower[0] < lim.lower[0]


def test_shared_stroke_when_the_box_is_not_reachable(robot):
    """With wide task ranges the mechanism limits: the box is shrunk by one factor < 1 until all of it is reachable."""
    from server.model.robot import Robot

    wide = (-math.radians(45), math.radians(45))
    robot = Robot(replace(robot.params, workspace=replace(robot.params.workspace, roll_range=wide, pitch_range=wide)))
    p = robot.params
    profile = replace(DEFAULT_PROFILE, workspace_margin=1.0, roll_limit_deg=45.0, pitch_limit_deg=45.0)
    lim = workspace_limits(robot, profile)
    assert 0.2 < lim.share < 0.95
    assert np.all(lim.reach_upper[1:] < wide[1])  # the mechanism, not the task range, ends each tilt
    np.testing.assert_allclose(lim.upper, lim.share * np.minimum(lim.reach_upper, [0.1, wide[1], wide[1]]))
    bigger = np.array([[a, b, c] for a in (lim.lower[0], lim.upper[0]) for b in (lim.lower[1], lim.upper[1])
                       for c in (lim.lower[2], lim.upper[2])]) * 1.02 + lim.neutral
    assert np.any(reach_codes(p, bigger) != 0)  # the share is the largest that fits
    grid = np.array([[a, b, c] for a in np.linspace(lim.lower[0], lim.upper[0], 4)
                     for b in np.linspace(lim.lower[1], lim.upper[1], 4)
                     for c in np.linspace(lim.lower[2], lim.upper[2], 4)]) + lim.neutral
    assert np.all(reach_codes(p, grid) == 0)


def test_neutral_must_be_reachable(robot):
    """An unreachable neutral pose is refused, naming the limit."""
    with pytest.raises(ConfigError, match="neutral pose is not reachable"):
        workspace_limits(robot, neutral=(0.1, 0.0, 0.0))


def test_default_profile_works_on_the_default_robot(robot):
    """Every synthetic drive, cued at the control period, stays in the workspace and the slider limits."""
    from server.scripts.limits import check_motion

    period = robot.params.control.period
    for kind in ("launch_braking", "lane_change", "cornering", "bumpy_road"):
        traj = cue_trajectory(synthetic_drive(kind, 8.0, 0), DEFAULT_PROFILE, robot, period)
        assert isinstance(traj, SampledTrajectory)
        assert check_motion(robot, traj, period) == [], kind
        np.testing.assert_allclose(traj.start, [p := robot.params.geometry.home_heave, 0, 0], atol=1e-12)
        np.testing.assert_allclose(traj.end, [p, 0, 0], atol=2e-4)


# -- profiles ----------------------------------------------------------------------------------------
def test_profile_from_dict_validates_every_key():
    """Unknown key, wrong type, out of bounds: ScriptError with the dotted key, the unit and the bounds."""
    with pytest.raises(ScriptError, match=r"parameters\.tilt_rate_limit_dps = 40 deg/s .*\[0\.1, 30\] deg/s") as e:
        DrivingProfile.from_dict({"tilt_rate_limit_dps": 40})
    assert e.value.key == "parameters.tilt_rate_limit_dps"
    with pytest.raises(ScriptError, match="unknown key") as e:
        DrivingProfile.from_dict({"tilt_rate": 3.0})
    assert e.value.key == "parameters.tilt_rate"
    with pytest.raises(ScriptError, match="true or false"):
        DrivingProfile.from_dict({"roll_invert": 1})
    with pytest.raises(ScriptError, match=r"\[m\]"):
        DrivingProfile.from_dict({"heave_limit_m": "big"})
    p = DrivingProfile.from_dict({"tilt_rate_limit_dps": 2, "pitch_invert": True})
    assert p.tilt_rate_limit_dps == 2.0 and p.pitch_invert and p.roll_gain == DEFAULT_PROFILE.roll_gain
    assert DrivingProfile.from_dict(p.to_dict()) == p
    assert set(p.to_dict()) == set(PROFILE_KEYS)


def test_profiles_save_load_list(tmp_path):
    """Profiles are TOML files under <data>/profiles/driving; a script may start from one by name."""
    comfort = replace(DEFAULT_PROFILE, tilt_rate_limit_dps=2.0, heave_gain=0.5)
    path = save_profile("comfort", comfort, tmp_path)
    assert path == tmp_path / "profiles" / "driving" / "comfort.toml"
    save_profile("sport", DEFAULT_PROFILE, tmp_path)
    assert list_profiles(tmp_path) == ["comfort", "sport"]
    assert load_profile("comfort", tmp_path) == comfort
    based = DrivingProfile.from_dict({"profile": "comfort", "roll_gain": 0.8}, data_dir=tmp_path)
    assert based == replace(comfort, roll_gain=0.8)
    with pytest.raises(NotFoundError, match="comfort, sport"):
        load_profile("race", tmp_path)
    with pytest.raises(ScriptError) as e:
        DrivingProfile.from_dict({"profile": "race"}, data_dir=tmp_path)
    assert e.value.key == "parameters.profile"
    with pytest.raises(ConfigError, match="profile name"):
        save_profile("../x", DEFAULT_PROFILE, tmp_path)
    (tmp_path / "profiles" / "driving" / "bad.toml").write_text("heave_gain = 99\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*heave_gain"):
        load_profile("bad", tmp_path)


# -- live cueing -------------------------------------------------------------------------------------
def test_live_cue_over_udp_matches_the_washout(robot):
    """Datagrams on 127.0.0.1 → LiveCue: the poses equal the washout stepped with the same held samples;
    when the datagrams stop the input fades to rest and the cue washes back to neutral."""
    import socket
    import time

    from server.scripts.live import LiveCue
    from server.scripts.telemetry import TelemetrySample
    from server.scripts.udp import TelemetryReceiver, encode_binary

    brake = TelemetrySample.of(0.0, (-2.0, 0.5, 0.0), (0.0, 0.01))
    with TelemetryReceiver(0) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        live = LiveCue(ClassicalWashout(DEFAULT_PROFILE, robot, T), rx, stale_s=0.5, fade_s=1.0)
        tx.sendto(encode_binary(brake), ("127.0.0.1", rx.port))
        for _ in range(200):
            live.advance(0.0)  # polls; no time passes
            if live.samples:
                break
            time.sleep(0.005)
        assert live.samples == 1
        poses = [p for _, p in live.advance(0.4)]  # fresh: the sample held
    reference = ClassicalWashout(DEFAULT_PROFILE, robot, T)
    np.testing.assert_array_equal(poses, [reference.step(brake) for _ in range(40)])
    rest = [p for _ in range(20) for _, p in live.advance(1.0)]  # stale: faded to rest, washed back
    n = live.washout.neutral
    assert abs(rest[0][2] - n[2]) > math.radians(1) and np.abs(rest[-1] - n).max() < 1e-3
    assert live.t == pytest.approx(20.4)
