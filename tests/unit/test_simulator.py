"""Virtual robot (server.model.simulator): closure, energy, drive chain, friction, encoders."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from server.errors import DynamicsError
from server.model import Robot, load_robot
from server.model.drive import quantize_dac, volts_to_forces
from server.model.dynamics import DynamicModel
from server.model.simulator import VirtualRobot

ROBOT = load_robot()
PARAMS = ROBOT.params
DRIVE = PARAMS.drive
DT = PARAMS.control.period
KF = DRIVE.force_per_volt
HOLD = np.asarray(ROBOT.dynamics.gravity(ROBOT.home.sliders)) / KF  # volts that hold home


def _closure_errors(state) -> tuple[float, float]:
    """(max |rod length − l|, max |joint distance − √3·h|) of a true state [m]."""
    g, h, rod = PARAMS.geometry.base_radius, PARAMS.geometry.platform_radius, PARAMS.geometry.rod_length
    joints = np.asarray(state.pose.joints)
    rails = np.column_stack([g * np.cos(np.radians([0, 120, 240])), g * np.sin(np.radians([0, 120, 240])),
                             state.sliders])
    rods = np.abs(np.linalg.norm(joints - rails, axis=1) - rod).max()
    d = [np.linalg.norm(joints[i] - joints[j]) for i, j in ((0, 1), (0, 2), (1, 2))]
    return float(rods), float(np.abs(np.array(d) - math.sqrt(3) * h).max())


def _unwrap(counts: np.ndarray, previous: np.ndarray, bits: int) -> np.ndarray:
    half = 1 << (bits - 1)
    return ((counts - previous + half) % (1 << bits)) - half


@pytest.mark.slow
def test_loop_closure_does_not_drift_over_60_s():
    """Under a PD loop on the encoders tracking a sine, rod lengths stay within 1e-9 m for 60 s."""
    sim = VirtualRobot(PARAMS, seed=3)
    cpm = DRIVE.counts_per_metre
    s0 = np.asarray(ROBOT.home.sliders)
    t = np.arange(60_000) * DT
    ref = s0 + np.column_stack([0.02 * np.sin(2 * np.pi * 0.5 * t), 0.015 * np.sin(2 * np.pi * 0.8 * t + 1.0),
                                0.015 * np.sin(2 * np.pi * 0.3 * t + 2.0)])
    raw0 = sim.read_encoders()
    prev, pos = raw0.copy(), np.zeros(3)
    s_meas_prev = s0.copy()
    worst = (0.0, 0.0)
    moved = 0.0
    for k in range(t.size):
        raw = sim.read_encoders()
        pos += _unwrap(raw, prev, DRIVE.encoder_counter_bits)
        prev = raw
        s_meas = s0 + pos / cpm
        v = (s_meas - s_meas_prev) / DT
        s_meas_prev = s_meas
        volts = HOLD + (4000.0 * (ref[k] - s_meas) - 150.0 * v) / KF
        sim.step(volts, DT)
        if k % 500 == 0:
            state = sim.true_state
            e = _closure_errors(state)
            worst = (max(worst[0], e[0]), max(worst[1], e[1]))
            moved = max(moved, float(np.abs(state.sliders - s0).max()))
    assert worst[0] < 1e-9 and worst[1] < 1e-9, worst
    assert moved > 0.01  # the robot really moved
    assert np.abs(sim.true_state.sliders - ref[-1]).max() < 1.5e-2  # and followed the sine (PD + friction)


def test_energy_is_conserved_without_friction_and_input():
    """Friction off, 0 V, gravity on, elastic stops: total energy drifts < 1e-6 (relative) over 10 s."""
    sim = VirtualRobot(PARAMS, friction=False, stop_damping=0.0)
    sim.reset(pose=(0.45, 0.05, -0.03))
    e0 = sim.energy().total
    drift, lowest = 0.0, np.inf
    for k in range(10_000):
        sim.step(np.zeros(3), DT)
        if k % 50 == 0:
            drift = max(drift, abs(sim.energy().total - e0))
            lowest = min(lowest, float(sim.true_state.sliders.min()))
    assert drift < 1e-6 * abs(e0)
    assert lowest < PARAMS.geometry.stroke[0]  # it fell onto the stops and bounced


def test_drive_work_equals_the_energy_change():
    """Friction off: Σ F_k·Δs_k of the held drive forces equals ΔE over a driven motion."""
    sim = VirtualRobot(PARAMS, friction=False, quantize_dac=False)
    rng = np.random.default_rng(4)
    e0 = sim.energy().total
    work = 0.0
    s_prev = s_home = np.asarray(sim.true_state.sliders)
    state = sim.true_state
    for k in range(1500):
        ref = s_home + 0.01 * np.sin(2 * np.pi * np.array([1.0, 1.7, 2.3]) * k * DT)
        pd = (3000.0 * (ref - state.sliders) - 100.0 * state.velocity) / KF  # keeps it in the workspace
        sim.step(HOLD + pd + 0.002 * rng.normal(size=3), DT)
        state = sim.true_state
        work += float(state.forces @ (state.sliders - s_prev))
        s_prev = np.asarray(state.sliders)
    de = sim.energy().total - e0
    assert abs(work) > 0.05
    assert de == pytest.approx(work, rel=1e-6, abs=1e-7)


def test_dac_and_amplifier_match_the_drive_module():
    """The held forces are drive.volts_to_forces of drive.quantize_dac of the clipped command."""
    sim = VirtualRobot(PARAMS)
    for cmd in ([0.1234567, -3.3333, 12.0], [-25.0, 0.0, 9.9999], [1e-4, -1e-4, 5.0]):
        sim.step(np.array(cmd), DT)
        state = sim.true_state
        dac = quantize_dac(DRIVE, np.clip(cmd, *DRIVE.dac_range))
        np.testing.assert_allclose(state.dac_volts, dac, rtol=0, atol=1e-12)
        np.testing.assert_allclose(state.forces, volts_to_forces(DRIVE, dac), rtol=1e-12)
    sim.step(np.array([math.nan, 0.0, 0.0]), DT)
    assert sim.true_state.forces[0] == 0.0  # a broken command is not passed on


def test_stiction_holds_below_and_releases_above_static_friction():
    """Net force below static friction leaves a stuck slider exactly still; above it moves, without chatter."""
    below = HOLD - 0.8 * DRIVE.coulomb_friction / KF
    sim = VirtualRobot(PARAMS, quantize_dac=False)
    s0 = np.asarray(sim.true_state.sliders)
    for _ in range(500):
        sim.step(below, DT)
    assert sim.true_state.stuck == (True, True, True)
    np.testing.assert_array_equal(sim.true_state.sliders, s0)
    # Push slider 1 up past breakaway: it slips upward and never re-sticks while pushed.
    push = below.copy()
    push[0] = HOLD[0] + 1.5 * DRIVE.coulomb_friction / KF
    transitions, last = 0, True
    velocity_history = []
    for _ in range(300):
        sim.step(push, DT)
        st = sim.true_state
        transitions += st.stuck[0] != last
        last = st.stuck[0]
        velocity_history.append(st.velocity[0])
    assert transitions == 1 and not last
    assert min(velocity_history) >= 0.0 and velocity_history[-1] > 0.0


def test_unpowered_robot_slides_down_and_stops_on_the_lower_stops():
    """At 0 V gravity beats static friction; the sliders come to rest on the lower end stops."""
    sim = VirtualRobot(PARAMS)
    for _ in range(3000):
        sim.step(np.zeros(3), DT)
    state = sim.true_state
    assert np.all(state.sliders < PARAMS.geometry.stroke[0] + 1e-3)
    assert np.abs(state.velocity).max() < 1e-6


def test_encoders_count_from_a_power_up_offset_and_wrap():
    """Raw counts are offset + floor(s·counts/m) modulo 2^32; offsets are random per power-up, seeded."""
    bits = DRIVE.encoder_counter_bits
    a, b = VirtualRobot(PARAMS, seed=1), VirtualRobot(PARAMS, seed=2)
    assert not np.array_equal(a.read_encoders(), b.read_encoders())
    np.testing.assert_array_equal(a.read_encoders(), VirtualRobot(PARAMS, seed=1).read_encoders())
    near_top = np.full(3, (1 << bits) - 3)
    sim = VirtualRobot(PARAMS, encoder_offsets=near_top - np.floor(ROBOT.home.sliders * DRIVE.counts_per_metre))
    np.testing.assert_array_equal(sim.read_encoders(), near_top)
    up = HOLD + 2.0 * DRIVE.coulomb_friction / KF
    for _ in range(50):
        sim.step(up, DT)
    raw = sim.read_encoders()
    assert np.all(raw < 1 << 20) and np.all(raw >= 0)  # wrapped past 2^32 − 1
    moved = _unwrap(raw, near_top, bits) / DRIVE.counts_per_metre
    np.testing.assert_allclose(moved, sim.true_state.sliders - ROBOT.home.sliders, atol=1.5 / DRIVE.counts_per_metre)


def test_runs_are_deterministic_for_a_seed():
    """Same seed and commands give identical counts with noise on; another seed differs."""
    def run(seed):
        sim = VirtualRobot(PARAMS, seed=seed, force_noise=2.0, force_noise_relative=0.01, encoder_noise=0.5)
        out = []
        for k in range(400):
            sim.step(HOLD + 0.1 * math.sin(k * 0.02), DT)
            out.append(sim.read_encoders())
        return np.array(out)
    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_force_noise_has_the_requested_spread():
    """The absolute force noise on the held forces has the requested standard deviation."""
    sim = VirtualRobot(PARAMS, seed=5, force_noise=3.0, quantize_dac=False)
    nominal = HOLD * KF
    dev = []
    for _ in range(3000):
        sim.step(HOLD, DT)
        dev.append(sim.true_state.forces - nominal)
    assert np.std(dev) == pytest.approx(3.0, rel=0.05)


def test_payload_change_at_run_time():
    """After set_payload the nominal hold sinks; the hold of the model with that payload stays put."""
    payload: dict[str, Any] = dict(mass=2.0, com=(0.02, 0.0, 0.05), inertia=(0.01, 0.01, 0.01))
    heavy = Robot(PARAMS.replace(inertia={"payload_mass": 2.0, "payload_com": [0.02, 0.0, 0.05],
                                          "payload_inertia": [0.01, 0.01, 0.01]}))
    hold_heavy = np.asarray(DynamicModel.from_params(heavy.params).gravity(heavy.home.sliders)) / KF
    for volts, should_move in ((HOLD, True), (hold_heavy, False)):
        sim = VirtualRobot(PARAMS, friction=False, quantize_dac=False)
        sim.set_payload(**payload)
        np.testing.assert_allclose(sim.parameters, heavy.dynamics.parameters, rtol=1e-12, atol=1e-15)
        for _ in range(300):
            sim.step(volts, DT)
        drift = np.abs(sim.true_state.sliders - ROBOT.home.sliders).max()
        assert (drift > 1e-3) if should_move else (drift < 1e-9)


def test_reset_to_a_pose_and_true_state():
    """reset(pose=...) starts at the IK of that pose, at rest, time 0."""
    sim = VirtualRobot(PARAMS)
    sim.step(HOLD, DT)
    sim.reset(pose=(0.47, 0.1, -0.05))
    state = sim.true_state
    ik = ROBOT.inverse_kinematics(0.47, 0.1, -0.05)
    np.testing.assert_allclose(state.sliders, ik.sliders, rtol=0, atol=1e-15)
    assert state.pose.heave == pytest.approx(0.47, abs=1e-12)
    assert state.time == 0.0 and not state.velocity.any()


def test_bad_options_and_commands_are_refused():
    """Out-of-range options and malformed commands raise DynamicsError naming the field."""
    with pytest.raises(DynamicsError, match="substeps"):
        VirtualRobot(PARAMS, substeps=1)
    with pytest.raises(DynamicsError, match="static_friction"):
        VirtualRobot(PARAMS, static_friction=1.0)
    with pytest.raises(DynamicsError, match=r"force_noise must be finite and >= 0 \[N\]"):
        VirtualRobot(PARAMS, force_noise=-1.0)
    sim = VirtualRobot(PARAMS)
    with pytest.raises(DynamicsError, match=r"volts must be 3 commands \[V\]"):
        sim.step(np.zeros(2), DT)
    with pytest.raises(DynamicsError, match="dt_control"):
        sim.step(np.zeros(3), 0.0)
    with pytest.raises(DynamicsError, match="payload mass"):
        sim.set_payload(-1.0)
    with pytest.raises(DynamicsError, match="sliders or pose"):
        sim.reset([0.1, 0.1, 0.1], pose=(0.45, 0.0, 0.0))


def test_every_command_layout_gives_the_same_run():
    """step calls its kernel without numba's type dispatch: lists, float32, strided, byte-swapped,
    read-only and integer commands must be converted, giving exactly the contiguous float64 run."""
    volts = HOLD + np.array([0.3, -0.2, 0.1])
    strided = np.repeat(volts, 2)[::2]
    readonly = volts.copy()
    readonly.setflags(write=False)
    layouts = [list(volts), volts.astype(np.float32).astype(np.float64), strided,
               volts.astype(">f8"), readonly, volts.reshape(3, 1)[:, 0]]
    ref = VirtualRobot(PARAMS, encoder_offsets=(0, 0, 0))
    for _ in range(50):
        ref.step(volts, DT)
    for cmd in layouts:
        sim = VirtualRobot(PARAMS, encoder_offsets=(0, 0, 0))
        for _ in range(50):
            sim.step(cmd, DT)
        np.testing.assert_array_equal(sim.true_state.sliders, ref.true_state.sliders)
        np.testing.assert_array_equal(sim.read_encoders(), ref.read_encoders())
    f32 = VirtualRobot(PARAMS, encoder_offsets=(0, 0, 0))
    f32.step(volts.astype(np.float32), DT)  # converted, not reinterpreted
    assert np.all(np.isfinite(f32.true_state.velocity)) and np.abs(f32.true_state.velocity).max() < 1.0
    z, ref0 = VirtualRobot(PARAMS), VirtualRobot(PARAMS)
    z.step(np.zeros(3, dtype=np.int64), np.float64(DT))  # integer volts, numpy-scalar period
    ref0.step(np.zeros(3), DT)
    np.testing.assert_array_equal(z.read_encoders(), ref0.read_encoders())
    with pytest.raises(DynamicsError, match=r"volts must be 3 commands \[V\]"):
        z.step(np.zeros((1, 3)), DT)


def test_leaving_the_assembly_region_is_reported_and_the_state_kept():
    """Driving the sliders apart until the rods cannot reach raises, leaving the last valid state."""
    sim = VirtualRobot(PARAMS, friction=False, end_stops=False)
    with pytest.raises(DynamicsError, match="assembly region"):
        for _ in range(5000):
            sim.step(np.array([10.0, -10.0, 0.0]), DT)
    state = sim.true_state  # still a valid, assembled state
    assert _closure_errors(state)[0] < 1e-9


def test_sim_benchmark_reports_every_figure():
    """bench sim returns the x-real-time rate, per-call stats of the dynamics and MuJoCo's figures."""
    from server.bench import sim as bench_sim

    r = bench_sim.run(ROBOT, seconds=0.3, n=200)
    assert r["sim_seconds_per_wall_second"] > 0 and r["sim_step_with_encoders"]["n"] == 290
    for name in ("inverse_dynamics", "mass_matrix", "coriolis_matrix", "gravity", "terms"):
        assert 0 < r["calls"][name]["median_us"] <= r["calls"][name]["p99_us"]
    fx = r["effects"]
    assert fx["preset"] == "prototype" and fx["sim_seconds_per_wall_second"] > 0
    assert fx["sim_step_with_encoders"]["n"] == 290
    assert 0 < fx["sim_step_with_encoders"]["median_us"] <= fx["sim_step_with_encoders"]["p99_us"]
    if "mujoco" in r:
        assert r["ratio_ours_to_mujoco"] > 0 and fx["ratio_to_mujoco"] > 0
    text = bench_sim.report(r)
    assert "x real time" in text and "every plant effect on" in text


