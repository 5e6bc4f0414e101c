"""Recording every motion of a real loop (server.runs.motion) into the runs catalog: outcomes from the
loop's own states, a recorder SIGKILLed mid-motion reconciled on restart, a full disk (a small tmpfs)
that stops the run and leaves the loop alone.

One loop (not real-time) for the module. Run under ``flock /tmp/prs3-rt.lock``.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import PointToPoint, Sine
from server.model import load_robot
from server.runs import Catalog, MotionRecorder, part_files, read_run

ROBOT = load_robot()
HOME = ROBOT.home.sliders
HOME_POSE = (ROBOT.params.geometry.home_heave, 0.0, 0.0)


def ok(reply):
    assert reply.accepted, reply
    return reply


@pytest.fixture(scope="module")
def client():
    c = LoopClient.start(LoopOptions(name=f"t_runs_{uuid.uuid4().hex[:8]}", realtime=False))
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture
def ready(client):
    """The loop READY at the home pose."""
    if client.safety_state() in (SafetyState.FAULT, SafetyState.ESTOP):
        deadline = time.monotonic() + 10.0
        while not client.reset().accepted:  # a category-1 stop brakes first
            assert time.monotonic() < deadline
            time.sleep(0.1)
    if client.safety_state() is SafetyState.IDLE:
        if not client.status().homed:
            ok(client.home())
        ok(client.enable())
    ok(client.move_sliders(HOME, duration=0.5, max_speed=0.1))
    client.wait_state("ready", 10)
    client.wait_for(lambda s: s.state is SafetyState.READY and max(abs(v) for v in s.slider_velocity) < 1e-3, 10)
    return client


def wait_runs(catalog: Catalog, count: int, timeout: float = 30.0):
    """The catalog's runs once ``count`` of them are closed (not 'recording'), oldest first."""
    deadline = time.monotonic() + timeout
    while True:
        runs = [e for e in catalog.query() if e.outcome != "recording"]
        if len(runs) >= count:
            return sorted(runs, key=lambda e: e.started_unix)
        assert time.monotonic() < deadline, f"only {len(runs)} of {count} runs closed: {catalog.query()}"
        time.sleep(0.05)


def test_motions_are_catalogued_finished_stopped_estop(ready, tmp_path):
    """A point-to-point run to its end: 'finished' with its figures; a sine stopped: 'stopped'; a sine
    e-stopped: 'estop' with the cause; each its own run with the front end's description."""
    client = ready
    catalog = Catalog(tmp_path / "data")
    recorder = MotionRecorder(client.state, catalog, client.status)
    try:
        t0 = client.snapshot().t
        client.wait_for(lambda s: s.t > t0 + 0.7, 10)  # the recorder's pre-roll buffer fills
        goal = (HOME_POSE[0] + 0.01, 0.02, 0.0)
        recorder.note_motion("p2p +10 mm", "key-p2p", "trajectory")
        ok(client.run_trajectory(PointToPoint(HOME_POSE, goal, 1.0), description="p2p"))
        (finished,) = wait_runs(catalog, 1)
        run = read_run(finished.path)
        assert (finished.outcome, finished.trajectory, finished.trajectory_key) == ("finished", "p2p +10 mm",
                                                                                     "key-p2p")
        assert finished.kind == "motion" and finished.backend == "sim" and finished.controller
        assert run.complete and run.summary.gaps == 0 and run.summary.lost == 0
        duration = float(run["t"][-1] - run["t"][0])
        assert 1.0 + 0.5 + 0.5 - 0.05 < duration < 1.0 + 0.5 + 0.5 + 0.5  # pre-roll, motion, post-roll
        err = run["sliders"] - run["slider_ref"]
        running = (run["state"] == SafetyState.RUNNING.code) & np.all(np.isfinite(run["slider_ref"]), axis=1)
        np.testing.assert_allclose(finished.errors.rms, np.sqrt((err[running] ** 2).mean(axis=0)), rtol=1e-9)
        assert finished.errors.samples == int(running.sum()) > 900

        client.wait_state("ready", 10)
        recorder.note_motion("sine heave", "key-sine", "trajectory")
        ok(client.run_trajectory(Sine(here(client), "heave", 0.005, 1.0, cycles=5)))
        client.wait_for(lambda s: s.t > finished_t(run) + 2.0 and s.state is SafetyState.RUNNING, 10)
        time.sleep(0.5)
        recorder.note_command("stop")
        ok(client.stop_motion())
        stopped = wait_runs(catalog, 2)[1]
        assert stopped.outcome == "stopped" and stopped.trajectory == "sine heave" and "stop at" in stopped.reason

        client.wait_state("ready", 10)
        recorder.note_motion("sine to be e-stopped", "key-sine", "trajectory")
        ok(client.run_trajectory(Sine(here(client), "heave", 0.005, 1.0, cycles=5)))
        client.wait_state("running", 10)
        time.sleep(0.5)
        client.estop("test e-stop mid-sine")
        estop = wait_runs(catalog, 3)[2]
        assert estop.outcome == "estop" and "test e-stop mid-sine" in estop.reason
        r = read_run(estop.path)
        assert r["state"][-1] == SafetyState.ESTOP.code
        assert [e.outcome for e in catalog.query(trajectory_key="key-sine")] == ["estop", "stopped"]
        assert recorder.error is None and recorder.alive
    finally:
        recorder.close()
        catalog.close()


