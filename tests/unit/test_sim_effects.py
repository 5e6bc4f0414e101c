"""The virtual robot's plant effects (params.sim), each alone against its analytic behaviour."""

from __future__ import annotations

import hashlib
import math
from typing import Any

import numpy as np
import pytest

from server.errors import DynamicsError
from server.model import load_robot
from server.model.dynamics import DynamicModel
from server.model.params import RobotParams
from server.model.simulator import VirtualRobot

ROBOT = load_robot()
PARAMS = ROBOT.params
DRIVE = PARAMS.drive
DT = PARAMS.control.period
KF = DRIVE.force_per_volt
RAD_PER_M = 2.0 * math.pi / DRIVE.screw_lead
F_PER_A = RAD_PER_M * DRIVE.torque_constant
PEAK = min(DRIVE.amplifier_peak_current, DRIVE.motor_peak_torque / DRIVE.torque_constant)
HOME = np.asarray(ROBOT.home.sliders)
HOLD = np.asarray(ROBOT.dynamics.gravity(HOME)) / KF
M_MOTOR = DRIVE.reflected_inertia


def _plant(gravity: float | None = None, **sim: Any) -> RobotParams:
    """The robot file with only the given [sim] keys on (ideal preset otherwise)."""
    extra = {} if gravity is None else {"gravity": gravity}
    return PARAMS.replace(sim={"preset": "ideal", **sim}, **extra)


