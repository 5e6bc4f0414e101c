"""One control period (server.control.cycle): the law's forces become volts once, its flags reach the supervisor."""

from __future__ import annotations

import numpy as np

import server.control.cycle as cycle_module
from server.control import JointReference, create_controller
from server.control.cycle import ControlCycle, ControlOutput
from server.control.safety.limits import Limits
from server.control.safety.supervisor import SafetyState, Supervisor
from server.io.sim import SimHardware
from server.model import load_robot
from server.model.drive import forces_to_volts, quantize_dac, volt_limits
from server.model.dynamics import DynamicModel

ROBOT = load_robot()
DRIVE = ROBOT.params.drive
MODEL = DynamicModel.from_params(ROBOT.params)
DT = 1e-3


def _sim() -> SimHardware:
    hw = SimHardware(ROBOT.params, seed=7, start=ROBOT.home.sliders)
    hw.configure()
    hw.home_to(ROBOT.home.sliders)
    hw.activate()
    return hw


def test_forces_become_volts_once_and_reach_the_dac_unchanged(monkeypatch):
    """Each period forces_to_volts runs once, on the law's forces, and the DAC gets those volts within its quantum."""
    calls = []
    real = cycle_module.forces_to_volts

    def counting(drive, forces):
        calls.append(np.array(forces))
        return real(drive, forces)

    monkeypatch.setattr(cycle_module, "forces_to_volts", counting)
    hw = _sim()
    law = create_controller("pd-g", MODEL, ROBOT.params)
    cycle = ControlCycle(ROBOT, law)
    cycle.reset(ROBOT.home.sliders)
    lsb = (DRIVE.dac_range[1] - DRIVE.dac_range[0]) / 2 ** DRIVE.dac_bits
    for k in range(300):
        ref = JointReference.hold(ROBOT.home.sliders + 0.004 * np.sin(k * DT * 2 * np.pi * np.array([1.0, 2.0, 3.0])))
        hw.read(k * DT, DT)
        before = len(calls)
        res = cycle.step(k * DT, DT, np.array(hw.positions), ref)
        assert len(calls) == before + 1 and isinstance(res.output, ControlOutput)
        np.testing.assert_array_equal(calls[-1], law.last_output.forces)
        hw.set_command(res.output.volts)
        hw.write(k * DT, DT)
        wanted = forces_to_volts(DRIVE, law.last_output.forces)[0]
        np.testing.assert_array_equal(res.output.volts, wanted)
        assert np.all(np.abs(quantize_dac(DRIVE, hw.card.volts) - wanted) <= lsb / 2 + 1e-12)
    assert not res.output.volts.flags.writeable


def test_saturated_law_trips_saturation_time_exactly_as_the_volts_rule_did():
    """A law held at its force limit trips saturation_time in the same period and on the same slider
    as the former rule (volts at the range end, 1e-9 relative) would have."""
    law = create_controller("pd-g", MODEL, ROBOT.params)
    cycle = ControlCycle(ROBOT, law)
    cycle.reset(ROBOT.home.sliders)
    sup = Supervisor(Limits.from_params(ROBOT.params))
    sup.set_homed(True)
    sup.require(SafetyState.READY)
    sup.require(SafetyState.RUNNING)
    here = np.array(ROBOT.home.sliders)
    ref = JointReference.hold(here + np.array([0.0, 0.25, 0.0]))  # slider 2 far off: its force saturates
    lo, hi = volt_limits(DRIVE)
    old_timer, old_trip, trip = 0.0, None, None
    for k in range(1000):
        res = cycle.step(k * DT, DT, here, ref)
        v = res.output.volts[1]
        old_timer = old_timer + DT if (v <= lo * (1 - 1e-9) or v >= hi * (1 - 1e-9)) else 0.0
        if old_trip is None and old_timer > sup.checker.limits.max_saturation_time:
            old_trip = k
        violation = sup.update(k * DT, DT, here, np.zeros(3), res.output.volts, saturated=res.output.saturated)
        if violation is not None:
            trip = (k, violation)
            break
    assert res.output.saturated.tolist() == [False, True, False]
    assert trip is not None and trip[1].limit == "saturation_time" and trip[1].axis == 1
    assert trip[0] == old_trip and sup.state is SafetyState.FAULT
