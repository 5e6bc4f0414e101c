"""The console's handle on the control loop: :class:`LoopService`.

It owns the one operator :class:`~server.control.link.client.LoopClient` of the console:
starts the loop on a thread (the HTTP server answers meanwhile, phase ``starting``), polls the
loop's status twice a second (one query, whatever the number of pages), records the run, keeps
the jog dead-man, and turns the console's requests into the typed commands. Requests are
checked at the edge (finite numbers, the workspace, the running law's gain bounds) so that a
bad one is refused with field, unit and bound before it reaches the loop; the loop's own
checks stay where they are (its refusal comes back as a Reject).
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from server.console import models
from server.console.config import ConsoleConfig
from server.control.link import commands
from server.control.link.client import LoopClient
from server.control.link.launcher import StartupProgress
from server.control.link.options import LoopOptions
from server.control.link.sample import Sample
from server.control.link.status import LoopStatus
from server.control.registry import available_controllers, describe_controllers, normalize_name
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import MultiSine, PointToPoint, Sine, SineComponent, plan
from server.control.trajectories.task import TaskTrajectory
from server.errors import (
    CommandError,
    ConfigError,
    ControllerError,
    InvalidGain,
    LoopDeadError,
    NotReadyError,
    Prs3Error,
    SharedStateError,
    TrajectoryError,
)
from server.model import load_robot
from server.model.params import load_params
from server.model.robot import Robot
from server.model.workspace import check_pose

if TYPE_CHECKING:
    from server.runs.catalog import Catalog
    from server.runs.motion import MotionRecorder

__all__ = ["EStopEntry", "LoopService", "Phase", "StartupState", "resolve_robot_file"]

log = logging.getLogger("prs3.console")

Phase = Literal["starting", "ready", "failed", "stopping"]
_STATUS_INTERVAL = 0.5
"""How often the service asks the loop for its status [s]."""
_JOG_RESEND = 0.1
"""While a jog is held, the service renews it towards the loop this often [s] (the loop's own
jog timeout, 0.25 s, would stop it otherwise)."""
_STALL_GRACE = 5.0
"""A loop whose process is alive but that has not answered or published (a stall: a starved
non-real-time loop, a VM pause) is reported as stalled, and the console fails only if it stays
so for this long [s]. A gone process fails the console at once. The robot's own safety does not
wait on this: the loop's supervisor and the card's hardware watchdog act in the loop's process."""
_STATUS_TIMEOUT = 1.0
"""How long a status poll waits for the loop's answer [s] (it comes within a period or two; a
longer wait is a stall, and the link's default 5 s would hide it)."""
_PREVIEW_POINTS = 600
_MAX_PLAN_S = 300.0
"""Longest trajectory the console plans [s]: 300 s at 1 kHz plans in about 2 s here, on the thread
that shares the GIL with the heartbeat; a longer one belongs in an experiment script."""
_ESTOPS_KEPT = 20


@dataclass(frozen=True)
class StartupState:
    """Start-up progress: stage, steps done of total (0: unknown), message, start [s, monotonic]."""

    stage: str
    done: int
    total: int
    message: str
    started: float

    def to_dict(self) -> dict[str, Any]:
        return {"stage": self.stage, "done": self.done, "total": self.total, "message": self.message,
                "elapsed_s": time.monotonic() - self.started}


@dataclass(frozen=True)
class EStopEntry:
    """One e-stop request: when [s, Unix time], who (client id, name, address), why, with the token or not."""

    t: float
    who: dict[str, str]
    cause: str
    token: bool

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "who": dict(self.who), "cause": self.cause, "token": self.token}


def resolve_robot_file(config: ConsoleConfig) -> str | None:
    """The robot file the loop runs: the config's, or a copy with ``[hardware] backend`` overridden.

    ``backend="sim"`` on a robot file that says ``comedi`` writes a copy of the file's resolved
    parameters with ``backend = "sim"`` into the data directory (the same robot, virtual). The
    other way round is refused: a real card is driven only from a robot file whose
    ``[hardware]`` section was written for it (devices, channels, signs).

    Raises:
        ConfigError: ``backend="comedi"`` for a robot file that says ``sim`` (or the file is bad).
    """
    params = load_params(config.robot_file)
    want, have = config.backend, params.hardware.backend
    if want is None or want == have:
        return config.robot_file
    if want == "comedi":
        where = config.robot_file or "the default robot file"
        raise ConfigError(f"--backend comedi: {where} has [hardware] backend = {have!r}; a real card is driven "
                          "only from a robot file whose [hardware] section names its devices, channels and signs: "
                          "set backend = \"comedi\" there (and check that section) instead")
    import tomli_w

    out = config.data_path / f"robot-{params.name}-sim.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    data = params.replace(hardware={"backend": "sim"}).to_dict()
    out.write_text(f"# {config.robot_file} with [hardware] backend = \"sim\" (written by prs3 serve --backend sim)\n"
                   + tomli_w.dumps(data), encoding="utf-8")
    return str(out)


