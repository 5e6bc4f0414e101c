"""``prs3 serve`` as a process (server.cli.serve): its two stdout lines, the token file, Ctrl-C, a taken port.

Each console runs the loop not real-time under its own loop name. Run under ``flock /tmp/prs3-rt.lock``.
The tests of ``served`` run in file order: the last one stops it.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from uuid import uuid4

import pytest

from server.control.link.channel import socket_path
from server.control.safety.supervisor import SafetyState
from server.runs import Catalog, read_run

PRS3 = Path(sys.prefix) / "bin" / "prs3"
START_LINE = 60.0
"""Longest wait for ``prs3 serve``'s first line [s] (imports and the robot's model on a busy machine)."""
READY = 180.0
"""Longest wait for the loop to be up [s] (a first start compiles kernels)."""
STOP = 60.0
"""Longest wait for ``prs3 serve`` to exit after SIGINT [s]."""


def free_port() -> int:
    """A TCP port on the loopback that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_is_free(port: int) -> bool:
    """Whether ``port`` on the loopback can be bound (as the console binds it)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


@dataclass
class Served:
    """A ``prs3 serve`` process, its stdout lines as they come, its stderr file."""

    process: subprocess.Popen[str]
    port: int
    loop_name: str
    base: Path
    lines: queue.Queue[str | None] = field(default_factory=queue.Queue)
    seen: list[str] = field(default_factory=list)
    first: dict[str, Any] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def line(self, timeout: float = START_LINE) -> str:
        """The next stdout line (without its newline); fails if the process ends first."""
        try:
            text = self.lines.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"no stdout line within {timeout:g} s; stderr: {self.stderr()}") from None
        assert text is not None, f"prs3 serve ended (exit code {self.process.poll()}); stderr: {self.stderr()}"
        self.seen.append(text)
        return text

    def stdout_rest(self) -> list[str]:
        """Every stdout line after those read, once the process has ended."""
        rest: list[str] = []
        while True:
            text = self.lines.get(timeout=10)
            if text is None:
                return rest
            rest.append(text)

    def stderr(self) -> str:
        return (self.base / "stderr").read_text(errors="replace")

    def get(self, path: str) -> tuple[int, Any]:
        """GET ``path``; (status, decoded JSON or text)."""
        with urllib.request.urlopen(self.url.rstrip("/") + path, timeout=20) as response:
            text = response.read().decode()
            try:
                return response.status, json.loads(text)
            except ValueError:
                return response.status, text

    def wait_ready(self) -> dict[str, Any]:
        deadline = time.monotonic() + READY
        while True:
            code, body = self.get("/api/status")
            assert code == 200 and body["phase"] in ("starting", "ready"), body
            if body["phase"] == "ready":
                return body
            assert time.monotonic() < deadline, f"not ready within {READY:g} s: {body['progress']}"
            time.sleep(0.2)

    def stop(self) -> int:
        """SIGINT (Ctrl-C), then its exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        return self.process.wait(timeout=STOP)


def serve(base: Path, *, port: int | None = None, env: dict[str, str] | None = None, loop_name: str | None = None,
          own_group: bool = False) -> Served:
    """Start ``prs3 serve`` on a free port (or ``port``) with its token file and data dir under ``base``."""
    base.mkdir(parents=True, exist_ok=True)
    port = free_port() if port is None else port
    name = loop_name or f"t_{uuid4().hex[:8]}"
    environ = {k: v for k, v in os.environ.items() if k != "PRS3_TOKEN"}
    environ.update(env or {})
    with open(base / "stderr", "w") as stderr:  # the process keeps its own descriptor
        process = subprocess.Popen(
            [str(PRS3), "serve", "--port", str(port), "--token-file", str(base / "token"), "--data-dir",
             str(base / "runs"), "--no-realtime", "--loop-name", name],
            stdout=subprocess.PIPE, stderr=stderr, stdin=subprocess.DEVNULL, text=True, cwd=base, env=environ,
            start_new_session=own_group)
    served = Served(process, port, name, base)

    def pump() -> None:
        assert process.stdout is not None
        for text in process.stdout:
            served.lines.put(text.rstrip("\n"))
        served.lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return served


