"""The control loop process: built, warmed, made real-time and served until SIGTERM.

:func:`main` (``python -m server.control.runtime.process``, started by
:class:`~server.control.link.launcher.LoopProcess`) turns transparent huge pages off for the
process before the big imports; :func:`serve` builds the loop, primes numba's cache in a
throw-away fork, starts the guardian that makes the outputs safe if this process dies
(:mod:`server.control.runtime.guardian`), applies the real-time settings and runs until
SIGTERM/SIGINT.
"""


from __future__ import annotations

import contextlib
import logging
import os
import pickle
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from server.control.link import commands
from server.control.link.launcher import READY_LINE, StartupProgress
from server.control.link.options import LoopOptions
from server.control.link.shm import SharedState
from server.control.runtime.guardian import start_guardian
from server.control.runtime.loop import ControlLoop
from server.control.runtime.realtime import (
    disable_transparent_hugepages,
    numba_cache_counts,
    release_code_pages,
    resident_memory,
)
from server.control.runtime.timing import TimingStats
from server.errors import Prs3Error, SharedStateError
from server.io.hardware import HardwareInterface
from server.io.sim_card import card_name
from server.model.robot import Robot

__all__ = ["main", "serve"]

log = logging.getLogger("prs3.loop")

class _ReadyPipe:
    """The start-up pipe to the starter (:class:`~server.control.link.launcher.LoopProcess`):
    progress lines while the process builds, then :data:`READY_LINE`, then closed.

    Each line is one ``write`` shorter than PIPE_BUF, so the cache-priming fork (which inherits
    the descriptor) and this process can both report without tearing each other's lines. While
    a step runs, a thread repeats it every ``tick`` seconds with the number of kernels compiled
    so far (the first start spends most of a minute compiling inside one step).
    """

    def __init__(self, fd: int, *, tick: float = 1.0) -> None:
        self.fd = fd
        self.done = 0
        self.total = 1
        self.tick = tick
        self._last: tuple[str, str] | None = None
        self._ticker_pid = 0
        self._finished = threading.Event()

    def _write(self, stage: str, message: str, done: int) -> None:
        if self.fd >= 0:
            step = StartupProgress(stage, min(done, self.total), self.total, message, numba_cache_counts()[1])
            with contextlib.suppress(OSError):  # a starter that has gone: the loop starts anyway
                os.write(self.fd, step.encode())

    def _repeat(self) -> None:
        while not self._finished.wait(self.tick):
            last, done = self._last, self.done - 1
            if last is not None:
                self._write(*last, done)

    def progress(self, stage: str, message: str, *, total: int | None = None) -> None:
        """Report the start of one more step (``total``: the number of steps, once known)."""
        if total is not None:
            self.total = max(total, 1)
        self._write(stage, message, self.done)
        self._last = (stage, message)
        self.done += 1
        if self._ticker_pid != os.getpid():  # one ticker per process (a fork has none of its parent's)
            self._ticker_pid = os.getpid()
            threading.Thread(target=self._repeat, name="startup-progress", daemon=True).start()

    def set(self) -> None:
        self._finished.set()
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.write(self.fd, READY_LINE)
            os.close(self.fd)
            self.fd = -1


def _no_report(stage: str, message: str, *, total: int | None = None) -> None:
    """The start-up report of a process nobody waits for."""


_START_STEPS = 4
"""Start-up steps besides the loop's warm-up: the robot file, the plant, the loop, real-time."""


def _warm(options: LoopOptions, *, open_hardware: bool, report: Callable[..., None] = _no_report) -> ControlLoop:
    """Build the loop and run each of its code paths once (every law, FK, workspace, plant)."""
    robot, hw, model = _build(options, report=report)
    loop = ControlLoop(robot, hw, options, model=model)
    if open_hardware:
        loop.start()
    loop.warm_up(report)
    if open_hardware:
        loop.step(0.0, loop.period)
    return loop


