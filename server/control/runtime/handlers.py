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
from server.control.trajectories.jog import JogLimiter
from server.control.trajectories.sources import JogSource, SliderGoal
from server.errors import HardwareError, Prs3Error
from server.io.hardware import Lifecycle, Status
from server.io.homing import home_at_known_pose, parked_sliders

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
    why = _needs(loop, SafetyState.READY, action="jog")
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
    why = _needs(loop, SafetyState.READY, action="a trajectory")
    if why:
        return why
    if isinstance(cmd.trajectory, SliderGoal):
        return loop.start_slider_move(cmd.trajectory, cmd.description)
    return loop.start_playback(cmd.trajectory, cmd.description)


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
    commands.SetGains: set_gains,
    commands.Stop: stop,
    commands.StatusQuery: status,
})
"""The handler of every command type."""