def here(client: LoopClient) -> tuple[float, float, float]:
    """The pose reference now (where the next trajectory must start)."""
    fk = ROBOT.forward_kinematics(np.asarray(client.snapshot().slider_ref, dtype=float))
    return (float(fk.heave), float(fk.roll), float(fk.pitch))


def finished_t(run) -> float:
    return float(run["t"][-1])


def _recorder_child(name: str, data_dir: Path) -> subprocess.Popen[str]:
    script = textwrap.dedent(f"""
        import time
        from server.control.link.client import LoopClient
        from server.runs import Catalog, MotionRecorder
        client = LoopClient.attach({name!r}, heartbeat_interval=None)
        recorder = MotionRecorder(client.state, Catalog({str(data_dir)!r}), client.status)
        print("recording", flush=True)
        time.sleep(600)
    """)
    return subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)


def test_a_sigkilled_recorder_leaves_a_readable_run_catalogued_on_restart(ready, tmp_path):
    """The recording process SIGKILLed mid-motion: its run reads back to within its last flush (<= 1 s
    before the kill, in loop time) and the next start's reconcile() catalogues it 'interrupted'."""
    client = ready
    data = tmp_path / "data"
    child = _recorder_child(client.name, data)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "recording"
        ok(client.run_trajectory(Sine(HOME_POSE, "heave", 0.005, 0.5, cycles=5)))
        catalog = Catalog(data)
        deadline = time.monotonic() + 30
        while True:
            rows = catalog.query(outcome="recording")
            if rows and len(part_files(rows[0].path)) >= 3:
                break
            assert time.monotonic() < deadline, "the child recorded nothing"
            time.sleep(0.05)
        child.send_signal(signal.SIGKILL)
        child.wait(10)
        killed_t = client.snapshot().t
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
    ok(client.stop_motion())
    (entry,) = catalog.query()
    assert entry.outcome == "recording"  # nobody told the catalog
    fixed = Catalog(data).reconcile()  # what the next console start does
    assert [e.id for e in fixed] == [entry.id]
    entry = catalog.get(entry.id)
    run = read_run(entry.path)
    last = float(run["t"][-1])
    assert entry.outcome == "interrupted" and f"t = {last:.3f} s" in entry.reason and "died" in entry.reason
    assert run.complete and not part_files(entry.path) and entry.samples == run.samples
    assert np.all(np.diff(run["index"].astype(np.int64)) == 1)
    # flushed every 1 s (and drained every 0.05 s): at most that lost before the kill, in loop time
    assert killed_t - 1.0 - 0.2 <= last <= killed_t
    catalog.close()


@contextlib.contextmanager
def tmpfs(path: Path, size: str):
    path.mkdir(parents=True, exist_ok=True)
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True,
                       capture_output=True, text=True)
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        pytest.skip(f"cannot mount a {size} tmpfs at {path} (needs root / CAP_SYS_ADMIN): "
                    f"{getattr(exc, 'stderr', exc)}")
    try:
        yield path
    finally:
        if subprocess.run(["umount", str(path)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_a_full_disk_stops_the_run_with_its_reason_and_the_loop_stays_controllable(ready, tmp_path):
    """Run files on a 2 MB tmpfs nearly full: the run stops 'failed' naming the directory and ENOSPC, what
    reached the disk reads back exactly as the loop wrote it, and the loop runs on, READY and obeying."""
    client = ready
    data = tmp_path / "data"
    catalog = Catalog(data)
    with tmpfs(catalog.runs_dir, "2m") as runs_dir:
        ballast = runs_dir / "ballast"
        with open(ballast, "wb") as f:  # leave ~500 kB: a few parts, then ENOSPC
            f.write(b"\0" * (2 * 1024 * 1024 - 500 * 1024))
        recorder = MotionRecorder(client.state, catalog, client.status, memory_limit=1.0)
        try:
            recorder.note_motion("sine onto a full disk", "", "trajectory")
            ok(client.run_trajectory(Sine(HOME_POSE, "heave", 0.005, 0.5, cycles=10)))
            deadline = time.monotonic() + 40
            while not catalog.query(outcome="failed"):
                assert time.monotonic() < deadline, f"the run never failed: {catalog.query()} {recorder.error}"
                time.sleep(0.1)
            (failed,) = catalog.query(outcome="failed")
            assert str(Path(failed.path).parent) in failed.reason and "No space left on device" in failed.reason
            assert "errno 28" in failed.reason and recorder.error is not None and "No space" in recorder.error
            # the loop never noticed: still running the sine, then obeying a stop and a move
            assert client.safety_state() is SafetyState.RUNNING
            ok(client.stop_motion())
            client.wait_state("ready", 10)
            ok(client.move_sliders(HOME, duration=0.5, max_speed=0.1))
            client.wait_state("ready", 10)
            assert client.status().state is SafetyState.READY
            # nothing that reached the disk is lost: the parts read back as the loop's own records
            run = read_run(failed.path)
            assert not run.complete and run.samples == failed.samples > 500
            idx = run["index"].astype(np.int64)
            assert np.all(np.diff(idx) == 1)
            ring = client.state.reader(int(idx[0])).drain(len(idx))
            assert ring.tobytes() == run.records.tobytes()
            assert recorder.alive
        finally:
            recorder.close()
            catalog.close()
