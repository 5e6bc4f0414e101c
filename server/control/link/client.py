"""Front-end side of the control loop: start or attach, command, read state, record.

::

    client = LoopClient.start(LoopOptions(name="prs3_state"))   # spawns the loop process
    client = LoopClient.attach("prs3_state")                     # or reattach to a running one
    client.home(); client.enable(); client.move_sliders(robot.home.sliders)
    reply = client.set_gains({"kp": 20000.0})                    # Ack or Reject(reason)
    snap = client.snapshot()                                     # latest record, never torn
    with client.record("run.parquet", {"controller": "pd-g"}): ...
    client.stop()                                                # SIGTERM: 0 V, amplifiers off

The client stamps the heartbeat in shared memory from a thread; if it dies or stops, the
loop parks the platform after ``heartbeat_timeout``. Trajectories are planned here (on the
front end: planning takes longer than a period) and sent as a :class:`PlannedTrajectory`;
the loop checks the plan once more before playing it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.link import commands
from server.control.link.channel import CommandClient
from server.control.link.commands import InjectFault, StatusQuery
from server.control.link.launcher import LoopProcess
from server.control.link.options import LoopOptions
from server.runs.recorder import Recorder, RunSummary
from server.control.trajectories.sources import PlannedTrajectory, SliderGoal
from server.control.safety.supervisor import SafetyState
from server.control.link.shm import DEFAULT_NAME, RingReader, SharedState
from server.control.trajectories import PointToPoint, plan
from server.errors import SharedStateError, TrajectoryError
from server.model.robot import Robot

__all__ = ["LoopClient"]

_STATES = list(SafetyState)


def _unchecked(cls: type[commands.Command], **fields: Any) -> commands.Command:
    """A command built without its own validation, for the loop to judge (see set_gains)."""
    cmd = object.__new__(cls)
    for k, v in fields.items():
        object.__setattr__(cmd, k, v)
    return cmd


class LoopClient:
    """A front end's handle on one control loop (by shared-state name).

    Args:
        name: the loop's shared-state name.
        robot: the robot (for planning); default: the default robot file.
        process: the loop process if this client spawned it.
        heartbeat_interval: beat every this often [s] from a thread (None: no thread).
        timeout: how long :meth:`send` waits for an answer [s].
    """

    def __init__(self, name: str = DEFAULT_NAME, *, robot: Robot | None = None, process: LoopProcess | None = None,
                 heartbeat_interval: float | None = 0.1, timeout: float = 5.0) -> None:
        self.name = name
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
        if heartbeat_interval is not None:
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
              startup_timeout: float = 120.0, **client_options: Any) -> LoopClient:
        """Start the loop process (:class:`~server.control.link.launcher.LoopProcess`) and attach to it.

        Raises:
            SharedStateError: the process exited, or did not get ready within ``startup_timeout`` [s].
        """
        options = options or LoopOptions()
        process = LoopProcess(options, startup_timeout=startup_timeout)
        if robot is None and options.robot_file is not None:
            from server.model import load_robot

            robot = load_robot(options.robot_file)
        return cls(options.name, robot=robot, process=process, **client_options)

    @classmethod
    def attach(cls, name: str = DEFAULT_NAME, **client_options: Any) -> LoopClient:
        """Attach to a running loop by name (e.g. after the front end restarted)."""
        return cls(name, **client_options)

    def close(self) -> None:
        """Detach; the loop keeps running (and parks if no other front end beats)."""
        self._closed.set()
        self._beating.clear()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.link.close()
        self.state.close()

    def stop(self, timeout: float = 10.0) -> int | None:
        """Stop the loop process (SIGTERM: 0 V, amplifiers off, shared state removed) and detach."""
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

    def __enter__(self) -> LoopClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- heartbeat -----------------------------------------------------------------------------
    def _beat_forever(self, interval: float) -> None:
        while not self._closed.wait(interval):
            if self._beating.is_set():
                self.state.beat()

    def heartbeat(self) -> None:
        """Beat once now."""
        self.state.beat()

    def pause_heartbeat(self, paused: bool = True) -> None:
        """Stop (or resume) the heartbeat thread's beats, as a hung front end would."""
        if paused:
            self._beating.clear()
        else:
            self._beating.set()

    # -- commands ------------------------------------------------------------------------------
    def send(self, command: commands.Command, timeout: float | None = None) -> commands.Reply:
        """Send a command and wait for its Ack or Reject (a Reject "timeout: ..." if none comes)."""
        if command.id < 0:
            command = _with_id(command, self.link.next_id())
        reply = self.link.request(command, timeout)
        # Records from the next one on show the command's effect (the loop drains after publishing).
        self._fence = self.state.written + 1
        return reply

    def home(self, method: str = "known_pose", sliders: npt.ArrayLike | None = None) -> commands.Reply:
        """Home: at the operator-confirmed known pose (default: parked) or at the hard stops."""
        if method == "known_pose":
            s = None if sliders is None else tuple(float(v) for v in np.asarray(sliders).reshape(3))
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
        items = tuple(sorted((k, v if isinstance(v, (tuple, list)) else (v, v, v)) for k, v in gains.items()))
        return self.send(_unchecked(commands.SetGains, gains=items, id=self.link.next_id()))

    def run_trajectory(self, trajectory: Any, description: str = "") -> commands.Reply:
        """Plan a task trajectory here (workspace and speed checks) and have the loop follow it.

        An unreachable or too fast trajectory is rejected with the :class:`TrajectoryError`
        message, without reaching the loop.
        """
        try:
            joint = plan(self.robot, trajectory, period=self.period)
        except TrajectoryError as exc:
            return commands.Reject(-1, "trajectory", str(exc))
        return self.send(commands.RunTrajectory(trajectory=PlannedTrajectory(joint, description), description=description))

    def move_sliders(self, goal: npt.ArrayLike, *, duration: float = 1.0, max_speed: float = 0.05) -> commands.Reply:
        """Slider-space move to ``goal`` [m] (e.g. out of the parked pose to home)."""
        g = tuple(float(v) for v in np.asarray(goal).reshape(3))
        return self.send(commands.RunTrajectory(trajectory=SliderGoal(g, duration, max_speed), description="slider move"))

    def jog(self, rates: npt.ArrayLike) -> commands.Reply:
        """Jog at (heave [m/s], roll [rad/s], pitch [rad/s]); repeat within the jog timeout to go on."""
        return self.send(commands.Jog(rates=tuple(float(v) for v in np.asarray(rates).reshape(3))))

    def stop_motion(self) -> commands.Reply:
        return self.send(commands.Stop())

    def park(self) -> commands.Reply:
        return self.send(commands.Park())

    def estop(self, cause: str = "operator") -> commands.Reply:
        return self.send(commands.EStop(cause=cause))

    def reset(self) -> commands.Reply:
        return self.send(commands.Reset())

    def inject_fault(self, fault: str, *, counts: int = 200_000, channel: int = 1) -> commands.Reply:
        """Test hook (loop started with ``LoopOptions(test_hooks=True)``, else rejected): an
        encoder jump of ``counts`` on ``channel`` (``"encoder_jump"``), a card that stops
        answering (``"read"``, ``"write"``; sim backend), or neither (``"none"``)."""
        return self.send(InjectFault(fault=fault, counts=counts, channel=channel))

    def status(self) -> dict[str, Any]:
        """The loop's state, controller, gains and timing summary (p50/p99/max per stage)."""
        reply = self.send(StatusQuery())
        if not reply.accepted:
            raise SharedStateError(f"status refused: {reply.reason}")  # type: ignore[union-attr]
        return json.loads(reply.message)  # type: ignore[union-attr]

    # -- state -----------------------------------------------------------------------------------
    @property
    def period(self) -> float:
        """The loop's control period [s] (asked once)."""
        if self._period is None:
            self._period = float(self.status()["period"])
        return self._period

    def snapshot(self) -> np.void:
        """The latest cycle's record (consistent; see :mod:`server.control.link.shm`)."""
        return self.state.snapshot()

    def safety_state(self) -> SafetyState:
        return _STATES[int(self.snapshot()["state"])]

    def reader(self, start: str = "latest") -> RingReader:
        """A reader of the full-rate history."""
        return self.state.reader(start)  # type: ignore[arg-type]

    def wait_for(self, predicate: Any, timeout: float = 10.0, poll: float = 0.005) -> np.void:
        """Poll snapshots until ``predicate(snapshot)`` holds; the last snapshot (raises on timeout).

        Only records written after the last command's answer count, so a wait after a command
        sees its effect.
        """
        deadline = time.monotonic() + timeout
        while True:
            snap = self.snapshot()
            if int(snap["index"]) >= self._fence and predicate(snap):
                return snap
            if time.monotonic() > deadline:
                raise TimeoutError(f"condition not met within {timeout:g} s; state "
                                   f"{_STATES[int(snap['state'])].value}, t = {float(snap['t']):.3f} s")
            time.sleep(poll)

    def wait_state(self, state: SafetyState | str, timeout: float = 10.0) -> np.void:
        code = SafetyState(state).code
        return self.wait_for(lambda s: int(s["state"]) == code, timeout)

    @contextlib.contextmanager
    def record(self, path: str | Path, metadata: dict[str, Any] | None = None, *,
               poll_interval: float = 0.05) -> Iterator[Recorder]:
        """Record every history sample into a run file from a thread while the block runs.

        The run's metadata starts from the loop's own account of itself (robot and model
        files, backend, period, the controller in charge and its gains, the controller and
        state names by the ids the records carry), under ``loop``; ``metadata`` (the
        trajectory, the operator's notes...) is added at the top level.
        """
        status = self.status()
        loop = {k: status.get(k) for k in ("robot_file", "model_file", "backend", "period", "controller", "gains",
                                           "controllers", "states", "source", "state")}
        recorder = Recorder(self.state, path, {"loop": loop, **(metadata or {})})
        stop = threading.Event()
        result: list[RunSummary] = []
        thread = threading.Thread(target=lambda: result.append(recorder.run(stop, poll_interval=poll_interval)),
                                  name="prs3-recorder", daemon=True)
        thread.start()
        try:
            yield recorder
        finally:
            stop.set()
            thread.join()


def _with_id(command: commands.Command, id: int) -> commands.Command:
    new = object.__new__(type(command))
    for f in dataclasses.fields(command):
        object.__setattr__(new, f.name, getattr(command, f.name))
    object.__setattr__(new, "id", id)
    return new