def _prime_cache(options: LoopOptions, backend: str, report: Callable[..., None] = _no_report) -> None:
    """Warm numba's disk cache in a forked child (see :attr:`LoopOptions.prime_cache`).

    Forked before this process has built anything, so the child shares the imported modules
    and compiles whatever the cache lacks; its memory goes with it. A real card is never
    opened by the child (the loop opens it once, itself).
    """
    if not hasattr(os, "fork"):
        return
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # child: compile into the cache, then leave without any cleanup of the parent's
        code = 1
        try:
            sim = backend != "comedi"
            _warm(options, open_hardware=sim, report=report)
            code = 0 if numba_cache_counts()[1] == 0 else 3
        except BaseException:  # the parent builds again and reports the error
            code = 2
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    if code == 3:
        log.info("numba cache was stale: kernels compiled into it in %.1f s by a throw-away process",
                 time.monotonic() - t0)
    elif code != 0:
        log.warning("numba cache priming process exited with %d; the loop builds on its own", code)


def _build(options: LoopOptions, *, card: str | None = None,
           report: Callable[..., None] = _no_report) -> tuple[Robot, HardwareInterface, Any]:
    """Robot, backend and model of ``options``; ``card``: the sim backend's shared card block."""
    from server.io.homing import parked_sliders as parked
    from server.model import load_robot

    report("robot", "loading the robot model (kinematics)")
    robot = load_robot(options.robot_file)
    model = None
    if options.model_file:
        from server.model.model_file import load_model

        model = load_model(options.model_file, robot.params).dynamic_model(robot.params)
    report("plant", "opening the Comedi cards" if robot.params.hardware.backend == "comedi"
           else "building the virtual robot (dynamics and simulator)")
    if robot.params.hardware.backend == "comedi":
        from server.io.comedi import ComediHardware

        hw: HardwareInterface = ComediHardware(robot.params)
    else:
        from server.io.sim import SimHardware

        start = options.sim_start if options.sim_start is not None else parked(robot.params)
        hw = SimHardware(robot.params, seed=options.sim_seed, start=start, card=card, **options.sim_options)
    return robot, hw, model


def _refuse_if_running(name: str) -> None:
    """One loop per name: raise if a live process owns the shared state ``name`` (a block
    left by a dead one is replaced later, by :meth:`SharedState.create`).

    Raises:
        SharedStateError: "loop 'x' already runs as pid N".
    """
    try:
        state = SharedState.attach(name)
    except SharedStateError:
        return  # no block, or a foreign one: create() decides
    try:
        pid = state.owner_pid
    finally:
        state.close()
    if pid == os.getpid():
        return
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return
    except PermissionError:
        pass
    raise SharedStateError(f"loop {name!r} already runs as pid {pid}")


