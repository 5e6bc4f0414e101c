"""What the loop does with each command, between two periods: one function per command type.

:func:`dispatch` looks the handler up by the command's *type* in :data:`HANDLERS` (no method
name built from a string). A handler gets the loop and the checked command and returns
``None`` (accepted), an :class:`~server.control.link.commands.Ack` with a message, or the
reason of a rejection (a string). It uses the loop's public methods only (``hold``,
``park``, ``follow_supervisor``, ``start_slider_move`` ...) and must be quick: it runs on the
loop's thread between two periods.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from server.control.homing import HardStopHoming
from server.control.link import commands
from server.control.registry import create_controller, normalize_name
from server.control.safety.supervisor import SafetyState
from server.control.trajectories.assist import AssistSettings, AssistSource, survey_range
from server.control.trajectories.jog import JogLimiter
from server.control.trajectories.sources import JogSource, SliderGoal
from server.control.trajectories.stream import StreamSettings, StreamSource, slider_limits
from server.errors import HardwareError, Prs3Error
from server.io.hardware import Lifecycle, Status
from server.io.homing import home_at_known_pose, parked_sliders
from server.model import workspace as ws

if TYPE_CHECKING:
    from server.control.runtime.loop import ControlLoop

__all__ = ["Answer", "HANDLERS", "Handler", "dispatch"]

log = logging.getLogger("prs3.loop")

Answer = commands.Reply | str | None
Handler = Callable[["ControlLoop", Any], Answer]


def dispatch(loop: ControlLoop, command: commands.Command) -> Answer:
    """Carry out ``command`` on ``loop``; never raises.

    A :class:`Prs3Error` becomes the rejection's reason; any other exception (a handler's
    bug, a value no check foresaw) is logged with its traceback and answered "internal error
    in <handler>: <type>: <message>", so that no command can end the loop process.
    """
    handler = HANDLERS.get(type(command))
    if handler is None:
        return f"no handler for command {type(command).__name__} (kind {command.kind!r})"
    try:
        return handler(loop, command)
    except Prs3Error as exc:
        return str(exc)
    except Exception as exc:
        log.exception("command %s: handler %s failed", command.kind, handler.__name__)
        return f"internal error in {handler.__name__}: {type(exc).__name__}: {commands.show(str(exc))}"


def _needs(loop: ControlLoop, *states: SafetyState, action: str) -> str:
    state = loop.supervisor.state
    if state in states:
        return ""
    return f"{action} needs state {' or '.join(s.value for s in states)}, state is {state.value}"


def heartbeat(loop: ControlLoop, cmd: commands.Heartbeat) -> Answer:
    """A sign of life of the operator's front end (the only command that counts as one)."""
    loop.beat()
    return None


def status(loop: ControlLoop, cmd: commands.StatusQuery) -> Answer:
    """The loop's account of itself (:meth:`ControlLoop.status`, a typed LoopStatus)."""
    return commands.StatusReply(cmd.id, cmd.kind, loop.status())


def inject_fault(loop: ControlLoop, cmd: commands.InjectFault) -> Answer:
    """Test hook: make the (simulated) hardware misbehave from the next cycle on."""
    if not loop.options.test_hooks:
        return "fault injection is a test hook: start the loop with LoopOptions(test_hooks=True)"
    inject = getattr(loop.hw, "inject_fault", None)
    if inject is None:
        return f"faults can only be injected into the sim backend, not {type(loop.hw).__name__}"
    inject(cmd.fault, channel=cmd.channel, counts=cmd.counts)
    log.warning("test hook: fault %r injected", cmd.fault)
    return None


def estop(loop: ControlLoop, cmd: commands.EStop) -> Answer:
    """Latch the e-stop now (0 V, amplifiers off before the next period)."""
    loop.estop(cmd.cause, f"e-stop by {cmd.cause}")
    return None


