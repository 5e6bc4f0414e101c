"""The real loop process against a hostile command socket: nothing runs, stalls, blocks or grows; e-stop first."""

from __future__ import annotations

import os
import pickle
import socket
import stat
import struct
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from server.control.link import commands
from server.control.link.channel import socket_path
from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
from server.control.link.wire import COMMAND_CODEC, REPLY_CODEC, frame_length
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import MultiSine, SineComponent
from server.errors import SharedStateError
from server.model import load_robot

ROBOT = load_robot()
HOME = ROBOT.home.sliders
MAX_PERIOD = 10e-3
"""No period of the loop may stretch beyond this under any abuse [s]: the stalls this file guards
against were 18-135 ms; a quiet loop on a shared 2-core machine already shows 4-6 ms now and then."""
MACHINE_MARGIN = 2e-3
"""On a machine whose quiet loop already stalls beyond MAX_PERIOD (a loaded CI runner: 10.2 ms at
rest), the abuse may not stretch a period more than this beyond the quiet loop's longest [s]."""
QUIET_BEFORE = 3000
"""Records before the abuse that show what the machine does to a quiet loop (3 s at 1 kHz)."""
FAULTS = {SafetyState.FAULT.code, SafetyState.ESTOP.code}


@pytest.fixture(scope="module")
def client():
    c = LoopClient.start(LoopOptions(name=f"t_{uuid.uuid4().hex[:8]}", heartbeat_timeout=2.0, park_speed=0.05,
                                     park_accel=0.5))
    yield c
    c.stop()


def ok(reply):
    assert reply.accepted, reply
    return reply


def records_since(c: LoopClient, start: int) -> np.ndarray:
    return c.state.reader(start).drain()


def assert_kept_its_period(c: LoopClient, start: int) -> None:
    """Every period since record ``start`` was short and none was spent in fault or e-stop.

    Short: below MAX_PERIOD, or, where the machine itself stalls the quiet loop longer (the
    QUIET_BEFORE records before ``start``), by at most MACHINE_MARGIN beyond its longest stall.
    """
    rec = records_since(c, start)
    assert len(rec) > 50
    quiet = c.state.reader(max(1, start - QUIET_BEFORE)).drain(max_records=min(start - 1, QUIET_BEFORE))
    background = float(quiet["period"][1:].max()) if len(quiet) > 1 else 0.0
    bound = max(MAX_PERIOD, background + MACHINE_MARGIN)
    longest = float(rec["period"][1:].max())
    assert longest < bound, (f"longest period {longest * 1e3:.2f} ms, bound {bound * 1e3:.2f} ms (the quiet "
                             f"loop's longest before: {background * 1e3:.2f} ms)")
    assert not set(np.unique(rec["state"]).tolist()) & FAULTS


def connect(c: LoopClient) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(5.0)
    for _ in range(5000):
        try:
            sock.connect(str(socket_path(c.name)))
            return sock
        except BlockingIOError:  # listen backlog full for a moment: the loop's thread accepts (and refuses) fast
            time.sleep(1e-3)
    raise AssertionError("could not connect within 5 s")


def read_reply(sock: socket.socket):
    data = b""
    while len(data) < 4:
        chunk = sock.recv(4 - len(data))
        if not chunk:
            return None
        data += chunk
    n = frame_length(data, REPLY_CODEC.max_frame)
    body = b""
    while len(body) < n:
        body += sock.recv(n - len(body))
    return REPLY_CODEC.decode(body)


