"""The shared control path (server.control.cycle, server.control.runtime.runner) on the simulated backend."""

from __future__ import annotations

import numpy as np
import pytest

from server.control import JointReference, create_controller
from server.control.cycle import ControlCycle
from server.control.runtime.runner import run_closed_loop, run_limits
from server.errors import SafetyError
from server.io.hardware import Lifecycle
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


def _ramp_up(rate: float = 0.05):
    """A reference that raises every slider at ``rate`` [m/s] from home, on past the workspace."""
    s0 = np.array(ROBOT.home.sliders)
    return lambda k, t: JointReference(s0 + rate * t, np.full(3, rate), np.zeros(3))


def test_run_faults_on_a_law_that_leaves_the_limits_instead_of_running_on():
    """A run driven out of the workspace stops in that period with a SafetyError naming the limit and time,
    0 V written and the amplifiers off, long before the stroke end."""
    hw = SimHardware(ROBOT.params, seed=1, start=ROBOT.home.sliders)
    with pytest.raises(SafetyError, match=r"workspace.*heave_range") as info:
        run_closed_loop(ROBOT, hw, create_controller("pid", MODEL, ROBOT.params), _ramp_up(), 6000, period=1e-3)
    assert info.value.reason == "workspace" and "t = 1.8" in str(info.value)
    assert np.all(hw.output == 0.0) and hw.state is Lifecycle.INACTIVE
    assert hw.plant.true_state.sliders.max() < ROBOT.params.geometry.stroke[1] - 0.05


def test_recording_run_keeps_going_and_lists_each_violation_once_per_episode():
    """on_violation='record': the run goes to its end with the law's own output, the violations are listed."""
    hw = SimHardware(ROBOT.params, seed=1, start=ROBOT.home.sliders)
    log = run_closed_loop(ROBOT, hw, create_controller("pid", MODEL, ROBOT.params), _ramp_up(), 2500, period=1e-3,
                          on_violation="record")
    assert log.t.shape == (2500,) and log.violations
    first = log.violations[0]
    assert first.violation.limit == "workspace" and first.step == 1800 and "t = 1.8 s" in first.message
    assert np.abs(log.volts[1800:]).max() > 0.0, "the output is not gated in record mode"


def test_supervisor_sees_a_clean_run_and_checks_the_loop_limits():
    """A run inside every limit records nothing; the run's limits are the loop's (stroke widened, period set)."""
    hw = SimHardware(ROBOT.params, seed=2, start=ROBOT.home.sliders)
    log = run_closed_loop(ROBOT, hw, create_controller("pid", MODEL, ROBOT.params),
                          lambda k, t: JointReference.hold(ROBOT.home.sliders), 200, period=1e-3, on_violation="record")
    assert log.violations == ()
    lim = run_limits(ROBOT.params, 0.01)
    lo, hi = ROBOT.params.geometry.stroke
    assert lim.period == 0.01 and lim.hard_stroke[0] < lo and lim.hard_stroke[1] > hi
    with pytest.raises(ValueError, match="on_violation"):
        run_closed_loop(ROBOT, hw, create_controller("pid", MODEL, ROBOT.params),
                        lambda k, t: JointReference.hold(ROBOT.home.sliders), 2, on_violation="ignore")
