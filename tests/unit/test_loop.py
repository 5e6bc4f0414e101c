"""The control loop stepped in-process on a fake clock (server.control.runtime.loop, references)."""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest

from server.control.link import commands
from server.control.link.options import LoopOptions
from server.control.link.shm import SharedState
from server.control.runtime.loop import ControlLoop
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import PointToPoint
from server.control.trajectories.sources import SliderGoal, SliderMove
from server.io.hardware import Lifecycle
from server.io.homing import parked_sliders
from server.io.sim import SimHardware
from server.model import load_robot

ROBOT = load_robot()
HOME = tuple(ROBOT.home.sliders)


def make_loop(**options) -> ControlLoop:
    hw = SimHardware(ROBOT.params, seed=3, start=parked_sliders(ROBOT.params))
    opts = {"heartbeat_timeout": math.inf, **options}
    loop = ControlLoop(ROBOT, hw, LoopOptions(**opts))
    loop.start()
    loop.run_for(30)  # the plant settles on its stops
    return loop


def ok(reply: commands.Reply) -> commands.Reply:
    assert reply.accepted, reply
    return reply


def ready_at_home(**options) -> ControlLoop:
    loop = make_loop(**options)
    ok(loop.submit(commands.Home(method="known_pose", confirmed=True)))
    ok(loop.submit(commands.Enable()))
    ok(loop.submit(commands.RunTrajectory(trajectory=SliderGoal(HOME, 0.5, 0.1, 0.5))))
    loop.run_for(3000)
    assert loop.supervisor.state is SafetyState.READY, loop.supervisor.cause
    return loop


@pytest.fixture(scope="module")
def at_home() -> ControlLoop:
    return ready_at_home()


def test_unhomed_robot_cannot_be_enabled():
    """Enable before homing is rejected with the reason; no controller runs."""
    loop = make_loop()
    reply = loop.submit(commands.Enable())
    assert not reply.accepted and "home first" in reply.reason
    assert loop.hw.state is Lifecycle.INACTIVE and not loop.hw.amplifiers_enabled


def test_slider_move_then_trajectory_tracks_it():
    """From the parked pose: slider move to home, then a planned move ends within 0.5 mm of its goal (PID)."""
    loop = ready_at_home(controller="pid")
    assert abs(loop._pose[0] - ROBOT.params.geometry.home_heave) < 1e-3
    goal = (0.47, 0.05, -0.03)
    ok(loop.submit(commands.RunTrajectory(trajectory=PointToPoint((0.45, 0.0, 0.0), goal, 1.0))))
    assert loop.supervisor.state is SafetyState.RUNNING
    loop.run_for(1500)
    assert loop.supervisor.state is SafetyState.READY
    target = ROBOT.inverse_kinematics(*goal).sliders
    assert np.abs(loop.hw.positions - target).max() < 5e-4


def test_the_hold_after_a_motion_has_the_pose_of_its_slider_reference():
    """When a move ends, the hold's pose reference is the FK of its slider reference, not the measured
    pose then: a lagging law (PD+G against stiction) ends off its reference, and a next trajectory planned
    from the pose reference must start where the slider reference is (no step)."""
    loop = ready_at_home(controller="pd-g")
    ok(loop.submit(commands.RunTrajectory(trajectory=PointToPoint((0.45, 0.0, 0.0), (0.46, 0.04, 0.0), 0.5))))
    loop.run_for(700)
    assert loop.supervisor.state is SafetyState.READY and loop.source.name == "hold"
    held = np.asarray(loop.source.reference.position)
    fk = ROBOT.forward_kinematics(held)
    assert np.allclose(loop.source.pose, (fk.heave, fk.roll, fk.pitch), rtol=0.0, atol=1e-9)
    assert np.allclose(loop.source.pose, (0.46, 0.04, 0.0), rtol=0.0, atol=1e-9)
    measured = np.asarray(loop._pose)
    assert np.abs(measured - np.asarray(loop.source.pose)).max() > 1e-5  # the law lags: the old rule differs


