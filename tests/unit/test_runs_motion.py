"""Motion recording (server.runs.motion) on a shared state fed by this test: segmentation, outcomes,
pre/post-roll, gain changes, a failing disk. The recorder is stepped by hand (no thread, no timing)."""

from __future__ import annotations

import errno
import uuid

import numpy as np
import pytest

import server.runs.writer as writer_module
from server.control.link.shm import RECORD_DTYPE, SharedState
from server.control.safety.supervisor import SafetyState as S
from server.runs import Catalog, MotionRecorder, read_run

PERIOD = 1e-3


class Feed:
    """A fake loop: publishes records of given states into a shared state, stepping the recorder."""

    def __init__(self, state: SharedState, recorder: MotionRecorder) -> None:
        self.state, self.recorder, self.k = state, recorder, 0

    def run(self, st: S, seconds: float, *, velocity: float = 0.0, controller: int = 0) -> None:
        n = round(seconds / PERIOD)
        r = np.zeros(n, RECORD_DTYPE)
        r["index"] = self.k + np.arange(n)
        r["t"] = (self.k + np.arange(n)) * PERIOD
        r["period"] = PERIOD
        r["state"] = st.code
        r["controller"] = controller
        r["slider_ref"] = 0.2
        r["sliders"] = 0.2 + 1e-4
        r["slider_velocity"] = velocity
        self.k += n
        for start in range(0, n, 100):
            self.state.publish_many(r[start:start + 100])
            self.recorder._step()


@pytest.fixture
def rig(tmp_path):
    state = SharedState.create(f"t_runs_{uuid.uuid4().hex[:8]}")
    catalog = Catalog(tmp_path / "data")
    status = {"state": "ready", "cause": "", "controller": "pd-gravity", "gains": {"kp": [1.0, 1.0, 1.0]},
              "controllers": ["pd-gravity", "pid"], "states": [s.value for s in S], "backend": "sim",
              "period": PERIOD, "source": "hold", "robot_file": None, "model_file": None}
    recorder = MotionRecorder(state, catalog, lambda: status, flush_interval=0.0, status_interval=0.0,
                              notes={"source": "test"}, start=False)
    yield Feed(state, recorder), catalog, status
    recorder.close()
    catalog.close()
    state.close()


def runs(catalog):
    """The catalogued runs in loop-time order (this fake loop runs faster than the wall clock)."""
    return sorted(catalog.query(), key=lambda e: e.trajectory_start_t)


def test_each_motion_is_one_run_with_pre_and_post_roll(rig):
    """Two trajectories: two runs, each from 0.5 s before its first moving sample to 0.5 s after its last,
    with the front end's description and key; idle time between them is in neither."""
    feed, catalog, _ = rig
    feed.run(S.READY, 2.0)
    feed.recorder.note_motion("sine heave 1 Hz", "k-sine", "trajectory")
    feed.run(S.RUNNING, 3.0)
    feed.run(S.READY, 2.0)
    feed.recorder.note_motion("point to point", "k-p2p", "trajectory")
    feed.run(S.RUNNING, 1.0)
    feed.run(S.READY, 1.0)
    first, second = runs(catalog)
    a, b = read_run(first.path), read_run(second.path)
    assert (first.outcome, first.trajectory, first.trajectory_key) == ("finished", "sine heave 1 Hz", "k-sine")
    assert (second.trajectory, second.trajectory_key) == ("point to point", "k-p2p")
    assert a["t"][0] == pytest.approx(1.5) and a["t"][-1] == pytest.approx(5.499)
    assert b["t"][0] == pytest.approx(6.5) and b["t"][-1] == pytest.approx(7.999 + 0.5)
    assert first.trajectory_start_t == pytest.approx(2.0) and second.trajectory_start_t == pytest.approx(7.0)
    assert np.all(np.diff(a["index"].astype(np.int64)) == 1) and a.summary.gaps == 0 and a.complete
    assert first.samples == len(a.records) == 4000 and first.errors is not None
    assert a.metadata.notes == {"source": "test", "command": "trajectory"} and a.metadata.backend == "sim"
    assert feed.recorder.runs == [first.id, second.id] and feed.recorder.current == ""


def test_a_new_command_in_the_post_roll_starts_a_new_run(rig):
    """Trajectory B started 0.2 s after A ended (inside A's post-roll): two runs, no sample in both."""
    feed, catalog, _ = rig
    feed.recorder.note_motion("A", "ka", "trajectory")
    feed.run(S.RUNNING, 1.0)
    feed.run(S.READY, 0.2)
    feed.recorder.note_motion("B", "kb", "trajectory")
    feed.run(S.RUNNING, 1.0)
    feed.run(S.READY, 1.0)
    a, b = runs(catalog)
    assert (a.trajectory, b.trajectory) == ("A", "B")
    ra, rb = read_run(a.path), read_run(b.path)
    assert int(ra["index"][-1]) + 1 == int(rb["index"][0])