def assert_no_loop_left(name: str) -> None:
    """No shared-memory block and no command socket of loop ``name`` remain."""
    assert not Path("/dev/shm", name).exists(), f"/dev/shm/{name} left behind"
    assert not socket_path(name).exists(), f"{socket_path(name)} left behind"


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """``prs3 serve`` with a token file; GET / and GET /api/status asked as soon as its first line is out."""
    s = serve(tmp_path_factory.mktemp("serve"))
    try:
        s.first["line"] = s.line()
        s.first["page"] = s.get("/")
        s.first["status"] = s.get("/api/status")
        s.first["where"] = s.line()
        yield s
    finally:
        if s.process.poll() is None:
            s.process.kill()
            s.process.wait(timeout=STOP)


def test_first_line_names_the_console_and_it_answers_at_once(served: Served) -> None:
    """The first stdout line is ``console: http://127.0.0.1:PORT/``; / and /api/status answer right after it."""
    assert served.first["line"] == f"console: http://127.0.0.1:{served.port}/"
    code, page = served.first["page"]
    assert code == 200 and "<html" in page.lower()
    code, status = served.first["status"]
    assert code == 200 and status["phase"] in ("starting", "ready"), status


def test_second_line_names_the_token_file_which_is_private(served: Served) -> None:
    """The second line names the token file (never the token); the file is mode 0600 and holds the token."""
    token_file = served.base / "token"
    assert served.first["where"].startswith(f"operator token: in {token_file} (mode 0600")
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
    token = token_file.read_text().strip()
    assert len(token) >= 32 and token not in served.first["where"]


def test_a_second_serve_on_the_same_port_fails_and_starts_no_loop(served: Served) -> None:
    """A second ``prs3 serve`` on a taken port exits != 0 naming the port; no loop of its name ever exists."""
    second = serve(served.base / "second", port=served.port)
    code = second.process.wait(timeout=START_LINE)
    err = second.stderr()
    assert code != 0 and f"port {served.port} on 127.0.0.1 is taken" in err and "--port" in err, err
    assert second.stdout_rest() == []
    assert "prs3.loop" not in err  # the loop process (which logs on this stderr) never ran
    assert_no_loop_left(second.loop_name)
    assert not (served.base / "second" / "runs").exists()
    assert served.get("/api/status")[0] == 200  # the first one serves on


def test_sigint_stops_cleanly_frees_the_port_and_leaves_a_readable_run(served: Served) -> None:
    """Once ready, SIGINT exits 0; stdout held exactly the two lines, no output held the token; the port is
    free, the loop's shared memory and socket gone, and the run of the motion SIGINT came in (its catalog
    row closed) reads back complete."""
    status = served.wait_ready()
    assert status["recording"] == ""  # no motion yet: no run
    assert post(served, "/api/home", {"method": "known_pose"})["accepted"]
    assert post(served, "/api/enable")["accepted"]
    deadline = time.monotonic() + 10.0
    while served.get("/api/status")[1]["loop"]["state"] != "ready":  # the brakes release first
        assert time.monotonic() < deadline, served.get("/api/status")[1]["loop"]
        time.sleep(0.05)
    assert post(served, "/api/move_home")["accepted"]
    deadline = time.monotonic() + 10.0
    while not (recording := served.get("/api/status")[1]["recording"]):
        assert time.monotonic() < deadline, "the move was not recorded"
        time.sleep(0.02)
    assert Path(recording).is_relative_to(served.base / "runs" / "runs")
    time.sleep(0.3)  # some samples into the run
    assert served.stop() == 0, served.stderr()
    assert served.stdout_rest() == []
    assert len(served.seen) == 2
    token = (served.base / "token").read_text().strip()
    assert all(token not in text for text in (*served.seen, served.stderr()))
    assert port_is_free(served.port)
    assert_no_loop_left(served.loop_name)
    run = read_run(recording)
    assert run.complete and run.samples > 0
    with Catalog(served.base / "runs") as catalog:
        entries = catalog.query()
        assert entries and recording in [e.path for e in entries]
        assert all(e.outcome != "recording" for e in entries), [(e.id, e.outcome) for e in entries]