def test_trajectory_outside_workspace_is_rejected_with_trajectory_error(at_home):
    """A trajectory leaving the workspace is rejected with the TrajectoryError message (time, limit)."""
    reply = at_home.submit(commands.RunTrajectory(trajectory=PointToPoint((0.45, 0.0, 0.0), (0.60, 0.0, 0.0), 1.0)))
    assert not reply.accepted and "leaves the workspace at t =" in reply.reason and "heave_range" in reply.reason
    assert at_home.supervisor.state is SafetyState.READY


def test_trajectory_far_from_the_reference_is_rejected(at_home):
    """A trajectory that starts away from the current reference is refused (no step in the reference)."""
    reply = at_home.submit(commands.RunTrajectory(trajectory=PointToPoint((0.40, 0.0, 0.0), (0.45, 0.0, 0.0), 1.0)))
    assert not reply.accepted and "mm from the current reference" in reply.reason


def test_nan_gain_is_rejected_with_gain_unit_and_bound(at_home):
    """A NaN gain reaching the loop is rejected with the InvalidGain message; the gains stay."""
    before = at_home.cycle.controller.gains["kp"].copy()
    reply = at_home.submit(commands.SetGains(gains=(("kp", (math.nan,) * 3),), id=7))
    assert not reply.accepted and "'kp' [N/m]" in reply.reason and "finite" in reply.reason
    reply = at_home.submit(commands.SetGains.of({"kp": -5.0}))
    assert not reply.accepted and "must be > 0 and <= 1e+08" in reply.reason
    assert np.array_equal(at_home.cycle.controller.gains["kp"], before)
    ok(at_home.submit(commands.SetGains.of({"kp": float(before[0]) * 1.1})))


def test_controller_switch_is_bumpless_and_refused_when_latched():
    """A switch while ready hands over with the same force; in estop it is rejected with the state."""
    loop = ready_at_home()
    last = loop.cycle.last.output.forces.copy()
    ok(loop.submit(commands.SelectController(name="paden-panja")))
    loop.run_for(1)
    assert loop.cycle.controller.name == "paden-panja"
    assert np.abs(loop.cycle.last.output.forces - last).max() < 2.0  # one period later, same state
    loop.submit(commands.EStop())
    reply = loop.submit(commands.SelectController(name="pid"))
    assert not reply.accepted and "state is estop" in reply.reason


def _into(state: SafetyState) -> ControlLoop:
    loop = make_loop()
    if state is SafetyState.IDLE:
        return loop
    if state is SafetyState.HOMING:
        ok(loop.submit(commands.Home(method="hard_stop")))
        loop.run_for(20)
        return loop
    if state is SafetyState.FAULT:
        loop.supervisor.fault("test", "a test fault")
        loop.run_for(1)
        return loop
    loop = ready_at_home()
    if state is SafetyState.RUNNING:
        ok(loop.submit(commands.Jog(rates=(0.005, 0.0, 0.0))))
        loop.run_for(20)
    elif state is SafetyState.PARKING:
        ok(loop.submit(commands.Park()))
        loop.run_for(20)
    return loop


@pytest.mark.parametrize("state", list(SafetyState))
def test_estop_from_every_state_latches_zero_volts_until_reset(state):
    """E-stop from any state: latched at once; 0 V and amplifiers off at once, or (category 1, from
    ready, running, parking) after braking to rest; latched through cycles, reset -> idle."""
    loop = _into(SafetyState.IDLE if state is SafetyState.ESTOP else state)
    assert loop.supervisor.state is (SafetyState.IDLE if state is SafetyState.ESTOP else state)
    # the default robot stops in category 1
    braking = state in (SafetyState.READY, SafetyState.RUNNING, SafetyState.PARKING)
    ok(loop.submit(commands.EStop()))
    if state is SafetyState.ESTOP:
        ok(loop.submit(commands.EStop(cause="again")))
    assert loop.supervisor.state is SafetyState.ESTOP and loop.hw.amplifiers_enabled is braking
    assert loop.supervisor.braking is braking
    loop.run_for(100)
    assert not loop.hw.amplifiers_enabled
    assert loop.supervisor.state is SafetyState.ESTOP and np.all(loop.hw.output == 0.0)
    assert not loop.submit(commands.Enable()).accepted
    ok(loop.submit(commands.Reset()))
    assert loop.supervisor.state is SafetyState.IDLE