def reset(loop: ControlLoop, cmd: commands.Reset) -> Answer:
    """Leave fault or estop for idle once the cause has cleared (re-configuring a failed card)."""
    hw, sup = loop.hw, loop.supervisor
    if sup.state not in (SafetyState.FAULT, SafetyState.ESTOP):
        if loop.force_latch:
            if sup.state is SafetyState.RUNNING:
                return "the force guard's stop is still running: reset when it has come to rest"
            message = loop.force_latch
            loop.clear_force_latch()
            return commands.Ack(cmd.id, cmd.kind, f"force latch cleared ({message})")
        return f"reset only leaves fault or estop, state is {sup.state.value}"
    if hw.state is Lifecycle.FINALIZED:
        return "the hardware could not be made safe after its failure and is finalized: restart the loop"
    if hw.state is Lifecycle.UNCONFIGURED:
        try:
            hw.configure()
        except HardwareError as exc:
            return f"hardware still failing: {exc}"
        sup.release("hardware")
    if hw.read(loop.t, loop.period) is Status.OK:
        sup.release("hardware")
    decision = sup.reset(t=loop.t)
    if decision:
        loop.clear_force_latch()
    return None if decision else decision.reason


def home(loop: ControlLoop, cmd: commands.Home) -> Answer:
    """Home at an operator-confirmed known pose (at once) or start hard-stop homing."""
    why = _needs(loop, SafetyState.IDLE, action="homing")
    if why:
        return why
    if cmd.method == "known_pose":
        sliders = cmd.sliders if cmd.sliders is not None else parked_sliders(loop.robot.params)
        home_at_known_pose(loop.hw, sliders)
        loop.supervisor.set_homed(True)
        loop.cycle.reset(loop.hw.positions.copy())
        return None
    decision = loop.supervisor.request(SafetyState.HOMING, t=loop.t, reason="hard-stop homing")
    if not decision:
        return decision.reason
    loop.homing = HardStopHoming(loop.robot.params)
    loop.follow_supervisor()
    return None


def enable(loop: ControlLoop, cmd: commands.Enable) -> Answer:
    """Amplifiers on, holding the measured pose (idle -> ready)."""
    why = _needs(loop, SafetyState.IDLE, action="enable")
    if why:
        return why
    decision = loop.supervisor.request(SafetyState.READY, t=loop.t, reason="enabled")
    if not decision:
        return decision.reason
    here = loop.hw.positions.copy()
    loop.cycle.reset(here)
    loop.hold(here)
    loop.follow_supervisor()
    return None


def disable(loop: ControlLoop, cmd: commands.Disable) -> Answer:
    """Amplifiers off (ready -> idle)."""
    why = _needs(loop, SafetyState.READY, action="disable")
    if why:
        return why
    decision = loop.supervisor.request(SafetyState.IDLE, t=loop.t, reason="disabled")
    loop.follow_supervisor()
    return None if decision else decision.reason


def stop(loop: ControlLoop, cmd: commands.Stop) -> Answer:
    """End the trajectory or jog and hold (running -> ready)."""
    why = _needs(loop, SafetyState.RUNNING, action="stop")
    if why:
        return why
    loop.hold_here("stopped")
    loop.supervisor.request(SafetyState.READY, t=loop.t, reason="stopped by the operator")
    return None


def park(loop: ControlLoop, cmd: commands.Park) -> Answer:
    """Move to the parked pose, then amplifiers off (or hold, per the loop's options)."""
    why = _needs(loop, SafetyState.READY, SafetyState.RUNNING, action="park")
    return why or loop.park("park requested")


