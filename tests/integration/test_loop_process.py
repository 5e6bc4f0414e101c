"""The control loop as its own OS process on the sim backend, driven through LoopClient."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import PointToPoint
from server.errors import ConfigError, SharedStateError
from server.model import load_robot
from server.runs import read_run, record

ROBOT = load_robot()
HOME = ROBOT.home.sliders


def ok(reply):
    assert reply.accepted, reply
    return reply


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    # Category 0 and no brakes: after a fault the platform sinks onto its stops, where these tests
    # home it again (known pose: parked). Category 1 with brakes: tests/integration/test_guardian.py.
    # The extra loops some tests start while this one runs are not real-time (realtime=False) unless
    # the test needs it: several SCHED_FIFO loops spinning on one CPU can pass the kernel's real-time
    # budget (sched_rt_runtime_us, 95 % of a second), which then stops them all for the rest of the
    # second: a 50 ms stall and a watchdog fault in whichever test runs then.
    from server.model.params import default_robot_path

    text = default_robot_path().read_text()
    for old, new in (("estop_category = 1", "estop_category = 0"), ("fault_category = 1", "fault_category = 0"),
                     ("holding_brakes = true", "holding_brakes = false")):
        assert old in text
        text = text.replace(old, new)
    robot = tmp_path_factory.mktemp("robot") / "category0.toml"
    robot.write_text(text)
    c = LoopClient.start(LoopOptions(name=f"prs3_t{os.getpid()}", robot_file=str(robot), heartbeat_timeout=0.5,
                                     park_speed=0.05, park_accel=0.5, test_hooks=True))
    yield c
    c.stop()


def to_ready_at_home(c: LoopClient) -> None:
    if c.safety_state() in (SafetyState.FAULT, SafetyState.ESTOP):
        ok(c.reset())
    if c.safety_state() is SafetyState.IDLE:
        if not c.status().homed:
            ok(c.home())
        ok(c.enable())
    ok(c.move_sliders(HOME, duration=0.5, max_speed=0.1))
    c.wait_state("ready", 10)


def test_full_session_through_the_process(client):
    """Home, move, trajectory, bumpless switch, gains, jog, e-stop, reset: each acknowledged and done."""
    to_ready_at_home(client)
    ok(client.run_trajectory(PointToPoint((0.45, 0.0, 0.0), (0.47, 0.04, 0.0), 0.6)))
    ok(client.select_controller("paden-panja"))
    client.wait_state("ready", 5)
    assert abs(client.snapshot().pose[1] - 0.04) < 5e-3
    ok(client.set_gains({"kp": 20000.0}))
    assert client.status().gains["kp"] == (20000.0,) * 3
    ok(client.jog((0.004, 0.0, 0.0)))
    client.wait_state("running", 2)
    ok(client.estop())
    client.wait_state("estop", 1)
    snap = _stopped(client)  # the default robot stops in category 1: braked to rest, then 0 V
    assert snap.volts == (0.0, 0.0, 0.0)
    assert not client.enable().accepted
    ok(client.reset())
    assert client.status().state is SafetyState.IDLE


def test_nan_gain_and_bad_trajectory_are_rejected_with_reasons(client):
    """NaN gain: InvalidGain message with gain and unit; unreachable trajectory: TrajectoryError message."""
    to_ready_at_home(client)
    reply = client.set_gains({"kp": math.nan})
    assert not reply.accepted and "'kp' [N/m]" in reply.reason and "finite" in reply.reason
    reply = client.run_trajectory(PointToPoint((0.45, 0.0, 0.0), (0.45, 0.6, 0.0), 1.0))
    assert not reply.accepted and "leaves the workspace" in reply.reason
    assert client.safety_state() is SafetyState.READY


def test_long_planned_trajectory_is_checked_off_the_loop_thread_and_unplanned_ones_refused(client):
    """A 120 s multi-sine (120 001 samples, planned on the front end): the loop's receiving thread
    checks every sample and the loop plays it without a fault. A task trajectory sent unplanned
    is refused with the reason (planning is the front end's work)."""
    from server.control.link import commands
    from server.control.trajectories import MultiSine, SineComponent

    to_ready_at_home(client)
    home = (0.45, 0.0, 0.0)
    sines = MultiSine(home, [SineComponent("heave", 0.005, 0.3), SineComponent("roll", 0.02, 0.2)],
                      duration=120.0, fade=1.0)
    ok(client.run_trajectory(sines, "long"))
    client.wait_state("running", 2)
    time.sleep(1.0)
    assert client.safety_state() is SafetyState.RUNNING, client.status().cause
    ok(client.stop_motion())
    client.wait_state("ready", 5)
    reply = client.send(commands.RunTrajectory(trajectory=PointToPoint(home, (0.46, 0.0, 0.0), 1.0)))
    assert not reply.accepted and "not planned" in reply.reason and "LoopClient.run_trajectory" in reply.reason


def test_snapshots_are_never_torn_under_concurrent_reads(client):
    """Snapshots read from three threads each equal the ring record of their index (no torn copy)."""
    bad, seen = [], []

    def read() -> None:
        ring, cap = client.state._ring, client.state.capacity
        for _ in range(3000):
            snap = client.snapshot_record()
            i = int(snap["index"])
            rec = ring[i % cap].copy()
            if int(rec["index"]) == i and rec.tobytes() != snap.tobytes():
                bad.append(i)
            seen.append(i)

    threads = [threading.Thread(target=read) for _ in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not bad and len(set(seen)) > 100


def test_loop_process_loads_its_kernels_from_the_cache_and_its_own_memory_stays_flat(client):
    """The loop compiled nothing itself (a forked child primed numba's cache), and after a full session its
    anonymous memory (heap, stacks: ours) grew by less than 8 MB since warm-up. The resident total depends on
    the page cache (a freshly installed library is resident about twice as much): `prs3 bench loop` reports it."""
    status = client.status()
    assert status.startup.numba_cache_hits > 0 and status.startup.numba_compiled == 0, status.startup
    # after a full session (moves, trajectories, switches, jog, e-stop): nothing compiled or loaded late
    assert (status.numba.cache_hits, status.numba.compiled) == (status.startup.numba_cache_hits, 0), status.numba
    growth = status.memory.anon - status.startup.anon_mb_warm
    assert growth < 8.0, (growth, status.memory, status.startup, _largest_mappings(client.process.pid))


def _largest_mappings(pid: int, n: int = 12) -> list[tuple[str, float]]:
    """The mappings with the most resident memory [MB] (for a failure message)."""
    rss: dict[str, float] = {}
    name = "?"
    with open(f"/proc/{pid}/smaps") as f:
        for line in f:
            parts = line.split()
            if parts[0] == "Rss:":
                rss[name] = rss.get(name, 0.0) + int(parts[1]) / 1024.0
            elif not parts[0].endswith(":"):
                name = parts[5] if len(parts) > 5 else "[anon]"
    return sorted(rss.items(), key=lambda kv: -kv[1])[:n]


def _stopped(c: LoopClient, seconds: float = 2.0):
    """The first snapshot with 0 V out after a stop (category 1 brakes under power first)."""
    deadline = time.monotonic() + seconds
    snap = c.snapshot()
    while snap.volts != (0.0, 0.0, 0.0) and time.monotonic() < deadline:
        time.sleep(0.005)
        snap = c.snapshot()
    return snap


def _settled_on_the_stops(c: LoopClient) -> None:
    """With 0 V the platform sinks onto its lower stops; wait until the sliders stop moving."""
    last = np.array(c.snapshot().sliders)
    for _ in range(40):
        time.sleep(0.1)
        now = np.array(c.snapshot().sliders)
        if np.abs(now - last).max() < 1e-6:
            return
        last = now


def test_encoder_glitch_in_the_process_faults_with_zero_volts_in_that_period(client):
    """A count jump injected into the running process: the record of the very period that reads it
    is already in fault with 0 V out (history ring, every period)."""
    to_ready_at_home(client)
    reader = client.reader("latest")
    reader.drain()
    ok(client.inject_fault("encoder_jump", counts=200_000, channel=1))
    client.wait_state("fault", 2)
    try:
        time.sleep(0.05)
        rec = reader.drain()
        jump = np.flatnonzero(np.abs(np.diff(rec["sliders"][:, 1])) > 0.01)
        assert jump.size, "the injected jump never showed in the records"
        k = int(jump[0]) + 1
        assert int(rec["state"][k - 1]) == SafetyState.READY.code and np.any(rec["volts"][k - 1] != 0.0)
        assert int(rec["state"][k]) == SafetyState.FAULT.code, "not in fault in the period that read the jump"
        assert np.all(rec["volts"][k] == 0.0)
        assert np.all(np.diff(rec["index"].astype(np.int64)) == 1)
        assert client.status().cause == "encoder_jump"
    finally:
        ok(client.inject_fault("none"))
    _settled_on_the_stops(client)
    ok(client.reset())


def _dead_card(c: LoopClient, kind: str) -> None:
    ok(c.inject_fault(kind))
    snap = c.wait_state("fault", 2)
    assert c.status().cause == "hardware" and snap.volts == (0.0, 0.0, 0.0)
    i0 = c.snapshot().index
    time.sleep(0.3)
    assert c.process.is_alive() and c.snapshot().index > i0 + 150  # still cycling, still publishing
    assert c.safety_state() is SafetyState.FAULT
    assert not c.reset().accepted  # the card is still dead


def test_dead_counter_card_in_the_process_faults_and_the_loop_runs_on(client):
    """Reads fail: fault (cause hardware), 0 V, the process lives and keeps publishing; reset is
    refused while the card is dead and reconfigures it once it answers again."""
    to_ready_at_home(client)
    try:
        _dead_card(client, "read")
    finally:
        ok(client.inject_fault("none"))
    _settled_on_the_stops(client)
    ok(client.reset())
    client.wait_state("idle", 1)


def test_dead_dac_card_in_the_process_faults_and_the_loop_runs_on():
    """Writes fail (0 V cannot even be written): fault, the process lives and publishes; the card is
    finalized, so reset says to restart the loop. Its own process: this loop cannot be reused."""
    c = LoopClient.start(LoopOptions(name=f"prs3_tw{os.getpid()}", heartbeat_timeout=math.inf, test_hooks=True))
    try:
        ok(c.home())
        ok(c.enable())
        c.wait_state("ready", 2)
        _dead_card(c, "write")
        ok(c.inject_fault("none"))
        reply = c.reset()
        assert not reply.accepted and "restart the loop" in reply.reason
    finally:
        assert c.stop() == 0


def test_recorder_loses_no_sample_over_20_seconds(client, tmp_path):
    """The front end records 20 s at 1 kHz while the loop runs: every index once, none lost."""
    to_ready_at_home(client)
    path = tmp_path / "run.parquet"
    in_charge = client.status().controller
    start = client.snapshot().index
    with record(client, path, {"trajectory": "hold", "operator": "test"}) as rec:
        # the recorder thread starts from the latest record a moment after `start`: a little margin
        client.wait_for(lambda s: s.index > start + 20_500, timeout=40)
    run = read_run(path)
    idx = run["index"].astype(np.int64)
    assert rec.lost == 0 and rec.gaps == 0
    assert run.samples >= 20_000 and np.all(np.diff(idx) == 1)
    # the metadata names what the records' ids mean, and what ran
    meta = run.metadata
    assert meta.notes["operator"] == "test" and meta.trajectory == "hold" and meta.prs3_version
    assert meta.backend == "sim" and meta.period == pytest.approx(1e-3)
    assert meta.controller == in_charge and meta.gains and meta.gain_changes == ()
    assert {meta.controllers[i] for i in np.unique(run["controller"])} == {in_charge}
    assert {meta.states[i] for i in np.unique(run["state"])} == {"ready"}


def test_front_end_killed_loop_parks_and_a_new_front_end_reattaches(client):
    """A front end that dies stops its heartbeat: the loop parks after the timeout; a new client attaches."""
    to_ready_at_home(client)
    script = textwrap.dedent(f"""
        import time
        from server.control.link.client import LoopClient
        c = LoopClient.attach({client.name!r}, role="operator")
        print(c.safety_state().value, flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        client.pause_heartbeat()
        time.sleep(1.0)
        assert client.safety_state() is SafetyState.READY  # the other front end's heartbeat keeps it up
        proc.kill()
        proc.wait()
        client.wait_state("parking", 3)
        again = LoopClient.attach(client.name, role="operator")
        try:
            again.wait_state("idle", 15)
            assert again.status().hardware != "active"
            ok(again.enable())
            ok(again.disable())
        finally:
            again.close()
    finally:
        proc.kill()
        client.pause_heartbeat(False)


def _sched(pid: int, tid: int) -> tuple[int, int]:
    """(policy, real-time priority) of a thread, from /proc."""
    fields = open(f"/proc/{pid}/task/{tid}/stat").read().rsplit(")", 1)[1].split()
    return int(fields[38]), int(fields[37])


def test_command_threads_run_below_the_loop_on_its_cpu(client):
    """Where SCHED_FIFO is granted, the loop process's command threads are FIFO one priority below the
    loop thread and pinned to its CPU: a busy front end cannot preempt one holding the GIL."""
    pid = client.state.owner_pid
    policy, prio = _sched(pid, pid)
    if policy != os.SCHED_FIFO:
        pytest.skip("real-time scheduling not granted here")
    loop_cpus = os.sched_getaffinity(pid)
    helpers = [int(t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid]
    names = {t: open(f"/proc/{pid}/task/{t}/comm").read().strip() for t in helpers}
    commands = [t for t in helpers if names[t].startswith("prs3-")]
    assert commands, names
    for t in commands:
        assert _sched(pid, t) == (os.SCHED_FIFO, prio - 1), names[t]
        assert os.sched_getaffinity(t) == loop_cpus, names[t]


def test_a_loop_that_cannot_start_says_so_with_its_exit_code(tmp_path):
    """A robot file the loop process cannot load (the front end was handed its robot, so it did not read the
    file first): the process exits, and start() raises with its exit code (no hang)."""
    with pytest.raises(SharedStateError, match=r"did not start \(exit code 1\)"):
        LoopClient.start(LoopOptions(name=f"prs3_tbad{os.getpid()}", robot_file=str(tmp_path / "missing.toml")),
                         robot=load_robot(), startup_timeout=60.0)


def test_a_missing_robot_file_is_refused_before_the_process_starts(tmp_path):
    """start() reads the robot file first: a missing one is a ConfigError naming it, and no process is spawned."""
    with pytest.raises(ConfigError, match=r"missing\.toml"):
        LoopClient.start(LoopOptions(name=f"prs3_tbad{os.getpid()}", robot_file=str(tmp_path / "missing.toml")))


# -- issue 9: the loop cannot be crashed, hijacked or blinded from outside ---------------------------

def _unique(prefix: str = "t") -> str:
    from uuid import uuid4

    return f"{prefix}_{uuid4().hex[:8]}"


def _forged(cls, **fields):
    """A command with fields its constructor would refuse (as a hostile front end could send)."""
    import dataclasses

    cmd = object.__new__(cls)
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            object.__setattr__(cmd, f.name, f.default)
    for k, v in fields.items():
        object.__setattr__(cmd, k, v)
    return cmd


def test_malformed_commands_mid_trajectory_are_refused_and_the_loop_plays_on(client):
    """The five crash variants of issue 9 (no controller name, Jog/Heartbeat with 10**400, an array as the
    homing method, an id beyond int64) sent mid-trajectory: each refused with its field, the process alive,
    still running the trajectory."""
    from server.control.link import commands

    to_ready_at_home(client)
    ok(client.run_trajectory(PointToPoint((0.45, 0.0, 0.0), (0.46, 0.0, 0.0), 3.0), "crash variants"))
    try:
        client.wait_state("running", 2)
        variants = {"name": _forged(commands.SelectController, name=None, id=901),
                    "rates": _forged(commands.Jog, rates=(10 ** 400, 0.0, 0.0), id=902),
                    "t": _forged(commands.Heartbeat, t=10 ** 400, id=903),
                    "method": _forged(commands.Home, method=np.array([1, 2, 3]), id=904),
                    "id": _forged(commands.Park, id=1 << 70)}
        for field, cmd in variants.items():
            reply = client.send(cmd)
            assert not reply.accepted and field in reply.reason, (field, reply)
        assert client.process.is_alive() and client.snapshot().state is SafetyState.RUNNING
        assert client.status().state is SafetyState.RUNNING
    finally:
        client.stop_motion()


def test_the_snapshot_after_an_ack_shows_the_command_and_a_limited_jog_says_so(client):
    """Right after an Ack the snapshot shows the command's effect (it is never older than the first
    record in which the jog runs); jog(1e6) is limited and the Ack says so.

    The jog ends at the workspace's heave limit about 0.35 s later: a test process descheduled that
    long (a loaded CI runner) sees it finished, which is still the command's effect."""
    to_ready_at_home(client)
    start = client.state.written
    try:
        reply = ok(client.jog((1e6, 0.0, 0.0)))
        snap = client.snapshot()
        assert "limited to max_speed" in reply.message and "heave" in reply.message
        rec = client.state.reader(start).drain()
        running = rec["index"][rec["state"] == SafetyState.RUNNING.code]
        assert running.size and snap.index >= int(running[0]), (snap.index, running[:1])
        assert snap.state is SafetyState.RUNNING or snap.index > int(running[-1])
    finally:
        if client.safety_state() is SafetyState.RUNNING:
            ok(client.stop_motion())
    client.wait_state("ready", 5)


@pytest.mark.parametrize("cause", ["", None, "c" * 65], ids=["empty", "none", "65-chars"])
def test_estop_with_any_cause_latches_within_three_periods(client, cause):
    """estop("") / estop(None) / a 65-character cause: accepted, estop latched within 3 periods."""
    to_ready_at_home(client)
    before = client.state.written
    ok(client.estop(cause))
    snap = client.wait_state("estop", 1)
    reader = client.reader("oldest")
    rec = reader.drain()
    rec = rec[rec["index"] >= before]
    first = int(rec["index"][np.flatnonzero(rec["state"] == SafetyState.ESTOP.code)[0]])
    assert first - before <= 3 and snap.state is SafetyState.ESTOP
    _settled_on_the_stops(client)
    ok(client.reset())


def test_a_viewer_neither_commands_nor_keeps_the_loop_from_parking(client):
    """A viewer (attach's default) may read and query but not command or beat; polling it does not keep
    a loop whose operator went silent from parking."""
    from server.errors import RoleError

    to_ready_at_home(client)
    viewer = LoopClient.attach(client.name)
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            viewer.status()
            viewer.snapshot()
            time.sleep(0.01)

    thread = threading.Thread(target=watch, daemon=True)
    try:
        assert viewer.role == "viewer"
        for action in (viewer.enable, viewer.park, lambda: viewer.jog((0.001, 0.0, 0.0)), viewer.heartbeat):
            with pytest.raises(RoleError, match="viewer"):
                action()
        thread.start()
        client.pause_heartbeat()
        client.wait_state("parking", 3)
        viewer.wait_state("idle", 15)
    finally:
        stop.set()
        thread.join()
        viewer.close()
        client.pause_heartbeat(False)
        client.heartbeat()  # at once: the silence must not park the next enable


def test_a_viewer_may_estop(client):
    """An e-stop from a viewer's client latches estop."""
    to_ready_at_home(client)
    viewer = LoopClient.attach(client.name)
    try:
        ok(viewer.estop("viewer saw a problem"))
        assert viewer.snapshot().state is SafetyState.ESTOP and client.status().cause
    finally:
        viewer.close()
    _settled_on_the_stops(client)
    ok(client.reset())


def test_a_second_loop_of_the_same_name_refuses_and_the_first_runs_on(client):
    """LoopClient.start, the loop process itself and SharedState.create(replace=True) all refuse a name whose
    loop lives ("already runs as pid N"); the first loop's block, socket and cycles are untouched."""
    from server.control.link.launcher import LoopProcess
    from server.control.link.shm import SharedState

    pid, created = client.state.owner_pid, client.state.created
    with pytest.raises(SharedStateError, match=rf"already runs as pid {pid}"):
        LoopClient.start(LoopOptions(name=client.name))
    with pytest.raises(SharedStateError, match=r"did not start \(exit code 1\)"):
        LoopProcess(LoopOptions(name=client.name, prime_cache=False), startup_timeout=60.0)
    with pytest.raises(SharedStateError, match=rf"already runs as pid {pid}"):
        SharedState.create(client.name, replace=True)
    i0 = client.snapshot().index
    time.sleep(0.2)
    assert client.state.owner_pid == pid and client.state.created == created and client.snapshot().index > i0 + 50
    assert client.status().t > 0 and client.process.is_alive()


def _loop_children() -> list[int]:
    """Pids of this process's children that run the loop module (a /proc scan, no psutil)."""
    from server.control.link.launcher import LOOP_MODULE

    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()
            cmdline = open(f"/proc/{entry}/cmdline", "rb").read().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat[1]) == os.getpid() and stat[0] != "Z" and LOOP_MODULE in cmdline:
            found.append(int(entry))
    return found


def test_a_start_that_fails_after_the_spawn_leaves_no_process(monkeypatch):
    """The front end fails after the loop process started (here its planner warm-up): start() stops the
    process before raising; no new child runs the loop and the name is free again."""
    from server.control.link.client import running_pid
    from server.errors import TrajectoryError

    def broken(self):
        raise TrajectoryError("planner broken (test)")

    name = _unique()
    before = set(_loop_children())  # the module's own loop runs as a child too
    monkeypatch.setattr(LoopClient, "_warm_planner", broken)
    with pytest.raises(TrajectoryError, match="planner broken"):
        LoopClient.start(LoopOptions(name=name, prime_cache=False, realtime=False))
    assert set(_loop_children()) == before and running_pid(name) is None


def test_a_sigkilled_loop_is_reported_dead_not_running():
    """After SIGKILL a viewer's snapshot, status and commands raise LoopDeadError naming the age (the last
    snapshot said running) once the loop has been silent for the client's limit (0.5 s at 1 kHz)."""
    import contextlib
    import signal

    from server.control.link import commands
    from server.control.link.channel import socket_path
    from server.control.link.shm import SharedState
    from server.errors import LoopDeadError

    c = LoopClient.start(LoopOptions(name=_unique(), heartbeat_timeout=math.inf, prime_cache=False, realtime=False))
    viewer = LoopClient.attach(c.name)
    try:
        assert viewer.snapshot().state is SafetyState.IDLE and viewer.dead_after == pytest.approx(0.5)
        os.kill(c.process.pid, signal.SIGKILL)
        time.sleep(viewer.dead_after + 0.1)
        for read in (viewer.snapshot, viewer.status, c.snapshot, lambda: c.send(commands.Park())):
            with pytest.raises(LoopDeadError, match=r"(dead|frozen).*s"):
                read()
    finally:
        viewer.close()
        c.close()
        c.process.join(5.0)
        SharedState.create(c.name, replace=True).close()  # the block a SIGKILLed loop leaves behind
        with contextlib.suppress(FileNotFoundError):
            socket_path(c.name).unlink()


def test_the_loop_process_maps_no_pydantic(client):
    """The running loop process never loaded pydantic (its validation library is the front end's)."""
    maps = open(f"/proc/{client.process.pid}/maps").read()
    assert "pydantic" not in maps


def test_category_1_estop_word_in_the_process_brakes_to_rest_and_the_brakes_hold():
    """Default robot (category 1, brakes), rising: an e-stop through the shared-memory word is latched
    within 2 periods with the output on; braked to rest, 0 V and brakes on within max_braking_time;
    the raised platform then stays within 1 mm for 2 s."""
    from server.io.sim_card import SimCard, card_name

    c = LoopClient.start(LoopOptions(name=f"t_c1_{os.getpid()}", heartbeat_timeout=math.inf, realtime=False))
    card = SimCard.attach(card_name(c.name))
    try:
        ok(c.home())
        ok(c.enable())
        ok(c.move_sliders(HOME, duration=1.0, max_speed=0.1))
        time.sleep(0.8)
        assert c.safety_state() is SafetyState.RUNNING
        before = c.state.written
        c.state.request_estop("test")
        c.wait_state("estop", 1)
        rec = c.reader("oldest").drain()
        rec = rec[rec["index"] >= before]
        k = int(np.flatnonzero(rec["state"] == SafetyState.ESTOP.code)[0])
        assert int(rec["index"][k]) - before <= 2 and np.any(rec["volts"][k] != 0.0)  # latched, braking
        snap = _stopped(c, ROBOT.params.safety.max_braking_time + 0.5)
        assert snap.volts == (0.0, 0.0, 0.0) and card.brakes_engaged and not card.enable
        rest = np.array(snap.sliders)
        assert rest.min() > ROBOT.params.geometry.stroke[0] + 0.01  # raised: unheld, it would sink to 0.02 m
        time.sleep(2.0)
        assert np.abs(np.array(c.snapshot().sliders) - rest).max() < 1e-3
        assert c.status().cause == "test"
    finally:
        card.close(unlink=False)
        assert c.stop() == 0
