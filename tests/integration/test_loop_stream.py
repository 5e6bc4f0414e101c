"""The streamed reference and the force-guarded motion through a real loop process (LoopClient): a
streamed sine followed, then silence: fade to neutral, then park; malformed and refused samples
answered while the loop runs on; a force-guarded hold that latches and stops under a disturbance on
the virtual robot.

One loop (not real-time) for the module. Run under ``flock /tmp/prs3-rt.lock``.
"""

from __future__ import annotations

import math
import time
import uuid

import numpy as np
import pytest

from server.control.link import commands
from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import Hold
from server.model import load_robot

ROBOT = load_robot()
HOME = ROBOT.home.sliders
Z = ROBOT.params.geometry.home_heave
NEUTRAL = (Z, 0.0, 0.0)


def ok(reply):
    assert reply.accepted, reply
    return reply


@pytest.fixture(scope="module")
def client():
    c = LoopClient.start(LoopOptions(name=f"t_stream_{uuid.uuid4().hex[:8]}", realtime=False, test_hooks=True,
                                     park_speed=0.05, park_accel=0.5))
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture
def ready(client):
    """The loop READY at the home pose, no disturbance, no latch."""
    ok(client.set_disturbance((0.0, 0.0, 0.0)))
    if client.status().force_latch:
        ok(client.reset())
    if client.safety_state() in (SafetyState.FAULT, SafetyState.ESTOP):
        deadline = time.monotonic() + 10.0
        while not client.reset().accepted:  # a category-1 stop brakes first
            assert time.monotonic() < deadline
            time.sleep(0.1)
    if client.safety_state() is SafetyState.PARKING:
        client.wait_for(lambda s: s.state is not SafetyState.PARKING, 20)
    if client.safety_state() is SafetyState.IDLE:
        if not client.status().homed:
            ok(client.home())
        ok(client.enable())
    ok(client.move_sliders(HOME, duration=0.5, max_speed=0.1))
    client.wait_state("ready", 10)
    client.wait_for(lambda s: s.state is SafetyState.READY and max(abs(v) for v in s.slider_velocity) < 1e-3, 10)
    return client


def test_streamed_sine_then_silence_fades_to_neutral_and_parks(ready):
    c = ready
    ok(c.start_stream(NEUTRAL, timeout_s=0.2, fade_s=1.0))
    c.wait_state("running", 2)
    t0 = time.monotonic()
    sent = 0
    peak = 0.0
    while (t := time.monotonic() - t0) < 2.0:  # ~100 samples/s of a 1 Hz sine, 8 mm and 3 degrees
        w = 2 * math.pi * 1.0 * t
        ok(c.stream_pose(t, (Z + 0.008 * math.sin(w), math.radians(3.0) * math.sin(w), 0.0)))
        sent += 1
        peak = max(peak, c.snapshot().pose[0] - Z)
        time.sleep(0.01)
    st = c.status().stream
    assert st is not None and st.phase == "tracking" and st.samples == sent and st.rejected == 0 and not st.stale
    assert peak > 0.004  # the platform moved with the stream
    seen = set()
    deadline = time.monotonic() + 10.0
    while c.safety_state() is not SafetyState.PARKING:  # no more samples: stale, then the fade, then the park
        seen.add((c.safety_state(), c.status().stream.phase))
        assert time.monotonic() < deadline, seen
        time.sleep(0.02)
    assert (SafetyState.RUNNING, "fading") in seen
    first = c.wait_state("parking", 1)
    np.testing.assert_allclose(first.slider_ref, ROBOT.inverse_kinematics(*NEUTRAL).sliders, atol=2e-4)
    st = c.status().stream
    assert st.stale and st.phase == "parking" and "no sample" in st.reason
    c.wait_state("idle", 20)  # parked, amplifiers off (park_then = "disable")


def test_malformed_and_refused_samples_are_answered_and_the_loop_runs_on(ready):
    c = ready
    reply = c.stream_pose(0.0, NEUTRAL)
    assert not reply.accepted and "StartStream first" in reply.reason
    reply = c.start_stream(NEUTRAL, timeout_s=0.0)
    assert not reply.accepted and "stream_start.timeout_s must be in [0.005, 10] [s]" in reply.reason
    ok(c.start_stream(NEUTRAL, timeout_s=2.0, fade_s=0.5))
    forged = object.__new__(commands.StreamPose)  # what no constructor would let through
    for name, value in (("id", 10 ** 9), ("t", math.nan), ("pose", NEUTRAL)):
        object.__setattr__(forged, name, value)
    reply = c.send(forged)
    assert not reply.accepted and "stream_pose.t must be a finite number [s]" in reply.reason
    reply = c.stream_pose(0.0, (Z, 0.0, "left"))
    assert not reply.accepted and "stream_pose.pose" in reply.reason
    ok(c.stream_pose(0.0, NEUTRAL))
    reply = c.stream_pose(0.01, (0.7, 0.0, 0.0))
    assert not reply.accepted and "outside the workspace" in reply.reason
    reply = c.stream_pose(0.02, (Z + 0.03, 0.0, 0.0))
    assert not reply.accepted and "exceeds the slider speed limit" in reply.reason
    status = c.status()
    assert status.state is SafetyState.RUNNING and status.source == "stream"
    assert (status.stream.samples, status.stream.rejected) == (1, 2)
    ok(c.stop_stream())
    c.wait_state("ready", 5)
    assert c.status().stream.phase == "done"


def test_force_guarded_hold_latches_and_stops_under_a_disturbance(ready):
    pytest.importorskip("server.control.observer")
    c = ready
    reply = ok(c.run_trajectory(Hold(NEUTRAL, 20.0), "guarded hold", force_limit_n=60.0))
    assert "60 N" in reply.message
    c.wait_state("running", 2)
    time.sleep(0.3)
    status = c.status()
    assert status.force_limit_n == 60.0 and status.force_estimate_n is not None and status.force_estimate_n < 60.0
    ok(c.set_disturbance((100.0, 0.0, 0.0)))
    stopped = c.wait_state("ready", 5)  # long before the hold's 20 s
    status = c.status()
    assert status.force_latch.startswith("force limit: estimated resistance") and "> 60 N" in status.force_latch
    assert status.cause == status.force_latch and status.force_estimate_n > 60.0
    assert max(abs(v) for v in stopped.slider_velocity) < 0.05
    reply = c.run_trajectory(Hold(NEUTRAL, 1.0))
    assert not reply.accepted and "force guard is latched" in reply.reason
    ok(c.set_disturbance((0.0, 0.0, 0.0)))
    assert "force latch cleared" in ok(c.reset()).message
    assert c.status().force_latch == ""
