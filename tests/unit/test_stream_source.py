"""The streamed reference (server.control.trajectories.stream) and the force-guarded motion, stepped
in-process: the tracker against its analytic step response and its limits, refused samples, the
stale -> fade -> park sequence through ControlLoop.submit, and the force guard's latched stop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.link import commands
from server.control.runtime.loop import ControlLoop
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import Hold
from server.control.trajectories.jog import pose_code_function
from server.control.trajectories.sources import SliderGoal
from server.control.trajectories.stream import SmoothStop, StreamSettings, StreamSource, slider_limits
from server.errors import CommandError, Prs3Error
from server.model import load_robot
from tests._loops import ready_loop as _ready_loop

ROBOT = load_robot()
HOME = tuple(ROBOT.home.sliders)
Z = ROBOT.params.geometry.home_heave
NEUTRAL = (Z, 0.0, 0.0)
T = ROBOT.params.control.period
SPEED_LIMIT, ACCEL_LIMIT = slider_limits(ROBOT)
CODE = pose_code_function(ROBOT.params)
STROKE = (float(ROBOT.params.geometry.stroke[0]), float(ROBOT.params.geometry.stroke[1]))


def settings(**over) -> StreamSettings:
    values = {"neutral": NEUTRAL, "timeout_s": 0.2, "fade_s": 0.5, "bandwidth_hz": 4.0, "max_speed_mps": 0.1,
              "max_accel_mps2": 2.0, "sample_speed_mps": SPEED_LIMIT, "sample_accel_mps2": ACCEL_LIMIT, **over}
    return StreamSettings(**values)


def source(**over) -> StreamSource:
    return StreamSource(ROBOT, CODE, settings(**over), HOME, 0.0, soft_stroke=STROKE)


def run(src: StreamSource, t0: float, seconds: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Step ``src`` for ``seconds`` from ``t0``: the end time and the (N, 3) positions, velocities, accelerations."""
    n = round(seconds / T)
    p, v, a = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    t = t0
    for k in range(n):
        t += T
        ref = src.step(t, T)
        p[k], v[k], a[k] = ref.position, ref.velocity, ref.acceleration
    return t, p, v, a


def test_small_step_follows_the_critically_damped_response():
    """Unsaturated, a step of the target is s(t) = s0 + Δ·(1 − (1 + ωt)·e^(−ωt)) (ω = 2π·bandwidth)."""
    src = source(timeout_s=5.0)
    goal = ROBOT.inverse_kinematics(Z + 2e-4, 0.0, 0.0).sliders
    assert src.push(0.0, (Z + 2e-4, 0.0, 0.0), 0.0) == ""
    _, p, _, _ = run(src, 0.0, 1.0)
    w = 2 * math.pi * 4.0
    t = np.arange(1, len(p) + 1) * T
    expected = np.asarray(HOME) + np.outer(1.0 - (1.0 + w * t) * np.exp(-w * t), np.asarray(goal) - HOME)
    delta = float(np.abs(np.asarray(goal) - HOME).max())
    assert np.abs(p - expected).max() < 0.02 * delta  # the discretisation at w·T = 0.025
    assert np.abs(p[-1] - goal).max() < 1e-3 * delta


def test_large_step_stays_within_the_speed_and_acceleration_bounds():
    """A 4 cm step in heave (and a roll): the smoothed sliders never pass 0.1 m/s or 2 m/s², arrive, and
    do not overshoot by more than a tenth of a millimetre."""
    src = source(timeout_s=5.0)
    pose = (Z + 0.04, 0.1, 0.0)
    goal = np.asarray(ROBOT.inverse_kinematics(*pose).sliders)
    assert src.push(0.0, pose, 0.0) == ""
    _, p, v, a = run(src, 0.0, 2.0)
    assert np.abs(v).max() <= 0.1 + 1e-12
    assert np.abs(a).max() <= 2.0 + 1e-9
    assert np.abs(v).max() > 0.09  # the bound is reached (the test can fail)
    assert np.abs(p[-1] - goal).max() < 1e-5
    direction = np.sign(goal - np.asarray(HOME))
    overshoot = ((p - goal) * direction).max()
    assert overshoot < 1e-4
    np.testing.assert_allclose(np.diff(p, axis=0) / T, v[1:], atol=1e-12)  # consistent derivatives


