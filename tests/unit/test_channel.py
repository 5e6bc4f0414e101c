"""Command socket: private directory, peer checks, caps on connections, rates and unread answers, e-stop first."""

from __future__ import annotations

import ctypes
import os
import pickle
import socket
import stat
import struct
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.control.link import commands
from server.control.link.channel import CommandClient, CommandServer, socket_path
from server.control.link.wire import COMMAND_CODEC, REPLY_CODEC, frame_length
from server.errors import SharedStateError


class _Word:
    """Stands in for SharedState's e-stop word."""

    def __init__(self) -> None:
        self.causes: list[object] = []

    def request_estop(self, cause: object = "operator") -> int:
        self.causes.append(cause)
        return len(self.causes)


class _Loop:
    """Drains the server from a thread, as the loop does between periods (unless paused)."""

    def __init__(self, server: CommandServer, period: float = 1e-3) -> None:
        self.server, self.period = server, period
        self.handled: list[commands.Command] = []
        self.running = threading.Event()
        self.running.set()
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def handle(self, command: commands.Command) -> str | None:
        self.handled.append(command)
        return "no jogging here" if isinstance(command, commands.Jog) else None

    def _run(self) -> None:
        while not self._stop:
            if self.running.is_set():
                self.server.drain(self.handle)
            time.sleep(self.period)

    def stop(self) -> None:
        self._stop = True
        self._thread.join()


@pytest.fixture
def name() -> str:
    return f"t_{uuid.uuid4().hex[:8]}"


@pytest.fixture
def served(name: str) -> Iterator[tuple[CommandServer, _Loop, _Word]]:
    word = _Word()
    server = CommandServer(name, state=word, max_connections=8, rate=500.0, max_output=1 << 14)
    loop = _Loop(server)
    yield server, loop, word
    loop.stop()
    server.close()


def raw(server: CommandServer) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(5.0)
    sock.connect(str(server.path))
    return sock


def read_reply(sock: socket.socket) -> object:
    head = _exactly(sock, 4)
    return REPLY_CODEC.decode(_exactly(sock, frame_length(head, REPLY_CODEC.max_frame)))


def _exactly(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionResetError("closed")
        data += chunk
    return data


def wait_until(predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def test_requests_are_answered_by_id(served):
    """Accepted, rejected (with the handler's reason) and pipelined commands each get their own answer."""
    server, _, _ = served
    client = CommandClient(server.path.stem)
    assert client.request(commands.Enable(id=1)) == commands.Ack(1, "enable")
    assert client.request(commands.Jog(rates=(0.0, 0.0, 0.0), id=2)) == commands.Reject(2, "jog", "no jogging here")
    sock = raw(server)
    sock.sendall(b"".join(COMMAND_CODEC.encode(commands.Heartbeat(t=float(i), id=100 + i)) for i in range(20)))
    assert sorted(read_reply(sock).id for _ in range(20)) == list(range(100, 120))
    client.close()
    sock.close()


def test_the_socket_is_private(served):
    """The directory is 0700 and ours, the socket 0600."""
    server, _, _ = served
    d = os.stat(server.path.parent)
    assert stat.S_IMODE(d.st_mode) == 0o700 and d.st_uid == os.getuid()
    assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o600


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o705])
def test_a_shared_directory_is_refused(monkeypatch, tmp_path, mode):
    """A pre-existing socket directory with group or world access is refused, naming path, mode and owner."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    base = tmp_path / f"prs3-{os.getuid()}"
    base.mkdir()
    base.chmod(mode)
    with pytest.raises(SharedStateError, match=rf"{base}.*mode {mode:04o}, owner uid {os.getuid()}"):
        socket_path("x")


@pytest.mark.skipif(os.getuid() != 0, reason="changing a directory's owner needs root")
def test_a_directory_of_another_user_is_refused(monkeypatch, tmp_path):
    """A socket directory owned by another uid is refused even with mode 0700."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    base = tmp_path / f"prs3-{os.getuid()}"
    base.mkdir(mode=0o700)
    os.chown(base, 65534, 65534)
    with pytest.raises(SharedStateError, match="owner uid 65534"):
        socket_path("x")


def test_a_symlinked_directory_is_refused(monkeypatch, tmp_path):
    """A symlink in place of the directory is refused (lstat, not followed)."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    target = tmp_path / "elsewhere"
    target.mkdir(mode=0o700)
    (tmp_path / f"prs3-{os.getuid()}").symlink_to(target)
    with pytest.raises(SharedStateError, match="not a directory"):
        socket_path("x")


def test_a_second_server_of_the_same_name_is_refused_a_stale_socket_replaced(name):
    """While a server answers, another with its name is refused; a dead server's socket file is reused."""
    first = CommandServer(name)
    with pytest.raises(SharedStateError, match="already answers"):
        CommandServer(name)
    first.close()
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(socket_path(name)))
    stale.close()  # bound, never listening: what a killed loop leaves
    second = CommandServer(name)
    second.close()


