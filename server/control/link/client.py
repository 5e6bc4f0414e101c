"""Front-end side of the control loop: start or attach, command, read state.

::

    client = LoopClient.start(LoopOptions(name="prs3_state"))   # spawns the loop process
    viewer = LoopClient.attach("prs3_state")                     # a viewer (no commands, no heartbeat)
    client.home(); client.enable(); client.move_sliders(robot.home.sliders)
    reply = client.set_gains({"kp": 20000.0})                    # Ack or Reject(reason)
    snap = client.snapshot()                                     # latest Sample, never torn
    client.stop()                                                # SIGTERM: 0 V, amplifiers off

The client stamps the heartbeat in shared memory from a thread; if it dies or stops, the
loop parks the platform after ``heartbeat_timeout``. Trajectories are planned here (on the
front end: planning takes longer than a period) and written into a shared-memory segment
(:mod:`~server.control.link.plan_shm`, arrays of a declared shape); the loop copies and checks
the plan once more before playing it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Literal, Self

import numpy as np
import numpy.typing as npt

from server.control.link import commands
from server.control.link.channel import CommandClient
from server.control.link.commands import EStop, InjectFault, StatusQuery, StatusReply
from server.control.link.launcher import LoopProcess, StartupProgress
from server.control.link.options import LoopOptions
from server.control.link.plan_shm import write_plan
from server.control.link.sample import Sample
from server.control.link.shm import DEFAULT_NAME, RingReader, SharedState, pid_alive
from server.control.link.status import LoopStatus
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import PointToPoint, plan
from server.control.trajectories.sources import SliderGoal
from server.errors import (
    CommandError,
    ConfigError,
    LoopDeadError,
    RoleError,
    SharedStateError,
    TrajectoryError,
    WireError,
)
from server.model.robot import Robot

__all__ = ["DEAD_AFTER", "DEAD_AFTER_PERIODS", "LoopClient", "ROLES", "Role", "STALL_WAIT", "VIEWER_COMMANDS",
           "running_pid"]

log = logging.getLogger("prs3.link")

_STATES = list(SafetyState)

Role = Literal["operator", "viewer"]
ROLES: tuple[Role, ...] = ("operator", "viewer")
VIEWER_COMMANDS: tuple[type[commands.Command], ...] = (StatusQuery, EStop)
"""What a viewer's client may send: it watches, and may stop the robot in an emergency."""
DEAD_AFTER = 0.5
"""A loop that has not published for longer than this [s] (or DEAD_AFTER_PERIODS periods) is dead or frozen."""
DEAD_AFTER_PERIODS = 50
STALL_WAIT = 2.0
"""A command to (or a snapshot of) a loop whose process is alive but that has not published for
:attr:`LoopClient.dead_after` waits up to this much longer [s] for it to publish again before it is
refused with :class:`LoopDeadError` (a non-real-time loop starved on a busy machine, a VM pause:
seen up to 1.06 s on CI, just after a loop's start). The e-stop does not wait (its shared word is
written first). The robot's safety does not hang on it: the loop's supervisor and the card's
hardware watchdog act in the loop."""


def running_pid(name: str) -> int | None:
    """The pid of the live loop whose shared state is ``name``, or None (no block, or a dead owner's)."""
    try:
        state = SharedState.attach(name)
    except SharedStateError:
        return None
    try:
        pid = state.owner_pid
    finally:
        state.close()
    return pid if pid_alive(pid) else None


def _vector(value: Any, field: str, unit: str) -> tuple[float, float, float]:
    """Three floats from any 3-sequence (an array, a list), or CommandError naming the field."""
    try:
        v = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError, OverflowError):
        raise CommandError(f"{field} must be 3 finite numbers [{unit}], got {commands.show(value)}") from None
    return (float(v[0]), float(v[1]), float(v[2]))