def test_unreachable_too_fast_and_out_of_order_samples_are_refused_and_counted():
    src = source(timeout_s=5.0)
    assert src.push(0.0, NEUTRAL, 0.0) == ""
    why = src.push(0.01, (0.60, 0.0, 0.0), 0.01)
    assert "outside the workspace" in why and "heave" in why
    why = src.push(0.02, (Z + 0.02, 0.0, 0.0), 0.02)  # 2 cm in 20 ms: 1 m/s
    assert "speed" in why and "m/s" in why and f"{SPEED_LIMIT:.4g}" in why
    why = src.push(0.0, NEUTRAL, 0.03)
    assert "later than" in why
    assert (src.samples, src.rejected) == (1, 3)
    assert src.last_rejection == why
    # a ramp at 0.1 m/s then a reversal of 0.2 m/s within 5 ms: 40 m/s² > the braking deceleration
    assert src.push(0.1, (Z + 0.01, 0.0, 0.0), 0.1) == ""
    why = src.push(0.105, (Z + 0.01 - 0.0005, 0.0, 0.0), 0.105)
    assert "acceleration" in why and "m/s^2" in why
    # the far sample is accepted once enough time has passed for the speed limit to allow it
    assert src.push(1.0, (Z + 0.03, 0.0, 0.0), 1.0) == ""
    assert src.samples == 3 and src.rejected == 4


def test_a_stale_stream_fades_to_neutral_and_asks_to_park():
    src = source(timeout_s=0.2, fade_s=0.5)
    assert src.push(0.0, (Z + 0.02, 0.05, -0.03), 0.0) == ""
    t, _, _, _ = run(src, 0.0, 0.15)
    assert src.phase == "tracking" and not src.stale
    t, _, _, _ = run(src, t, 0.1)
    assert src.phase == "fading" and src.stale and "no sample" in src.reason
    assert "fading" in src.push(0.3, NEUTRAL, t)  # samples are refused once fading
    t, p, v, a = run(src, t, 1.5)
    assert src.phase == "parking" and src.park_requested
    assert np.abs(p[-1] - ROBOT.inverse_kinematics(*NEUTRAL).sliders).max() < 1e-4
    assert np.abs(v).max() <= 0.1 + 1e-12 and np.abs(a).max() <= 2.0 + 1e-9
    assert abs(src.pose[0] - Z) < 1e-4 and abs(src.pose[1]) < 1e-4


def test_stop_to_rest_holds_where_it_is():
    src = source(timeout_s=5.0)
    assert src.push(0.0, (Z + 0.03, 0.0, 0.0), 0.0) == ""
    t, p, _, _ = run(src, 0.0, 0.2)
    src.stop(t, to_neutral=False)
    _, p2, v2, _ = run(src, t, 1.0)
    assert src.done
    assert abs(p2[-1][0] - p[-1][0]) < 0.01 and abs(v2[-1]).max() < 2e-4


def test_smooth_stop_comes_to_rest_at_half_the_speed_times_its_duration():
    stop = SmoothStop(HOME, (0.05, -0.02, 0.0), 5.0, 1.0, min_duration=0.1)
    assert stop.duration == pytest.approx(max(0.1, 1.5 * 0.05 / 5.0))
    p = [stop.step(1.0 + k * T, T).position.copy() for k in range(int(stop.duration / T) + 2)]
    np.testing.assert_allclose(p[-1], np.asarray(HOME) + 0.5 * np.array([0.05, -0.02, 0.0]) * stop.duration,
                               atol=1e-12)
    assert stop.done


# -- through the loop (ControlLoop.submit on a fake clock) -------------------------------------------
def ready_loop(**options) -> ControlLoop:
    return _ready_loop(ROBOT, **options)