def test_prs3_token_from_the_environment_writes_no_file(tmp_path: Path) -> None:
    """With PRS3_TOKEN set the second line names the variable, no token file is written, the token is never
    printed; SIGINT while the loop may still be starting exits 0 and leaves no loop behind."""
    token = f"env-token-{uuid4().hex}"
    s = serve(tmp_path, env={"PRS3_TOKEN": token})
    try:
        assert s.line() == f"console: http://127.0.0.1:{s.port}/"
        assert s.line() == "operator token: from the environment variable PRS3_TOKEN"
        request = urllib.request.Request(s.url + "api/status", headers={"Authorization": f"Bearer {token}"})
        with urllib.request.urlopen(request, timeout=20) as response:
            assert json.loads(response.read())["you"]["operator"] is True
        assert s.stop() == 0, s.stderr()
    finally:
        if s.process.poll() is None:
            s.process.kill()
            s.process.wait(timeout=STOP)
    assert s.stdout_rest() == [] and len(s.seen) == 2
    assert not (tmp_path / "token").exists()
    assert all(token not in text for text in (*s.seen, s.stderr()))
    assert port_is_free(s.port)
    assert_no_loop_left(s.loop_name)


def post(s: Served, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
    """POST with the operator token; the decoded answer (fails on an HTTP error)."""
    token = (s.base / "token").read_text().strip()
    request = urllib.request.Request(s.url.rstrip("/") + path, data=json.dumps(body or {}).encode(), method="POST",
                                     headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=20) as response:
            return dict(json.loads(response.read()))
    except urllib.error.HTTPError as exc:
        raise AssertionError(f"POST {path}: {exc.code} {exc.read().decode(errors='replace')}") from None


def test_ctrl_c_at_the_terminal_parks_the_platform_before_the_loop_stops(tmp_path: Path) -> None:
    """A Ctrl-C reaches the terminal's whole process group, the loop process too: the loop waits for the
    console, which parks the enabled platform first (the run file ends parked), then stops it; exit 0."""
    s = serve(tmp_path, own_group=True)
    try:
        s.line(), s.line()
        s.wait_ready()
        assert post(s, "/api/home", {"method": "known_pose"})["accepted"]
        assert post(s, "/api/enable")["accepted"]
        deadline = time.monotonic() + 10.0
        while s.get("/api/status")[1]["loop"]["state"] != "ready":  # the brakes release first
            assert time.monotonic() < deadline, s.get("/api/status")[1]["loop"]
            time.sleep(0.05)
        assert post(s, "/api/move_home")["accepted"]  # out of the parked pose, towards home
        deadline = time.monotonic() + 10.0
        while not (recording := s.get("/api/status")[1]["recording"]):  # the move's own run
            assert time.monotonic() < deadline, "the move was not recorded"
            time.sleep(0.02)
        time.sleep(0.4)  # a few centimetres up
        os.killpg(s.process.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        assert s.process.wait(timeout=STOP) == 0, s.stderr()
    finally:
        if s.process.poll() is None:
            s.process.kill()
            s.process.wait(timeout=STOP)
    assert "park at shutdown" not in s.stderr(), s.stderr()
    run = read_run(recording)
    names = [state.value for state in SafetyState]
    states = [names[int(code)] for code in run["state"]]
    assert "parking" in states, sorted(set(states))
    assert states[-1] not in ("ready", "running", "parking"), states[-1]
    with Catalog(s.base / "runs") as catalog:  # the catalog says why the move ended parked
        entry = next(e for e in catalog.query() if e.path == recording)
    assert "move to the home pose" in entry.trajectory and "park as the console stops" in entry.trajectory, entry
    assert_no_loop_left(s.loop_name)
