"""Patients: profiles within the workspace, the store, therapy logs, teach mode, the ROM chart."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.link.shm import RECORD_DTYPE
from server.control.trajectories import plan
from server.errors import ConfigError, NotFoundError
from server.model import load_robot
from server.model.robot import Robot
from server.scripts.ankle import AnkleParameters, ExerciseSpan, RangeOfMotion, ankle_trajectory
from server.scripts.patients import PatientProfile, PatientStore, TeachSession, TherapyLog, therapy_log

PERIOD = 0.005  # [s] of the synthetic records (coarser than the loop's, to keep the test fast)


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load_robot(None)


@pytest.fixture(scope="module")
def frictionless(robot: Robot) -> Robot:
    return Robot(robot.params.replace(drive={"viscous_friction": 0.0, "coulomb_friction": 0.0}))


def _profile(**changes) -> PatientProfile:
    values = {"id": "p-01", "name": "Ann", "foot": "right", "rom": RangeOfMotion(15, 18, 10, 8),
              "max_speed_dps": 12.0, "force_threshold_n": 40.0}
    values.update(changes)
    return PatientProfile(**values)


def test_store_saves_gets_and_lists_profiles(tmp_path, robot):
    """save/get/list round trip under <data dir>/patients/; an unknown id names the stored ones."""
    store = PatientStore(tmp_path)
    path = store.save(_profile(), robot=robot)
    assert path == tmp_path / "patients" / "p-01.json"
    store.save(_profile(id="p-02", foot="left"), robot=robot)
    assert store.get("p-01") == _profile()
    assert [p.id for p in store.list()] == ["p-01", "p-02"]
    with pytest.raises(NotFoundError, match=r"no patient 'p-03'.*p-01, p-02"):
        store.get("p-03")
    with pytest.raises(ConfigError, match="patient id"):
        store.get("../etc")


def test_a_range_of_motion_outside_the_workspace_is_refused_at_save(tmp_path, robot):
    """The pitch range of the default robot is ±20°: a 25° plantarflexion is refused with the limit."""
    store = PatientStore(tmp_path)
    with pytest.raises(ConfigError, match=r"plantarflexion 25 deg is outside the robot's workspace at heave "
                                          r"0.45 m; the largest reachable plantarflexion there is 20 deg"):
        store.save(_profile(rom=RangeOfMotion(10, 25, 5, 5)), robot=robot)
    assert store.ids() == []
    with pytest.raises(ConfigError, match=r"max_speed_dps = 0 \[deg/s\] must be a number in \(0, 120\]"):
        _profile(max_speed_dps=0)


def _synthetic_records(robot: Robot, frictionless: Robot, *, push_n: float, push_window: tuple[float, float],
                       pitch_scale: float, until_s: float | None = None):
    """Records of a perfectly tracked dorsi/plantar exercise; the measured pitch is scaled (the patient
    did not reach the full range) and, in a window, the forces are the model's minus ``push_n`` on slider 1
    (so the momentum observer sees an external push of +push_n there)."""
    params = AnkleParameters.from_dict({"foot": "right"})
    segments = [{"type": "dorsi_plantar", "dorsi_deg": 10, "plantar_deg": 12, "speed_dps": 10, "repetitions": 2,
                 "hold_s": 0.5}]
    trajectory, spans = ankle_trajectory(params, segments, None, robot, None)
    joint = plan(robot, trajectory, period=PERIOD)
    n = len(joint) if until_s is None else int(until_s / PERIOD)
    rec = np.zeros(n, RECORD_DTYPE)
    rec["t"] = 3.0 + np.arange(n) * PERIOD  # the loop's clock does not start at 0
    rec["sliders"], rec["slider_velocity"] = joint.position[:n], joint.velocity[:n]
    pose = np.array(joint.task.pose[:n])
    pose[:, 2] *= pitch_scale
    rec["pose"] = pose
    forces = np.array([frictionless.dynamics.inverse_dynamics(joint.position[k], joint.velocity[k],
                                                              joint.acceleration[k]) for k in range(n)])
    local = np.arange(n) * PERIOD
    window = (local >= push_window[0]) & (local < push_window[1])
    forces[window, 0] -= push_n
    rec["forces"] = forces
    return rec, spans, params


def test_therapy_log_from_records(robot, frictionless):
    """Repetitions done, the range reached per direction (from the measured pose), the peak estimated
    force (the observer over the records) and the duration."""
    rec, spans, params = _synthetic_records(robot, frictionless, push_n=25.0, push_window=(2.0, 3.0),
                                            pitch_scale=0.9)
    log = therapy_log(rec, spans, params, exercise="dorsi-plantar", model=frictionless.dynamics)
    assert log.repetitions_done == 2 and log.repetitions_planned == 2 and log.stopped == ""
    assert log.range_reached_deg["dorsiflexion"] == pytest.approx(9.0, abs=1e-6)
    assert log.range_reached_deg["plantarflexion"] == pytest.approx(10.8, abs=1e-6)
    assert log.range_reached_deg["inversion"] == 0.0 and log.range_reached_deg["eversion"] == 0.0
    assert log.peak_force_n == pytest.approx(25.0, abs=1.0)
    assert log.duration_s == pytest.approx(spans[-1].t1_s, abs=PERIOD)
    assert log.segments[0]["repetitions_done"] == 2
    assert TherapyLog.from_dict(log.to_dict()) == log


def test_therapy_log_of_a_stopped_run_counts_the_repetitions_finished(robot, frictionless):
    """A run stopped half way through the second repetition did one; the duration ends with the records."""
    rec, spans, params = _synthetic_records(robot, frictionless, push_n=0.0, push_window=(0.0, 0.0),
                                            pitch_scale=1.0, until_s=None)
    half = int((spans[0].repetition_ends_s[0] + 1.0) / PERIOD)
    log = therapy_log(rec[:half], [s.to_dict() for s in spans], params, stopped="force limit",
                      model=frictionless.dynamics)
    assert log.repetitions_done == 1 and log.repetitions_planned == 2 and log.stopped == "force limit"
    assert log.duration_s == pytest.approx((half - 1) * PERIOD)
    assert log.peak_force_n < 1.0
    assert isinstance(ExerciseSpan.from_dict(spans[0].to_dict()), ExerciseSpan)


def test_teach_session_records_the_range_reached_per_direction():
    """Jogging to each end records dorsi/plantar and (left foot: roll < 0) inversion/eversion; fast jogs counted."""
    teach = TeachSession("left", slow_dps=5.0)
    h, t = 0.45, 0.0
    ramp = np.concatenate([np.linspace(0.0, 1.0, 400), np.linspace(1.0, 0.0, 400)])  # 4 s out, 4 s back
    for roll_deg, pitch_deg in ((0, -13.0), (0, 17.5), (-6.0, 0), (4.5, 0)):
        for a in ramp:  # at most 17.5° in 4 s: below 5 deg/s
            teach.add((h, math.radians(roll_deg * a), math.radians(pitch_deg * a)), t)
            t += 0.01
    teach.add((h, math.nan, 0.0), t)
    assert teach.fast_samples == 0 and teach.samples == 3200
    rom = teach.ranges
    assert (rom.dorsi_deg, rom.plantar_deg, rom.inversion_deg, rom.eversion_deg) == pytest.approx((13.0, 17.5, 6.0,
                                                                                                   4.5))
    teach.add((h, 0.0, math.radians(-2.0)), t + 0.01)  # 2° in 10 ms: 200 deg/s
    assert teach.fast_samples == 1 and teach.peak_speed_dps > 100.0
    profile = teach.profile("p-9", max_speed_dps=8.0)
    assert profile.foot == "left" and profile.rom == rom


def test_rom_chart_across_visits(tmp_path, robot):
    """Two visits give a PNG chart; a patient without visits is refused."""
    store = PatientStore(tmp_path)
    store.save(_profile(), robot=robot)
    with pytest.raises(ConfigError, match="no visits"):
        store.rom_chart("p-01", tmp_path / "none.png")
    for k, reach in enumerate((8.0, 11.0)):
        log = TherapyLog("dorsi", 3, {"dorsiflexion": reach, "plantarflexion": reach + 2, "inversion": 5.0,
                                      "eversion": 3.0}, 12.0, 60.0, f"2026-12-{10 + k}T10:00:00+00:00")
        assert store.add_visit("p-01", log) == k + 1
    assert [v.range_reached_deg["dorsiflexion"] for v in store.visits("p-01")] == [8.0, 11.0]
    store.save(_profile(name="Ann B."), robot=robot)  # re-saving a profile keeps its visits
    assert len(store.visits("p-01")) == 2
    out = store.rom_chart("p-01", tmp_path / "charts" / "rom.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