@pytest.fixture(scope="module")
def loop() -> ControlLoop:
    return ready_loop()


def test_stream_commands_name_field_unit_and_bound(loop):
    with pytest.raises(CommandError, match=r"stream_start.timeout_s must be in \[0.005, 10\] \[s\]"):
        commands.StartStream(neutral=NEUTRAL, timeout_s=0.0)
    with pytest.raises(CommandError, match=r"stream_start.bandwidth_hz .*\[Hz\]"):
        commands.StartStream(neutral=NEUTRAL, bandwidth_hz=float("nan"))
    with pytest.raises(CommandError, match=r"stream_pose.pose must be a finite number \[m, rad, rad\]"):
        commands.StreamPose(t=0.0, pose=(Z, math.inf, 0.0))
    with pytest.raises(CommandError, match=r"trajectory.force_limit_n must be in \(0, 10000\] \[N\]"):
        commands.RunTrajectory(goal=SliderGoal(HOME), force_limit_n=-1.0)
    bad = object.__new__(commands.StreamPose)  # as decoded without __init__: checked again in the loop
    object.__setattr__(bad, "id", 7)
    object.__setattr__(bad, "t", "soon")
    object.__setattr__(bad, "pose", NEUTRAL)
    reply = loop.submit(bad)
    assert not reply.accepted and "stream_pose.t must be a finite number [s]" in reply.reason


def test_stream_start_refusals(loop):
    reply = loop.submit(commands.StreamPose(t=0.0, pose=NEUTRAL))
    assert not reply.accepted and "StartStream first" in reply.reason
    reply = loop.submit(commands.StartStream(neutral=(0.6, 0.0, 0.0)))
    assert not reply.accepted and "outside the workspace" in reply.reason
    reply = loop.submit(commands.StartStream(neutral=NEUTRAL, max_speed_mps=1.0))
    assert not reply.accepted and "slider speed limit" in reply.reason and "m/s" in reply.reason
    assert loop.supervisor.state is SafetyState.READY


def test_stream_sine_then_stale_fade_and_park_through_the_loop():
    """Stream a sine at 200 samples/s: tracked, status counting; then silence: fade to neutral, then park."""
    loop = ready_loop()
    assert loop.submit(commands.StartStream(neutral=NEUTRAL, timeout_s=0.1, fade_s=0.5)).accepted
    assert loop.supervisor.state is SafetyState.RUNNING and loop.source.name == "stream"
    for k in range(200):
        ts = k * 0.005
        pose = (Z + 0.01 * math.sin(2 * math.pi * 0.5 * ts), 0.04 * math.sin(2 * math.pi * 0.5 * ts), 0.0)
        assert loop.submit(commands.StreamPose(t=ts, pose=pose)).accepted
        loop.run_for(5)
    assert not loop.submit(commands.StreamPose(t=1.5, pose=(0.6, 0.0, 0.0))).accepted
    st = loop.status().stream
    assert st is not None and (st.phase, st.samples, st.rejected, st.stale) == ("tracking", 200, 1, False)
    assert "workspace" in st.last_rejection
    assert loop.pose[0] > Z + 0.005  # it moved with the sine
    phases = []
    for _ in range(300):
        loop.run_for(10)
        phases.append((loop.supervisor.state, loop.stream.phase))
        if loop.supervisor.state is SafetyState.PARKING:
            break
    assert (SafetyState.RUNNING, "fading") in phases
    assert phases[-1] == (SafetyState.PARKING, "parking")
    ref = loop.stream.pose  # the smoothed reference at neutral when the park began; the measured pose near it
    assert abs(ref[0] - Z) < 1e-4 and abs(ref[1]) < 1e-4
    assert abs(loop.pose[0] - Z) < 2e-3 and abs(loop.pose[1]) < 2e-3
    st = loop.status().stream
    assert st.stale and "no sample" in st.reason