def select_controller(loop: ControlLoop, cmd: commands.SelectController) -> Answer:
    """Hand control to another registered law, bumplessly."""
    why = _needs(loop, SafetyState.IDLE, SafetyState.READY, SafetyState.RUNNING, action="a controller switch")
    if why:
        return why
    key = normalize_name(cmd.name)
    if key not in loop.registry:
        return f"unknown controller {cmd.name!r} (valid: {', '.join(loop.controller_names)})"
    new = create_controller(loop.registry[key], loop.model, loop.robot.params, period=loop.period)
    if loop.supervisor.state is SafetyState.IDLE:
        loop.cycle.controller = new
        return None
    loop.cycle.switch(new, loop.last_reference, loop.t)
    return commands.Ack(cmd.id, cmd.kind, f"switched to {new.title or new.name} bumplessly")


def set_gains(loop: ControlLoop, cmd: commands.SetGains) -> Answer:
    """New gains of the running law, ramped (InvalidGain names gain, unit and bound)."""
    loop.cycle.controller.set_gains(cmd.as_dict(), explain=False)  # judged off this thread by precheck
    return None


def jog(loop: ControlLoop, cmd: commands.Jog) -> Answer:
    """Start or continue a rate-limited jog from the current reference."""
    sup = loop.supervisor
    if sup.state is SafetyState.RUNNING and isinstance(loop.source, JogSource):
        loop.source.request(cmd.rates, loop.t)
        return _limited(cmd, loop.source.limiter)
    why = _needs(loop, SafetyState.READY, action="jog") or _latched(loop, "jog")
    if why:
        return why
    pose = loop.pose
    if not math.isfinite(pose[0]) or loop.pose_code(*pose) != 0:
        return f"jog needs the platform inside the workspace; pose is {pose} (heave m, roll, pitch rad)"
    fk = loop.robot.forward_kinematics(np.asarray(loop.reference))
    source = JogSource(loop.robot, JogLimiter(loop.robot.params), (fk.heave, fk.roll, fk.pitch))
    source.request(cmd.rates, loop.t)
    decision = sup.request(SafetyState.RUNNING, t=loop.t, reason="jog")
    if not decision:
        return decision.reason
    loop.source = source
    return _limited(cmd, source.limiter)


def _limited(cmd: commands.Jog, limiter: JogLimiter) -> Answer:
    """An Ack that says which jog rates were limited to the limiter's max_speed (None if none were)."""
    names, units = ("heave", "roll", "pitch"), ("m/s", "rad/s", "rad/s")
    over = [f"{n} {abs(r):.4g} {u} to {m:.4g} {u}"
            for n, u, r, m in zip(names, units, cmd.rates, limiter.max_speed, strict=True) if abs(r) > m]
    if not over:
        return None
    return commands.Ack(cmd.id, cmd.kind, f"jog rates limited to max_speed: {', '.join(over)}")


def run_trajectory(loop: ControlLoop, cmd: commands.RunTrajectory) -> Answer:
    """Play a checked plan (or a slider-space move) from the current reference."""
    why = _needs(loop, SafetyState.READY, action="a trajectory") or _latched(loop, "a trajectory")
    if why:
        return why
    observer = None
    if cmd.force_limit_n is not None:
        observer = loop.make_observer()  # a Prs3Error is the rejection's reason
    if isinstance(cmd.trajectory, SliderGoal):
        refused = loop.start_slider_move(cmd.trajectory, cmd.description)
    else:
        refused = loop.start_playback(cmd.trajectory, cmd.description)
    if refused is None and observer is not None and cmd.force_limit_n is not None:
        loop.guard_motion(observer, cmd.force_limit_n)
        return commands.Ack(cmd.id, cmd.kind, f"force-guarded: stops and latches above an estimated resistance of "
                                              f"{cmd.force_limit_n:g} N")
    return refused


def _latched(loop: ControlLoop, action: str) -> str:
    """Why ``action`` is refused while the force guard's stop is latched ("" if it is not)."""
    if loop.force_latch:
        return f"{action} is refused while the force guard is latched ({loop.force_latch}): reset first"
    return ""


