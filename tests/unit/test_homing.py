"""Homing: hard-stop homing as a control law (server.control.homing), known-pose homing (server.io.homing)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.homing import HardStopHoming, HomingStatus
from server.control.link import commands
from server.control.link.options import LoopOptions
from server.control.runtime.loop import ControlLoop
from server.control.safety.supervisor import SafetyState
from server.io import Status, home_at_known_pose, parked_sliders
from server.io.sim import SimHardware
from server.model import load_robot
from server.model.drive import forces_to_volts
from server.model.params import load_params
from tests.hardware_fakes import SliderRig

DT = 0.001


def cycle(rig: SliderRig, homing: HardStopHoming, t: float) -> HomingStatus:
    """One period in the loop's order: read, the homing law, offsets when done, volts written."""
    assert rig.read(t, DT) is Status.OK
    out = homing.step(t, DT, rig.positions)
    if homing.status is HomingStatus.DONE:
        rig.home_to(np.full(3, homing.stop_position))
    rig.set_command(forces_to_volts(rig.params.drive, out.forces)[0])
    assert rig.write(t, DT) is Status.OK
    return homing.status


def run(rig: SliderRig, homing: HardStopHoming, seconds: float) -> tuple[HomingStatus, list[float]]:
    """Periods until homing ends (or ``seconds`` pass), the rig moving after each.

    Returns the final status and the velocity [m/s] at which sliders met their lower stop.
    """
    impacts: list[float] = []
    t = 0.0
    status = HomingStatus.RUNNING
    for _ in range(int(seconds / DT)):
        status = cycle(rig, homing, t)
        before = list(rig.v)
        rig.advance(DT)
        impacts += [before[i] for i in range(3) if before[i] < 0.0 and rig.v[i] == 0.0 and rig.x[i] == rig.stops[0]]
        t += DT
        if status is not HomingStatus.RUNNING:
            break
    return status, impacts


def active_rig(params, **kwargs) -> SliderRig:
    rig = SliderRig(params, **kwargs)
    rig.configure()
    rig.activate()
    return rig


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hard_stop_homing_sets_offsets_to_stroke_low(seed):
    """From unknown heights, homing ends with every slider reading geometry.stroke low at its stop."""
    params = load_params()
    rng = np.random.default_rng(seed)
    zero = tuple(rng.uniform(0.05, 0.3, 3))
    start = tuple(int(v) for v in rng.integers(0, 2**32, 3))
    rig = active_rig(params, zero=zero, start=start, gravity_force=float(rng.uniform(-40.0, 10.0)))
    homing = HardStopHoming(params)
    status, impacts = run(rig, homing, 60.0)
    assert status is HomingStatus.DONE and rig.homed
    low = params.geometry.stroke[0]
    np.testing.assert_allclose(rig.positions, [low] * 3, atol=1e-6)
    assert rig.volts == (0.0, 0.0, 0.0)
    assert len(impacts) >= 3 and min(impacts) > -1.5 * params.hardware.homing_speed, "the stops are met slowly"
    rig.x = [low + 0.01, low + 0.02, low + 0.03]
    rig.read(0.0, DT)
    np.testing.assert_allclose(rig.positions, rig.x, atol=1e-6)


def test_homing_force_never_exceeds_the_bound():
    """Every command during homing stays within ±homing_force."""
    params = load_params()
    rig = active_rig(params, gravity_force=-60.0)
    run(rig, HardStopHoming(params), 60.0)
    bound = params.hardware.homing_force / params.drive.force_per_volt
    assert max(abs(v) for w in rig.writes for v in w) <= bound + 1e-12


def test_wrong_dac_sign_fails_homing_with_the_reason():
    """A slider running upward while driven down stops homing at 0 V, naming the signs to check."""
    params = load_params().replace(hardware={"dac_signs": [1, -1, 1]})
    rig = active_rig(params, gravity_force=0.0)
    homing = HardStopHoming(params)
    status, _ = run(rig, homing, 10.0)
    assert status is HomingStatus.FAILED and "slider 2 moves up" in homing.reason and "dac_signs" in homing.reason
    assert rig.volts == (0.0, 0.0, 0.0) and not rig.homed