class LoopClient:
    """A front end's handle on one control loop (by shared-state name).

    Roles: the ``"operator"``'s client commands the robot and beats the heartbeat from a
    thread (the loop parks the platform when the beats stop); a ``"viewer"``'s client (a
    console view, a recorder) reads snapshots, history and status and may e-stop, but sends
    no other command (:class:`~server.errors.RoleError`) and never beats, so it cannot keep
    the loop from parking once the operator's front end died. :meth:`start` makes an
    operator; :meth:`attach` a viewer unless asked otherwise (the safe default: a forgotten
    attach never keeps a robot moving).

    Liveness: :meth:`snapshot`, :meth:`status` and :meth:`send` raise
    :class:`~server.errors.LoopDeadError` when the loop's process is gone or it has not
    published for ``max(DEAD_AFTER, DEAD_AFTER_PERIODS × T)`` seconds, whatever its last
    snapshot says.

    Args:
        name: the loop's shared-state name.
        role: ``"operator"`` or ``"viewer"`` (see above).
        robot: the robot (for planning); default: the default robot file.
        process: the loop process if this client spawned it.
        heartbeat_interval: the operator beats every this often [s] from a thread (None: no thread).
        timeout: how long :meth:`send` waits for an answer [s].
    """

    def __init__(self, name: str = DEFAULT_NAME, *, role: Role = "operator", robot: Robot | None = None,
                 process: LoopProcess | None = None, heartbeat_interval: float | None = 0.1,
                 timeout: float = 5.0) -> None:
        if role not in ROLES:
            raise ConfigError(f"role must be one of {', '.join(ROLES)}, got {commands.show(role)}")
        self.name = name
        self.role: Role = role
        self.process = process
        self.state = SharedState.attach(name)
        self.link = CommandClient(name, timeout=timeout)
        if robot is None:
            from server.model import load_robot

            robot = load_robot()
        self.robot = robot
        self._period: float | None = None
        self._fence = 0
        self._warm_planner()
        self._beating = threading.Event()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        if heartbeat_interval is not None and role == "operator":
            self._beating.set()
            self._thread = threading.Thread(target=self._beat_forever, args=(heartbeat_interval,),
                                            name="prs3-heartbeat", daemon=True)
            self._thread.start()

    def _warm_planner(self) -> None:
        """Plan one short move now, before the heartbeat thread starts.

        The planner's numba kernels load from the disk cache, or compile where it is stale,
        holding the GIL meanwhile (seconds for a compilation): done on a front end's first
        trajectory instead, that would silence the heartbeat thread for as long, and the loop
        would park the platform.
        """
        z = self.robot.params.geometry.home_heave
        plan(self.robot, PointToPoint((z, 0.0, 0.0), (z + 1e-3, 0.0, 0.0), 0.05), period=1e-3)

    # -- lifetime ----------------------------------------------------------------------------
    @classmethod
    def start(cls, options: LoopOptions | None = None, *, robot: Robot | None = None,
              startup_timeout: float = 120.0, on_progress: Callable[[StartupProgress], None] | None = None,
              **client_options: Any) -> LoopClient:
        """Start the loop process (:class:`~server.control.link.launcher.LoopProcess`) and attach
        to it as its operator.

        One loop per name: refused while a loop of that name lives. If anything fails after
        the spawn (the robot file, the client), the process is stopped (SIGTERM, then SIGKILL)
        before the error goes on: a failed start leaves no process behind. ``on_progress`` gets
        the process's start-up steps (:class:`~server.control.link.launcher.StartupProgress`)
        while this call waits (the first start on a fresh install compiles the kernels).

        Raises:
            ConfigError: the robot file or the options are refused (key, unit and bound named),
                before any process is started.
            SharedStateError: a loop of that name runs already; the process exited, or did not
                get ready within ``startup_timeout`` [s].
        """
        options = options or LoopOptions()
        pid = running_pid(options.name)
        if pid is not None:
            raise SharedStateError(f"loop {options.name!r} already runs as pid {pid}: stop it or choose another name")
        if robot is None and options.robot_file is not None:
            from server.model import load_robot

            # before the spawn: a bad robot file is one ConfigError naming key, unit and bound, here
            robot = load_robot(options.robot_file)
        if robot is not None:
            options.check_robot(robot.params)
        process = LoopProcess(options, startup_timeout=startup_timeout, on_progress=on_progress)
        try:
            return cls(options.name, robot=robot, process=process, **{"role": "operator", **client_options})
        except BaseException:
            process.terminate()
            if process.join(5.0) is None:
                process.kill()
            raise

    @classmethod
    def attach(cls, name: str = DEFAULT_NAME, *, role: Role = "viewer", **client_options: Any) -> LoopClient:
        """Attach to a running loop by name: a viewer by default; a restarted operator's front
        end passes ``role="operator"`` (and beats the heartbeat again)."""
        return cls(name, role=role, **client_options)

    def close(self) -> None:
        """Detach; the loop keeps running (and parks if no other front end beats)."""
        self._closed.set()
        self._beating.clear()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.link.close()
        self.state.close()

    def stop(self, timeout: float = 10.0) -> int | None:
        """Stop the loop process (SIGTERM: 0 V, amplifiers off, shared state removed) and detach (operator only)."""
        self._operator("stop the loop")
        pid = self.state.owner_pid
        self.close()
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)
        if self.process is not None:
            self.process.join(timeout)
            return self.process.exitcode
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return 0
            time.sleep(0.05)
        return None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- heartbeat -----------------------------------------------------------------------------
    def _beat_forever(self, interval: float) -> None:
        while not self._closed.wait(interval):
            if self._beating.is_set():
                self.state.beat()

    def heartbeat(self) -> None:
        """Beat once now (operator only)."""
        self._operator("beat the heartbeat")
        self.state.beat()

    def pause_heartbeat(self, paused: bool = True) -> None:
        """Stop (or resume) the heartbeat thread's beats, as a hung front end would (operator only)."""
        self._operator("beat the heartbeat")
        if paused:
            self._beating.clear()
        else:
            self._beating.set()

    def _operator(self, action: str) -> None:
        if self.role != "operator":
            raise RoleError(f"a viewer's client cannot {action}: attach with role='operator' (viewers may only "
                            f"query the status and e-stop)")

    # -- liveness ------------------------------------------------------------------------------
    @property
    def dead_after(self) -> float:
        """A loop silent for longer than this is dead or frozen [s]: max(DEAD_AFTER, DEAD_AFTER_PERIODS × T)."""
        return max(DEAD_AFTER, DEAD_AFTER_PERIODS * (self._period or 0.0))

    def _await_alive(self, wait: float) -> None:
        """:meth:`check_alive`, giving a live but silent loop up to ``wait`` [s] to publish again."""
        try:
            self.check_alive()
            return
        except LoopDeadError as exc:
            if not (exc.alive and wait > 0.0):
                raise
            first = exc
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            time.sleep(0.005)
            if self.state.loop_age() <= self.dead_after:
                log.warning("control loop %r was silent for %.3g s and publishes again", self.name, first.age)
                return
        try:
            self.check_alive()
        except LoopDeadError as exc:
            raise LoopDeadError(f"{exc} (still after waiting {wait:g} s)", age=exc.age, pid=exc.pid,
                                alive=exc.alive) from None

    def process_alive(self) -> bool:
        """Whether the loop's process is still there (it may be frozen: see :meth:`check_alive`)."""
        return self.process.is_alive() if self.process is not None else pid_alive(self.state.owner_pid)

    def check_alive(self) -> None:
        """Raise :class:`LoopDeadError` if the loop's process is gone or it stopped publishing.

        Raises:
            LoopDeadError: naming the age of its last publish [s] and its pid.
        """
        pid = self.state.owner_pid
        age = self.state.loop_age()
        alive = self.process_alive()
        if not alive:
            raise LoopDeadError(f"control loop {self.name!r} is dead: its process {pid} is gone (last publish "
                                f"{age:.3g} s ago); the robot's state is unknown", age=age, pid=pid)
        limit = self.dead_after
        if age > limit:
            raise LoopDeadError(f"control loop {self.name!r} (pid {pid}) is frozen or dead: no publish for {age:.3g} s "
                                f"(limit {limit:g} s)", age=age, pid=pid, alive=True)

    # -- commands ------------------------------------------------------------------------------
    def send(self, command: commands.Command, timeout: float | None = None) -> commands.Reply:
        """Send a command and wait for its Ack or Reject (a Reject "timeout: ..." if none comes).

        Raises:
            RoleError: a viewer's client sends a command other than StatusQuery or EStop.
            LoopDeadError: the loop is dead or frozen.
        """
        if not isinstance(command, VIEWER_COMMANDS):
            self._operator(f"send {type(command).__name__}")
        self._await_alive(0.0 if isinstance(command, EStop) else STALL_WAIT)
        if command.id < 0:
            command = dataclasses.replace(command, id=self.link.next_id())
        try:
            reply = self.link.request(command, timeout)
        except WireError as exc:  # a field the socket cannot carry (beyond its range or cap)
            return commands.Reject(command.id, command.kind, str(exc))
        # The loop answers between its publish and the next one: records from index `written`
        # on show the command's effect; snapshot() waits for the first of them.
        self._fence = self.state.written
        return reply

    def home(self, method: str = "known_pose", sliders: npt.ArrayLike | None = None) -> commands.Reply:
        """Home: at the operator-confirmed known pose (default: parked) or at the hard stops."""
        if method == "known_pose":
            s = None if sliders is None else _vector(sliders, "home.sliders", "m")
            return self.send(commands.Home(method="known_pose", sliders=s, confirmed=True))
        return self.send(commands.Home(method="hard_stop"))

    def enable(self) -> commands.Reply:
        return self.send(commands.Enable())

    def disable(self) -> commands.Reply:
        return self.send(commands.Disable())

    def select_controller(self, name: str) -> commands.Reply:
        return self.send(commands.SelectController(name=name))

    def set_gains(self, gains: Mapping[str, Any]) -> commands.Reply:
        """New gains; the loop judges them against the running law's bounds (InvalidGain message)."""
        try:
            command = commands.SetGains.of(gains)
        except CommandError as exc:
            return commands.Reject(-1, "gains", str(exc))
        return self.send(command)

    def run_trajectory(self, trajectory: Any, description: str = "", *,
                       force_limit_n: float | None = None) -> commands.Reply:
        """Plan a task trajectory here (workspace and speed checks) and have the loop follow it.

        An unreachable or too fast trajectory is rejected with the :class:`TrajectoryError`
        message, without reaching the loop. ``force_limit_n`` [N] guards the motion: the loop
        estimates the resistance on the platform (momentum observer) and, above the limit,
        stops smoothly where it is and latches until :meth:`reset` (status ``force_latch``).
        """
        try:
            limit = commands.force_limit(force_limit_n)  # before the planning: field, unit and bound named
            joint = plan(self.robot, trajectory, period=self.period)
            segment = write_plan(joint)
        except (TrajectoryError, CommandError) as exc:
            return commands.Reject(-1, "trajectory", str(exc))
        with segment:  # unlinked when answered (the loop unlinks it once copied, too)
            try:
                command = commands.RunTrajectory(plan=segment.name, description=description, force_limit_n=limit)
            except CommandError as exc:
                return commands.Reject(-1, "trajectory", str(exc))
            # the loop checks ~1 µs a sample: allow for it beyond the usual answer time
            return self.send(command, timeout=self.link.timeout + 2e-6 * len(joint))

    def move_sliders(self, goal: npt.ArrayLike, *, duration: float = 1.0, max_speed: float = 0.05) -> commands.Reply:
        """Slider-space move to ``goal`` [m] (e.g. out of the parked pose to home)."""
        try:
            g = tuple(float(v) for v in np.asarray(goal, dtype=np.float64).reshape(3))
            command = commands.RunTrajectory(goal=SliderGoal(g, duration, max_speed),  # type: ignore[arg-type]
                                             description="slider move")
        except (CommandError, TypeError, ValueError) as exc:
            return commands.Reject(-1, "trajectory", f"slider goal must be 3 heights [m]: {exc}")
        return self.send(command)

    def jog(self, rates: npt.ArrayLike) -> commands.Reply:
        """Jog at (heave [m/s], roll [rad/s], pitch [rad/s]); repeat within the jog timeout to go on."""
        return self.send(commands.Jog(rates=_vector(rates, "jog.rates", "m/s, rad/s, rad/s")))

    def stop_motion(self) -> commands.Reply:
        return self.send(commands.Stop())

    # -- the streamed reference ------------------------------------------------------------------
    def start_stream(self, neutral: npt.ArrayLike, *, timeout_s: float = 0.5, fade_s: float = 2.0,
                     bandwidth_hz: float = 4.0, max_speed_mps: float | None = None,
                     max_accel_mps2: float | None = None) -> commands.Reply:
        """Have the loop follow streamed poses (:meth:`stream_pose`) from the current reference.

        Each sample is checked (workspace, soft stroke, slider speed and acceleration limits)
        and smoothed (a rate- and acceleration-limited second-order tracker of
        ``bandwidth_hz`` [Hz], slider speed and acceleration bounds ``max_speed_mps``,
        ``max_accel_mps2``; None: 0.8 x the slider speed limit, 0.5 x the braking deceleration).
        With no accepted sample for ``timeout_s`` [s] the platform fades to ``neutral``
        (heave [m], roll, pitch [rad]) over ``fade_s`` [s] and then parks. The loop's status
        shows the stream (``stream``: phase, samples, rejected, stale).
        """
        try:
            command = commands.StartStream(neutral=_vector(neutral, "stream_start.neutral", "m, rad, rad"),
                                           timeout_s=timeout_s, fade_s=fade_s, bandwidth_hz=bandwidth_hz,
                                           max_speed_mps=max_speed_mps, max_accel_mps2=max_accel_mps2)
        except CommandError as exc:
            return commands.Reject(-1, commands.StartStream.kind, str(exc))
        return self.send(command)

    def stream_pose(self, t: float, pose: npt.ArrayLike) -> commands.Reply:
        """One stream sample: sender time ``t`` [s] (strictly increasing) and the pose (heave [m],
        roll, pitch [rad]). A Reject names why the loop refused it (unreachable, too fast; it is
        counted and not played). One round trip through the command socket (about a period)."""
        try:
            command = commands.StreamPose(t=t, pose=_vector(pose, "stream_pose.pose", "m, rad, rad"))
        except CommandError as exc:
            return commands.Reject(-1, commands.StreamPose.kind, str(exc))
        return self.send(command)

    def stop_stream(self, *, to_neutral: bool = True) -> commands.Reply:
        """End the stream: glide to its neutral pose over its fade_s (or come to rest where it is), then hold."""
        return self.send(commands.StopStream(to_neutral=to_neutral))

    # -- the active-assisted exercise --------------------------------------------------------------
    def start_assist(self, centre: npt.ArrayLike, roll_range_rad: tuple[float, float],
                     pitch_range_rad: tuple[float, float], *, inertia_kgm2: tuple[float, float] = (0.5, 0.5),
                     damping_nms_per_rad: tuple[float, float] = (20.0, 20.0),
                     stiffness_nm_per_rad: tuple[float, float] = (0.0, 0.0),
                     deadband_nm: tuple[float, float] | None = None, max_rate_radps: float = 0.35,
                     max_accel_radps2: float = 2.0, force_limit_n: float | None = None,
                     duration_s: float | None = None) -> commands.Reply:
        """An active-assisted exercise (:class:`~server.control.link.commands.StartAssist`): the
        patient's estimated moments move the platform in roll and pitch about ``centre`` (heave
        [m], roll, pitch [rad]; the platform must be there) within the (low, high) offsets
        ``roll_range_rad`` and ``pitch_range_rad`` [rad], through a virtual inertia [kg·m²],
        damping [N·m·s/rad] and optional spring [N·m/rad] per axis, above a deadband [N·m]
        (None: the drives' static friction as a moment), at most ``max_rate_radps`` [rad/s] and
        ``max_accel_radps2`` [rad/s²]; the force guard stops and latches above ``force_limit_n``
        [N]; after ``duration_s`` [s] (None: until :meth:`stop_assist`) it glides back to the
        centre. The status's ``assist`` shows the phase, offset and estimated moments."""
        def pair(value: Any) -> Any:
            return tuple(value) if isinstance(value, (list, np.ndarray)) else value

        try:
            command = commands.StartAssist(
                centre=_vector(centre, "assist.centre", "m, rad, rad"), roll_range_rad=pair(roll_range_rad),
                pitch_range_rad=pair(pitch_range_rad), inertia_kgm2=pair(inertia_kgm2),
                damping_nms_per_rad=pair(damping_nms_per_rad), stiffness_nm_per_rad=pair(stiffness_nm_per_rad),
                deadband_nm=pair(deadband_nm), max_rate_radps=max_rate_radps, max_accel_radps2=max_accel_radps2,
                force_limit_n=force_limit_n, duration_s=duration_s)
        except CommandError as exc:
            return commands.Reject(-1, commands.StartAssist.kind, str(exc))
        return self.send(command)

    def stop_assist(self, *, to_centre: bool = True) -> commands.Reply:
        """End the assist: coast to rest, then glide back to the centre (or stay where it came to rest); then hold."""
        return self.send(commands.StopAssist(to_centre=to_centre))

    def set_disturbance(self, forces: npt.ArrayLike) -> commands.Reply:
        """Test hook (loop started with ``LoopOptions(test_hooks=True)``, sim backend): a constant
        external force on each slider of the virtual robot [N] (zeros remove it)."""
        try:
            command = commands.SetDisturbance(forces=_vector(forces, "disturbance.forces", "N"))
        except CommandError as exc:
            return commands.Reject(-1, commands.SetDisturbance.kind, str(exc))
        return self.send(command)

    def park(self) -> commands.Reply:
        return self.send(commands.Park())

    def estop(self, cause: object = "operator") -> commands.Reply:
        """Emergency stop, never refused (any cause; viewers too).

        Writes the shared e-stop word first (the loop checks it at the start of every
        period, behind no command queue), then sends the :class:`EStop` command as well and
        returns its answer (within about a period).

        Raises:
            LoopDeadError: the loop is dead or frozen (the word is written all the same).
        """
        text = commands.estop_cause(cause)
        self.state.request_estop(text)
        return self.send(commands.EStop(cause=text))

    def reset(self) -> commands.Reply:
        return self.send(commands.Reset())

    def inject_fault(self, fault: str, *, counts: int = 200_000, channel: int = 1) -> commands.Reply:
        """Test hook (loop started with ``LoopOptions(test_hooks=True)``, else rejected): an
        encoder jump of ``counts`` on ``channel`` (``"encoder_jump"``), a card that stops
        answering (``"read"``, ``"write"``; sim backend), or neither (``"none"``)."""
        return self.send(InjectFault(fault=fault, counts=counts, channel=channel))

    def status(self, timeout: float | None = None) -> LoopStatus:
        """The loop's account of itself: state, controller, gains, files, timing summary.

        Args:
            timeout: how long to wait for the answer [s] (default: the link's).

        Raises:
            SharedStateError: no status came (the answer's reason named).
            LoopDeadError: the loop is dead or frozen.
        """
        reply = self.send(StatusQuery(), timeout)
        if not isinstance(reply, StatusReply):
            raise SharedStateError(f"status refused: {getattr(reply, 'reason', reply)}")
        self._period = reply.status.period
        return reply.status

    # -- state -----------------------------------------------------------------------------------
    @property
    def period(self) -> float:
        """The loop's control period [s] (asked once)."""
        if self._period is None:
            self._period = float(self.status().period)
        return self._period

    def snapshot_record(self) -> np.void:
        """The latest cycle's raw :data:`RECORD_DTYPE` record (consistent; the hot path).

        A live loop that is silent (starved) is given :data:`STALL_WAIT` to publish again.

        Raises:
            LoopDeadError: the loop is dead, or frozen beyond the wait.
        """
        self._await_alive(STALL_WAIT)
        return self.state.snapshot()

    def snapshot(self) -> Sample:
        """The latest cycle as a :class:`Sample` (consistent; see :mod:`server.control.link.shm`).

        After a command's answer it is a record written after the command was carried out
        (it waits for that record, at most a period), so it shows the command's effect.

        Raises:
            LoopDeadError: the loop is dead or frozen.
        """
        return Sample.from_record(self._fenced_record())

    def _fenced_record(self) -> np.void:
        """The latest raw record, written after the last command's answer (waits for it, about a period)."""
        record = self.snapshot_record()
        while int(record["index"]) < self._fence:
            time.sleep(2e-4)
            record = self.snapshot_record()
        return record

    def safety_state(self) -> SafetyState:
        """The safety state of the latest record (written after the last command's answer, as :meth:`snapshot`)."""
        return _STATES[int(self._fenced_record()["state"])]

    def reader(self, start: str = "latest") -> RingReader:
        """A reader of the full-rate history."""
        return self.state.reader(start)  # type: ignore[arg-type]

    def wait_for(self, predicate: Callable[[Sample], bool], timeout: float = 10.0, poll: float = 0.005) -> Sample:
        """Poll snapshots until ``predicate(sample)`` holds; the last sample (raises on timeout).

        Only records written after the last command's answer count (see :meth:`snapshot`),
        so a wait after a command sees its effect.

        Raises:
            TimeoutError: not within ``timeout`` [s] (the last state and loop time named).
            LoopDeadError: the loop died or froze meanwhile.
        """
        deadline = time.monotonic() + timeout
        while True:
            snap = self.snapshot()
            if predicate(snap):
                return snap
            if time.monotonic() > deadline:
                raise TimeoutError(f"condition not met within {timeout:g} s; state {snap.state.value}, "
                                   f"t = {snap.t:.3f} s")
            time.sleep(poll)

    def wait_state(self, state: SafetyState | str, timeout: float = 10.0) -> Sample:
        """Wait until the loop is in ``state``; the first sample in it."""
        want = SafetyState(state)
        return self.wait_for(lambda s: s.state is want, timeout)
