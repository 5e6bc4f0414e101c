"""Ankle exercises: foot signs, minimum-jerk moves, spans, and refusals before motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.errors import ScriptError
from server.model import load_robot
from server.model.robot import Robot
from server.scripts.ankle import AnkleParameters, RangeOfMotion, ankle_trajectory, parse_segments
from server.scripts.patients import PatientProfile

DT = 0.001


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load_robot(None)


def _run(robot, segments, *, foot="right", patient=None, **parameters):
    params = AnkleParameters.from_dict({"foot": foot, **parameters})
    trajectory, spans = ankle_trajectory(params, segments, patient, robot, None)
    t = np.arange(0.0, trajectory.duration + DT / 2, DT)
    return trajectory, spans, t, trajectory.evaluate(t)


def _quintic(tau):
    """Minimum-jerk blend and its first two derivatives (Flash & Hogan), written out here."""
    return (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5, 30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4,
            60 * tau - 180 * tau ** 2 + 120 * tau ** 3)


def test_dorsiflexion_is_pitch_down_and_plantarflexion_pitch_up(robot):
    """dorsi_plantar: the pitch reaches −dorsi_deg and +plantar_deg; roll stays 0; heave constant."""
    _, _, _, s = _run(robot, [{"type": "dorsi_plantar", "dorsi_deg": 12, "plantar_deg": 18}])
    assert math.degrees(s.pose[:, 2].min()) == pytest.approx(-12.0)
    assert math.degrees(s.pose[:, 2].max()) == pytest.approx(18.0)
    assert np.all(s.pose[:, 1] == 0.0)
    assert np.ptp(s.pose[:, 0]) == 0.0
    first = s.pose[np.argmax(np.abs(s.pose[:, 2]) > 1e-6), 2]
    assert first < 0.0  # dorsiflexion first


@pytest.mark.parametrize(("foot", "inversion_sign"), [("right", 1.0), ("left", -1.0)])
def test_inversion_raises_the_medial_edge_of_each_foot(robot, foot, inversion_sign):
    """inversion_eversion: inversion is roll > 0 for a right foot, roll < 0 for a left foot; eversion opposite."""
    _, _, _, s = _run(robot, [{"type": "inversion_eversion", "inversion_deg": 9, "eversion_deg": 4}], foot=foot)
    roll = np.degrees(s.pose[:, 1]) * inversion_sign
    assert roll.max() == pytest.approx(9.0) and roll.min() == pytest.approx(-4.0)
    assert roll[np.argmax(np.abs(roll) > 1e-6)] > 0.0  # inversion first
    assert np.all(s.pose[:, 2] == 0.0)


def test_each_move_is_minimum_jerk_with_peak_rate_15_8_range_over_time(robot):
    """One move of Δ at v lasts T = (15/8)·Δ/v; pose, rate, accel follow the quintic; rest at both ends."""
    delta, speed = 14.0, 7.0
    trajectory, _, t, s = _run(robot, [{"type": "dorsi_plantar", "dorsi_deg": delta, "speed_dps": speed}])
    T = 15.0 / 8.0 * delta / speed
    assert trajectory.duration == pytest.approx(2 * T)  # out and back
    out = t <= T
    p, dp, ddp = _quintic(t[out] / T)
    np.testing.assert_allclose(np.degrees(s.pose[out, 2]), -delta * p, atol=1e-9)
    np.testing.assert_allclose(np.degrees(s.rate[out, 2]), -delta * dp / T, atol=1e-9)
    np.testing.assert_allclose(np.degrees(s.accel[out, 2]), -delta * ddp / T ** 2, atol=1e-9)
    peak = np.degrees(np.abs(s.rate[:, 2])).max()
    assert peak == pytest.approx(15.0 / 8.0 * delta / T, rel=1e-6) and peak == pytest.approx(speed, rel=1e-6)
    assert np.degrees(abs(s.rate[out, 2][np.argmax(np.abs(s.rate[out, 2]))])) == pytest.approx(speed, rel=1e-6)
    for k in (0, round(T / DT), len(t) - 1):
        assert s.rate[k, 2] == pytest.approx(0.0, abs=1e-12) and s.accel[k, 2] == pytest.approx(0.0, abs=1e-9)


def test_repetitions_holds_and_rest_make_the_spans(robot):
    """Each repetition holds hold_s at each end; spans tile the trajectory; the rest is at neutral."""
    segments = [{"type": "dorsi_plantar", "dorsi_deg": 10, "plantar_deg": 10, "speed_dps": 10, "hold_s": 1.5,
                 "repetitions": 3, "rest_s": 2.0}, {"type": "rest", "rest_s": 1.0}]
    trajectory, spans, t, s = _run(robot, segments)
    move = 15.0 / 8.0 * 10.0 / 10.0
    rep = move + 1.5 + 2 * move + 1.5 + move
    assert [sp.type for sp in spans] == ["dorsi_plantar", "rest"]
    np.testing.assert_allclose(spans[0].repetition_ends_s, [rep, 2 * rep, 3 * rep])
    assert spans[0].t1_s == pytest.approx(3 * rep + 2.0) and spans[1].t0_s == spans[0].t1_s
    assert spans[-1].t1_s == pytest.approx(trajectory.duration)
    at_end = (t > move + 1e-3) & (t < move + 1.5 - 1e-3)  # the first hold at full dorsiflexion
    np.testing.assert_allclose(np.degrees(s.pose[at_end, 2]), -10.0)
    rest = t > 3 * rep
    assert np.all(s.pose[rest, 1:] == 0.0)
    assert spans[0].targets_deg == {"dorsiflexion": 10.0, "plantarflexion": 10.0}


@pytest.mark.parametrize("reverse", [False, True])
def test_circumduction_turns_through_the_four_ends_within_the_speed(robot, reverse):
    """Each turn passes dorsiflexion → inversion → plantarflexion → eversion (reversed: eversion second)
    and never exceeds speed_dps; the segment starts and ends at neutral."""
    seg = {"type": "circumduction", "dorsi_deg": 10, "plantar_deg": 14, "inversion_deg": 8, "eversion_deg": 5,
           "speed_dps": 12, "repetitions": 2, "reverse": reverse}
    _, spans, t, s = _run(robot, [seg])
    roll, pitch = np.degrees(s.pose[:, 1]), np.degrees(s.pose[:, 2])
    assert pitch.min() == pytest.approx(-10.0, abs=1e-4) and pitch.max() == pytest.approx(14.0, abs=1e-4)
    assert roll.max() == pytest.approx(8.0, abs=1e-4) and roll.min() == pytest.approx(-5.0, abs=1e-4)
    speed = np.degrees(np.hypot(s.rate[:, 1], s.rate[:, 2]))
    assert speed.max() <= 12.0 + 1e-9
    first_turn = (t > spans[0].t0_s) & (t < spans[0].repetition_ends_s[0])
    order = [int(np.argmax(np.where(first_turn, v, -np.inf))) for v in (roll, pitch, -roll)]
    inversion, plantar, eversion = order
    assert (inversion < plantar < eversion) if not reverse else (eversion < plantar < inversion)
    assert np.all(s.pose[0, 1:] == 0.0) and np.allclose(s.pose[-1, 1:], 0.0, atol=1e-12)


def test_hold_segment_holds_at_the_position(robot):
    """hold: neutral → position → hold_s → neutral."""
    _, _, t, s = _run(robot, [{"type": "hold", "position": "eversion", "angle_deg": 6, "hold_s": 2.0}], foot="left")
    move = 15.0 / 8.0 * 6.0 / 10.0
    inside = (t > move + 1e-3) & (t < move + 2.0 - 1e-3)
    np.testing.assert_allclose(np.degrees(s.pose[inside, 1]), 6.0)  # left foot: eversion is roll > 0


def test_a_motion_beyond_the_patients_range_is_refused_naming_segment_motion_value_and_limit(robot):
    """Range and speed against the patient's profile, before any trajectory exists."""
    patient = PatientProfile("p1", "Ann", "right", RangeOfMotion(12, 15, 8, 6), max_speed_dps=9.0)
    segs = [{"type": "rest", "rest_s": 1}, {"type": "inversion_eversion", "inversion_deg": 10, "eversion_deg": 3,
                                            "speed_dps": 5}]
    with pytest.raises(ScriptError, match=r"segment 2.*inversion 10 deg exceeds patient p1's range of motion 8 deg") \
            as info:
        _run(robot, segs, patient=patient)
    assert info.value.key == "segments[2].inversion_deg"
    with pytest.raises(ScriptError, match=r"speed 12 deg/s exceeds patient p1's maximum speed 9 deg/s") as info:
        _run(robot, [{"type": "dorsi_plantar", "dorsi_deg": 5, "speed_dps": 12}], patient=patient)
    assert info.value.key == "segments[1].speed_dps"
    with pytest.raises(ScriptError, match=r"left foot but patient p1 is profiled for the right foot"):
        _run(robot, [{"type": "dorsi_plantar", "dorsi_deg": 5, "speed_dps": 5}], patient=patient, foot="left")
    _run(robot, [{"type": "dorsi_plantar", "dorsi_deg": 12, "plantar_deg": 15, "speed_dps": 9}], patient=patient)