def test_stop_estop_fault_and_interrupted_outcomes(rig):
    """stop during a motion: stopped; e-stop: estop with the loop's cause, braking recorded to rest;
    fault likewise; a motion still moving at close: interrupted."""
    feed, catalog, status = rig
    feed.run(S.RUNNING, 1.0)
    feed.recorder.note_command("stop")
    feed.run(S.RUNNING, 0.1)
    feed.run(S.READY, 1.0)
    feed.run(S.READY, 1.0)
    feed.recorder.note_command("stop")  # between motions: counts for none
    feed.run(S.RUNNING, 1.0)
    status["cause"] = "e-stop: operator (console: ab)"
    feed.run(S.ESTOP, 1.5, velocity=0.02)  # braking
    feed.run(S.ESTOP, 1.0)  # at rest
    feed.run(S.IDLE, 1.0)
    status["cause"] = "fault: encoder jump on slider 2"
    feed.run(S.RUNNING, 0.5)
    feed.run(S.FAULT, 5.0, velocity=0.02)  # never at rest: cut after brake_max
    feed.run(S.IDLE, 1.0)
    feed.run(S.PARKING, 1.0)
    feed.recorder.close()
    stopped, estop, fault, interrupted = runs(catalog)
    assert stopped.outcome == "stopped" and "stop at loop time" in stopped.reason
    assert (estop.outcome, estop.reason) == ("estop", "e-stop: operator (console: ab)")
    r = read_run(estop.path)
    assert np.any(np.abs(r["slider_velocity"]) > 0.01)  # the braking is in the run
    assert r["t"][-1] == pytest.approx(5.6 + 0.5, abs=2e-3)  # and 0.5 s at rest after it
    assert (fault.outcome, fault.reason) == ("fault", "fault: encoder jump on slider 2")
    rf = read_run(fault.path)
    assert rf["t"][-1] == pytest.approx(8.1 + 3.0, abs=2e-3)  # brake_max after the fault
    assert interrupted.outcome == "interrupted" and "closed" in interrupted.reason


def test_gain_changes_during_a_motion_are_recorded(rig):
    """A law switch is dated by the controller column; the new gains come from the status."""
    feed, catalog, status = rig
    feed.run(S.RUNNING, 1.0)
    status.update(controller="pid", gains={"kp": [2.0, 2.0, 2.0], "ki": [1.0, 1.0, 1.0]})
    feed.run(S.RUNNING, 1.0, controller=1)
    feed.run(S.READY, 1.0, controller=1)
    (entry,) = runs(catalog)
    assert entry.controller == "pd-gravity" and entry.gains == {"kp": [1.0, 1.0, 1.0]}
    assert entry.gain_changes == [{"t": pytest.approx(1.0), "controller": "pid",
                                   "gains": {"kp": [2.0, 2.0, 2.0], "ki": [1.0, 1.0, 1.0]}}]
    assert read_run(entry.path).metadata.gains_at(1.5)[0] == "pid"


def test_a_full_disk_stops_the_run_and_keeps_what_is_on_disk(rig, monkeypatch):
    """Writes failing with ENOSPC and more than memory_limit of samples held: the run is 'failed' with the
    directory and the OS error named, the parts on disk readable; once the disk has room the next motion
    records again."""
    feed, catalog, _ = rig
    feed.recorder.memory_limit = 0.5
    real = writer_module.pq.write_table
    feed.run(S.RUNNING, 1.0)
    on_disk = read_run(feed.recorder.current_path).samples

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(writer_module.pq, "write_table", full)
    feed.run(S.RUNNING, 2.0)
    assert feed.recorder.current == ""
    (failed,) = runs(catalog)
    directory = str(catalog.runs_dir)
    assert failed.outcome == "failed" and directory in failed.reason and "No space left on device" in failed.reason
    assert "errno 28" in failed.reason and failed.samples == on_disk
    assert "No space left" in feed.recorder.error
    run = read_run(failed.path)
    assert not run.complete and run.samples == on_disk and run["t"][0] == 0.0
    monkeypatch.setattr(writer_module.pq, "write_table", real)
    feed.run(S.READY, 1.0)
    feed.run(S.RUNNING, 1.0)
    feed.run(S.READY, 1.0)
    assert [e.outcome for e in runs(catalog)] == ["failed", "finished"] and feed.recorder.error is None