def glitch(hw: SimHardware, jump: int) -> None:
    """From the next read on, counter 2 reads ``jump`` counts off (a noisy line, a lost count)."""
    read = hw._read_counts

    def glitched(raw: list[int]) -> None:
        read(raw)
        raw[1] += jump

    hw._read_counts = glitched


def test_encoder_glitch_faults_with_zero_volts_in_the_same_period():
    """A count jump no motion can make: fault and 0 V written in the very cycle that reads it."""
    loop = ready_at_home()
    assert np.any(loop.hw.output != 0.0)
    glitch(loop.hw, 200_000)
    loop.run_for(1)
    assert loop.supervisor.state is SafetyState.FAULT and loop.supervisor.cause == "encoder_jump"
    assert np.all(loop.hw.output == 0.0) and not loop.hw.amplifiers_enabled
    assert not loop.supervisor.homed  # positions are doubtful: home again


def test_nan_controller_output_faults_without_crashing():
    """A law that returns NaN: fault (non_finite_output), 0 V, and the loop keeps cycling."""
    loop = ready_at_home()
    loop.cycle.controller.compute = lambda t, dt, state, ref: np.full(3, np.nan)
    loop.run_for(5)
    assert loop.supervisor.state is SafetyState.FAULT and loop.supervisor.cause == "non_finite_output"
    assert np.all(loop.hw.output == 0.0)


def test_law_raising_faults_without_crashing():
    """A plug-in law that raises: fault naming the exception, 0 V, the loop goes on."""
    loop = ready_at_home()

    def broken(t, dt, state, ref):
        raise ZeroDivisionError("plug-in bug")

    loop.cycle.controller.compute = broken
    loop.run_for(5)
    assert loop.supervisor.state is SafetyState.FAULT and "plug-in bug" in loop.supervisor.events[-1].message
    assert loop.supervisor.braking and loop._braking.fallback  # category 1: the fallback law brakes
    loop.run_for(200)
    assert not loop.supervisor.braking and np.all(loop.hw.output == 0.0) and not loop.hw.amplifiers_enabled


@pytest.mark.parametrize("kind", ["read", "write"])
def test_card_that_stops_answering_faults_and_the_loop_runs_on(kind):
    """A dead card: fault (cause hardware), amplifiers off, cycles go on; reset refused while it is dead."""
    loop = ready_at_home()
    loop.hw.inject_fault(kind)
    loop.run_for(10)
    assert loop.supervisor.state is SafetyState.FAULT and loop.supervisor.cause == "hardware"
    assert not loop.hw.amplifiers_enabled
    cycles = loop.timing.cycles
    loop.run_for(10)
    assert loop.timing.cycles == cycles + 10
    reply = loop.submit(commands.Reset())
    assert not reply.accepted


def test_read_fault_cleared_then_reset_reconfigures():
    """After a read fault clears, reset reconfigures the card and leaves for idle, homing needed again."""
    loop = ready_at_home()
    loop.hw.inject_fault("read")
    loop.run_for(5)
    loop.hw.inject_fault("none")
    ok(loop.submit(commands.Reset()))
    assert loop.supervisor.state is SafetyState.IDLE and not loop.supervisor.homed
    assert loop.hw.state is Lifecycle.INACTIVE


