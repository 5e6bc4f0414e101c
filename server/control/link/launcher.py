"""Starting the control loop as an OS process of its own (:class:`LoopProcess`).

It starts ``python -m server.control.runtime.process`` (a fresh interpreter, not a fork or a
multiprocessing child: it imports only what the loop needs, not the front end's web server,
plotting or test modules) with the settings on its stdin and a pipe on which it says when it
is ready. Its environment pins the numeric libraries to one thread each (a BLAS or OpenMP
thread pool would spin on the loop's CPU and keep arenas of its own) and caps glibc's malloc
arenas. This module imports nothing of the loop itself: the front end starts it by name.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import subprocess
import sys
import time

from server.control.link.options import LoopOptions
from server.errors import SharedStateError

__all__ = ["LOOP_MODULE", "LoopProcess", "PROCESS_ENVIRONMENT"]

LOOP_MODULE = "server.control.runtime.process"
"""The module run as the loop process (``python -m``)."""

PROCESS_ENVIRONMENT = {
    "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
    "MALLOC_ARENA_MAX": "2", "PYTHONUNBUFFERED": "1",
}
"""Set in the loop process's environment (on top of the caller's)."""


class LoopProcess:
    """A running loop process (what :meth:`LoopClient.start` holds).

    Args:
        options: the loop's settings (pickled to the process's stdin).
        startup_timeout: how long to wait for it to say it is ready [s].

    Raises:
        SharedStateError: it exited, or did not get ready in time (it is killed then).
    """

    def __init__(self, options: LoopOptions, *, startup_timeout: float = 120.0) -> None:
        self.options = options
        read_fd, write_fd = os.pipe()
        env = {**os.environ, **PROCESS_ENVIRONMENT}
        try:
            self._popen = subprocess.Popen(
                [sys.executable, "-m", LOOP_MODULE, "--ready-fd", str(write_fd)],
                stdin=subprocess.PIPE, pass_fds=(write_fd,), env=env, close_fds=True)
        finally:
            os.close(write_fd)
        try:
            assert self._popen.stdin is not None
            try:
                self._popen.stdin.write(pickle.dumps(options))
                self._popen.stdin.close()
            except BrokenPipeError:  # it died at once: _wait_ready reports its exit code
                pass
            self._wait_ready(read_fd, startup_timeout)
        finally:
            os.close(read_fd)

    def _wait_ready(self, fd: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self.kill()
                raise SharedStateError(f"control loop {self.options.name!r} did not get ready within {timeout:g} s; "
                                       "killed (see its log on stderr)")
            ready, _, _ = select.select([fd], [], [], min(left, 0.5))
            if ready:
                if os.read(fd, 1):
                    return
                code = self._popen.wait(timeout=5.0)
                raise SharedStateError(f"control loop {self.options.name!r} did not start (exit code {code}); "
                                       "see its log on stderr")

    @property
    def pid(self) -> int:
        """The process id."""
        return self._popen.pid

    @property
    def exitcode(self) -> int | None:
        """Its exit code once it has ended (negative: killed by that signal), else None."""
        return self._popen.poll()

    def is_alive(self) -> bool:
        """True while the process runs."""
        return self._popen.poll() is None

    def join(self, timeout: float | None = None) -> int | None:
        """Wait up to ``timeout`` [s] for it to end; its exit code, or None if it still runs."""
        try:
            return self._popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def terminate(self) -> None:
        """SIGTERM: the loop writes 0 V, disables the amplifiers and removes its shared state."""
        if self.is_alive():
            self._popen.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL (a last resort: the shared block stays behind, for the next loop to replace)."""
        if self.is_alive():
            self._popen.kill()
            self._popen.wait()