def start_stream(loop: ControlLoop, cmd: commands.StartStream) -> Answer:
    """Follow a stream of pose samples from the current reference (ready -> running)."""
    why = _needs(loop, SafetyState.READY, action="a stream") or _latched(loop, "a stream")
    if why:
        return why
    speed_limit, accel_limit = slider_limits(loop.robot)
    max_speed = 0.8 * speed_limit if cmd.max_speed_mps is None else cmd.max_speed_mps
    max_accel = 0.5 * accel_limit if cmd.max_accel_mps2 is None else cmd.max_accel_mps2
    if not max_speed <= speed_limit:
        return (f"stream_start.max_speed_mps {max_speed:.4g} m/s exceeds the slider speed limit {speed_limit:.4g} m/s "
                f"(drive.max_speed x screw_lead / 2 pi)")
    if not max_accel <= accel_limit:
        return (f"stream_start.max_accel_mps2 {max_accel:.4g} m/s^2 exceeds the slider acceleration limit "
                f"{accel_limit:.4g} m/s^2 (safety.braking_deceleration)")
    code = loop.pose_code(*cmd.neutral)
    if code != 0:
        return (f"stream_start.neutral {cmd.neutral} (heave m, roll, pitch rad) is outside the workspace: "
                f"{ws.REASONS.get(code, code)}")
    settings = StreamSettings(neutral=cmd.neutral, timeout_s=cmd.timeout_s, fade_s=cmd.fade_s,
                              bandwidth_hz=cmd.bandwidth_hz, max_speed_mps=max_speed, max_accel_mps2=max_accel,
                              sample_speed_mps=speed_limit, sample_accel_mps2=accel_limit)
    return loop.start_stream(settings)


def _stream(loop: ControlLoop, action: str) -> StreamSource | str:
    src = loop.source
    if isinstance(src, StreamSource) and src is loop.stream and loop.supervisor.state is SafetyState.RUNNING:
        return src
    return (f"{action} needs a running stream (StartStream first); state is {loop.supervisor.state.value}, "
            f"source {src.name}")


def stream_pose(loop: ControlLoop, cmd: commands.StreamPose) -> Answer:
    """One sample of the stream: checked, then the tracker's target; refused (and counted) if not."""
    src = _stream(loop, "a stream sample")
    if isinstance(src, str):
        return src
    return src.push(cmd.t, cmd.pose, loop.t) or None


def stop_stream(loop: ControlLoop, cmd: commands.StopStream) -> Answer:
    """End the stream: to neutral over its fade_s, or to rest where it is; then hold."""
    src = _stream(loop, "stream_stop")
    if isinstance(src, str):
        return src
    if src.phase not in ("waiting", "tracking"):
        return f"the stream is {src.phase} already ({src.reason})"
    src.stop(loop.t, to_neutral=cmd.to_neutral)
    return None