def test_silent_front_end_parks_the_platform_after_the_timeout():
    """No heartbeat for heartbeat_timeout: the loop parks (slider move down), then amplifiers off, idle."""
    loop = ready_at_home()
    loop.options = dataclasses.replace(loop.options, heartbeat_timeout=0.2, park_speed=0.05, park_accel=0.5)
    loop.beat()
    loop.run_for(150)
    assert loop.supervisor.state is SafetyState.READY
    loop.run_for(100)
    assert loop.supervisor.state is SafetyState.PARKING and isinstance(loop.source, SliderMove)
    loop.run_for(6000)
    assert loop.supervisor.state is SafetyState.IDLE, loop.supervisor.cause
    assert not loop.hw.amplifiers_enabled
    assert np.all(loop.hw.positions < ROBOT.params.geometry.stroke[0] + 3e-3)


def test_hard_stop_homing_through_a_command():
    """Home(hard_stop): the sliders go down to their stops, the offsets are set, state back to idle."""
    hw = SimHardware(ROBOT.params, seed=5, start=np.array(parked_sliders(ROBOT.params)) + 0.01)
    loop = ControlLoop(ROBOT, hw, LoopOptions(heartbeat_timeout=math.inf))
    loop.start()
    ok(loop.submit(commands.Home(method="hard_stop")))
    assert loop.supervisor.state is SafetyState.HOMING
    loop.run_for(4000)
    assert loop.supervisor.state is SafetyState.IDLE and loop.supervisor.homed
    assert np.abs(hw.positions - hw.plant.true_state.sliders).max() < 1e-4


def test_jog_moves_the_pose_and_stops_by_itself():
    """A jog raises the heave while repeated; without repeats it stops (dead-man) and returns to ready."""
    loop = ready_at_home()
    h0 = loop._pose[0]
    for _ in range(5):
        ok(loop.submit(commands.Jog(rates=(0.01, 0.0, 0.0))))
        loop.run_for(100)
    assert loop.supervisor.state is SafetyState.RUNNING and loop._pose[0] > h0 + 2e-3
    loop.run_for(1000)
    assert loop.supervisor.state is SafetyState.READY


def test_overrun_is_counted_flagged_and_checked():
    """A 5 ms period: counted as an overrun, flagged in the record, and the safety checks still ran."""
    name = f"prs3_test_loop_{os.getpid()}"
    with SharedState.create(name, capacity=256, replace=True) as shm:
        loop = ready_at_home()
        loop.shm = shm
        loop.t += 0.005
        loop.step(loop.t, 0.005, late=0.004, overrun=True)
        rec = shm.snapshot()
        assert loop.timing.overruns == 1 and int(rec["overruns"]) == 1 and int(rec["flags"]) & 128
        assert abs(float(rec["period"]) - 0.005) < 1e-12
        glitch(loop.hw, 500_000)
        loop.t += 0.005
        loop.step(loop.t, 0.005, late=0.004, overrun=True)
        assert loop.supervisor.state is SafetyState.FAULT and int(shm.snapshot()["state"]) == SafetyState.FAULT.code


def _settle(loop: ControlLoop) -> None:
    while loop.supervisor.state in (SafetyState.RUNNING, SafetyState.PARKING):
        loop.run_for(200)


