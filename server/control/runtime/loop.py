"""The real-time control loop: one process that owns the hardware and keeps the robot safe.

Every period T (absolute deadlines, :class:`~server.control.runtime.timing.PeriodicTimer`)::

    shm e-stop word                     changed since the last period: latch the e-stop first
    hw.read(t, dt)                      encoders -> sliders
    source.step(t, dt)                  reference (hold, jog, trajectory, park move)
    cycle.step(t, dt, sliders, ref)     FK, velocity, law -> forces + saturation -> volts (as runner.py;
                                        hard-stop homing is such a law too, server.control.homing)
    supervisor.update(...); gate()      limits (saturation from the law's flags); 0 V the same cycle one breaks
    hw.set_command(); hw.write(t, dt)   volts -> DAC
    shm.publish(...)                    snapshot + history record
    commands.drain(handle)              between cycles: Ack or Reject each

``dt`` is the measured period; after an overrun the timer re-syncs (no catch-up burst) and
the cycle runs as usual, safety checks included. The loop never waits on the front end: if
no heartbeat arrives for ``heartbeat_timeout`` while the amplifiers are on, it parks the
platform (a slow slider-space move to the parked pose, then amplifiers off).

Stops (IEC 60204-1, ``[safety]`` of the robot file). Category 0: 0 V, amplifiers off and
brakes engaged at once. Category 1 (:attr:`Supervisor.braking`): the state is latched at
once, but the drives stay on while a :class:`BrakingSource` brings each slider from its
measured height and speed to rest at ``braking_deceleration``; at rest the brakes engage
under power, and after ``brake_engage_time`` the power goes off (at once without brakes).
``max_braking_time`` bounds it all. After enable, a timed move waits until the brakes have
let go (``brake_release_time``). The braking reference is followed by the law in charge;
if that law is what failed (an exception, or a fault naming the law: :data:`_LAW_CAUSES`),
by a fresh PD + gravity law with its default gains instead, the most robust law here (no
model of inertia or friction needed beyond G, no state beyond the measurement). If that one
fails too, or a category-0 limit breaks, the stop becomes category 0 at once.

:meth:`ControlLoop.run_for` steps cycles on a fake clock (tests, deterministic);
:meth:`ControlLoop.run` holds the wall-clock period; :mod:`server.control.runtime.process` runs it as a
process of its own (:class:`~server.control.link.client.LoopClient` starts it).
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from server.control.controller import JointReference
from server.control.cycle import ControlCycle, ControlOutput
from server.control.homing import HardStopHoming, HomingStatus
from server.control.link import commands
from server.control.link.options import LoopOptions
from server.control.link.plan_shm import PlanChunk
from server.control.link.shm import SharedState
from server.control.link.status import (
    AssistStatus,
    LoopStatus,
    MemoryUse,
    NumbaCounts,
    StartupReport,
    StreamStatus,
    TimingReport,
)
from server.control.registry import available_controllers, create_controller
from server.control.runtime import handlers
from server.control.runtime.intake import CommandIntake
from server.control.runtime.realtime import numba_cache_counts, resident_memory
from server.control.runtime.timing import PeriodicTimer, TimingStats
from server.control.safety.limits import Limits
from server.control.safety.supervisor import OUTPUT_STATES, SafetyEvent, SafetyState, Supervisor
from server.control.trajectories import JointTrajectory
from server.control.trajectories.assist import AssistSettings, AssistSource
from server.control.trajectories.braking import BrakingSource
from server.control.trajectories.jog import JogLimiter, pose_code_function
from server.control.trajectories.sources import (
    HoldSource,
    JogSource,
    PlaybackSource,
    ReferenceSource,
    SliderGoal,
    SliderMove,
)
from server.control.trajectories.stream import SmoothStop, StreamSettings, StreamSource
from server.errors import HardwareError, Prs3Error
from server.io.hardware import HardwareInterface, Lifecycle, Status
from server.io.homing import parked_sliders
from server.model.robot import Robot

__all__ = ["ControlLoop", "FORCE_OBSERVER_GAIN_PER_S", "FORCE_STOP_MIN_S", "ObserverFactory"]

log = logging.getLogger("prs3.loop")

_LAW_CAUSES = frozenset({"estimation", "instability", "saturation_time", "slider_speed"})
"""Latch causes that blame the law in charge: a category-1 stop then brakes with the fallback law."""
_FALLBACK_LAW = "pd-g"
"""Law of a category-1 stop when the one in charge failed (PD + gravity, default gains)."""
FORCE_OBSERVER_GAIN_PER_S = 50.0
"""Gain K of the force guard's momentum observer [1/s] (the estimate's time constant is 1/K: 20 ms)."""
FORCE_STOP_MIN_S = 0.1
"""Shortest smooth stop of the force guard [s]; its peak deceleration is a quarter of
``safety.braking_deceleration`` (:class:`~server.control.trajectories.stream.SmoothStop`)."""
ObserverFactory = Callable[[Any, float], Any]
"""``factory(model, period) -> observer`` with ``update(sliders, velocity, forces) -> (3,)`` external
slider forces [N] and ``resistance(external) -> float`` [N] (:mod:`server.control.observer`)."""


def _triple(gain: np.ndarray) -> tuple[float, float, float]:
    """One gain per slider as plain floats."""
    a, b, c = np.ravel(gain).tolist()
    return float(a), float(b), float(c)


class ControlLoop:
    """Hardware + control cycle + supervisor + reference source + shared state + commands.

    Args:
        robot: the robot model (kinematics and, by default, the nominal dynamics).
        hardware: an unconfigured or configured backend (configured by :meth:`start`).
        options: loop settings.
        shm: shared state to publish into (None: nothing published).
        commands: a :class:`CommandChannel` or :class:`~server.control.link.channel.CommandServer`
            (None: only :meth:`handle` feeds commands).
        model: dynamic model of the laws (None: ``robot.dynamics``).
    """

    def __init__(self, robot: Robot, hardware: HardwareInterface, options: LoopOptions | None = None, *,
                 shm: SharedState | None = None, commands: Any = None, model: Any = None) -> None:
        self.options = o = options or LoopOptions()
        self.robot, self.hw, self.shm, self.commands = robot, hardware, shm, commands
        params = robot.params
        o.check_robot(params)
        self.period = float(o.period or params.control.period)
        self.model = model if model is not None else robot.dynamics
        lim = Limits.from_params(params)
        lo, hi = lim.hard_stroke
        # A slider resting on its stop reads a little past it (stop compliance, stiction): the
        # hard-stroke bound allows stop_tolerance, else a parked robot would e-stop itself.
        self.limits = replace(lim, hard_stroke=(lo - o.stop_tolerance, hi + o.stop_tolerance))
        safety = params.safety
        self.supervisor = Supervisor(self.limits, estop_category=safety.estop_category,
                                     fault_category=safety.fault_category, on_event=self._on_event)
        self._estop_seen = shm.estop_requests() if shm is not None else 0
        self._braking: _Braking | None = None
        self.registry = available_controllers(o.controller_files)
        self.controller_names = list(self.registry)
        self.intake = CommandIntake(self)
        """Checks of plans and gain changes, off the loop's thread (the command server's plans thread)."""
        controller = create_controller(o.controller, self.model, params, o.gains, files=o.controller_files,
                                       period=self.period)
        self.cycle = ControlCycle(robot, controller)
        self._fallback = ControlCycle(robot, create_controller(_FALLBACK_LAW, self.model, params,
                                                                              period=self.period))
        """The category-1 stop's law when the one in charge failed (built now: no work in a stop)."""
        self._code = pose_code_function(params)
        self.source: ReferenceSource = HoldSource(parked_sliders(params))
        self.homing: HardStopHoming | None = None
        self.timing = TimingStats()
        self.t = 0.0
        self._last_beat_t = 0.0
        self._beats_seen = 0
        self.starter_pid: int | None = None  # the front end that started this process (process mode only)
        self._orphan_check_t = 0.0
        self._zeros = np.zeros(3)
        self._nan3 = (math.nan, math.nan, math.nan)
        self._volts = np.zeros(3)
        self._forces = np.zeros(3)
        self._velocity = np.zeros(3)
        self._pose: tuple[float, float, float] = self._nan3
        self._ref: tuple[float, ...] | np.ndarray = self._nan3  # slider reference [m]
        self._last_reference: JointReference | None = None
        self._stop = False
        self._last_overrun_log = -math.inf
        self._overruns_unlogged = 0
        low = params.geometry.stroke[0]
        self.park_goal = (low + o.park_clearance,) * 3
        self.log_events: list[SafetyEvent] = []
        self.startup: dict[str, Any] = {}
        self.stream: StreamSource | None = None
        """The last stream started (its counts stay in the status after it ended)."""
        self.observer_factory: ObserverFactory | None = None
        """Builds the force guard's observer (None: :class:`server.control.observer.MomentumObserver`)."""
        self._observer: Any = None
        self._guard: _ForceGuard | None = None
        self.force_latch = ""
        """The force guard's latched stop ("force limit: ..."; "" when none): new motions are
        refused until a Reset clears it."""
        self.force_estimate: float | None = None
        """The latest estimated resistance of a force-guarded motion [N] (None before the first)."""
        self.assist: AssistSource | None = None
        """The last active-assisted exercise started (its state stays in the status after it ended)."""

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Configure the hardware (0 V, amplifiers off) and take the first reading."""
        if self.hw.state is Lifecycle.UNCONFIGURED:
            self.hw.configure()
        self.hw.read(0.0, self.period)

    def warm_up_steps(self) -> int:
        """How many steps :meth:`warm_up` reports: one per registered law, then braking, the
        workspace check and the jog path."""
        return len(self.registry) + 4

    def warm_up(self, progress: Callable[[str, str], None] | None = None) -> None:
        """Run every registered law, the workspace check, the jog path and the force guard's
        observer once at the home pose,
        so that no compilation or cache load (numba) or first-call cost lands inside a
        real-time period later (the process test checks that none happens in a session).

        Args:
            progress: called as ``progress(stage, message)`` before each of the
                :meth:`warm_up_steps` steps (the start-up report of the loop process).
        """
        say = progress if progress is not None else (lambda stage, message: None)

        home = np.asarray(self.robot.home.sliders)
        cycle = ControlCycle(self.robot, self.cycle.controller)
        cycle.reset(home)
        ref = JointReference.hold(home)
        for name, cls in self.registry.items():
            say("law", f"preparing the {name} law")
            try:
                law = create_controller(cls, self.model, self.robot.params, period=self.period)
            except Prs3Error:  # a plug-in that cannot be built with defaults: built on demand
                continue
            cycle.controller = law
            law.reset()
            cycle.step(0.0, self.period, home, ref)
        say("braking", "preparing the braking reference")
        self._fallback.reset(home)
        self._fallback.step(0.0, self.period, home, BrakingSource(home, (0.01, -0.01, 0.0), 1.0, 0.0).step(
            self.period, self.period))
        say("workspace", "preparing the workspace check")
        self._code(*self.robot.params.workspace.heave_range[:1], 0.0, 0.0)
        say("jog", "preparing the jog path")
        # the jog path (IK + the exact velocity problem at the jogged pose) once, at home
        fk = self.robot.forward_kinematics(home)
        jog = JogSource(self.robot, JogLimiter(self.robot.params), (fk.heave, fk.roll, fk.pitch))
        jog.request((1e-3, 0.0, 0.0), 0.0)
        jog.step(self.period, self.period)
        # the assist path too: its kernels take writable buffers (another signature than the jog's)
        centre = (fk.heave, fk.roll, fk.pitch)
        assist = AssistSource(self.robot, self._code, AssistSettings(centre, (-1e-3, 1e-3), (-1e-3, 1e-3), (1.0, 1.0),
                                                                     (1.0, 1.0)), 0.0)
        assist.observe(self._zeros)
        assist.step(self.period, self.period)
        say("observer", "preparing the force guard's observer")
        try:  # built once here (its kernel compiled or loaded now, not in a period); reset per motion
            observer = self._observer = self._build_observer()
            for _ in range(2):
                observer.update(home, self._zeros, self._zeros)
            observer.reset()
        except Prs3Error as exc:
            log.warning("force-guarded motions unavailable: %s", exc)

    def shutdown(self) -> None:
        """0 V, amplifiers off, devices released."""
        self.hw.shutdown()

    def request_stop(self, *_: Any) -> None:
        """Make :meth:`run` return after the current cycle (signal-handler safe)."""
        self._stop = True

    @property
    def controller_id(self) -> int:
        return self.controller_names.index(self.cycle.controller.name) if self.cycle.controller.name in \
            self.controller_names else -1

    # -- running -----------------------------------------------------------------------------
    def run_for(self, cycles: int, *, dt: float | None = None) -> None:
        """Step ``cycles`` periods on a fake clock (t advances by ``dt``, default T): no waiting."""
        T = self.period if dt is None else float(dt)
        for _ in range(int(cycles)):
            self.t += T
            self.step(self.t, T)

    def run(self, *, seconds: float = math.inf) -> TimingStats:
        """Hold the period on the wall clock until :meth:`request_stop` (or ``seconds`` pass)."""
        timer = PeriodicTimer(self.period)
        t0 = timer.start() - self.t
        end = self.t + seconds
        while not self._stop and self.t < end:
            w = timer.wait()
            self.t = w.now - t0
            self.step(self.t, w.dt, late=w.lateness, overrun=w.overrun)
        return self.timing

    def step(self, t: float, dt: float, *, late: float = 0.0, overrun: bool = False) -> None:
        """One period: read, estimate, reference, law, safety, write, publish, commands."""
        clock = time.perf_counter_ns
        stages = self.timing.stages
        hw, sup = self.hw, self.supervisor
        c0 = clock()
        shm = self.shm
        if shm is not None and shm.estop_requests() != self._estop_seen:  # before anything else runs
            self._estop_seen = shm.estop_requests()
            cause = shm.estop_cause() or "operator"
            self.estop(cause, f"e-stop by {cause} (shared-memory e-stop word)")
        read_ok = hw.read(t, dt) is Status.OK
        if not read_ok:
            self._hardware_failed(t, hw.last_error or "read failed")
        c1 = clock()
        sliders = hw.positions
        state = sup.state
        volts, reference, pose_code = self._zeros, None, None
        saturated = None
        failure = ""
        est_ns = law_ns = 0
        if state is SafetyState.HOMING and self.homing is not None and read_ok:
            homing_out = self._homing_step(self.homing, t, dt, sliders)
            volts, saturated, self._forces = homing_out.volts, homing_out.saturated, homing_out.forces
        elif read_ok and (sup.homed or sup.braking):
            try:
                if state in OUTPUT_STATES or sup.braking:
                    if not hw.brakes_engaged and not hw.brakes_settled:
                        self._wait_for_brakes(dt)
                    ref = self.source.step(t, dt)
                    brake = self._braking
                    cycle = self._fallback if brake is not None and brake.fallback else self.cycle
                    res = cycle.step(t, dt, sliders.copy(), ref)
                    est_ns, law_ns = res.estimate_ns, res.control_ns
                    volts, saturated, js = res.output.volts, res.output.saturated, res.state
                    self._forces = res.output.forces
                    reference = ref.position
                    self._ref = ref.position
                    self._last_reference = ref
                    if self._guard is not None:
                        self._guard_step(t, sliders, js.velocity, self._forces, js.pose)
                else:
                    t_e = clock()
                    js, _ = self.cycle.estimate(dt, sliders.copy())
                    est_ns = clock() - t_e
                    self._forces = self._zeros
                self._velocity = js.velocity
                p = js.pose
                if p is not None:
                    self._pose = (p.heave, p.roll, p.pitch)
                    pose_code = self._code(p.heave, p.roll, p.pitch)
            except Exception as exc:  # FK on a glitched reading, a plug-in law's bug: fault, never crash
                failure = f"{type(exc).__name__}: {exc}"
                volts, saturated = self._zeros, None
        c2 = clock()
        self._volts = volts
        violation = sup.update(t, dt, sliders, self._velocity, volts, saturated=saturated, count_step=hw.max_count_step,
                               reference=reference, pose_code=pose_code)
        if failure and violation is None:
            if self._braking is not None:
                self._law_failed_braking(t, failure)
            else:
                sup.fault("estimation", f"state estimation or control law failed: {failure}", t=t)
        self._sync_braking(t)
        if self._braking is not None:
            self._braking_progress(t)
        out = sup.gate(volts)
        hw.set_command(out)
        if state is not sup.state and self.homing is not None and sup.state is not SafetyState.HOMING:
            self.homing.abort(f"left homing for {sup.state.value}")
            self.homing = None
        c3 = clock()
        if hw.write(t, dt) is Status.ERROR:
            self._hardware_failed(t, hw.last_error or "write failed")
            out = sup.gate(out)  # nothing reached the card: the record says 0 V, as the latch gates
        elif read_ok:
            sup.release("hardware")
        self._follow(t)
        c4 = clock()
        self._source_progress(t)
        if overrun:
            self._overrun(t, late)
        self._publish(t, dt, late, out, overrun)
        c5 = clock()
        self._heartbeat_check(t)
        if self.commands is not None:
            self.commands.drain(self.handle)
        c6 = clock()
        tm = self.timing
        tm.cycles += 1
        tm.jitter.add(late * 1e6)
        stages["read"].add((c1 - c0) * 1e-3)
        stages["estimate"].add(est_ns * 1e-3)
        stages["control"].add(law_ns * 1e-3)
        stages["safety"].add((c3 - c2) * 1e-3)
        stages["write"].add((c4 - c3) * 1e-3)
        stages["publish"].add((c5 - c4) * 1e-3)
        stages["commands"].add((c6 - c5) * 1e-3)
        stages["total"].add((c6 - c0) * 1e-3)
        self._compute = (c5 - c0) * 1e-9

    # -- per-cycle helpers -------------------------------------------------------------------
    def _wait_for_brakes(self, dt: float) -> None:
        """The brakes are still letting go (brake_release_time after enable): a timed move that
        started meanwhile waits for them, its start time t0 pushed on by the period, so the
        drive never pulls against a gripping brake (the law holds the start meanwhile)."""
        src = self.source
        t0 = getattr(src, "t0", None)
        if t0 is not None:
            src.t0 = t0 + dt  # type: ignore[attr-defined]

    def _sync_braking(self, t: float) -> None:
        """Start the braking reference when the supervisor began a category-1 stop; forget it
        when the stop ended (the output is cut by the gate and _follow in this same cycle)."""
        sup = self.supervisor
        if sup.braking and self._braking is None:
            self._start_braking(t)
        elif not sup.braking and self._braking is not None:
            self._braking = None

    def _start_braking(self, t: float) -> None:
        sup, hw = self.supervisor, self.hw
        sliders = hw.positions.copy()
        fallback = sup.cause in _LAW_CAUSES
        self.source = source = BrakingSource(sliders, self._velocity, self.robot.params.safety.braking_deceleration, t)
        if fallback:
            self._fallback.reset(sliders)
        self._braking = _Braking(t0=t, fallback=fallback)
        log.warning("category-1 stop (%s): braking to rest in %.3g s with %s", sup.cause, source.stop_time,
                    f"the fallback law {_FALLBACK_LAW}" if fallback else f"the law {self.cycle.controller.name}")

    def _law_failed_braking(self, t: float, failure: str) -> None:
        brake, sup = self._braking, self.supervisor
        if brake is not None and not brake.fallback:
            brake.fallback = True  # this period's 0 V, then the fallback law from the next one
            self._fallback.reset(self.hw.positions.copy())
            log.warning("law failed while braking (%s): braking on with %s", failure, _FALLBACK_LAW)
        else:
            sup.end_braking(f"the braking law failed too: {failure}", t=t)

    def _braking_progress(self, t: float) -> None:
        """At rest: brakes on (under power), then power off once they hold; or time is up."""
        brake, sup, hw = self._braking, self.supervisor, self.hw
        sf = self.robot.params.safety
        if brake is None:
            return
        if t - brake.t0 > sf.max_braking_time:
            sup.end_braking(f"max_braking_time {sf.max_braking_time:g} s passed before rest", t=t)
        elif brake.brakes_at is None:
            velocity = self._velocity
            rest = sf.rest_speed
            if self.source.done and abs(velocity[0]) < rest and abs(velocity[1]) < rest and abs(velocity[2]) < rest:
                if not hw.params.hardware.holding_brakes:
                    sup.end_braking(f"at rest after {t - brake.t0:.3g} s", t=t)
                else:
                    try:
                        hw.engage_brakes()
                    except HardwareError as exc:
                        sup.end_braking(f"brakes could not be engaged: {exc}", t=t)
                    else:
                        brake.brakes_at = t
        elif hw.brakes_settled:
            sup.end_braking(f"at rest after {brake.brakes_at - brake.t0:.3g} s, brakes holding", t=t)
        self._sync_braking(t)

    def _homing_step(self, homing: HardStopHoming, t: float, dt: float, sliders: np.ndarray) -> ControlOutput:
        """The homing law's forces as volts (the cycle's one conversion); on DONE the offsets."""
        out = self.cycle.command(homing.step(t, dt, sliders))
        status = homing.status
        self._velocity = np.array(homing.velocity)
        if status is HomingStatus.DONE:
            self.homing = None
            self.hw.home_to(np.full(3, homing.stop_position))
            self.supervisor.set_homed(True)
            self.cycle.reset(self.hw.positions.copy())
            self.supervisor.request(SafetyState.IDLE, t=t, reason="homed at the hard stops")
        elif status is HomingStatus.FAILED:
            self.homing = None
            self.supervisor.fault("homing", homing.reason, t=t)
        return out

    def _hardware_failed(self, t: float, message: str) -> None:
        sup = self.supervisor
        sup.hold("hardware", message)
        if sup.state is not SafetyState.FAULT and sup.state is not SafetyState.ESTOP:
            sup.fault("hardware", message, t=t)

    def _follow(self, t: float) -> None:
        """Make the amplifiers follow the supervisor (off at once when it says so)."""
        hw, want = self.hw, self.supervisor.amplifiers_enabled
        try:
            if want and hw.state is Lifecycle.INACTIVE:
                hw.activate()
            elif not want and hw.state is Lifecycle.ACTIVE:
                hw.deactivate()
        except HardwareError as exc:
            self._hardware_failed(t, str(exc))
            hw.handle_error()

    def _source_progress(self, t: float) -> None:
        sup, src = self.supervisor, self.source
        if sup.state is SafetyState.RUNNING and src.done:
            self._hold_here(t, f"{src.name} finished")
            sup.request(SafetyState.READY, t=t, reason=f"{src.name} finished")
        elif sup.state is SafetyState.RUNNING and (stream := self.stream) is not None and src is stream \
                and stream.park_requested:
            stream.park_requested = False
            why = self._park(t, f"stream stale: {stream.reason}")
            if why:  # parking refused: hold where the fade ended
                log.warning("stream faded to neutral but parking was refused (%s): holding", why)
                self._hold_here(t, "stream faded")
                sup.request(SafetyState.READY, t=t, reason="stream faded to neutral")
        elif sup.state is SafetyState.PARKING and src.done:
            if self.options.park_then == "disable":
                sup.request(SafetyState.IDLE, t=t, reason="parked")
                self._follow(t)
            else:
                self._hold_here(t, "parked")
                sup.request(SafetyState.READY, t=t, reason="parked, holding")

    def _hold_here(self, t: float, why: str) -> None:
        ref = self._ref if math.isfinite(self._ref[0]) else tuple(self.hw.positions)
        self.source = HoldSource(ref, self._pose_of(ref))

    def _pose_of(self, sliders: Any) -> tuple[float, float, float]:
        """The pose of held slider heights [m] (FK, ~20 µs, once per hold): the pose reference of a
        hold is the pose of its slider reference, not the measured pose at the moment it began (a law
        that lags would leave the two apart, and a next trajectory planned from the pose reference
        would start with a step). NaN where FK fails (the console then solves it itself)."""
        try:
            fk = self.robot.forward_kinematics(np.asarray(sliders, dtype=np.float64))
        except Exception:  # a reference FK cannot solve: no pose reference, never a crash of the loop
            return self._nan3
        return (float(fk.heave), float(fk.roll), float(fk.pitch))

    def _heartbeat_check(self, t: float) -> None:
        if self.shm is not None:
            count = self.shm.beat_count()
            if count != self._beats_seen:
                self._beats_seen = count
                self._last_beat_t = t
        if (t - self._last_beat_t > self.options.heartbeat_timeout
                and self.supervisor.state in (SafetyState.READY, SafetyState.RUNNING)):
            log.warning("front end silent for %.3g s (> heartbeat_timeout %.3g s): parking",
                        t - self._last_beat_t, self.options.heartbeat_timeout)
            self._park(t, "front end heartbeat lost")
        if self.starter_pid is not None and t >= self._orphan_check_t:
            self._orphan_check_t = t + 1.0  # one getppid() a second
            if (os.getppid() != self.starter_pid and t - self._last_beat_t > self.options.orphan_timeout
                    and self.supervisor.state in (SafetyState.IDLE, SafetyState.FAULT, SafetyState.ESTOP)):
                log.warning("the front end that started this loop (pid %d) is gone and none has beaten for "
                            "%.3g s (> orphan_timeout %.3g s); the platform is at rest (%s): stopping",
                            self.starter_pid, t - self._last_beat_t, self.options.orphan_timeout,
                            self.supervisor.state.value)
                self._stop = True

    def beat(self) -> None:
        """Count a sign of life of the front end now (tests; the Heartbeat command)."""
        self._last_beat_t = self.t

    def _publish(self, t: float, dt: float, late: float, volts: np.ndarray, overrun: bool) -> None:
        shm = self.shm
        if shm is None:
            return
        sat = self.cycle.last.output.saturated if self.cycle.last is not None else (False, False, False)
        flags = (1 if sat[0] else 0) | (2 if sat[1] else 0) | (4 if sat[2] else 0) | (128 if overrun else 0)
        shm.publish(t=t, period=dt, compute=getattr(self, "_compute", 0.0), late=late, slider_ref=self._ref,
                    pose_ref=self.source.pose, sliders=self.hw.positions, slider_velocity=self._velocity,
                    pose=self._pose, forces=self._forces, volts=volts, overruns=self.timing.overruns,
                    controller=self.controller_id, state=self.supervisor.state.code, flags=flags)

    def _overrun(self, t: float, late: float) -> None:
        self.timing.overruns += 1
        self._overruns_unlogged += 1
        if t - self._last_overrun_log >= 1.0:  # log every overrun, at most one line a second
            log.warning("overrun: woken %.3f ms late at t = %.3f s (%d overrun(s) since the last line, "
                        "%d in all); deadline re-synchronised", late * 1e3, t, self._overruns_unlogged,
                        self.timing.overruns)
            self._last_overrun_log = t
            self._overruns_unlogged = 0

    def _on_event(self, event: SafetyEvent) -> None:
        stop = event.target in (SafetyState.FAULT, SafetyState.ESTOP)
        level = logging.WARNING if event.kind in ("violation",) or stop else logging.INFO
        log.log(level, "safety %s: %s -> %s: %s", event.kind, event.source.value, event.target.value, event.message)

    # -- commands (carried out by server.control.runtime.handlers, dispatched on type) ---------------
    def handle(self, command: commands.Command) -> commands.Reply | str | None:
        """Carry out one command between cycles: None/Ack (accepted) or the reason of a rejection.

        Only a Heartbeat (and the shared-memory beat) is a sign of life: a viewer's status
        queries must not keep the loop from parking when the operator's front end died.
        """
        return handlers.dispatch(self, command)

    def submit(self, command: commands.Command) -> commands.Reply:
        """Handle ``command`` now and answer it like the socket would (in-process use, tests): checked,
        prechecked (plans, gains) and handled on this thread."""
        checked = commands.check(command)
        if isinstance(checked, commands.Reject):
            return checked
        checked = self.precheck(checked, plan_here=True)
        if isinstance(checked, commands.Reject):
            return checked
        answer = self.handle(checked)
        if answer is None:
            return commands.Ack(checked.id, checked.kind)
        if isinstance(answer, str):
            return commands.Reject(checked.id, checked.kind, answer)
        return answer

    def status(self) -> LoopStatus:
        """State, cause, controller, gains, settings and the timing summary (a typed value).

        ``controllers`` lists the law names by the id the history records carry (their
        ``controller`` field); ``states`` the safety states by their ``state`` code.
        """
        ctl, o = self.cycle.controller, self.options
        hits, compiled = numba_cache_counts()
        stream, guard, assist = self.stream, self._guard, self.assist
        return LoopStatus(
            state=self.supervisor.state, cause=str(self.supervisor.cause or self.force_latch),
            homed=bool(self.supervisor.homed),
            controller=ctl.name, gains={k: _triple(v) for k, v in ctl.gains.items()},
            controllers=tuple(self.controller_names), states=tuple(s.value for s in SafetyState),
            robot_file=None if o.robot_file is None else str(o.robot_file),
            model_file=None if o.model_file is None else str(o.model_file),
            backend=str(self.robot.params.hardware.backend), source=str(self.source.name),
            hardware=str(self.hw.state.value), hardware_error=str(self.hw.last_error or ""), period=self.period,
            t=self.t, startup=StartupReport.from_dict(self.startup), memory=MemoryUse.from_dict(resident_memory()),
            numba=NumbaCounts(hits, compiled), timing=TimingReport.from_summary(self.timing.summary()),
            stream=None if stream is None else StreamStatus(
                stream.phase if stream is self.source or stream.phase in ("parking", "done") else "ended",
                stream.samples, stream.rejected, stream.stale, stream.last_rejection, stream.age(self.t),
                stream.blocked, stream.reason),
            force_limit_n=None if guard is None else guard.limit, force_estimate_n=self.force_estimate,
            force_latch=self.force_latch,
            assist=None if assist is None else AssistStatus(
                assist.phase if assist is self.source or assist.phase == "done" else "ended",
                assist.settings.centre, assist.offset, assist.rate, assist.moment, assist.heave_force,
                assist.settings.deadband, assist.at_bound, assist.blocked, assist.elapsed, assist.reason))

    # -- what the command handlers use -------------------------------------------------------------
    @property
    def reference(self) -> tuple[float, ...] | np.ndarray:
        """The slider reference the law last followed [m] (NaN before the first)."""
        return self._ref

    @property
    def pose(self) -> tuple[float, float, float]:
        """The measured pose of the last cycle (heave [m], roll, pitch [rad]; NaN if unknown)."""
        return self._pose

    @property
    def last_reference(self) -> JointReference:
        """The joint reference of the last cycle's law (a hold at the measured sliders before one)."""
        if self._last_reference is None:
            return JointReference.hold(self.hw.positions.copy())
        return self._last_reference

    def pose_code(self, heave: float, roll: float, pitch: float) -> int:
        """Workspace reason code of a pose (0: inside; see server.model.workspace.REASONS)."""
        return self._code(heave, roll, pitch)

    def follow_supervisor(self) -> None:
        """Make the amplifiers follow the supervisor now (on at once, or off at once)."""
        self._follow(self.t)

    def hold(self, sliders: Any) -> None:
        """Hold ``sliders`` [m] from now on (the reference becomes that set point)."""
        here = tuple(float(v) for v in sliders)
        self._ref = here
        self.source = HoldSource(here, self._pose_of(here))

    def hold_here(self, why: str) -> None:
        """Hold the current reference (or the measured sliders if there is none)."""
        self._hold_here(self.t, why)

    def park(self, why: str) -> str | None:
        """Start the park move (None) or say why it cannot start."""
        return self._park(self.t, why)

    def _park(self, t: float, why: str) -> str | None:
        start = self._ref if math.isfinite(self._ref[0]) else tuple(self.hw.positions)
        decision = self.supervisor.request(SafetyState.PARKING, t=t, reason=why)
        if not decision:
            return decision.reason
        o = self.options
        self.source = SliderMove(start, self.park_goal, t, max_speed=o.park_speed, max_accel=o.park_accel)
        return None

    def estop(self, cause: str, message: str = "", *, category: int | None = None) -> None:
        """Latch the e-stop now, homing aborted.

        Category 0 (``category=0``, or ``safety.estop_category = 0``, or a state that cannot
        brake): 0 V, amplifiers off and brakes engaged at once. Category 1: the braking
        reference starts now; the output stays on until the robot is at rest (see the module
        docstring). An e-stop during a category-1 stop keeps braking unless ``category=0``.
        """
        sup = self.supervisor
        sup.estop(cause, message or f"e-stop by {cause}", t=self.t, category=category)
        self._sync_braking(self.t)
        if not sup.braking:
            self.hw.set_command(self._zeros)
            self._follow(self.t)  # amplifiers off now, not next cycle
        if self.homing is not None:
            self.homing.abort("e-stop")
            self.homing = None

    def start_playback(self, trajectory: Any, description: str = "") -> str | None:
        """Play a planned trajectory from now (None), or say why not (plan, start gap, state)."""
        joint = self.intake.joint_of(trajectory)
        why = ("" if self.intake.checked(joint) else self.check_plan(joint)) or self.check_start(joint)
        if why:
            return why
        decision = self.supervisor.request(SafetyState.RUNNING, t=self.t, reason=f"trajectory {description}".strip())
        if not decision:
            return decision.reason
        self.source = PlaybackSource(joint, self.t)
        return None

    def precheck(self, item: Any, *, plan_here: bool = False) -> Any:
        """The long part of a command, off the loop's thread (:meth:`CommandIntake.precheck`)."""
        return self.intake.precheck(item, plan_here=plan_here)

    def start_slider_move(self, goal: SliderGoal, description: str) -> str | None:
        lo, hi = self.limits.soft_stroke
        g = np.asarray(goal.goal, dtype=np.float64)
        if g.shape != (3,) or not np.all((g >= lo) & (g <= hi)):
            return f"slider goal {goal.goal} m must be 3 heights inside the soft stroke [{lo:g}, {hi:g}] m"
        if not (goal.max_speed <= self.limits.max_slider_speed and goal.max_speed > 0 and goal.max_accel > 0):
            return (f"slider move max_speed {goal.max_speed:g} m/s must be in (0, {self.limits.max_slider_speed:.4g}] "
                    f"and max_accel {goal.max_accel:g} m/s^2 > 0")
        decision = self.supervisor.request(SafetyState.RUNNING, t=self.t, reason=f"slider move {description}".strip())
        if not decision:
            return decision.reason
        self.source = SliderMove(self._ref, g, self.t, max_speed=goal.max_speed, max_accel=goal.max_accel,
                                 min_duration=goal.duration)
        return None

    # -- the streamed reference ------------------------------------------------------------------
    def start_stream(self, settings: StreamSettings) -> str | None:
        """Follow a stream of samples from the current reference (None), or say why not."""
        start = self._ref if math.isfinite(self._ref[0]) else tuple(self.hw.positions)
        source = StreamSource(self.robot, self._code, settings, start, self.t, soft_stroke=self.limits.soft_stroke)
        decision = self.supervisor.request(SafetyState.RUNNING, t=self.t, reason="stream")
        if not decision:
            return decision.reason
        self.source = self.stream = source
        return None

    # -- the active-assisted exercise ---------------------------------------------------------------
    def start_assist(self, settings: AssistSettings, observer: Any, force_limit_n: float | None) -> str | None:
        """Start an active-assisted exercise at its centre (None), or say why not. ``observer``
        (:meth:`make_observer`) feeds the source its estimate every period; above
        ``force_limit_n`` [N] (None: no limit) the force guard stops and latches."""
        source = AssistSource(self.robot, self._code, settings, self.t)
        decision = self.supervisor.request(SafetyState.RUNNING, t=self.t, reason="assist")
        if not decision:
            return decision.reason
        self.source = self.assist = source
        self.guard_motion(observer, force_limit_n, sink=source.observe)
        return None

    # -- the force guard ------------------------------------------------------------------------------
    def make_observer(self) -> Any:
        """The force guard's observer, reset for a new motion: :attr:`observer_factory`'s, or the
        momentum observer built by :meth:`warm_up` (built here if it was not: in-process use).

        Raises:
            Prs3Error: no observer can be built (its message says why).
        """
        factory = self.observer_factory
        if factory is not None:
            return factory(self.model, self.period)
        if self._observer is None:
            self._observer = self._build_observer()
        self._observer.reset()
        return self._observer

    def _build_observer(self) -> Any:
        try:
            from server.control.observer import MomentumObserver
        except ImportError as exc:
            raise Prs3Error(f"force-guarded motions need the momentum observer (server.control.observer): {exc}") \
                from None
        return MomentumObserver(self.model, self.period, FORCE_OBSERVER_GAIN_PER_S)

    def guard_motion(self, observer: Any, limit_n: float | None, *,
                     sink: Callable[[np.ndarray], None] | None = None) -> None:
        """Watch the motion that just started (the current source) with ``observer``: above
        ``limit_n`` [N] of estimated resistance (None: no limit) it stops smoothly and latches;
        ``sink`` gets each period's external slider forces [N] (the assist's admittance)."""
        self._guard = _ForceGuard(self.source, observer, None if limit_n is None else float(limit_n), sink)
        self.force_estimate = None

    def clear_force_latch(self) -> bool:
        """Clear the force guard's latch (a Reset); whether there was one."""
        was = bool(self.force_latch)
        self.force_latch = ""
        return was

    def _guard_step(self, t: float, sliders: np.ndarray, velocity: np.ndarray, forces: np.ndarray,
                    pose: Any) -> None:
        """One observer update of the guarded motion; above the limit: the smooth stop and the latch."""
        guard = self._guard
        assert guard is not None
        if self.source is not guard.source or self.supervisor.state is not SafetyState.RUNNING:
            self._guard = None  # the motion ended, was stopped or replaced
            return
        try:
            external = guard.observer.update(sliders, velocity, forces, pose=pose)
            resistance = float(guard.observer.resistance(external))
            if guard.sink is not None:
                guard.sink(external)
        except Exception as exc:  # the observer failed: stop as if the limit were passed (never a crash)
            self._force_stop(t, f"force guard failed ({type(exc).__name__}: {exc}): stopped")
            return
        self.force_estimate = resistance
        limit = guard.limit
        if limit is None:
            if not math.isfinite(resistance):
                self._force_stop(t, f"force guard: the estimated resistance is {resistance} N: stopped")
        elif not resistance <= limit:  # NaN stops too
            self._force_stop(t, f"force limit: estimated resistance {resistance:.4g} N > {limit:.4g} N")

    def _force_stop(self, t: float, message: str) -> None:
        ref = self.last_reference
        self._guard = None
        self.force_latch = message
        decel = 0.25 * self.robot.params.safety.braking_deceleration
        self.source = SmoothStop(ref.position, ref.velocity, decel, t, min_duration=FORCE_STOP_MIN_S, name="force-stop")
        log.warning("%s: stopping smoothly where it is; latched until a reset", message)

    def check_plan(self, joint: JointTrajectory | PlanChunk) -> str:
        """A planned trajectory the loop may play (:meth:`CommandIntake.check_plan`)."""
        return self.intake.check_plan(joint)

    def check_start(self, joint: JointTrajectory) -> str:
        """The trajectory starts at the current reference (within the tolerance)."""
        q = joint.position
        gap = float(np.abs(q[0] - np.asarray(self._ref)).max())
        tol = self.options.trajectory_start_tolerance
        if not gap <= tol:
            return (f"trajectory starts {gap * 1e3:.3g} mm from the current reference (tolerance {tol * 1e3:g} mm): "
                    f"start it at the current pose")
        return ""


class _ForceGuard:
    """A force-guarded motion in progress: its source, the observer, the limit [N] (None: none), the
    consumer of the estimate (None: none)."""

    __slots__ = ("limit", "observer", "sink", "source")

    def __init__(self, source: Any, observer: Any, limit: float | None,
                 sink: Callable[[np.ndarray], None] | None = None) -> None:
        self.source, self.observer, self.limit, self.sink = source, observer, limit, sink


class _Braking:
    """The loop's side of a category-1 stop in progress."""

    __slots__ = ("brakes_at", "fallback", "t0")

    def __init__(self, *, t0: float, fallback: bool) -> None:
        self.t0 = t0
        """When the stop began [s]."""
        self.fallback = fallback
        """The fallback law follows the braking reference (the law in charge failed)."""
        self.brakes_at: float | None = None
        """When the brakes were commanded on at rest [s] (None: still braking)."""