def test_homing_times_out_without_a_stop():
    """With no stop within reach, homing fails after hardware.homing_timeout at 0 V."""
    params = load_params().replace(hardware={"homing_timeout": 0.5})
    rig = active_rig(params, stops=(-100.0, 100.0))
    homing = HardStopHoming(params)
    status, _ = run(rig, homing, 5.0)
    assert status is HomingStatus.FAILED and "homing_timeout" in homing.reason
    assert homing.elapsed == pytest.approx(0.5, abs=2 * DT) and rig.volts == (0.0, 0.0, 0.0)


def test_abort_zeroes_the_command():
    """abort() leaves FAILED with the given reason, and the next period's forces write 0 V."""
    params = load_params()
    rig = active_rig(params)
    homing = HardStopHoming(params)
    run(rig, homing, 0.05)
    assert any(v != 0.0 for v in rig.volts)
    homing.abort("operator")
    assert homing.status is HomingStatus.FAILED and homing.reason == "operator"
    cycle(rig, homing, 0.05)
    assert rig.volts == (0.0, 0.0, 0.0)


def test_homing_law_never_touches_the_hardware():
    """The law takes positions and returns forces: it has no hardware to write (one writer, the loop)."""
    params = load_params()
    homing = HardStopHoming(params)
    out = homing.step(0.0, DT, np.full(3, 0.2))
    assert out.forces.tolist() == [0.0, 0.0, 0.0] and not out.saturated.any()
    out = homing.step(DT, DT, np.full(3, 0.2))
    assert np.all(out.forces < 0.0) and np.all(np.abs(out.forces) <= params.hardware.homing_force)
    assert not out.forces.flags.writeable and not hasattr(homing, "_hw")


def test_bad_speed_loop_gains_are_refused_naming_them():
    """A speed gain <= 0 is a ConfigError (a ValueError) naming the gain and its unit."""
    with pytest.raises(ValueError, match=r"speed_gain must be > 0 \[N\*s/m\]"):
        HardStopHoming(load_params(), speed_gain=0.0)


def test_hard_stop_homing_runs_through_the_loop_gate_on_the_sim_backend():
    """Through the loop on SimHardware the homing law homes at the stops, and each period the DAC
    command is the gate of forces_to_volts(homing forces) (one conversion, one writer)."""
    robot = load_robot()
    hw = SimHardware(robot.params, seed=5, start=np.array(parked_sliders(robot.params)) + 0.01)
    loop = ControlLoop(robot, hw, LoopOptions(heartbeat_timeout=math.inf))
    loop.start()
    assert loop.submit(commands.Home(method="hard_stop")).accepted
    law = loop.homing
    assert isinstance(law, HardStopHoming)
    seen = []
    original = law.step

    def spy(t, dt, positions):
        out = original(t, dt, positions)
        seen.append(out.forces)
        return out

    law.step = spy
    for _ in range(4000):
        loop.run_for(1)
        if seen and loop.supervisor.state is SafetyState.HOMING:
            np.testing.assert_array_equal(hw.command, forces_to_volts(robot.params.drive, seen[-1])[0])
    assert loop.supervisor.state is SafetyState.IDLE and loop.supervisor.homed and loop.homing is None
    assert any(np.any(f != 0.0) for f in seen) and law.status is HomingStatus.DONE
    np.testing.assert_allclose(hw.positions, [robot.params.geometry.stroke[0]] * 3, atol=2e-4)
    assert np.abs(hw.positions - hw.plant.true_state.sliders).max() < 1e-4


def test_known_pose_homing_sets_the_confirmed_heights():
    """The operator-confirmed parked pose (stroke low) becomes the reading at once."""
    params = load_params()
    rig = SliderRig(params)
    rig.configure()
    home_at_known_pose(rig, parked_sliders(params))
    np.testing.assert_allclose(rig.positions, [params.geometry.stroke[0]] * 3)
    with pytest.raises(ValueError, match="three finite slider heights"):
        home_at_known_pose(rig, [0.1, float("nan"), 0.1])