def test_stop_stream_to_neutral_then_holds_ready():
    loop = ready_loop()
    assert loop.submit(commands.StartStream(neutral=NEUTRAL, timeout_s=1.0, fade_s=0.3)).accepted
    assert loop.submit(commands.StreamPose(t=0.0, pose=(Z + 0.01, 0.0, 0.0))).accepted
    loop.run_for(300)
    assert loop.submit(commands.StopStream()).accepted
    loop.run_for(1500)
    assert loop.supervisor.state is SafetyState.READY and loop.source.name == "hold"
    assert loop.stream.phase == "done" and abs(loop.stream.pose[0] - Z) < 1e-4 and abs(loop.pose[0] - Z) < 2e-3


def test_a_stream_replaced_by_a_stop_shows_as_ended_and_takes_no_sample():
    loop = ready_loop()
    assert loop.submit(commands.StartStream(neutral=NEUTRAL, timeout_s=1.0)).accepted
    assert loop.submit(commands.StreamPose(t=0.0, pose=NEUTRAL)).accepted
    loop.run_for(10)
    assert loop.submit(commands.Stop()).accepted
    assert loop.status().stream.phase == "ended"
    reply = loop.submit(commands.StreamPose(t=0.1, pose=NEUTRAL))
    assert not reply.accepted and "StartStream first" in reply.reason


class StandInObserver:
    """Code against B's MomentumObserver signature: G(s) − F, low-passed at 50 /s; resistance max |·|."""

    def __init__(self, model, period):
        self.model, self.k, self.T, self.r = model, 50.0, period, None

    def update(self, sliders, velocity, forces, *, pose=None):
        ext = self.model.gravity(np.asarray(sliders)) - np.asarray(forces)
        self.r = ext if self.r is None else self.r + self.k * self.T * (ext - self.r)
        return self.r

    def resistance(self, external):
        return float(np.max(np.abs(external)))


@pytest.mark.parametrize("observer", ["stand-in", "momentum"])
def test_force_guarded_hold_latches_and_stops_under_a_disturbance(observer):
    loop = ready_loop()
    if observer == "stand-in":
        loop.observer_factory = StandInObserver
    else:
        pytest.importorskip("server.control.observer")
    reply = loop.submit(commands.RunTrajectory(trajectory=Hold(NEUTRAL, 5.0), force_limit_n=60.0))
    assert reply.accepted and "60 N" in reply.message
    loop.run_for(500)
    assert loop.supervisor.state is SafetyState.RUNNING and loop.force_estimate < 60.0
    assert loop.status().force_limit_n == 60.0
    loop.hw.plant.set_disturbance((100.0, 0.0, 0.0))
    loop.run_for(300)
    status = loop.status()
    assert status.force_latch.startswith("force limit: estimated resistance ") and "> 60 N" in status.force_latch
    assert status.cause == status.force_latch and status.force_estimate_n > 60.0
    loop.run_for(300)
    assert loop.supervisor.state is SafetyState.READY and loop.source.name == "hold"  # stopped before the hold's end
    for c in (commands.RunTrajectory(trajectory=Hold(NEUTRAL, 1.0)), commands.Jog(rates=(0.001, 0.0, 0.0)),
              commands.StartStream(neutral=NEUTRAL)):
        reply = loop.submit(c)
        assert not reply.accepted and "force guard is latched" in reply.reason
    reply = loop.submit(commands.Reset())
    assert reply.accepted and "force latch cleared" in reply.message
    assert loop.status().force_latch == "" and loop.status().cause == ""
    loop.hw.plant.set_disturbance((0.0, 0.0, 0.0))
    assert loop.submit(commands.RunTrajectory(trajectory=Hold(NEUTRAL, 0.2))).accepted


def test_force_guard_without_an_observer_is_refused(loop):
    def broken(model, period):
        raise Prs3Error("no observer here")

    loop.observer_factory = broken
    try:
        reply = loop.submit(commands.RunTrajectory(trajectory=Hold(NEUTRAL, 0.5), force_limit_n=50.0))
    finally:
        loop.observer_factory = None
    assert not reply.accepted and "no observer here" in reply.reason
    assert loop.supervisor.state is SafetyState.READY