def test_connections_beyond_the_cap_are_refused_with_a_reason(served):
    """The ninth connection of a server capped at 8 gets a rejection frame and is closed."""
    server, _, _ = served
    held = [raw(server) for _ in range(8)]
    extra = raw(server)
    reply = read_reply(extra)
    assert isinstance(reply, commands.Reject) and "too many connections" in reply.reason
    assert extra.recv(10) == b""
    assert server.refused == 1
    for s in held:
        s.close()
    assert wait_until(lambda: len(server._conns) == 0)


def test_broken_framing_closes_the_connection_others_go_on(served):
    """A length prefix beyond the cap is answered once and the connection closed; another client is served."""
    server, _, _ = served
    bad = raw(server)
    bad.sendall(struct.pack("<I", 4_000_000) + b"x" * 1000)
    reply = read_reply(bad)
    assert isinstance(reply, commands.Reject) and "framing broken" in reply.reason
    assert wait_until(lambda: bad.recv(10) == b"")
    client = CommandClient(server.path.stem)
    assert client.request(commands.Enable(id=5)).accepted
    client.close()


def test_a_pickle_payload_is_never_unpickled(served, tmp_path):
    """A __reduce__ pickle, framed or raw, runs nothing: no file appears, and the server keeps serving."""
    server, _, _ = served
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    blob = pickle.dumps(Evil())
    framed = raw(server)
    framed.sendall(struct.pack("<I", len(blob)) + blob)
    reply = read_reply(framed)
    assert isinstance(reply, commands.Reject) and "malformed command" in reply.reason
    naked = raw(server)
    naked.sendall(blob)
    time.sleep(0.2)
    assert not marker.exists()
    client = CommandClient(server.path.stem)
    assert client.request(commands.Enable(id=6)).accepted
    client.close()


def test_a_client_that_never_reads_is_dropped_not_waited_for(served):
    """Answers piling up past the output cap drop that connection; the drain never blocks meanwhile."""
    server, _, _ = served
    greedy = raw(server)
    greedy.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    frame = COMMAND_CODEC.encode(commands.Jog(rates=(0.0, 0.0, 0.0), id=1))
    try:
        for _ in range(20000):
            greedy.sendall(frame)
    except OSError:
        pass
    assert wait_until(lambda: server.dropped >= 1, 10.0)
    client = CommandClient(server.path.stem)
    assert client.request(commands.Enable(id=7)).accepted
    client.close()


def test_rates_beyond_the_limit_are_rejected_then_the_peer_dropped(name):
    """Past `rate` commands a second, commands are answered "rate limit"; a second's worth more drops the peer."""
    server = CommandServer(name, rate=50.0, max_pending=1000)
    loop = _Loop(server)
    try:
        sock = raw(server)
        sock.sendall(b"".join(COMMAND_CODEC.encode(commands.Heartbeat(t=0.0, id=i)) for i in range(90)))
        replies = [read_reply(sock) for _ in range(90)]
        limited = [r for r in replies if not r.accepted and "rate limit" in r.reason]
        assert 25 <= len(limited) <= 40
        try:
            sock.sendall(b"".join(COMMAND_CODEC.encode(commands.Heartbeat(t=0.0, id=i)) for i in range(200)))
            with pytest.raises(ConnectionResetError):
                while True:
                    read_reply(sock)
        except (BrokenPipeError, ConnectionResetError):
            pass
        sock.close()
    finally:
        loop.stop()
        server.close()


def test_an_estop_writes_the_word_at_once_even_malformed_and_when_the_loop_is_busy(served):
    """With the loop not draining, an EStop (also one with a non-UTF-8 cause) writes the word and is acknowledged."""
    server, loop, word = served
    loop.running.clear()
    client = CommandClient(server.path.stem, timeout=2.0)
    reply = client.request(commands.EStop(cause="pedal", id=3))
    assert reply.accepted and word.causes == ["pedal"]
    body = struct.pack("<HqH", COMMAND_CODEC.code(commands.EStop), 4, 2) + b"\xff\xfe"
    sock = raw(server)
    sock.sendall(struct.pack("<I", len(body)) + body)
    assert read_reply(sock).accepted and word.causes == ["pedal", "operator"]
    client.close()
    sock.close()


