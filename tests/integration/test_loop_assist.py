"""The active-assisted exercise through the loop on the virtual robot: a push (a constant disturbance
on the sliders that makes a pitch moment, SetDisturbance) pitches the platform the way it is pushed
until it stops at the range bound; with no push it stays at the centre; the force guard latches
above its limit; the duration ends with the return to the centre; the handler's refusals. Stepped
in-process (ControlLoop.submit, fake clock), then once through a real loop process (LoopClient;
run under ``flock /tmp/prs3-rt.lock``)."""

from __future__ import annotations

import math
import time
import uuid

import numpy as np
import pytest

from server.control.link import commands
from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
from server.control.runtime.loop import ControlLoop
from server.control.safety.supervisor import SafetyState
from server.control.trajectories.sources import SliderGoal
from server.model import load_robot
from tests._loops import ready_loop as _ready_loop

ROBOT = load_robot()
HOME = tuple(ROBOT.home.sliders)
Z = ROBOT.params.geometry.home_heave
CENTRE = (Z, 0.0, 0.0)
RANGE = {"roll_range_rad": (-0.1, 0.1), "pitch_range_rad": (-0.12, 0.15)}


def pitch_push(newtons: float) -> tuple[float, float, float]:
    """Slider forces [N] with no heave force and (nearly) no roll moment: down on slider 1 (the front,
    +x) and up on 2 and 3 for newtons > 0, a positive pitch moment (front down)."""
    return (-newtons, newtons / 2.0, newtons / 2.0)


def ready_loop() -> ControlLoop:
    return _ready_loop(ROBOT, test_hooks=True)


def assist(loop: ControlLoop, **over) -> commands.Reply:
    return loop.submit(commands.StartAssist(**{"centre": CENTRE, **RANGE, "force_limit_n": 150.0, **over}))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_pitch_push_pitches_the_platform_that_way_until_the_range_bound(sign):
    """No push: the reference stays exactly at the centre (deadband) and the platform near it; a push of
    ~10 N·m pitches it the way it is pushed; it stops at the bound and stays while pushed."""
    loop = ready_loop()
    reply = assist(loop)
    assert reply.accepted and "deadband 2.97, 3.37 N*m" in reply.message and "150 N" in reply.message
    loop.run_for(2000)
    st = loop.status().assist
    assert st is not None and st.phase == "admitting" and st.offset_rad == (0.0, 0.0)
    assert abs(loop.pose[1]) < math.radians(0.5) and abs(loop.pose[2]) < math.radians(0.5)
    assert max(abs(m) for m in st.moment_nm) < st.deadband_nm[1]  # the estimate at rest is inside the deadband
    loop.hw.plant.set_disturbance(pitch_push(sign * 60.0))
    loop.run_for(300)
    st = loop.status().assist
    assert sign * st.offset_rad[1] > 0.02 and sign * st.rate_radps[1] > 0.1 and abs(st.offset_rad[0]) < 0.01
    assert 8.0 < sign * st.moment_nm[1] < 11.0  # 60 N x (0.1115 + 0.0566/2 + 0.0533/2) m = 10.0 N*m
    assert sign * loop.pose[2] > 0.02  # the platform itself pitched that way
    bound = RANGE["pitch_range_rad"][1 if sign > 0 else 0]
    loop.run_for(1700)
    st = loop.status().assist
    assert st.offset_rad[1] == pytest.approx(bound, abs=1e-9) and st.rate_radps[1] == 0.0
    assert st.at_bound == f"pitch {'high' if sign > 0 else 'low'}"
    held = loop.pose[2]
    loop.run_for(500)
    assert st.phase == "admitting" and loop.status().assist.offset_rad[1] == pytest.approx(bound, abs=1e-9)
    # the platform stopped there: still, a little past the reference by the law's compliance under the push
    assert abs(loop.pose[2] - held) < 1e-3 and 0.0 <= sign * (loop.pose[2] - bound) < math.radians(2.0)
    assert loop.supervisor.state is SafetyState.RUNNING and loop.force_latch == ""


