"""The guardian: a small process that makes the outputs safe if the loop process dies.

The loop process starts it (:func:`start_guardian`) before its loop runs, keeping the only
write end of a pipe whose read end the guardian holds. However the loop process ends —
``kill -9``, a segfault in a native library, the kernel's OOM killer — the kernel closes
that write end, the guardian's read returns end-of-file, and it puts the outputs to 0 V,
the amplifiers off and the brakes on:

* ``sim``: it zeroes the simulated card's registers (:class:`~server.io.sim_card.SimCard`,
  the shared block ``"<name>_card"``), which outlive the loop process like a card's, and
  removes the block's name (whoever attached before keeps reading the safe registers).
* ``comedi``: it opens the cards afresh (:func:`server.io.comedi.make_safe`).

A loop that ends normally has already made everything safe in its own shutdown; it writes
:data:`CLEAN_EXIT` before closing the pipe and the guardian then leaves the outputs alone.
Either way the guardian exits by itself. It runs at the normal (not real-time) priority on
any CPU: its one blocking read costs nothing, and the loop's CPU is the loop's. It ignores
SIGINT and SIGTERM, so a Ctrl-C to the terminal's process group cannot take it down before
the loop it watches.

A hardware watchdog relay (README, "Real hardware") covers what the guardian cannot: a
frozen loop process that is still alive, a dead machine.
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import signal
import subprocess
import sys
import time

from server.errors import HardwareError

__all__ = ["CLEAN_EXIT", "Guardian", "main", "start_guardian"]

log = logging.getLogger("prs3.guardian")

CLEAN_EXIT = b"x"
"""Written by a loop that shut down normally, before it closes the pipe."""
_READY = b"r"


class Guardian:
    """The loop side of a running guardian: the pipe's write end and the child process."""

    def __init__(self, process: subprocess.Popen[bytes], fd: int, ready_fd: int) -> None:
        self.process = process
        self._fd = fd
        self._ready_fd = ready_fd

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Wait until the guardian watches (it imports and attaches in the meantime).

        Raises:
            HardwareError: it exited or did not get ready within ``timeout`` [s] (then killed).
        """
        fd = self._ready_fd
        if fd < 0:
            return
        self._ready_fd = -1
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
            answer = os.read(fd, 1) if ready else b""
        finally:
            os.close(fd)
        if answer != _READY:
            if self.process.poll() is None:
                self.process.kill()
                self.process.wait()
            raise HardwareError(f"guardian process did not get ready within {timeout:g} s "
                                f"(exit code {self.process.returncode}): see its log")

    @property
    def pid(self) -> int:
        return self.process.pid

    def release(self, *, timeout: float = 5.0) -> int | None:
        """The loop made everything safe and exits: tell the guardian, wait for it to end.

        Returns its exit code (None if it had not ended within ``timeout`` [s]).
        """
        if self._ready_fd >= 0:
            os.close(self._ready_fd)
            self._ready_fd = -1
        if self._fd >= 0:
            try:
                os.write(self._fd, CLEAN_EXIT)
            except OSError:  # the guardian is gone already
                pass
            os.close(self._fd)
            self._fd = -1
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            return None


def start_guardian(*, backend: str, robot_file: str | None, card: str) -> Guardian:
    """Start the guardian of this process; :meth:`Guardian.wait_ready` before the loop runs.

    Its start-up (about 1 s: it imports the backends) overlaps the loop's warm-up.

    Args:
        backend: ``"sim"`` or ``"comedi"`` (``hardware.backend``).
        robot_file: the robot file (Comedi: where the outputs are; None: the default robot).
        card: the simulated card block's name (sim).

    Raises:
        HardwareError: the guardian could not be started.
    """
    watch_r, watch_w = os.pipe()  # both close-on-exec: no other child inherits the write end
    ready_r, ready_w = os.pipe()
    args = [sys.executable, "-m", "server.control.runtime.guardian", "--watch-fd", str(watch_r),
            "--ready-fd", str(ready_w), "--backend", backend, "--card", card]
    if robot_file:
        args += ["--robot-file", str(robot_file)]
    try:
        process = subprocess.Popen(args, pass_fds=(watch_r, ready_w), stdin=subprocess.DEVNULL,
                                   start_new_session=True)  # no terminal signal reaches it
    except OSError as exc:
        for fd in (watch_r, watch_w, ready_r, ready_w):
            os.close(fd)
        raise HardwareError(f"guardian process could not start: {exc}") from exc
    os.close(watch_r)
    os.close(ready_w)
    return Guardian(process, watch_w, ready_r)


def _make_safe(backend: str, robot_file: str | None, card: object) -> None:
    if backend == "comedi":
        from server.io.comedi import make_safe
        from server.model.params import load_params

        make_safe(load_params(robot_file))
    else:
        card.make_safe()  # type: ignore[attr-defined]
        # The name goes with the dead loop (a reader that attached keeps seeing the safe
        # registers); a new loop of that name creates fresh ones.
        card.close(unlink=True)  # type: ignore[attr-defined]


def main(argv: list[str] | None = None) -> int:
    """``python -m server.control.runtime.guardian --watch-fd R --ready-fd W --backend B --card NAME``."""
    parser = argparse.ArgumentParser(prog="python -m server.control.runtime.guardian")
    parser.add_argument("--watch-fd", type=int, required=True, help="read end of the loop's pipe")
    parser.add_argument("--ready-fd", type=int, required=True, help="one byte is written here once watching")
    parser.add_argument("--backend", choices=("sim", "comedi"), required=True)
    parser.add_argument("--card", default="", help="simulated card block (sim)")
    parser.add_argument("--robot-file", default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    try:  # never real-time, whatever the parent was
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    card = None
    if args.backend == "sim":
        from server.io.sim_card import SimCard

        card = SimCard.attach(args.card)  # now: after the loop died its name may be all there is
    else:
        import server.io.comedi  # noqa: F401 - imported now, not after the loop died
    os.write(args.ready_fd, _READY)
    os.close(args.ready_fd)
    clean = False
    while True:
        try:
            data = os.read(args.watch_fd, 64)
        except InterruptedError:
            continue
        if not data:
            break
        clean = clean or CLEAN_EXIT in data
    if clean:
        return 0
    t0 = time.monotonic()
    try:
        _make_safe(args.backend, args.robot_file, card)
    except (HardwareError, OSError) as exc:
        log.error("the control loop process died and the outputs could NOT be made safe: %s", exc)
        return 1
    log.warning("the control loop process died: outputs made safe (0 V, amplifiers off, brakes on) in %.1f ms",
                (time.monotonic() - t0) * 1e3)
    return 0


if __name__ == "__main__":
    sys.exit(main())