def serve(options: LoopOptions, *, ready: Any = None) -> int:
    """Process entry point: build, apply the real-time settings, run until SIGTERM (or SIGINT
    when no front end started it: ``ready`` None).

    Args:
        options: the loop's settings.
        ready: an event set once the shared state and the command socket exist.
    """
    from server.control.link.channel import CommandServer
    from server.control.registry import available_controllers
    from server.control.runtime.realtime import configure_realtime

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from server.model.params import load_params

    _refuse_if_running(options.name)  # before anything is created: never touch a live loop's block or socket
    params = load_params(options.robot_file)  # a bad robot file is one error line, before anything else
    if ready is not None:  # the number of steps is known before the first: the laws are counted, not built
        ready.total = _START_STEPS + len(available_controllers(options.controller_files)) + 3
    if options.prime_cache:
        # the fork compiles and reports; this process then loads the kernels from the cache
        _prime_cache(options, params.hardware.backend, ready.progress if ready is not None else _no_report)
        if ready is not None:
            ready.done = ready.total - 2  # the fork's steps; the loop and real-time remain
    report = ready.progress if ready is not None and not options.prime_cache else _no_report
    robot, hw, model = _build(options, card=card_name(options.name), report=report)
    # The socket first: it refuses to start while a loop of this name answers on it, before
    # the shared block of that loop is touched.
    server = CommandServer(options.name)
    try:
        shm = SharedState.create(options.name, capacity=options.capacity, replace=options.replace_stale)
    except BaseException:
        server.close()
        raise
    server.state = shm  # an EStop frame writes the block's e-stop word at once
    shm.prefault()
    if ready is not None:
        ready.progress("loop", "starting the control loop")
    loop = ControlLoop(robot, hw, options, shm=shm, commands=server, model=model)
    if ready is not None:  # started by a front end: stop once it is gone for good (LoopOptions.orphan_timeout)
        loop.starter_pid = os.getppid()
    server.precheck = loop.intake.precheck  # plans copied and checked on the server's plans thread
    server.slow_types = (commands.RunTrajectory, commands.SetGains)  # gains: the stability check
    signal.signal(signal.SIGTERM, loop.request_stop)
    # Started by a front end (a start-up pipe): a Ctrl-C at the terminal reaches the whole process
    # group, and the front end must park the platform before it stops this process (SIGTERM).
    # Run by hand, Ctrl-C stops it like SIGTERM.
    signal.signal(signal.SIGINT, signal.SIG_IGN if ready is not None else loop.request_stop)
    guardian = None
    try:
        loop.start()
        # Before the loop runs and before anything real-time: it makes the outputs safe if
        # this process dies (server.control.runtime.guardian).
        guardian = start_guardian(backend=params.hardware.backend, robot_file=options.robot_file,
                                  card=card_name(options.name))
        loop.warm_up(report)
        released = release_code_pages()  # start-up's code (LLVM linking the kernels) leaves
        loop.warm_up()
        loop.step(0.0, loop.period)  # warm every path once (again) before the deadlines start
        log.info("start-up code pages released: %.1f MB", released)
        loop.timing = TimingStats()
        hits, compiled = numba_cache_counts()
        warm = resident_memory()
        loop.startup = {"numba_cache_hits": hits, "numba_compiled": compiled, "rss_mb_warm": warm["rss"],
                        "anon_mb_warm": warm["anon"]}
        (log.warning if compiled else log.info)(
            "numba: %d kernel(s) loaded from the disk cache, %d compiled in this process; resident %.1f MB",
            hits, compiled, loop.startup["rss_mb_warm"])
        if ready is not None:
            ready.progress("realtime", "real-time settings and the guardian")
        if options.realtime:
            settings = configure_realtime(priority=options.priority, cpu=options.cpu)
            if not settings.fifo:
                log.warning("real-time scheduling refused: the period will jitter more (%s)",
                            "; ".join(settings.notes))
            else:
                helpers = max(1, options.priority - 1)
                if server.set_thread_policy(helpers, os.sched_getaffinity(0)):
                    log.info("realtime: command threads SCHED_FIFO priority %d on the loop's CPU", helpers)
                # A thread waiting for the GIL asks its holder to drop it after this long (5 ms by
                # default): the longest the loop waits on a command thread running Python code.
                sys.setswitchinterval(2e-4)
        log.info("control loop %r running at %g Hz (pid %d)", options.name, 1.0 / loop.period, os.getpid())
        guardian.wait_ready()
        if ready is not None:
            ready.set()
        loop.run()
        log.info("control loop %r stopping: %s", options.name, loop.timing.summary())
    finally:
        loop.shutdown()
        if guardian is not None:
            guardian.release()  # everything is safe already: it leaves the outputs alone and exits
        server.close()
        shm.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m server.control.runtime.process --ready-fd N``: settings on stdin (pickled LoopOptions)."""
    import argparse

    disable_transparent_hugepages()
    parser = argparse.ArgumentParser(prog="python -m server.control.runtime.process")
    parser.add_argument("--ready-fd", type=int, default=-1, help="pipe to write one byte to once ready")
    args = parser.parse_args(argv)
    options = pickle.loads(sys.stdin.buffer.read())
    if not isinstance(options, LoopOptions):
        raise SystemExit(f"stdin: expected pickled LoopOptions, got {type(options).__name__}")
    try:
        return serve(options, ready=_ReadyPipe(args.ready_fd) if args.ready_fd >= 0 else None)
    except Prs3Error as exc:  # a bad robot or model file, a card that cannot be opened: one line
        log.error("control loop %r not started: %s", options.name, exc)
        return 1


if __name__ == "__main__":
    sys.exit(main())