class LoopService:
    """The console's control loop: start-up, commands, status, recording, jog dead-man, shutdown.

    Args:
        config: the console's settings.
        robot: the robot (default: loaded from the config's robot file).
    """

    def __init__(self, config: ConsoleConfig, *, robot: Robot | None = None) -> None:
        self.config = config
        self.robot_file = resolve_robot_file(config)
        self.params = robot.params if robot is not None else load_params(self.robot_file)
        self._robot = robot
        self._robot_lock = threading.Lock()
        self.client: LoopClient | None = None
        self._phase: Phase = "starting"
        self._progress = StartupState("starting", 0, 0, "starting the control loop", time.monotonic())
        self._error = ""
        self._lock = threading.RLock()
        self._closing = threading.Event()
        self._estops: collections.deque[EStopEntry] = collections.deque(maxlen=_ESTOPS_KEPT)
        self._pending_estop: str | None = None
        self._status: LoopStatus | None = None
        self._stalled: tuple[float, str] | None = None  # (since [s, monotonic], why) while the loop is stalled
        self._jog: tuple[tuple[float, float, float], float] | None = None  # (rates, deadline [s, monotonic])
        self._jog_sent = 0.0
        self._threads: list[threading.Thread] = []
        self._motions: MotionRecorder | None = None
        self._catalog_db: Catalog | None = None
        self._catalog_lock = threading.Lock()
        self._catalog: list[dict[str, Any]] | None = None
        self._listeners: list[Callable[[], None]] = []
        self._registry = available_controllers()

    @property
    def robot(self) -> Robot:
        """The robot, built on first use (on a fresh install its kernels compile: not before the
        HTTP server answers)."""
        with self._robot_lock:
            if self._robot is None:
                self._robot = load_robot(self.robot_file)
            return self._robot

    # -- lifetime ------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the loop on a thread; returns at once (phase ``starting`` until it is up)."""
        self._spawn(self._start_loop, "prs3-console-start")

    def _spawn(self, target: Callable[[], None], name: str) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()

    def _options(self) -> LoopOptions:
        c = self.config
        return LoopOptions(name=c.loop_name, robot_file=self.robot_file, model_file=c.model_file, realtime=c.realtime,
                           test_hooks=c.test_hooks)

    def _start_loop(self) -> None:
        self._set_progress("loop", 0, 0, "starting the control loop process (the first start compiles kernels)")
        try:
            robot = self.robot
            client = LoopClient.start(self._options(), robot=robot,
                                      startup_timeout=self.config.startup_timeout, on_progress=self._on_progress)
        except Exception as exc:
            log.error("the control loop did not start: %s", exc)
            with self._lock:
                self._phase, self._error = "failed", f"the control loop did not start: {exc}"
            self._notify()
            return
        with self._lock:
            if self._closing.is_set():  # closed while starting: nothing to keep
                client.stop()
                return
            self.client = client
            pending, self._pending_estop = self._pending_estop, None
        if pending is not None:
            client.estop(pending)
        self._refresh_status()
        self._start_recording(client)
        with self._lock:
            self._phase = "ready"
            self._set_progress("ready", 1, 1, "the control loop is up")
        self._spawn(self._poll_status, "prs3-console-status")
        self._spawn(self._jog_watchdog, "prs3-console-jog")
        self._notify()

    def _on_progress(self, progress: StartupProgress) -> None:
        message = progress.message
        if progress.compiled:
            message += f" ({progress.compiled} kernels compiled so far)"
        self._set_progress(progress.stage, progress.done, progress.total, message)
        self._notify()

    def _set_progress(self, stage: str, done: int, total: int, message: str) -> None:
        with self._lock:
            self._progress = StartupState(stage, done, total, message, self._progress.started)

    @property
    def catalog_db(self) -> Catalog:
        """The runs catalog of the data directory (opened on first use).

        Raises:
            RunFileError: the catalog cannot be opened (its file and the reason named).
        """
        with self._catalog_lock:
            if self._catalog_db is None:
                from server.runs.catalog import Catalog

                self._catalog_db = Catalog(self.config.data_path)
            return self._catalog_db

    def _start_recording(self, client: LoopClient) -> None:
        """Every motion into its own catalogued run; first, runs a dead console left are closed and
        the retention applied."""
        if not self.config.record:
            return
        from server.runs.motion import MotionRecorder

        try:
            catalog = self.catalog_db
            for entry in catalog.reconcile():
                log.warning("run %s closed as interrupted: %s", entry.id, entry.reason)
            removed = catalog.apply_retention(max_runs=self.config.retention_runs,
                                              max_bytes=self.config.retention_bytes)
            if removed:
                log.info("retention removed %d run(s): %s", len(removed), ", ".join(removed))
            self._motions = MotionRecorder(client.state, catalog, lambda: self._status,
                                           notes={"source": "prs3 serve", "loop": self.config.loop_name})
        except (OSError, Prs3Error) as exc:
            log.error("not recording: %s", exc)

    def _note_motion(self, description: str, key: str, kind_hint: str) -> None:
        motions = self._motions
        if motions is not None:
            motions.note_motion(description, key, kind_hint)

    def close(self) -> None:
        """Stop cleanly: jog off, park (wait up to ``park_timeout``), 0 V and amplifiers off, recording closed."""
        with self._lock:
            if self._phase == "stopping" and self._closing.is_set():
                return
            self._phase = "stopping"  # commands are refused (503) from now on; the e-stop still works
            self._closing.set()
            self._jog = None
            client = self.client
        self._notify()
        if client is not None:
            self._park(client)
        if self._motions is not None:  # before the loop stops: the recorder drains its shared memory
            try:
                self._motions.close()
            except Exception as exc:  # the run stays unclosed (reconciled at the next start); shutdown goes on
                log.error("closing the motion recorder: %s", exc)
            self._motions = None
        if client is not None:
            with self._lock:
                self.client = None
            try:
                client.stop()
            except Prs3Error as exc:
                log.error("stopping the loop: %s", exc)
        for thread in self._threads:
            if thread is not threading.current_thread():
                # a loop still starting is stopped by its start thread once up: wait for that (no orphan process)
                starting = thread.name == "prs3-console-start"
                thread.join(timeout=self.config.startup_timeout + 5.0 if starting else 2.0)
        with self._catalog_lock:
            if self._catalog_db is not None:
                self._catalog_db.close()
                self._catalog_db = None

    def _park(self, client: LoopClient) -> None:
        """Park the platform if it stands enabled, and wait until it is parked (or the timeout)."""
        try:
            if client.safety_state() not in (SafetyState.READY, SafetyState.RUNNING):
                return
            self._note_motion("park as the console stops", "park", "park")
            client.park()
            client.wait_for(lambda s: s.state not in (SafetyState.PARKING, SafetyState.READY, SafetyState.RUNNING),
                            timeout=self.config.park_timeout)
        except (Prs3Error, TimeoutError) as exc:
            log.error("park at shutdown: %s", exc)

    # -- state -----------------------------------------------------------------------------------
    def on_change(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` (from any thread) when the phase, the loop's state or controller change."""
        self._listeners.append(callback)

    def _notify(self) -> None:
        for callback in list(self._listeners):
            try:
                callback()
            except Exception:  # a listener's bug must not stop the service
                log.exception("console change listener failed")

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def error(self) -> str:
        return self._error

    @property
    def stalled(self) -> str:
        """Why the loop is stalled (alive, but not answering or publishing) now, "" if it is not."""
        stalled = self._stalled
        return stalled[1] if stalled is not None else ""

    @property
    def recording(self) -> str:
        """The run file of the motion being recorded ("" between motions, or not recording)."""
        motions = self._motions
        return motions.current_path if motions is not None else ""

    @property
    def recording_error(self) -> str | None:
        """The latest recording failure (a full disk, the catalog), None if none."""
        motions = self._motions
        return motions.error if motions is not None else None

    def progress(self) -> dict[str, Any]:
        return self._progress.to_dict()

    def loop_status(self) -> LoopStatus | None:
        """The loop's latest status (polled every 0.5 s; None before the first)."""
        return self._status

    def estops(self) -> list[dict[str, Any]]:
        return [e.to_dict() for e in list(self._estops)]

    def _poll_status(self) -> None:
        while not self._closing.wait(_STATUS_INTERVAL):
            self._refresh_status()

    def _refresh_status(self) -> None:
        client = self.client
        if client is None:
            return
        try:
            status = client.status(_STATUS_TIMEOUT)
        except SharedStateError as exc:
            if self._closing.is_set():
                return
            alive = exc.alive if isinstance(exc, LoopDeadError) else client.process_alive()
            now = time.monotonic()
            with self._lock:
                first = self._stalled is None
                since = now if self._stalled is None else self._stalled[0]
                if alive and now - since < _STALL_GRACE:
                    self._stalled = (since, str(exc))
                else:
                    held = f" (stalled for {now - since:.3g} s, limit {_STALL_GRACE:g} s)" if alive else ""
                    self._phase, self._error = "failed", f"{exc}{held}"
                    first = True
            if first:
                if self._phase == "failed":
                    log.error("control loop lost: %s", self._error)
                else:
                    log.warning("control loop stalled: %s", exc)
                self._notify()
            return
        if self._stalled is not None:
            log.info("control loop answers again after a %.3g s stall", time.monotonic() - self._stalled[0])
            self._stalled = None
            self._notify()
        old, self._status = self._status, status
        if old is None or (old.state, old.controller, old.cause) != (status.state, status.controller, status.cause):
            self._notify()

    def latest_sample(self) -> Sample | None:
        """The newest sample in shared memory (None while the loop is not up); for the 3D view."""
        client = self.client
        if client is None:
            return None
        try:
            return Sample.from_record(client.state.snapshot())
        except (SharedStateError, TypeError):
            return None

    def controller_names(self) -> tuple[str, ...]:
        """Law names by the id the records carry."""
        status = self._status
        return status.controllers if status is not None else ()

    def catalog(self) -> list[dict[str, Any]]:
        """Every law with its gains (``prs3 controllers --json``'s ``controllers``), computed once."""
        if self._catalog is None:
            self._catalog = describe_controllers(self.robot.params, self.period)
        return self._catalog

    @property
    def period(self) -> float:
        """The control period [s] (the loop's once known, else the robot file's)."""
        status = self._status
        return float(status.period) if status is not None else float(self.robot.params.control.period)

    def _ready(self) -> LoopClient:
        client = self.client
        if client is not None and self._phase == "ready":
            return client
        if self._phase == "starting":
            p = self._progress
            count = f" ({p.done}/{p.total})" if p.total else ""
            raise NotReadyError(f"loop is starting: {p.message}{count}")
        if self._phase == "failed":
            raise NotReadyError(f"the control loop is not running: {self._error}")
        raise NotReadyError("the console is stopping")

    def _after(self, reply: commands.Reply) -> commands.Reply:
        if reply.accepted:  # GET /api/status and the next status frame show the change at once
            self._refresh_status()
        return reply

    def _spawn_refresh(self) -> None:
        # a changed state shows in the next status frame without waiting for the poll
        threading.Thread(target=self._refresh_status, name="prs3-console-refresh", daemon=True).start()

    # -- commands --------------------------------------------------------------------------------
    def select_controller(self, name: str) -> commands.Reply:
        """Switch law; an unknown name is refused here (CommandError listing the laws)."""
        key = normalize_name(name)
        if key not in self._registry:
            raise ControllerError(f"controller.name {name!r} is not a known law; available: "
                                  f"{', '.join(self._registry)}")
        return self._after(self._ready().select_controller(key))

    def set_gains(self, gains: dict[str, Any]) -> commands.Reply:
        """New gains of the running law, checked against its gain specs first (InvalidGain: gain, unit, bound)."""
        client = self._ready()
        status = self._status
        if status is None:
            raise NotReadyError("loop is starting: its status is not known yet")
        cls = self._registry.get(status.controller)
        if cls is not None:
            specs = {s.name: s for s in cls.gain_specs}
            for name, value in gains.items():
                if name not in specs:
                    raise InvalidGain(f"gains.{name}: {status.controller} has no gain {name!r}; its gains: "
                                      f"{', '.join(specs)}")
                specs[name].validate(value, owner=status.controller)
        return self._after(client.set_gains(gains))

    def jog(self, rates: tuple[float, float, float]) -> commands.Reply:
        """Jog at (heave [m/s], roll [rad/s], pitch [rad/s]) for ``jog_hold`` seconds unless renewed."""
        for value in rates:
            if not math.isfinite(value):
                raise CommandError(f"jog rates must be finite (heave [m/s], roll, pitch [rad/s]), got {rates}")
        client = self._ready()
        if any(rates) and self._jog is None:
            self._note_motion("jog", "", "jog")
        reply = client.jog(rates)
        with self._lock:
            if reply.accepted and any(rates):
                self._jog = (rates, time.monotonic() + self.config.jog_hold)
                self._jog_sent = time.monotonic()
            else:
                self._jog = None
        return self._after(reply)

    def _jog_watchdog(self) -> None:
        """The dead-man: keep a held jog alive towards the loop; zero it when ``jog_hold`` lapses."""
        while not self._closing.wait(0.02):
            with self._lock:
                jog, client = self._jog, self.client
                if jog is None or client is None:
                    continue
                now = time.monotonic()
                lapsed = now >= jog[1]
                if lapsed:
                    self._jog = None
                elif now - self._jog_sent < _JOG_RESEND:
                    continue
                self._jog_sent = now
            try:
                client.jog((0.0, 0.0, 0.0) if lapsed else jog[0])
            except Prs3Error as exc:
                log.warning("jog dead-man: %s", exc)

    def home(self, method: Literal["hard_stop", "known_pose"]) -> commands.Reply:
        client = self._ready()
        self._note_motion(f"home ({method.replace('_', ' ')})", f"home:{method}", "home")
        return self._after(client.home(method))

    def move_home(self) -> commands.Reply:
        """Slider move to the home pose (e.g. out of the parked pose after homing and enabling)."""
        client = self._ready()
        self._note_motion("move to the home pose", "move_home", "move_home")
        return self._after(client.move_sliders(self.robot.home.sliders, duration=2.0, max_speed=0.05))

    def simple(self, kind: Literal["enable", "disable", "stop", "park", "reset"]) -> commands.Reply:
        """Enable, disable, stop (end the motion, hold), park, reset."""
        client = self._ready()
        if kind != "reset":
            with self._lock:
                self._jog = None
        call = {"enable": client.enable, "disable": client.disable, "stop": client.stop_motion,
                "park": client.park, "reset": client.reset}[kind]
        motions = self._motions
        if motions is not None:
            motions.note_command(kind)
            if kind == "park":
                motions.note_motion("park", "park", "park")
        return self._after(call())

    def estop(self, cause: str | None, who: dict[str, str], token: bool) -> commands.Reply:
        """Emergency stop, never refused; recorded with who asked.

        Writes the shared e-stop word first (:meth:`LoopClient.estop`). While the loop is
        starting nothing moves; the e-stop is remembered and latched as soon as the loop is up.
        """
        text = commands.estop_cause(cause)
        label = who.get("name") or who.get("client") or "?"
        latched = commands.estop_cause(f"{text} (console: {label} from {who.get('address', '?')})")
        self._estops.append(EStopEntry(time.time(), dict(who), text, token))
        log.warning("e-stop by %s: %s", label, text)
        with self._lock:
            self._jog = None
            client = self.client
            if client is None:
                self._pending_estop = latched
        if client is None:
            self._notify()
            return commands.Ack(-1, "estop", "the control loop is not up: nothing moves; the e-stop is latched "
                                "as soon as it is")
        try:
            reply = client.estop(latched)
        except SharedStateError as exc:  # the word is written all the same
            reply = commands.Ack(-1, "estop", f"e-stop word written; the loop does not answer: {exc}")
        self._spawn_refresh()
        self._notify()
        if not reply.accepted:  # an e-stop is never refused; a timeout still leaves the word written
            return commands.Ack(reply.id, "estop", f"e-stop word written ({getattr(reply, 'reason', '')})")
        return reply

    # -- trajectories ----------------------------------------------------------------------------
    def _reference(self) -> tuple[float, float, float]:
        """The pose reference now (where a new trajectory must start)."""
        sample = self.latest_sample()
        if sample is None:
            raise NotReadyError("loop is starting: no sample yet")
        if all(math.isfinite(v) for v in sample.pose_ref):
            return sample.pose_ref
        # a joint-space move (homing, a slider move) has no task reference: the pose of the
        # slider reference is where the loop's reference is
        fk = self.robot.forward_kinematics(np.asarray(sample.slider_ref, dtype=float))
        return (float(fk.heave), float(fk.roll), float(fk.pitch))

    def build_trajectory(self, request: Any) -> TaskTrajectory:
        """The task trajectory of a :data:`~server.console.models.TrajectoryRequest`.

        Raises:
            TrajectoryError: the goal outside the workspace, a too long or malformed trajectory
                (field, unit and bound named).
        """
        start = np.array(self._reference())
        kind = request.kind
        if kind == "point_to_point":
            goal = (request.heave_m, math.radians(request.roll_deg), math.radians(request.pitch_deg))
            reach = check_pose(self.robot.params, *goal)
            if not reach.reachable:
                raise TrajectoryError(f"point_to_point goal: {reach.message}", reason=reach.reason)
            if request.duration_s is None and request.max_speed_mps is None:
                raise TrajectoryError("point_to_point: give duration_s [s] or max_speed_mps [m/s] (or both)")
            return PointToPoint(start, goal, request.duration_s, max_speed=request.max_speed_mps)
        if kind == "sine":
            duration = request.cycles / request.frequency_hz
            _check_duration(duration, f"sine cycles / frequency_hz = {request.cycles} / {request.frequency_hz:g} Hz")
            scale = 1.0 if request.axis == "heave" else math.radians(1.0)
            center = start.copy()
            center[("heave", "roll", "pitch").index(request.axis)] += request.offset * scale
            return Sine(center, request.axis, request.amplitude * scale, request.frequency_hz,
                        cycles=request.cycles, fade=min(duration / 4.0, 1.0))
        _check_duration(request.duration_s, "multisine duration_s")
        parts = [SineComponent(c.axis, c.amplitude * (1.0 if c.axis == "heave" else math.radians(1.0)),
                               c.frequency_hz, math.radians(c.phase_deg)) for c in request.components]
        return MultiSine(start, parts, request.duration_s, fade=min(request.duration_s / 4.0, 1.0))

    def run_trajectory(self, request: Any) -> commands.Reply:
        """Plan and check the trajectory here (TrajectoryError: 422), then have the loop follow it."""
        client = self._ready()
        trajectory = self.build_trajectory(request)
        plan(self.robot, trajectory, period=self.period)  # the check, with its message, before the loop sees it
        self._note_motion(models.describe_trajectory(request), models.trajectory_key(request), "trajectory")
        return self._after(client.run_trajectory(trajectory, description=f"console {request.kind}"))

    def preview(self, request: Any) -> dict[str, Any]:
        """The trajectory sampled (<= 600 points) and checked: workspace, slider speed."""
        trajectory = self.build_trajectory(request)
        duration = trajectory.duration
        t = np.linspace(0.0, duration, min(_PREVIEW_POINTS, max(2, math.ceil(duration / self.period) + 1)))
        pose = trajectory.evaluate(t).pose
        violations: list[dict[str, Any]] = []
        peak: float | None = None
        limit = self.robot.params.drive.max_speed * self.robot.params.drive.screw_lead / (2.0 * math.pi)
        try:
            joint = plan(self.robot, trajectory, period=self.period, check_speed=False)
            peak = float(np.max(np.abs(joint.velocity)))
            if peak > limit:
                k = int(np.argmax(np.max(np.abs(joint.velocity), axis=1)))
                violations.append({"t_s": float(joint.t[k]), "axis": "slider_speed", "value": peak,
                                   "bound": f"{limit:g} m/s", "message": f"slider speed {peak:.4g} m/s at t = "
                                   f"{joint.t[k]:.4g} s exceeds the drive's top slider speed {limit:.4g} m/s"})
        except TrajectoryError as exc:
            violations.append({"t_s": exc.time if exc.time is not None else 0.0, "axis": exc.reason or "workspace",
                               "value": None, "bound": "", "message": str(exc)})
        return {"ok": not violations, "duration_s": duration, "t_s": t.tolist(), "heave_m": pose[:, 0].tolist(),
                "roll_deg": np.degrees(pose[:, 1]).tolist(), "pitch_deg": np.degrees(pose[:, 2]).tolist(),
                "peak_slider_speed_mps": peak, "violations": violations}


def _check_duration(duration: float, what: str) -> None:
    if not duration <= _MAX_PLAN_S:
        raise TrajectoryError(f"{what} gives {duration:g} s: at most {_MAX_PLAN_S:g} s [s] per trajectory")