def tasks(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/task"))


def anonymous_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("RssAnon:"):
                return int(line.split()[1])
    raise AssertionError("no RssAnon")


def to_ready_at_home(c: LoopClient) -> None:
    if c.safety_state() in (SafetyState.FAULT, SafetyState.ESTOP):
        deadline = time.monotonic() + 10.0
        while not c.reset().accepted and time.monotonic() < deadline:  # a category-1 stop brakes first
            time.sleep(0.1)
    if c.safety_state() is SafetyState.IDLE:
        if not c.status().homed:
            ok(c.home())
        ok(c.enable())
    ok(c.move_sliders(HOME, duration=0.5, max_speed=0.1))
    c.wait_state("ready", 10)


def test_a_pickle_payload_runs_nothing_in_the_loop_process(client, tmp_path):
    """A __reduce__ pickle, framed or raw, is refused; the file it would create never appears."""
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    blob = pickle.dumps(Evil())
    start = client.state.written
    framed = connect(client)
    framed.sendall(struct.pack("<I", len(blob)) + blob)
    reply = read_reply(framed)
    assert reply is not None and not reply.accepted and "malformed command" in reply.reason
    raw = connect(client)
    raw.sendall(blob)  # its first 4 bytes read as a length beyond the cap: the connection is closed
    assert read_reply(raw).reason.startswith("framing broken")
    time.sleep(0.3)
    assert not marker.exists()
    assert client.safety_state() not in (SafetyState.FAULT, SafetyState.ESTOP)
    assert_kept_its_period(client, start)


def test_four_megabyte_frames_close_the_connection_and_the_loop_keeps_its_period(client):
    """Frames announcing or carrying 4 MB are refused and their connections closed, the loop unaffected."""
    start = client.state.written
    for _ in range(4):
        sock = connect(client)
        try:
            sock.sendall(struct.pack("<I", 4 << 20) + os.urandom(4 << 20))
        except (BrokenPipeError, ConnectionResetError):
            pass
        sock.close()
    time.sleep(0.2)
    ok(client.send(commands.Heartbeat(t=0.0)))
    assert_kept_its_period(client, start)


def test_a_thousand_idle_connections_are_capped_and_threads_and_memory_stay_flat(client):
    """1 000 idle connections: at most 64 kept, the rest refused; the loop process gains no thread, little memory."""
    pid = client.state.owner_pid
    threads0, anon0 = tasks(pid), anonymous_kb(pid)
    start = client.state.written
    socks = [connect(client) for _ in range(1000)]
    time.sleep(0.5)
    refused = 0
    for s in socks:
        s.settimeout(0.0)
        try:
            refused += 1 if s.recv(1 << 12) else 0
        except BlockingIOError:
            pass
    assert 1000 - 64 <= refused <= 1000 - 63  # the client's own link holds one of the 64
    assert tasks(pid) == threads0
    assert anonymous_kb(pid) - anon0 < 4096
    ok(client.send(commands.Heartbeat(t=0.0)))  # the operator's link still works
    for s in socks:
        s.close()
    assert_kept_its_period(client, start)


def test_a_client_that_never_reads_its_answers_is_dropped_and_the_loop_runs(client):
    """A front end sending thousands of commands unread: dropped, never waited for; the loop keeps its period."""
    start = client.state.written
    greedy = connect(client)
    greedy.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    greedy.settimeout(2.0)
    frame = COMMAND_CODEC.encode(commands.StatusQuery(id=1))  # the biggest answer there is
    sent = 0
    try:
        for _ in range(20000):
            greedy.sendall(frame)
            sent += 1
    except OSError:
        pass
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            greedy.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if greedy.recv(1 << 20) == b"":
                break
        except (ConnectionResetError, TimeoutError):
            break
    ok(client.send(commands.Heartbeat(t=0.0)))
    assert_kept_its_period(client, start)


def test_a_world_writable_socket_directory_refuses_to_start_the_loop(monkeypatch, tmp_path):
    """With a group- and world-writable prs3-<uid> directory the loop does not start and creates no socket there."""
    base = tmp_path / f"prs3-{os.getuid()}"
    base.mkdir()
    base.chmod(0o777)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    with pytest.raises(SharedStateError, match="did not start"):
        LoopClient.start(LoopOptions(name=f"t_{uuid.uuid4().hex[:8]}", prime_cache=False, realtime=False))
    assert list(base.iterdir()) == [] and stat.S_IMODE(os.stat(base).st_mode) == 0o777


def test_a_five_minute_plan_is_checked_without_stretching_a_period(client):
    """A 5-minute plan (300 001 samples) crosses in shared memory and is checked while the loop holds its period."""
    to_ready_at_home(client)
    sines = MultiSine((0.45, 0.0, 0.0), [SineComponent("heave", 0.005, 0.3), SineComponent("roll", 0.02, 0.2)],
                      duration=300.0, fade=1.0)
    start = client.state.written
    ok(client.run_trajectory(sines, "five minutes"))
    client.wait_state("running", 2)
    time.sleep(0.3)
    ok(client.stop_motion())
    client.wait_state("ready", 5)
    assert not list(Path("/dev/shm").glob("prs3_plan_*"))
    assert_kept_its_period(client, start)


def test_an_estop_under_a_flood_of_heartbeats_latches_within_three_periods(client):
    """250 clients x 40 pipelined heartbeats: the operator's e-stop still latches within 3 periods of its request."""
    to_ready_at_home(client)
    frames = b"".join(COMMAND_CODEC.encode(commands.Heartbeat(t=0.0, id=i + 1)) for i in range(40))
    flood = []
    for _ in range(250):
        s = connect(client)
        s.settimeout(0.0)
        try:
            s.sendall(frames)
        except OSError:
            pass
        flood.append(s)
    time.sleep(0.05)
    asked = client.state.written
    ok(client.estop("flood"))
    client.wait_state("estop", 1)
    rec = records_since(client, asked)
    latched = int(np.flatnonzero(rec["state"] == SafetyState.ESTOP.code)[0])
    assert latched <= 3, f"e-stop latched {latched} periods after it was asked for"
    for s in flood:
        s.close()