def test_commands_leave_no_reference_cycles_with_the_collector_off():
    """The loop process runs with the GC disabled: repeated trajectories and every other command
    (pickled as the socket would carry them, rejections included) must create no garbage cycles,
    or its memory would grow for as long as it runs."""
    import gc
    import pickle

    from server.control.link.commands import StatusQuery
    from server.control.trajectories import Sine, plan
    from server.control.trajectories.sources import PlannedTrajectory

    name = f"prs3_test_gc_{os.getpid()}"
    with SharedState.create(name, capacity=512, replace=True) as shm:
        loop = ready_at_home()
        loop.shm = shm
        sine = plan(ROBOT, Sine((ROBOT.params.geometry.home_heave, 0.0, 0.0), "heave", 0.01, 0.5, cycles=1,
                                fade=0.2), period=loop.period)
        off = plan(ROBOT, PointToPoint((0.47, 0.0, 0.0), (0.46, 0.0, 0.0), 0.5), period=loop.period)

        def send(cmd: commands.Command) -> commands.Reply:  # as the process does: unpickled, prechecked, submitted
            item = loop.precheck(pickle.loads(pickle.dumps(cmd)))
            return item if isinstance(item, commands.Reject) else loop.submit(item)

        def session() -> None:
            ok(send(commands.RunTrajectory(trajectory=PlannedTrajectory(sine, "sine"), description="sine")))
            _settle(loop)
            assert send(StatusQuery()).accepted
            assert not send(commands.SetGains(gains=(("kp", (math.nan,) * 3),))).accepted
            ok(send(commands.SetGains(gains=(("kp", (20000.0,) * 3),))))
            assert not send(commands.RunTrajectory(trajectory=PlannedTrajectory(off, "off"))).accepted
            unplanned = PointToPoint((0.45, 0.0, 0.0), (0.6, 0.0, 0.0), 1.0)
            assert not send(commands.RunTrajectory(trajectory=unplanned)).accepted
            ok(send(commands.SelectController(name="paden-panja")))
            ok(send(commands.SelectController(name="pd-g")))
            ok(send(commands.Jog(rates=(0.002, 0.0, 0.0))))
            _settle(loop)
            ok(send(commands.RunTrajectory(trajectory=SliderGoal(HOME, 0.3, 0.1, 0.5))))
            _settle(loop)
            ok(send(commands.EStop()))
            loop.run_for(100)  # category 1: braked to rest, brakes on, power off
            ok(send(commands.Reset()))
            ok(send(commands.Enable()))
            ok(send(commands.RunTrajectory(trajectory=SliderGoal(HOME, 0.3, 0.1, 0.5))))
            _settle(loop)
            assert loop.supervisor.state is SafetyState.READY, loop.supervisor.cause

        session()  # first calls: caches, lazily built objects
        gc.collect()
        was_enabled = gc.isenabled()
        gc.disable()
        gc.set_debug(gc.DEBUG_SAVEALL)
        try:
            for _ in range(3):
                session()
            found = gc.collect()
            garbage = [type(o).__name__ for o in gc.garbage]
        finally:
            gc.set_debug(0)
            gc.garbage.clear()
            if was_enabled:
                gc.enable()
        assert found == 0, f"reference cycles left by the loop: {sorted(set(garbage))}"


def test_fault_injection_is_refused_without_the_test_hook():
    """InjectFault is a test hook: a loop started without LoopOptions(test_hooks=True) rejects it."""
    from server.control.link.commands import InjectFault
    from server.errors import CommandError

    loop = make_loop()
    reply = loop.submit(InjectFault(fault="encoder_jump"))
    assert not reply.accepted and "test_hooks=True" in reply.reason
    with pytest.raises(CommandError, match=r"inject\.fault must be one of"):
        InjectFault(fault="melt")


def test_injected_encoder_jump_faults_in_the_same_period():
    """The hook's encoder jump acts like a glitched line: fault and 0 V the cycle that reads it; 'none' undoes it."""
    from server.control.link.commands import InjectFault

    loop = ready_at_home(test_hooks=True)
    ok(loop.submit(InjectFault(fault="encoder_jump", counts=200_000, channel=2)))
    loop.run_for(1)
    assert loop.supervisor.state is SafetyState.FAULT and loop.supervisor.cause == "encoder_jump"
    assert np.all(loop.hw.output == 0.0)
    ok(loop.submit(InjectFault(fault="none")))
    assert "_read_counts" not in vars(loop.hw)


