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
from server.runs.recorder import read_run
from server.control.safety.supervisor import SafetyState as S
from server.control.trajectories import PointToPoint
from server.model import load_robot
from server.errors import SharedStateError

ROBOT = load_robot()
HOME = ROBOT.home.sliders


def ok(reply):
    assert reply.accepted, reply
    return reply


@pytest.fixture(scope="module")
def client():
    c = LoopClient.start(LoopOptions(name=f"prs3_t{os.getpid()}", heartbeat_timeout=0.5, park_speed=0.05,
                                     park_accel=0.5, test_hooks=True))
    yield c
    c.stop()


def to_ready_at_home(c: LoopClient) -> None:
    if c.safety_state() in (S.FAULT, S.ESTOP):
        ok(c.reset())
    if c.safety_state() is S.IDLE:
        if not c.status()["homed"]:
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
    assert abs(float(client.snapshot()["pose"][1]) - 0.04) < 5e-3
    ok(client.set_gains({"kp": 20000.0}))
    assert client.status()["gains"]["kp"] == [20000.0] * 3
    ok(client.jog((0.004, 0.0, 0.0)))
    client.wait_state("running", 2)
    ok(client.estop())
    snap = client.wait_state("estop", 1)
    assert np.all(snap["volts"] == 0.0)
    assert not client.enable().accepted
    ok(client.reset())
    assert client.status()["state"] == "idle"


def test_nan_gain_and_bad_trajectory_are_rejected_with_reasons(client):
    """NaN gain: InvalidGain message with gain and unit; unreachable trajectory: TrajectoryError message."""
    to_ready_at_home(client)
    reply = client.set_gains({"kp": math.nan})
    assert not reply.accepted and "'kp' [N/m]" in reply.reason and "finite" in reply.reason
    reply = client.run_trajectory(PointToPoint((0.45, 0.0, 0.0), (0.45, 0.6, 0.0), 1.0))
    assert not reply.accepted and "leaves the workspace" in reply.reason
    assert client.safety_state() is S.READY


def test_long_planned_trajectory_is_checked_off_the_loop_thread_and_unplanned_ones_refused(client):
    """A 120 s multi-sine (120 001 samples, planned on the front end): the loop's receiving thread
    checks every sample and the loop plays it without a fault. A task trajectory sent unplanned
    is refused with the reason (planning is the front end's work)."""
    from server.control import commands as C
    from server.control.trajectories import MultiSine, SineComponent

    to_ready_at_home(client)
    home = (0.45, 0.0, 0.0)
    sines = MultiSine(home, [SineComponent("heave", 0.005, 0.3), SineComponent("roll", 0.02, 0.2)],
                      duration=120.0, fade=1.0)
    ok(client.run_trajectory(sines, "long"))
    client.wait_state("running", 2)
    time.sleep(1.0)
    assert client.safety_state() is S.RUNNING, client.status()["cause"]
    ok(client.stop_motion())
    client.wait_state("ready", 5)
    reply = client.send(C.RunTrajectory(trajectory=PointToPoint(home, (0.46, 0.0, 0.0), 1.0)))
    assert not reply.accepted and "not planned" in reply.reason and "LoopClient.run_trajectory" in reply.reason


def test_snapshots_are_never_torn_under_concurrent_reads(client):
    """Snapshots read from three threads each equal the ring record of their index (no torn copy)."""
    bad, seen = [], []

    def read() -> None:
        ring, cap = client.state._ring, client.state.capacity
        for _ in range(3000):
            snap = client.snapshot()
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


def test_loop_process_loads_its_kernels_from_the_cache_and_stays_small(client):
    """The loop compiled nothing itself (a forked child primed numba's cache) and is < 200 MB resident."""
    status = client.status()
    assert status["startup"]["numba_cache_hits"] > 0 and status["startup"]["numba_compiled"] == 0, status["startup"]
    # after a full session (moves, trajectories, switches, jog, e-stop): nothing compiled or loaded late
    assert status["numba"] == {"cache_hits": status["startup"]["numba_cache_hits"], "compiled": 0}, status["numba"]
    assert status["rss_mb"] < 200.0, (status["memory_mb"], status["startup"], _largest_mappings(client.process.pid))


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


def _settled_on_the_stops(c: LoopClient) -> None:
    """With 0 V the platform sinks onto its lower stops; wait until the sliders stop moving."""
    last = c.snapshot()["sliders"].copy()
    for _ in range(40):
        time.sleep(0.1)
        now = c.snapshot()["sliders"].copy()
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
        assert int(rec["state"][k - 1]) == S.READY.code and np.any(rec["volts"][k - 1] != 0.0)
        assert int(rec["state"][k]) == S.FAULT.code, "not in fault in the period that read the jump"
        assert np.all(rec["volts"][k] == 0.0)
        assert np.all(np.diff(rec["index"].astype(np.int64)) == 1)
        assert client.status()["cause"] == "encoder_jump"
    finally:
        ok(client.inject_fault("none"))
    _settled_on_the_stops(client)
    ok(client.reset())


def _dead_card(c: LoopClient, kind: str) -> None:
    ok(c.inject_fault(kind))
    snap = c.wait_state("fault", 2)
    assert c.status()["cause"] == "hardware" and np.all(snap["volts"] == 0.0)
    i0 = int(c.snapshot()["index"])
    time.sleep(0.3)
    assert c.process.is_alive() and int(c.snapshot()["index"]) > i0 + 150  # still cycling, still publishing
    assert c.safety_state() is S.FAULT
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
    in_charge = client.status()["controller"]
    start = int(client.snapshot()["index"])
    with client.record(path, {"trajectory": "hold", "operator": "test"}) as rec:
        # the recorder thread starts from the latest record a moment after `start`: a little margin
        client.wait_for(lambda s: int(s["index"]) > start + 20_500, timeout=40)
    run = read_run(path)
    idx = run["index"].astype(np.int64)
    assert rec.lost == 0 and rec.gaps == 0
    assert run.samples >= 20_000 and np.all(np.diff(idx) == 1)
    # the metadata names what the records' ids mean, and what ran
    loop = run.metadata["loop"]
    assert run.metadata["operator"] == "test" and "prs3_version" in run.metadata
    assert loop["backend"] == "sim" and loop["period"] == pytest.approx(1e-3)
    assert loop["controller"] == in_charge and loop["gains"]
    assert {loop["controllers"][i] for i in np.unique(run["controller"])} == {in_charge}
    assert {loop["states"][i] for i in np.unique(run["state"])} == {"ready"}


def test_front_end_killed_loop_parks_and_a_new_front_end_reattaches(client):
    """A front end that dies stops its heartbeat: the loop parks after the timeout; a new client attaches."""
    to_ready_at_home(client)
    script = textwrap.dedent(f"""
        import time
        from server.control.link.client import LoopClient
        c = LoopClient.attach({client.name!r})
        print(c.safety_state().value, flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        client.pause_heartbeat()
        time.sleep(1.0)
        assert client.safety_state() is S.READY  # the other front end's heartbeat keeps it up
        proc.kill()
        proc.wait()
        client.wait_state("parking", 3)
        again = LoopClient.attach(client.name)
        try:
            again.wait_state("idle", 15)
            assert again.status()["hardware"] != "active"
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
    """A robot file that does not exist: the process exits, and start() raises (no hang)."""
    with pytest.raises(SharedStateError, match=r"did not start \(exit code 1\)"):
        LoopClient.start(LoopOptions(name=f"prs3_tbad{os.getpid()}", robot_file=str(tmp_path / "missing.toml")),
                         startup_timeout=60.0)