def test_an_estop_is_not_queued_behind_a_flood(served):
    """Pipelined commands of other clients waiting for the loop do not delay an e-stop on its own connection."""
    server, loop, word = served
    loop.running.clear()
    floods = [raw(server) for _ in range(6)]
    for s in floods:
        s.sendall(b"".join(COMMAND_CODEC.encode(commands.Heartbeat(t=0.0, id=i)) for i in range(40)))
    client = CommandClient(server.path.stem, timeout=2.0)
    assert client.request(commands.EStop(cause="flood", id=1)).accepted and word.causes == ["flood"]
    assert len(server._inbox) <= 6 * server.max_pending + 1  # the floods wait in their own sockets
    loop.running.set()
    for s in floods:
        assert sorted(read_reply(s).id for _ in range(40)) == list(range(40))
        s.close()
    client.close()


def test_plans_are_prechecked_on_their_own_thread(served):
    """A RunTrajectory goes through precheck (off the loop's thread) before it is queued; its Reject is answered."""
    server, loop, _ = served
    threads: list[str] = []

    def precheck(item):
        threads.append(threading.current_thread().name)
        return commands.Reject(item.id, item.kind, "plan refused") if item.description == "bad" else item

    server.precheck = precheck
    client = CommandClient(server.path.stem)
    plan = "prs3_plan_0123456789abcdef"
    refused = commands.Reject(1, "trajectory", "plan refused")
    assert client.request(commands.RunTrajectory(plan=plan, description="bad", id=1)) == refused
    assert client.request(commands.RunTrajectory(plan=plan, description="ok", id=2)).accepted
    assert threads == ["prs3-plans", "prs3-plans"]
    assert [c.description for c in loop.handled if isinstance(c, commands.RunTrajectory)] == ["ok"]
    client.close()


def test_a_handler_exception_becomes_a_reject(name):
    """A handler bug is answered "internal error: ..." and the server goes on."""
    server = CommandServer(name)

    def boom(command):
        raise RuntimeError("bug")

    client = CommandClient(name)
    result: list[object] = []
    t = threading.Thread(target=lambda: result.append(client.request(commands.Enable(id=9))))
    t.start()
    assert wait_until(lambda: server.drain(boom) == 1)
    t.join()
    assert result == [commands.Reject(9, "enable", "internal error: RuntimeError: bug")]
    client.close()
    server.close()


def test_a_client_times_out_and_reconnects(name):
    """No answer within the timeout is a Reject "timeout"; a dropped link is a Reject "link" and then reconnects."""
    server = CommandServer(name)
    client = CommandClient(name, timeout=0.2)
    assert client.request(commands.Enable(id=1)).reason.startswith("timeout")
    for conn in list(server._conns.values()):
        conn.sock.shutdown(socket.SHUT_RDWR)
    assert client.request(commands.Enable(id=2)).reason.startswith("link")
    loop = _Loop(server)
    assert client.request(commands.Enable(id=3)) == commands.Ack(3, "enable")
    loop.stop()
    client.close()
    server.close()


@pytest.mark.skipif(os.getuid() != 0, reason="taking another user's identity needs root")
def test_peers_of_another_user_are_refused(served):
    """A peer whose effective uid is neither the loop's nor root's is refused (SO_PEERCRED)."""
    server, _, _ = served
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: euid nobody, filesystem access still root's, so only the peer check can refuse it
        code = 1
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            os.seteuid(65534)
            libc.setfsuid(0)
            sock = raw(server)
            reply = read_reply(sock)
            code = 0 if isinstance(reply, commands.Reject) and "uid 65534" in reply.reason else 2
        except BaseException:  # reported through the exit code
            code = 3
        finally:
            os.write(w, bytes([code]))
            os._exit(code)
    os.close(w)
    result = os.read(r, 1)
    os.waitpid(pid, 0)
    os.close(r)
    assert result == b"\x00" and server.refused == 1


def test_socket_path_refuses_names_with_slashes():
    """A shared-state name that would leave the private directory is refused."""
    for bad in ("../x", "", "a/b"):
        with pytest.raises(SharedStateError, match="name"):
            socket_path(bad)
    assert isinstance(socket_path("ok"), Path)


def test_without_a_shared_block_an_estop_is_handled_before_queued_commands(name):
    """A server given no shared state puts an EStop in front of every command already waiting for the loop."""
    server = CommandServer(name)
    try:
        sock = raw(server)
        sock.sendall(b"".join(COMMAND_CODEC.encode(commands.Heartbeat(t=0.0, id=i + 1)) for i in range(5)))
        assert wait_until(lambda: len(server._inbox) == 5)
        sock.sendall(COMMAND_CODEC.encode(commands.EStop(cause="pedal", id=99)))
        assert wait_until(lambda: len(server._inbox) == 6)
        handled: list[commands.Command] = []
        server.drain(lambda c: handled.append(c))
        assert [c.id for c in handled] == [99, 1, 2, 3, 4, 5]
        sock.close()
    finally:
        server.close()