@pytest.mark.parametrize("friction", [True, False])
def test_engaged_brakes_hold_the_unpowered_platform_and_release_lets_it_fall(friction):
    """Brakes (200 N) hold a falling platform within a few mm and then still; released, it falls to its stops."""
    sim = VirtualRobot(PARAMS, friction=friction)
    sim.reset(velocity=(-0.1, -0.1, -0.1))  # moving down when the brakes grip
    sim.set_brakes(True, 200.0)
    for _ in range(200):
        sim.step(np.zeros(3), DT)
    held = np.asarray(sim.true_state.sliders).copy()
    assert np.all(held > ROBOT.home.sliders[0] - 5e-3) and sim.brakes_engaged
    for _ in range(2000):
        sim.step(np.zeros(3), DT)
    np.testing.assert_allclose(sim.true_state.sliders, held, atol=1e-9)
    sim.set_brakes(False)
    for _ in range(3000):
        sim.step(np.zeros(3), DT)
    assert np.all(sim.true_state.sliders < PARAMS.geometry.stroke[0] + 1e-3)


def test_a_brake_weaker_than_the_load_slips():
    """A 1 N brake on a frictionless plant cannot hold the platform's weight: it slides down."""
    sim = VirtualRobot(PARAMS, friction=False)
    sim.set_brakes(True, 1.0)
    s0 = np.asarray(sim.true_state.sliders).copy()
    for _ in range(300):
        sim.step(np.zeros(3), DT)
    assert np.all(sim.true_state.sliders < s0 - 1e-3)
    with pytest.raises(DynamicsError, match=r"holding_force must be finite and >= 0 \[N\]"):
        sim.set_brakes(True, math.nan)
