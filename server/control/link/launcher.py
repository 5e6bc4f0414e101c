"""Starting the control loop as an OS process of its own (:class:`LoopProcess`).

It starts ``python -m server.control.runtime.process`` (a fresh interpreter, not a fork or a
multiprocessing child: it imports only what the loop needs, not the front end's web server,
plotting or test modules) with the settings on its stdin and a pipe on which it reports its
start-up (:class:`StartupProgress` lines: which stage, how many of how many) and says when it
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
from collections.abc import Callable
from dataclasses import dataclass

from server.control.link.options import LoopOptions
from server.errors import SharedStateError

__all__ = ["LOOP_MODULE", "LoopProcess", "PROCESS_ENVIRONMENT", "READY_LINE", "StartupProgress"]

LOOP_MODULE = "server.control.runtime.process"
"""The module run as the loop process (``python -m``)."""

PROCESS_ENVIRONMENT = {
    "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
    "MALLOC_ARENA_MAX": "2", "PYTHONUNBUFFERED": "1",
}
"""Set in the loop process's environment (on top of the caller's)."""

READY_LINE = b"ready\n"
"""What the loop process writes on its start-up pipe once it runs (after any progress lines)."""


@dataclass(frozen=True)
class StartupProgress:
    """One step of the loop process's start-up, as it reports it on its start-up pipe.

    The first start on a fresh install compiles the numba kernels (about a minute on a
    2-core machine); later starts load them from numba's disk cache in about a second.

    Attributes:
        stage: short machine name of the step (``"robot"``, ``"plant"``, ``"law"``, ``"warm-up"``, …).
        done: steps finished so far, of ``total``.
        total: steps of the start-up known to the process (fixed before the first step).
        message: the step in words, for the console ("compiling the PD+G law").
        compiled: numba kernels compiled so far in the reporting process (0 once the cache is warm).
    """

    stage: str
    done: int
    total: int
    message: str
    compiled: int = 0

    def encode(self) -> bytes:
        """One line of the start-up pipe (tab-separated, shorter than PIPE_BUF: written atomically)."""
        text = "\t".join(("progress", self.stage, str(self.done), str(self.total), str(self.compiled),
                          self.message.replace("\t", " ").replace("\n", " ")))
        return text.encode()[:480] + b"\n"

    @classmethod
    def decode(cls, line: bytes) -> StartupProgress | None:
        """The progress of one pipe line, or None if the line is not a progress line."""
        parts = line.decode(errors="replace").split("\t")
        if len(parts) != 6 or parts[0] != "progress":
            return None
        try:
            return cls(parts[1], int(parts[2]), int(parts[3]), parts[5], int(parts[4]))
        except ValueError:
            return None


class LoopProcess:
    """A running loop process (what :meth:`LoopClient.start` holds).

    Args:
        options: the loop's settings (pickled to the process's stdin).
        startup_timeout: how long to wait for it to say it is ready [s].
        on_progress: called (on the caller's thread, while this constructor waits) with each
            :class:`StartupProgress` the process reports; an exception in it is not caught.

    Raises:
        SharedStateError: it exited, or did not get ready in time (it is killed then).
    """

    def __init__(self, options: LoopOptions, *, startup_timeout: float = 120.0,
                 on_progress: Callable[[StartupProgress], None] | None = None) -> None:
        self.options = options
        self._on_progress = on_progress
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
        pending = b""
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self.kill()
                raise SharedStateError(f"control loop {self.options.name!r} did not get ready within {timeout:g} s; "
                                       "killed (see its log on stderr)")
            ready, _, _ = select.select([fd], [], [], min(left, 0.5))
            if ready:
                chunk = os.read(fd, 4096)
                if chunk:
                    pending += chunk
                    *lines, pending = pending.split(b"\n")
                    for line in lines:
                        if line + b"\n" == READY_LINE:
                            return
                        progress = StartupProgress.decode(line)
                        if progress is not None and self._on_progress is not None:
                            self._on_progress(progress)
                    continue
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