def test_precheck_checks_every_sample_before_the_loop_sees_the_command():
    """The receiving thread's precheck checks all samples of a planned trajectory and refuses an
    unplanned one; the loop then checks only the start. A plan it did not check (a forged one) the
    loop still checks in full."""
    from server.control.trajectories import plan
    from server.control.trajectories.sources import PlannedTrajectory

    loop = ready_at_home()
    planned = PlannedTrajectory(plan(ROBOT, PointToPoint((0.45, 0.0, 0.0), (0.46, 0.0, 0.0), 0.5), period=loop.period))
    cmd = commands.RunTrajectory(trajectory=planned, description="p2p", id=7)
    pre = loop.precheck(cmd)
    assert isinstance(pre, commands.RunTrajectory) and pre.id == 7 and pre.description == "p2p"
    assert isinstance(pre.trajectory, PlannedTrajectory)
    assert loop.intake.checked(pre.trajectory.joint)
    bad = loop.precheck(commands.RunTrajectory(trajectory=PointToPoint((0.45, 0.0, 0.0), (0.46, 0.0, 0.0), 1.0), id=8))
    assert isinstance(bad, commands.Reject) and bad.id == 8 and "not planned" in bad.reason
    jog = commands.Jog(rates=(0.0, 0.0, 0.0))
    assert loop.precheck(jog) is jog
    joint = pre.trajectory.joint
    position = joint.position.copy()
    position[len(joint) // 2, 0] = math.nan
    forged = PlannedTrajectory(dataclasses.replace(joint, position=position), "forged")
    reply = loop.submit(commands.RunTrajectory(trajectory=forged))
    assert not reply.accepted and "non-finite" in reply.reason
    assert isinstance(loop.precheck(commands.RunTrajectory(trajectory=forged)), commands.Reject)
    ok(loop.submit(pre))
    loop.run_for(800)
    assert loop.supervisor.state is SafetyState.READY and abs(loop._pose[0] - 0.46) < 1e-3


# -- stopping safely: the e-stop word, stop categories, brakes ----------------------------------
class _Backlog:
    """A command queue that is never empty: drain handles 16 heartbeats a period, as the socket would."""

    def __init__(self) -> None:
        self.handled = 0

    def drain(self, handle, **_) -> None:
        for _ in range(16):
            handle(commands.Heartbeat(t=0.0))
            self.handled += 1


@pytest.mark.parametrize("state", list(SafetyState))
def test_estop_word_latches_within_one_period_from_every_state_under_a_command_backlog(state):
    """A request through the shared-memory word (empty cause included) latches the e-stop in the next
    period, before the queue's backlog is touched; category 0 states are at 0 V in that period."""
    loop = _into(SafetyState.READY if state is SafetyState.ESTOP else state)
    if state is SafetyState.ESTOP:
        loop.estop("first", category=0)
    with SharedState.create(f"t_{os.urandom(4).hex()}", capacity=64) as shm:
        loop.shm, loop._estop_seen = shm, shm.estop_requests()
        loop.commands = backlog = _Backlog()
        loop.run_for(2)
        assert loop.supervisor.state is state and backlog.handled == 32
        shm.request_estop("")
        loop.run_for(1)
        sup = loop.supervisor
        assert sup.state is SafetyState.ESTOP and sup.cause == "operator"
        assert sup.braking is (state in (SafetyState.READY, SafetyState.RUNNING, SafetyState.PARKING))
        if not sup.braking:
            assert np.all(loop.hw.output == 0.0) and not loop.hw.amplifiers_enabled
        loop.commands = None
        loop.shm = None


def _raised_and_moving(**options) -> ControlLoop:
    loop = ready_at_home(**options)
    ok(loop.submit(commands.RunTrajectory(trajectory=SliderGoal((0.30, 0.26, 0.22), 1.0, 0.2, 1.0))))
    loop.run_for(400)
    assert loop.supervisor.state is SafetyState.RUNNING and np.abs(loop._velocity).min() > 0.03
    return loop


def test_category_1_stop_from_a_raised_moving_pose_rests_then_powers_off_and_the_platform_stays():
    """E-stop while rising at ~0.1-0.2 m/s: braked to rest within max_braking_time, brakes on under power,
    then 0 V and amplifiers off; the platform then stays within 1 mm for 2 s (brakes hold it)."""
    loop = _raised_and_moving()
    sf, hw = ROBOT.params.safety, loop.hw
    ok(loop.submit(commands.EStop()))
    periods = 0
    while loop.supervisor.braking:
        assert hw.amplifiers_enabled and loop.supervisor.state is SafetyState.ESTOP
        loop.run_for(1)
        periods += 1
        assert periods * loop.period <= sf.max_braking_time
    assert "brakes holding" in loop.supervisor.events[-1].message
    assert np.all(hw.output == 0.0) and not hw.amplifiers_enabled and hw.card.brakes_engaged
    rest = hw.plant.true_state.sliders.copy()
    assert np.all(rest > HOME[0] + 0.005)  # stopped above home, on its way up
    loop.run_for(2000)
    assert np.abs(hw.plant.true_state.sliders - rest).max() < 1e-3
    ok(loop.submit(commands.Reset()))
    assert loop.supervisor.state is SafetyState.IDLE and loop.supervisor.homed


def _robot(**sections):
    from server.model.robot import Robot

    return Robot(ROBOT.params.replace(**sections))


def test_category_0_cuts_at_once_and_an_unbraked_platform_falls_without_latching_again():
    """Category 0 and no brakes: 0 V and amplifiers off in the e-stop's own call; the platform falls onto
    its stops (physics), and reset then leads to idle and stays there, homing kept."""
    robot = _robot(safety={"estop_category": 0}, hardware={"holding_brakes": False})
    hw = SimHardware(robot.params, seed=3, start=parked_sliders(robot.params))
    loop = ControlLoop(robot, hw, LoopOptions(heartbeat_timeout=math.inf))
    loop.start()
    loop.run_for(30)
    ok(loop.submit(commands.Home(method="known_pose", confirmed=True)))
    ok(loop.submit(commands.Enable()))
    ok(loop.submit(commands.RunTrajectory(trajectory=SliderGoal((0.24, 0.24, 0.24), 1.0, 0.1, 0.2))))
    loop.run_for(8000)
    assert loop.supervisor.state is SafetyState.READY, loop.supervisor.cause
    ok(loop.submit(commands.EStop()))
    assert not loop.supervisor.braking and not hw.amplifiers_enabled and np.all(hw.card.volts == 0.0)
    loop.run_for(1500)
    assert np.all(hw.plant.true_state.sliders < robot.params.geometry.stroke[0] + 1e-3)  # it fell
    ok(loop.submit(commands.Reset()))
    loop.run_for(500)
    assert loop.supervisor.state is SafetyState.IDLE and loop.supervisor.homed


@pytest.mark.parametrize("limit", ["hard_stroke", "encoder_jump"])
def test_a_category_0_limit_while_braking_cuts_the_output_at_once(limit):
    """During a category-1 stop a hard-stroke reading or an encoder jump ends the braking in that period."""
    loop = _raised_and_moving()
    ok(loop.submit(commands.EStop()))
    loop.run_for(3)
    assert loop.supervisor.braking
    if limit == "encoder_jump":
        loop.hw.inject_fault("encoder_jump")
    else:
        lim = loop.supervisor.checker.limits
        top = float(loop.hw.positions.max()) - 1e-3
        loop.supervisor.checker.limits = dataclasses.replace(lim, hard_stroke=(lim.hard_stroke[0], top),
                                                             soft_stroke=(lim.soft_stroke[0], top - 1e-3))
    loop.run_for(1)
    sup = loop.supervisor
    assert not sup.braking and sup.state is SafetyState.ESTOP and sup.last_violation.limit == limit
    assert np.all(loop.hw.output == 0.0) and not loop.hw.amplifiers_enabled and loop.hw.card.brakes_engaged


def test_a_law_that_fails_while_braking_hands_over_to_the_fallback_then_category_0():
    """The law raising mid-stop: the fallback PD+G brakes on; if that raises too, the output is cut."""
    loop = _raised_and_moving()
    ok(loop.submit(commands.EStop()))
    loop.run_for(2)

    def broken(t, dt, state, ref):
        raise ZeroDivisionError("plug-in bug")

    loop.cycle.controller.compute = broken
    loop.run_for(2)
    assert loop.supervisor.braking and loop._braking.fallback and np.any(loop.hw.output != 0.0)
    loop._fallback.controller.compute = broken
    loop.run_for(1)
    assert not loop.supervisor.braking and np.all(loop.hw.output == 0.0)
