"""A stalled loop (its process alive but silent) is reported, and the console carries on once it
answers again; a loop whose process is gone fails the console at once.

CI once failed a whole test module because a non-real-time loop, starved for 0.65 s beside another
console on a 2-core machine, was declared dead at its first status poll; the console now waits
``_STALL_GRACE`` [s] before it gives up on a live process.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from uuid import uuid4

import pytest

from server.console import ConsoleConfig, ConsoleRuntime
from server.console.service import _STALL_GRACE


def _console(base) -> ConsoleRuntime:
    config = ConsoleConfig(port=0, loop_name=f"t_stall_{uuid4().hex[:6]}", realtime=False, record=False,
                           token_file=str(base / "token"), data_dir=str(base / "data"), park_timeout=2.0)
    runtime = ConsoleRuntime(config, scene=False)
    try:
        runtime.wait_ready(180)
    except BaseException:
        runtime.close()
        raise
    return runtime


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleRuntime]:
    """One console for the stalls it lives through."""
    runtime = _console(tmp_path_factory.mktemp("stall"))
    try:
        yield runtime
    finally:
        runtime.close()


@pytest.fixture
def doomed(tmp_path) -> Iterator[ConsoleRuntime]:
    """A console of its own, for a test that ends its loop."""
    runtime = _console(tmp_path)
    try:
        yield runtime
    finally:
        runtime.close()


def _wait(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_a_short_stall_is_reported_and_the_console_carries_on(console: ConsoleRuntime) -> None:
    service = console.service
    assert service.client is not None
    pid = service.client.state.owner_pid
    os.kill(pid, signal.SIGSTOP)
    try:
        assert _wait(lambda: service.stalled != "", 4.0), f"not reported as stalled: {service.phase} {service.error}"
        assert service.phase == "ready"
        assert "frozen or dead" in service.stalled or "timeout" in service.stalled, service.stalled
    finally:
        os.kill(pid, signal.SIGCONT)
    assert _wait(lambda: service.stalled == "" and service.loop_status() is not None, 5.0), service.stalled
    assert service.phase == "ready", service.error


def test_a_stall_longer_than_the_grace_fails_the_console(doomed: ConsoleRuntime) -> None:
    service = doomed.service
    assert service.client is not None
    pid = service.client.state.owner_pid
    os.kill(pid, signal.SIGSTOP)
    try:
        assert _wait(lambda: service.phase == "failed", _STALL_GRACE + 3.0), service.stalled
    finally:
        os.kill(pid, signal.SIGCONT)
    assert "stalled for" in service.error and f"limit {_STALL_GRACE:g} s" in service.error, service.error


def test_a_gone_loop_fails_the_console_at_once(doomed: ConsoleRuntime) -> None:
    service = doomed.service
    assert service.client is not None
    pid = service.client.state.owner_pid
    os.kill(pid, signal.SIGKILL)
    assert _wait(lambda: service.phase == "failed", 2.0), service.stalled
    assert "is dead" in service.error and "gone" in service.error, service.error


def test_a_command_during_a_short_stall_waits_for_the_loop(console: ConsoleRuntime) -> None:
    """A command sent 0.6 s into a stall (past the 0.5 s liveness limit) is answered once the loop
    runs again 0.3 s later, instead of being refused: the client gives a live process STALL_WAIT."""
    import threading

    client = console.service.client
    assert client is not None
    pid = client.state.owner_pid
    os.kill(pid, signal.SIGSTOP)
    resume = threading.Timer(0.9, os.kill, (pid, signal.SIGCONT))
    try:
        time.sleep(0.6)
        resume.start()
        status = client.status()
        assert status.period > 0
    finally:
        resume.join()
        os.kill(pid, signal.SIGCONT)


def test_a_command_to_a_loop_silent_beyond_the_wait_is_refused(console: ConsoleRuntime) -> None:
    from server.control.link.client import STALL_WAIT
    from server.errors import LoopDeadError

    client = console.service.client
    assert client is not None
    pid = client.state.owner_pid
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(0.6)
        t0 = time.monotonic()
        with pytest.raises(LoopDeadError, match=f"still after waiting {STALL_WAIT:g} s") as err:
            client.status()
        assert err.value.alive and time.monotonic() - t0 >= STALL_WAIT
    finally:
        os.kill(pid, signal.SIGCONT)