def test_force_guard_latches_duration_returns_and_refusals():
    """A push above force_limit_n: the smooth stop and the latch (assist ended); after a reset, an assist
    with duration_s returns to the centre and holds; the handler's refusals name the reason."""
    loop = ready_loop()
    assert assist(loop, force_limit_n=80.0).accepted
    loop.run_for(200)
    loop.hw.plant.set_disturbance(pitch_push(120.0))
    loop.run_for(600)
    status = loop.status()
    assert status.force_latch.startswith("force limit: estimated resistance") and "> 80 N" in status.force_latch
    assert status.assist.phase == "ended" and loop.supervisor.state is SafetyState.READY
    reply = assist(loop)
    assert not reply.accepted and "force guard is latched" in reply.reason
    loop.hw.plant.set_disturbance((0.0, 0.0, 0.0))
    assert loop.submit(commands.Reset()).accepted
    for goal in ((HOME[0] + 0.005, HOME[1], HOME[2]), HOME):
        assert loop.submit(commands.RunTrajectory(trajectory=SliderGoal(goal, 0.5, 0.1, 0.5))).accepted
        loop.run_for(1500)
        if goal != HOME:
            reply = assist(loop)
            assert not reply.accepted and "move the platform to the centre first" in reply.reason
    reply = assist(loop, pitch_range_rad=(-0.1, 0.5))
    assert not reply.accepted and "outside the workspace: pitch_range" in reply.reason
    assert loop.supervisor.state is SafetyState.READY
    assert assist(loop, duration_s=1.0).accepted
    loop.hw.plant.set_disturbance(pitch_push(60.0))
    loop.run_for(1000)
    assert loop.status().assist.phase == "returning" and loop.status().assist.offset_rad[1] > 0.05
    loop.hw.plant.set_disturbance((0.0, 0.0, 0.0))
    loop.run_for(3000)
    st = loop.status().assist
    assert st.phase == "done" and st.offset_rad == (0.0, 0.0) and "duration_s 1 s" in st.reason
    assert loop.supervisor.state is SafetyState.READY and loop.source.name == "hold"
    np.testing.assert_allclose(loop.reference, ROBOT.inverse_kinematics(*CENTRE).sliders, atol=1e-9)
    reply = loop.submit(commands.StopAssist())
    assert not reply.accepted and "StartAssist first" in reply.reason


@pytest.fixture
def client():
    c = LoopClient.start(LoopOptions(name=f"t_assist_{uuid.uuid4().hex[:8]}", realtime=False, test_hooks=True))
    try:
        yield c
    finally:
        c.stop()


def test_assist_through_a_loop_process(client):
    """LoopClient.start_assist over the socket: pushed to the bound, StopAssist glides back, status fields;
    nothing compiled or loaded in the periods (the warm-up's jog path loads the kernels the assist uses)."""
    c = client
    assert c.home().accepted and c.enable().accepted
    assert c.move_sliders(HOME, duration=0.5, max_speed=0.1).accepted
    c.wait_for(lambda s: s.state is SafetyState.READY and max(abs(v) for v in s.slider_velocity) < 1e-3, 20)
    before = c.status().numba
    reply = c.start_assist(CENTRE, (-0.05, 0.05), (-0.1, 0.08), damping_nms_per_rad=(15.0, 15.0),
                           max_rate_radps=0.3, force_limit_n=150.0)
    assert reply.accepted, reply
    assert c.set_disturbance(pitch_push(60.0)).accepted
    deadline = time.monotonic() + 10.0
    while (st := c.status().assist).at_bound != "pitch high":
        assert time.monotonic() < deadline, st
        time.sleep(0.05)
    assert st.phase == "admitting" and st.offset_rad[1] == pytest.approx(0.08) and st.moment_nm[1] > 5.0
    assert c.set_disturbance((0.0, 0.0, 0.0)).accepted
    assert c.stop_assist().accepted
    c.wait_state("ready", 10)
    st = c.status().assist
    assert st.phase == "done" and st.offset_rad == (0.0, 0.0) and "back to the centre" in st.reason
    assert c.status().numba == before  # no kernel compiled or loaded from the cache during the exercise