def start_assist(loop: ControlLoop, cmd: commands.StartAssist) -> Answer:
    """Start an active-assisted exercise at its centre (ready -> running): the range box checked
    against the workspace (centre, corners, edge points), the rate limit against the slider speed
    limit over the box, the start against the current reference; the force guard armed. ~0.3 ms."""
    why = _needs(loop, SafetyState.READY, action="an assist") or _latched(loop, "an assist")
    if why:
        return why
    centre = cmd.centre
    code = loop.pose_code(*centre)
    if code != 0:
        return (f"assist.centre ({centre[0]:.4g} m, {math.degrees(centre[1]):.4g} deg, "
                f"{math.degrees(centre[2]):.4g} deg) is outside the workspace: {ws.REASONS.get(code, code)}")
    survey = survey_range(loop.robot, loop.pose_code, centre, cmd.roll_range_rad, cmd.pitch_range_rad)
    if survey.problem:
        return f"assist.roll_range_rad / pitch_range_rad: {survey.problem}"
    speed_limit, _ = slider_limits(loop.robot)
    speed = survey.speed_per_rate * cmd.max_rate_radps
    if not speed <= speed_limit:
        return (f"assist.max_rate_radps {cmd.max_rate_radps:.4g} rad/s on both axes asks up to {speed:.4g} m/s of a "
                f"slider in the range, above the slider speed limit {speed_limit:.4g} m/s")
    gap = float(np.abs(loop.robot.inverse_kinematics(*centre).sliders - np.asarray(loop.reference)).max())
    tol = loop.options.trajectory_start_tolerance
    if not gap <= tol:
        return (f"assist.centre is {gap * 1e3:.3g} mm (slider heights) from the current reference (tolerance "
                f"{tol * 1e3:g} mm): move the platform to the centre first")
    fc = float(loop.robot.params.drive.coulomb_friction)
    deadband = cmd.deadband_nm if cmd.deadband_nm is not None else (fc * survey.lever_m[0], fc * survey.lever_m[1])
    settings = AssistSettings(centre=centre, roll_range=cmd.roll_range_rad, pitch_range=cmd.pitch_range_rad,
                              inertia=cmd.inertia_kgm2, damping=cmd.damping_nms_per_rad,
                              stiffness=cmd.stiffness_nm_per_rad, deadband=deadband, max_rate=cmd.max_rate_radps,
                              max_accel=cmd.max_accel_radps2, duration=cmd.duration_s)
    observer = loop.make_observer()  # a Prs3Error is the rejection's reason
    refused = loop.start_assist(settings, observer, cmd.force_limit_n)
    if refused:
        return refused
    guard = "no force limit" if cmd.force_limit_n is None else \
        f"stops and latches above an estimated resistance of {cmd.force_limit_n:g} N"
    return commands.Ack(cmd.id, cmd.kind, f"assisting: deadband {deadband[0]:.3g}, {deadband[1]:.3g} N*m "
                                          f"(roll, pitch); {guard}")


def stop_assist(loop: ControlLoop, cmd: commands.StopAssist) -> Answer:
    """End the assist: coast to rest, then glide to the centre (or stay); then hold."""
    src = loop.source
    if not (isinstance(src, AssistSource) and src is loop.assist and loop.supervisor.state is SafetyState.RUNNING):
        return (f"assist_stop needs a running assist (StartAssist first); state is {loop.supervisor.state.value}, "
                f"source {src.name}")
    if src.phase != "admitting":
        return f"the assist is {src.phase} already ({src.reason})"
    src.stop(loop.t, to_centre=cmd.to_centre)
    return None


def set_disturbance(loop: ControlLoop, cmd: commands.SetDisturbance) -> Answer:
    """Test hook: a constant external force on each slider of the virtual robot [N]."""
    if not loop.options.test_hooks:
        return "a disturbance is a test hook: start the loop with LoopOptions(test_hooks=True)"
    plant = getattr(loop.hw, "plant", None)
    if plant is None or not callable(getattr(plant, "set_disturbance", None)):
        return f"a disturbance needs the sim backend's virtual robot, not {type(loop.hw).__name__}"
    plant.set_disturbance(cmd.forces)
    log.warning("test hook: disturbance %s N on the sliders", cmd.forces)
    return None


HANDLERS: Mapping[type[commands.Command], Handler] = MappingProxyType({
    commands.Disable: disable,
    commands.EStop: estop,
    commands.Enable: enable,
    commands.Heartbeat: heartbeat,
    commands.Home: home,
    commands.InjectFault: inject_fault,
    commands.Jog: jog,
    commands.Park: park,
    commands.Reset: reset,
    commands.RunTrajectory: run_trajectory,
    commands.SelectController: select_controller,
    commands.SetDisturbance: set_disturbance,
    commands.SetGains: set_gains,
    commands.StartAssist: start_assist,
    commands.StartStream: start_stream,
    commands.StatusQuery: status,
    commands.Stop: stop,
    commands.StopAssist: stop_assist,
    commands.StopStream: stop_stream,
    commands.StreamPose: stream_pose,
})
"""The handler of every command type."""
