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

from server.control.client import LoopClient
from server.control.loop import LoopOptions
from server.control.recorder import read_run
from server.control.safety import SafetyState as S
from server.control.trajectories import PointToPoint
from server.model import load_robot

ROBOT = load_robot()
HOME = ROBOT.home.sliders


def ok(reply):
    assert reply.accepted, reply
    return reply


@pytest.fixture(scope="module")
def client():
    c = LoopClient.start(LoopOptions(name=f"prs3_t{os.getpid()}", heartbeat_timeout=0.5, park_speed=0.05,
                                     park_accel=0.5))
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


def test_recorder_loses_no_sample_over_20_seconds(client, tmp_path):
    """The front end records 20 s at 1 kHz while the loop runs: every index once, none lost."""
    to_ready_at_home(client)
    path = tmp_path / "run.parquet"
    start = int(client.snapshot()["index"])
    with client.record(path, {"controller": "pd-g"}) as rec:
        client.wait_for(lambda s: int(s["index"]) > start + 20_000, timeout=40)
    run = read_run(path)
    idx = run["index"].astype(np.int64)
    assert rec.lost == 0 and rec.gaps == 0
    assert run.samples >= 20_000 and np.all(np.diff(idx) == 1)


def test_front_end_killed_loop_parks_and_a_new_front_end_reattaches(client):
    """A front end that dies stops its heartbeat: the loop parks after the timeout; a new client attaches."""
    to_ready_at_home(client)
    script = textwrap.dedent(f"""
        import time
        from server.control.client import LoopClient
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
