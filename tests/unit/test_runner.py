"""The shared control path (server.control.cycle, server.control.runtime.runner) on the simulated backend."""

from __future__ import annotations

import numpy as np

from server.control import JointReference, create_controller
from server.control.cycle import ControlCycle
from server.control.runtime.runner import run_closed_loop
from server.io.sim import SimHardware
from server.model import load_robot
from server.model.dynamics import DynamicModel

ROBOT = load_robot()
MODEL = DynamicModel.from_params(ROBOT.params)


def test_pid_reaches_a_set_point_on_the_virtual_robot():
    """PID drives the virtual robot (friction, DAC, encoders) to a 5 mm step within 0.1 mm."""
    target = ROBOT.home.sliders + np.array([0.005, -0.003, 0.004])
    hw = SimHardware(ROBOT.params, seed=2, start=ROBOT.home.sliders)
    pid = create_controller("pid", MODEL, ROBOT.params)
    log = run_closed_loop(ROBOT, hw, pid, lambda k, t: JointReference.hold(target), 3000, period=1e-3,
                          start=ROBOT.home.sliders)
    assert np.abs(log.sliders[-1] - target).max() < 1e-4
    assert np.abs(hw.plant.true_state.sliders - target).max() < 1e-4
    assert log.t.shape == (3000,) and log.counts.shape == (3000, 3) and log.fk_iterations.max() <= 3
    assert set(log.columns()) >= {"t", "q1", "q_ref3", "force2", "volts1", "heave", "compute_us"}


def test_cycle_switch_is_bumpless():
    """Switching PD+G -> Paden-Panja between periods gives the same first output as the last one."""
    hw = SimHardware(ROBOT.params, seed=4, start=ROBOT.home.sliders)
    hw.configure()
    hw.home_to(ROBOT.home.sliders)
    hw.activate()
    ref = JointReference.hold(ROBOT.home.sliders + 0.002)
    cycle = ControlCycle(ROBOT, create_controller("pd-g", MODEL, ROBOT.params))
    cycle.reset(ROBOT.home.sliders)
    for k in range(300):
        hw.read(k * 1e-3, 1e-3)
        res = cycle.step(k * 1e-3, 1e-3, np.array(hw.positions), ref)
        hw.set_command(res.output.volts)
        hw.write(k * 1e-3, 1e-3)
    last = res.output.forces.copy()
    cycle.switch(create_controller("paden-panja", MODEL, ROBOT.params), ref, 0.3)
    first = cycle.controller.step(0.3, 0.0, res.state, ref).forces
    assert np.allclose(first, last, atol=1e-9)