def test_a_motion_outside_the_workspace_is_refused_with_the_largest_reachable_angle(robot):
    """The robot's workspace (pitch_range ±20° at home heave) bounds every pose, patient or not."""
    with pytest.raises(ScriptError, match=r"dorsi_plantar segment 1: plantarflexion 25 deg leaves the robot's "
                                          r"workspace .*largest reachable plantarflexion there is 20 deg") as info:
        _run(robot, [{"type": "dorsi_plantar", "plantar_deg": 25}])
    assert info.value.key == "segments[1].plantar_deg"
    with pytest.raises(ScriptError, match=r"parameters.heave_m.*outside the robot's workspace"):
        _run(robot, [{"type": "rest", "rest_s": 1}], heave_m=0.6)


@pytest.mark.parametrize(("segment", "key", "text"), [
    ({"type": "dorsi_plantar", "dorsi_deg": -3}, "segments[1].dorsi_deg", r"\[0, 60\] \[deg\]"),
    ({"type": "dorsi_plantar", "dorsi_deg": 3, "speed_dps": 0}, "segments[1].speed_dps", r"\(0, 120\] \[deg/s\]"),
    ({"type": "dorsi_plantar", "dorsi_deg": 3, "repetitions": 0}, "segments[1].repetitions", "integer"),
    ({"type": "dorsi_plantar", "inversion_deg": 3}, "segments[1].inversion_deg", "unknown key"),
    ({"type": "dorsi_plantar"}, "segments[1].dorsi_deg", "range > 0"),
    ({"type": "circumduction", "dorsi_deg": 3}, "segments[1].inversion_deg", "both axes"),
    ({"type": "hold", "position": "inversion", "hold_s": 1}, "segments[1].angle_deg", "angle_deg > 0"),
    ({"type": "twist"}, "segments[1].type", "unknown ankle segment type"),
])
def test_malformed_segments_name_key_unit_and_bound(segment, key, text):
    """Segment validation: the key, the unit and the bound are in the message."""
    with pytest.raises(ScriptError, match=text) as info:
        parse_segments([segment])
    assert info.value.key == key


def test_parameters_from_dict_validates_and_round_trips():
    """AnkleParameters.from_dict: defaults, each key checked with its unit, to_dict round trip."""
    p = AnkleParameters.from_dict({"foot": "left", "patient": "p7", "force_threshold_n": 35, "mode": "active_assisted"})
    assert (p.foot, p.patient, p.force_threshold_n, p.mode, p.heave_m) == ("left", "p7", 35.0, "active_assisted", None)
    assert AnkleParameters.from_dict(p.to_dict()) == p
    for bad, key in (({"foot": "middle"}, "parameters.foot"),
                     ({"force_threshold_n": -1}, "parameters.force_threshold_n"),
                     ({"mode": "fast"}, "parameters.mode"), ({"speed": 3}, "parameters.speed")):
        with pytest.raises(ScriptError) as info:
            AnkleParameters.from_dict(bad)
        assert info.value.key == key
    with pytest.raises(ScriptError, match=r"\[N\]"):
        AnkleParameters.from_dict({"force_threshold_n": 0})
