"""The control loop process: built, warmed, made real-time and served until SIGTERM.

:func:`main` (``python -m server.control.runtime.process``, started by
:class:`~server.control.link.launcher.LoopProcess`) turns transparent huge pages off for the
process before the big imports; :func:`serve` builds the loop, primes numba's cache in a
throw-away fork, starts the guardian that makes the outputs safe if this process dies
(:mod:`server.control.runtime.guardian`), applies the real-time settings and runs until
SIGTERM/SIGINT.
"""


from __future__ import annotations

import logging
import os
import pickle
import signal
import sys
import time
from typing import Any

from server.control.link import commands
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
    """``set()`` writes one byte to the starter's pipe and closes it."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def set(self) -> None:
        if self.fd >= 0:
            os.write(self.fd, b"1")
            os.close(self.fd)
            self.fd = -1


def _warm(options: LoopOptions, *, open_hardware: bool) -> ControlLoop:
    """Build the loop and run each of its code paths once (every law, FK, workspace, plant)."""
    robot, hw, model = _build(options)
    loop = ControlLoop(robot, hw, options, model=model)
    if open_hardware:
        loop.start()
    loop.warm_up()
    if open_hardware:
        loop.step(0.0, loop.period)
    return loop


def _prime_cache(options: LoopOptions, backend: str) -> None:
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
            _warm(options, open_hardware=sim)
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


def _build(options: LoopOptions, *, card: str | None = None) -> tuple[Robot, HardwareInterface, Any]:
    """Robot, backend and model of ``options``; ``card``: the sim backend's shared card block."""
    from server.io.homing import parked_sliders as parked
    from server.model import load_robot

    robot = load_robot(options.robot_file)
    model = None
    if options.model_file:
        from server.model.model_file import load_model

        model = load_model(options.model_file, robot.params).dynamic_model(robot.params)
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
    """Process entry point: build, apply the real-time settings, run until SIGTERM/SIGINT.

    Args:
        options: the loop's settings.
        ready: an event set once the shared state and the command socket exist.
    """
    from server.control.link.channel import CommandServer
    from server.control.runtime.realtime import configure_realtime

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from server.model.params import load_params

    _refuse_if_running(options.name)  # before anything is created: never touch a live loop's block or socket
    params = load_params(options.robot_file)  # a bad robot file is one error line, before anything else
    if options.prime_cache:
        _prime_cache(options, params.hardware.backend)
    robot, hw, model = _build(options, card=card_name(options.name))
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
    loop = ControlLoop(robot, hw, options, shm=shm, commands=server, model=model)
    server.precheck = loop.intake.precheck  # plans copied and checked on the server's plans thread
    server.slow_types = (commands.RunTrajectory, commands.SetGains)  # gains: the stability check
    signal.signal(signal.SIGTERM, loop.request_stop)
    signal.signal(signal.SIGINT, loop.request_stop)
    guardian = None
    try:
        loop.start()
        # Before the loop runs and before anything real-time: it makes the outputs safe if
        # this process dies (server.control.runtime.guardian).
        guardian = start_guardian(backend=params.hardware.backend, robot_file=options.robot_file,
                                  card=card_name(options.name))
        loop.warm_up()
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
        if options.realtime:
            report = configure_realtime(priority=options.priority, cpu=options.cpu)
            if not report.fifo:
                log.warning("real-time scheduling refused: the period will jitter more (%s)", "; ".join(report.notes))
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