def _applied_force(sim: VirtualRobot, model: DynamicModel, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Net force on the sliders beyond the rigid-body dynamics at (s, v) at 0 V [N]:
    M·s̈ + C·ṡ + G from the model, s̈ by a finite difference of the plant over 10 ns."""
    sim.reset(s, velocity=v)
    sim.step(np.zeros(3), 1e-8)
    acc = (np.asarray(sim.true_state.velocity) - v) / 1e-8
    return np.asarray(model.inverse_dynamics(s, v, acc, friction=False))


# -- ideal plant unchanged -------------------------------------------------------------------
# Recorded with the kernels as they were before the effects were added (this machine): a PD
# on the true state around a sine, 1500 periods at 1 ms; sha256 of every period's counts,
# sliders and velocities, and the final sliders as float.hex. numba's kernels compiled in
# the running process and those loaded from its disk cache differ in the last bits (the
# fastmath substep; the old kernels did the same): both digests were recorded, old code.
_REFERENCE: dict[str, tuple[dict[str, Any], tuple[str, str], list[str]]] = {
    "default": ({}, ("f81d9831e0de469c", "1002fc0b5b437961"),
                ["0x1.5a2c795a914a0p-3", "0x1.4abcb98568064p-3", "0x1.3fdda5dbb6738p-3"]),
    "noisy": (dict(force_noise=2.0, force_noise_relative=0.01, encoder_noise=0.5),
              ("c6db91dabb153372", "37e4c7a0a57d5127"),
              ["0x1.5a0c16c744f5dp-3", "0x1.4abd3d54c9cb3p-3", "0x1.40303f9b7f9b2p-3"]),
    "nofriction": (dict(friction=False, quantize_dac=False), ("37cb3e72c0a9ab10", "824d6c471b26efa3"),
                   ["0x1.4e81e19a5e6a1p-3", "0x1.390701bc2eeacp-3", "0x1.452cf90af64a5p-3"]),
}


def _reference_run(params: RobotParams, kw: dict[str, Any]) -> tuple[str, list[str]]:
    sim = VirtualRobot(params, seed=11, **kw)
    digest = hashlib.sha256()
    for k in range(1500):
        st = sim.true_state
        ref = HOME + 0.01 * np.array([math.sin(0.011 * k), math.sin(0.017 * k + 1), math.sin(0.007 * k + 2)])
        sim.step(HOLD + (3000.0 * (ref - st.sliders) - 100.0 * st.velocity) / KF, DT)
        st = sim.true_state
        digest.update(sim.read_encoders().tobytes())
        digest.update(st.sliders.tobytes())
        digest.update(st.velocity.tobytes())
    return digest.hexdigest()[:16], [float(a).hex() for a in sim.true_state.sliders]


@pytest.mark.parametrize("case", sorted(_REFERENCE))
def test_ideal_preset_is_bit_for_bit_the_plant_before_the_effects(case):
    """preset = "ideal" runs the ideal kernel: every period's state equals the recorded run exactly."""
    kw, digests, final = _REFERENCE[case]
    digest, ends = _reference_run(_plant(), kw)
    assert digest in digests
    assert ends == final


# -- amplifier -------------------------------------------------------------------------------
def test_current_loop_is_a_first_order_lag():
    """A current step reaches 1 − e^(−t/τ) of its command, 63.2 % at τ = 1/(2π f_c), for any substep."""
    fc = 50.0
    tau = 1.0 / (2.0 * math.pi * fc)
    volts = np.array([0.05, -0.08, 0.1])
    for substeps in (2, 7):
        sim = VirtualRobot(_plant(current_bandwidth=fc), substeps=substeps, quantize_dac=False)
        assert np.all(sim.true_state.current == 0.0)
        for n in range(1, 9):
            sim.step(volts, tau / 4.0)
            np.testing.assert_allclose(sim.true_state.current, volts * DRIVE.amplifier_gain
                                       * (1.0 - math.exp(-n / 4.0)), rtol=1e-12)
    sim = VirtualRobot(_plant(current_bandwidth=fc), quantize_dac=False)
    sim.step(volts, tau)
    np.testing.assert_allclose(sim.true_state.current / volts, 1.0 - math.exp(-1.0), rtol=1e-12)
    # The force over the last substep is that of its mean current.
    h = tau / 2.0
    i0 = volts * (1.0 - math.exp(-0.5))
    mean = volts + (i0 - volts) * (1.0 - math.exp(-h / tau)) * tau / h
    np.testing.assert_allclose(sim.true_state.forces, mean * F_PER_A, rtol=1e-12)


@pytest.mark.parametrize("speed", [0.0, 0.1, 0.2, 0.3, 0.5])
def test_back_emf_caps_the_motoring_current_linearly_in_speed(speed):
    """Motoring at ω_m the current is I_peak·max(0, 1 − ω_m/ω_0); braking keeps the full peak."""
    w0 = 300.0
    sim = VirtualRobot(_plant(no_load_speed=w0), friction=False, quantize_dac=False, end_stops=False)
    w = RAD_PER_M * speed
    envelope = PEAK * max(0.0, 1.0 - w / w0)
    sim.reset(velocity=(speed, speed, speed))
    sim.step(np.array([10.0, 10.0, -10.0]), 1e-5)  # sliders 1, 2 motoring, 3 braking
    cur = sim.true_state.current
    dw = RAD_PER_M * np.abs(np.asarray(sim.true_state.velocity) - speed).max()  # speed change in the period
    assert abs(cur[0] - envelope) <= PEAK * dw / w0 + 1e-12 and abs(cur[1] - envelope) <= PEAK * dw / w0 + 1e-12
    if speed > 0.0:  # at rest slider 3 is motoring too (downwards)
        assert cur[2] == -PEAK


# -- transmission ----------------------------------------------------------------------------
def _two_mass_modes(params: RobotParams, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ω² [rad²/s²], relative-displacement shapes) of the generalised eigenproblem
    K·v = ω²·diag(m_m, M(s))·v, K the three springs between motor and slider sides (gravity 0)."""
    mech = np.asarray(DynamicModel.from_params(params).mass_matrix(s)) - M_MOTOR * np.eye(3)
    k = params.sim.screw_stiffness
    mass = np.block([[M_MOTOR * np.eye(3), np.zeros((3, 3))], [np.zeros((3, 3)), mech]])
    eye = np.eye(3)
    stiff = k * np.block([[eye, -eye], [-eye, eye]])
    w2, vec = np.linalg.eig(np.linalg.solve(mass, stiff))
    order = np.argsort(w2.real)[3:]  # the three rigid modes have ω = 0
    return w2.real[order], vec.real[:, order]


@pytest.mark.parametrize("mode", [0, 2])
def test_two_mass_transmission_rings_at_its_linearised_frequency(mode):
    """Gravity 0, no friction, c = 0: a mode's shape released from rest oscillates at that mode's ω."""
    params = _plant(gravity=0.0, screw_stiffness=5e6)
    w2, shapes = _two_mass_modes(params, HOME)
    w = math.sqrt(w2[mode])
    shape = shapes[:, mode] / np.abs(shapes[:, mode]).max() * 2e-6
    period = 2.0 * math.pi / w
    sim = VirtualRobot(params, friction=False, end_stops=False, substeps=4)
    sim.reset(HOME + shape[3:], motor=HOME + shape[:3])
    rel0 = shape[:3] - shape[3:]
    t, proj = [0.0], [float(rel0 @ rel0)]
    for _ in range(200):  # 5 cycles, 40 samples each
        sim.step(np.zeros(3), period / 40.0)
        st = sim.true_state
        t.append(st.time)
        proj.append(float((st.motor_sliders - st.sliders) @ rel0))
    p = np.array(proj)
    crossings = [t[i] - p[i] * (t[i + 1] - t[i]) / (p[i + 1] - p[i]) for i in range(len(p) - 1) if p[i] * p[i + 1] < 0]
    measured = 2.0 * math.pi / (2.0 * float(np.mean(np.diff(crossings))))
    assert len(crossings) == 10
    assert measured == pytest.approx(w, rel=2e-4)
    assert p.max() == pytest.approx(p[0], rel=1e-3)  # undamped: the amplitude stays


def test_default_substep_resolves_the_resonance():
    """At the plant's own substep (h·ω_r ≤ 0.9) a ringing transmission matches a 20× finer run."""
    params = _plant(gravity=0.0, screw_stiffness=5e6)
    _, shapes = _two_mass_modes(params, HOME)
    shape = shapes[:, 2] / np.abs(shapes[:, 2]).max() * 2e-6
    runs = []
    for substeps in (2, 40):
        sim = VirtualRobot(params, friction=False, end_stops=False, substeps=substeps)
        sim.reset(HOME + shape[3:], motor=HOME + shape[:3])
        rel = []
        for _ in range(20):  # 20 ms: 4-5 cycles
            sim.step(np.zeros(3), DT)
            rel.append(sim.true_state.motor_sliders - sim.true_state.sliders)
        runs.append(np.array(rel))
    assert np.abs(runs[0] - runs[1]).max() < 0.03 * np.abs(runs[1]).max()


def test_backlash_dead_band_transmits_nothing_inside_and_k_outside():
    """Inside ±play/2 the sides do not interact; beyond, the motor side feels k·(|Δ| − play/2)."""
    k, play = 5e6, 20e-6
    params = _plant(gravity=0.0, screw_stiffness=k, backlash=play)
    sim = VirtualRobot(params, friction=False, end_stops=False)
    inside = np.array([0.9, -0.5, 0.0]) * play / 2.0
    sim.reset(HOME, motor=HOME + inside)
    sim.step(np.zeros(3), DT)
    np.testing.assert_array_equal(sim.true_state.sliders, HOME)
    np.testing.assert_array_equal(sim.true_state.motor_sliders, HOME + inside)
    for beyond in (0.5e-6, 1e-6, 2e-6):
        offset = np.array([1.0, -1.0, 1.0]) * (play / 2.0 + beyond)
        sim.reset(HOME, motor=HOME + offset)
        sim.step(np.zeros(3), 1e-6)
        acc = np.asarray(sim.true_state.motor_velocity) / 1e-6
        np.testing.assert_allclose(-acc * M_MOTOR, np.sign(offset) * k * beyond, rtol=1e-6)


def test_energy_balances_with_spring_backlash_and_cogging():
    """k > 0, c = 0, friction, stops and drive off, gravity on: kinetic (both sides) + gravity +
    spring + cogging energy stays constant."""
    params = _plant(screw_stiffness=5e6, backlash=4e-6, cogging_torque=0.05, cogging_cycles=6)
    sim = VirtualRobot(params, friction=False, end_stops=False, substeps=16)
    s0 = np.asarray(ROBOT.inverse_kinematics(0.45, 0.05, -0.03).sliders)
    sim.reset(s0, motor=s0 + np.array([8e-6, -5e-6, 3e-6]), velocity=(0.2, 0.25, 0.15))
    e0 = sim.energy()
    drift = 0.0
    for _ in range(100):
        sim.step(np.zeros(3), DT)
        drift = max(drift, abs(sim.energy().total - e0.total))
    assert drift < 1e-7 * abs(e0.total)
    assert np.abs(sim.true_state.motor_sliders - sim.true_state.sliders).max() > 2e-6  # it really rang


def test_encoders_read_the_motor_side():
    """With a two-mass transmission the counts follow s_m, not s."""
    params = _plant(gravity=0.0, screw_stiffness=5e6)
    sim = VirtualRobot(params, friction=False, end_stops=False, encoder_offsets=(0, 0, 0))
    motor = HOME + np.array([3e-4, 0.0, -3e-4])
    sim.reset(HOME, motor=motor)
    counts = sim.read_encoders().astype(np.int64)
    np.testing.assert_array_equal(counts, np.floor(motor * DRIVE.counts_per_metre))
    with pytest.raises(DynamicsError, match="two-mass"):
        VirtualRobot(PARAMS).reset(HOME, motor=HOME)


# -- friction --------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", [0.0005, 0.002, 0.005, 0.02, 0.1])
def test_stribeck_curve_at_steady_speeds(speed):
    """Sliding friction (F_c + (F_s − F_c)·exp(−(v/v_s)²))·sign v + f_v·v, per slider, each direction."""
    fs, vs = 30.0, 0.002
    params = _plant(breakaway_friction=fs, stribeck_speed=vs)
    sim = VirtualRobot(params, end_stops=False)
    v = np.array([speed, -speed, speed])
    force = _applied_force(sim, ROBOT.dynamics, HOME, v)
    expected = (DRIVE.coulomb_friction + (fs - DRIVE.coulomb_friction) * math.exp(-(speed / vs) ** 2)) * np.sign(v) \
        + DRIVE.viscous_friction * v
    np.testing.assert_allclose(-force, expected, rtol=1e-4)


def test_breakaway_friction_holds_until_exceeded():
    """A stuck slider holds against F_s (above Coulomb) and slips past it."""
    fs = 30.0
    sim = VirtualRobot(_plant(breakaway_friction=fs), quantize_dac=False)
    for push, moves in ((0.9, False), (1.1, True)):
        sim.reset()
        volts = HOLD + np.array([push * fs / KF, 0.0, 0.0])
        for _ in range(5):
            sim.step(volts, DT)
        moved = abs(sim.true_state.sliders[0] - HOME[0]) > 1e-9
        assert moved == moves


def test_friction_scale_and_ripple_along_the_stroke():
    """Each slider's friction is scale_i·(1 + r·sin(2π s/λ + 2π i/3)) times the file's."""
    scale, ripple, lam = [1.0, 1.3, 0.7], 0.2, 0.04
    params = _plant(friction_scale=scale, friction_ripple=ripple, friction_ripple_wavelength=lam)
    sim = VirtualRobot(params, end_stops=False)
    v = np.array([0.05, -0.05, 0.05])
    for heave in (0.40, 0.43, 0.47, 0.50):
        s = np.asarray(ROBOT.inverse_kinematics(heave, 0.02, -0.01).sliders)
        force = _applied_force(sim, ROBOT.dynamics, s, v)
        g = np.array(scale) * (1.0 + ripple * np.sin(2 * math.pi * s / lam + 2 * math.pi * np.arange(3) / 3))
        expected = g * (DRIVE.viscous_friction * v + DRIVE.coulomb_friction * np.sign(v))
        np.testing.assert_allclose(-force, expected, rtol=1e-4)


# -- cogging ---------------------------------------------------------------------------------
def test_cogging_force_has_its_period_and_amplitude():
    """(2π/lead)·T_c·sin(n·2π s/lead + 2π i/3) on a rigid transmission, n cycles per revolution."""
    tc, n = 0.05, 6
    sim = VirtualRobot(_plant(cogging_torque=tc, cogging_cycles=n), friction=False, end_stops=False)
    pitch = DRIVE.screw_lead / n
    for x in np.linspace(0.0, pitch, 7):
        s = HOME + x
        force = _applied_force(sim, ROBOT.dynamics, s, np.zeros(3))
        expected = RAD_PER_M * tc * np.sin(n * RAD_PER_M * s + 2 * math.pi * np.arange(3) / 3)
        np.testing.assert_allclose(force, expected, rtol=1e-4, atol=1e-6 * RAD_PER_M * tc)


# -- payload, noise, presets -----------------------------------------------------------------
def test_hidden_payload_and_noise_come_from_the_sim_section():
    """payload_mass adds a cylinder to the plant only; noise keys are read, kwargs override them."""
    params = _plant(payload_mass=2.0, force_noise=3.0)
    sim = VirtualRobot(params, seed=5, quantize_dac=False)
    assert sim.parameters[0] == pytest.approx(ROBOT.dynamics.parameters[0] + 2.0)
    assert params.inertia.payload_mass == 0.0
    dev = []
    for _ in range(2000):
        sim.step(HOLD, DT)
        dev.append(sim.true_state.forces - HOLD * KF)
    assert np.std(dev) == pytest.approx(3.0, rel=0.06)
    quiet = VirtualRobot(params, force_noise=0.0, quantize_dac=False)
    quiet.step(HOLD, DT)
    np.testing.assert_allclose(quiet.true_state.forces, HOLD * KF, rtol=1e-12)


def test_prototype_preset_runs_a_closed_loop_and_reports_its_state():
    """Every effect on: a PD on the encoders holds home; the motor sides lead the sliders by the play."""
    params = PARAMS.replace(sim={"preset": "prototype"})
    sim = VirtualRobot(params, seed=2)
    raw0 = sim.read_encoders().astype(np.int64)
    prev = HOME.copy()
    for _ in range(500):
        s = HOME + (sim.read_encoders().astype(np.int64) - raw0) / DRIVE.counts_per_metre
        sim.step(HOLD + (4000.0 * (HOME - s) - 150.0 * (s - prev) / DT) / KF, DT)
        prev = s
    st = sim.true_state
    assert np.abs(st.sliders - HOME).max() < 5e-3
    assert np.all(np.abs(st.current) < PEAK)
    assert np.abs(st.motor_sliders - st.sliders).max() < 5e-5


def test_effects_kernel_with_neutral_effects_follows_the_ideal_kernel():
    """A Stribeck speed with breakaway = Coulomb changes nothing physically but runs the effects
    kernel: stick–slip, end stops, brakes and encoders then match the ideal kernel's run."""
    neutral = _plant(stribeck_speed=0.002)
    runs = []
    for params in (_plant(), neutral):
        sim = VirtualRobot(params, seed=4, encoder_offsets=(0, 0, 0))
        assert sim._effects == (params is neutral)
        counts = []
        for k in range(3500):
            if k == 600:
                sim.set_brakes(True, 40.0)
            if k == 800:
                sim.set_brakes(False)  # then unpowered: it slides onto the lower stops
            st = sim.true_state
            ref = HOME + 0.01 * np.sin(0.01 * k + np.arange(3))
            volts = HOLD + (3000.0 * (ref - st.sliders) - 100.0 * st.velocity) / KF if k < 600 else np.zeros(3)
            sim.step(volts, DT)
            counts.append(sim.read_encoders().copy())
        runs.append((np.array(counts), np.asarray(sim.true_state.sliders)))
    assert np.abs(runs[0][0].astype(np.int64) - runs[1][0].astype(np.int64)).max() <= 1
    np.testing.assert_allclose(runs[1][1], runs[0][1], atol=1e-9)
    assert np.all(runs[0][1] < PARAMS.geometry.stroke[0] + 1e-3)  # it reached the stops
