"""Recorder: every sample to a run file, metadata, crash recovery from the ring, write failures never silent."""

from __future__ import annotations

import multiprocessing as mp
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from server.control.link.shm import RECORD_DTYPE, SharedState
from server.errors import RunFileError, SharedStateError
from server.runs import (
    GainChange,
    Recorder,
    RunMetadata,
    parts_dir,
    read_run,
    record,
    recover,
)

CTX = mp.get_context("spawn")
META = RunMetadata(robot="default_robot.toml", model="nominal", controller="pid", gains={"kp": [4000.0] * 3},
                   trajectory="sine 1 Hz")


@pytest.fixture()
def state():
    st = SharedState.create(f"t_{uuid.uuid4().hex[:8]}", capacity=1 << 15)
    yield st
    st.close()


def _batch(start: int, n: int, seed: int, controller: int = 0) -> np.ndarray:
    rec = np.zeros(n, RECORD_DTYPE)
    k = np.arange(start, start + n)
    rec["t"] = k * 1e-3
    rec["sliders"] = np.random.default_rng(seed + start).random((n, 3))
    rec["state"] = k % 7
    rec["controller"] = controller
    return rec


def _publish(state: SharedState, n: int, seed: int = 0, controller: int = 0) -> None:
    for k in range(0, n, 1000):
        m = min(1000, n - k)
        state.publish_many(_batch(state.written, m, seed, controller))


class FakeClient:
    """The part of a LoopClient that recording uses: the shared state and a status dict."""

    def __init__(self, state: SharedState) -> None:
        self.state = state
        self.gains = {"kp": [4000.0] * 3}
        self.controller = "pd-g"
        self.queries = 0

    def status(self) -> dict:
        self.queries += 1
        snap = self.state.snapshot()
        return {"controller": self.controller, "gains": self.gains, "controllers": ["pd-g", "pid"],
                "states": ["idle", "ready"], "robot_file": None, "model_file": "m.toml", "backend": "sim",
                "period": 1e-3, "t": float(snap["t"])}


def _wait(predicate, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not met"
        time.sleep(0.01)


class _Blocked:
    """Make a run's parts directory unwritable (a regular file in its place) until restored.

    Root ignores permission bits, so the directory is moved away instead: every write into
    it fails with a real OS error (ENOTDIR) until it is put back.
    """

    def __init__(self, path: Path) -> None:
        self.parts = parts_dir(path)
        self.aside = self.parts.with_name(self.parts.name + ".aside")

    def block(self) -> None:
        self.parts.rename(self.aside)
        self.parts.write_bytes(b"")

    def restore(self) -> None:
        self.parts.unlink()
        self.aside.rename(self.parts)


def test_samples_fields_and_metadata_round_trip(state, tmp_path):
    """Every published sample is in the run file with its values, units and the run's typed metadata."""
    rec = Recorder(state, tmp_path / "run.parquet", META, flush_interval=10.0)
    data = _batch(0, 5000, seed=1)
    for k in range(0, 5000, 1000):
        state.publish_many(data[k:k + 1000])
        rec.poll()
    summary = rec.close()
    run = read_run(tmp_path / "run.parquet")
    assert summary.samples == run.samples == 5000 and summary.lost == summary.gaps == 0 and run.complete
    np.testing.assert_array_equal(run["index"], np.arange(5000))
    np.testing.assert_array_equal(run["sliders"], data["sliders"])
    np.testing.assert_array_equal(run["state"], data["state"])
    meta = run.metadata
    assert meta.controller == "pid" and meta.gains == {"kp": [4000.0] * 3} and meta.trajectory == "sine 1 Hz"
    assert meta.prs3_version and meta.summary == summary and meta.shared_state == (state.name, state.created)
    assert run.units["sliders"] == "m" and run.units["pose"] == "m,rad,rad"
    assert not parts_dir(tmp_path / "run.parquet").exists()


def test_front_end_crash_loses_at_most_the_unflushed_samples(state, tmp_path):
    """Without close(), the flushed parts stay readable: only samples after the last flush are missing."""
    path = tmp_path / "crash.parquet"
    rec = Recorder(state, path, META, flush_interval=1e-9)
    state.publish_many(_batch(0, 3000, seed=2))
    rec.poll()  # drained and flushed
    state.publish_many(_batch(3000, 500, seed=2))  # never drained: the front end "crashes" here
    del rec
    run = read_run(path)
    assert not run.complete and run.samples == 3000 and run.metadata.controller == "pid"
    assert run.summary.last_index == 2999 and run.summary.gaps == 0


def test_a_dead_recorders_run_is_recovered_from_the_ring(state, tmp_path):
    """A recorder dropped with samples in memory: recover() continues from the next index, 0 gaps, 0 lost."""
    path = tmp_path / "dead.parquet"
    rec = Recorder(state, path, META, flush_interval=1e-9)
    _publish(state, 3000)
    rec.poll()  # on disk
    _publish(state, 700)
    rec._writer.flush = lambda: True  # this one never writes again: it dies holding 700 samples
    rec.poll()
    del rec
    _publish(state, 1200)
    again = recover(state, path)
    assert again.behind == 0 and again.buffered == 1900
    _publish(state, 100)
    again.poll()
    summary = again.close()
    run = read_run(path)
    assert summary.samples == run.samples == 5000 and summary.gaps == summary.lost == 0
    assert np.array_equal(run["index"], np.arange(5000)) and run.metadata.trajectory == "sine 1 Hz"


def test_resume_past_the_ring_counts_the_lost_samples(tmp_path):
    """Resumed after the ring overwrote the next samples: the loss is counted, in gaps and lost, never hidden."""
    st = SharedState.create(f"t_{uuid.uuid4().hex[:8]}", capacity=1000)
    try:
        path = tmp_path / "late.parquet"
        rec = Recorder(st, path, META, flush_interval=1e-9)
        st.publish_many(_batch(0, 500, 0))
        rec.poll()
        del rec
        for k in range(5):
            st.publish_many(_batch(500 + 500 * k, 500, 0))
        summary = recover(st, path).close()
        assert summary.lost == summary.gaps == 3000 - 999 - 500 and summary.samples == 500 + 999
    finally:
        st.close()


def test_resume_refuses_another_loop_or_a_closed_run(state, tmp_path):
    """A run is resumed only from the loop that recorded it, only while unclosed."""
    path = tmp_path / "r.parquet"
    rec = Recorder(state, path, META, flush_interval=1e-9)
    _publish(state, 10)
    rec.poll()
    other = SharedState.create(f"t_{uuid.uuid4().hex[:8]}", capacity=64)
    try:
        with pytest.raises(RunFileError, match=r"recorded from loop .* samples after index 9 are gone"):
            recover(other, path)
    finally:
        other.close()
    rec.close()
    with pytest.raises(RunFileError, match="closed already"):
        recover(state, path)
    with pytest.raises(RunFileError, match="no part"):
        recover(state, tmp_path / "never.parquet")
    with pytest.raises(SharedStateError, match=r"start index 11 must be in \[0, 10\]"):
        state.reader(11)


def test_existing_run_is_not_overwritten(state, tmp_path):
    """Recording onto an existing run file is refused, and so is a flush interval that is not positive."""
    (tmp_path / "run.parquet").write_bytes(b"x")
    with pytest.raises(RunFileError, match="exists already"):
        Recorder(state, tmp_path / "run.parquet")
    with pytest.raises(RunFileError, match=r"flush_interval must be > 0 \[s\]"):
        Recorder(state, tmp_path / "other.parquet", flush_interval=0.0)


def test_unwritable_directory_raises_at_the_end_of_the_block_and_loses_nothing(state, tmp_path):
    """Failing writes: RunFileError at the block's end naming path, OS error and counts; closed later, all there."""
    path = tmp_path / "blocked.parquet"
    blocked = _Blocked(path)
    with (pytest.raises(RunFileError) as err,
          record(FakeClient(state), path, {"trajectory": "hold"}, poll_interval=0.01, flush_interval=0.02) as rec):
        blocked.block()
        _publish(state, 2019)
        _wait(lambda: rec.error is not None and rec.behind == 0)
        assert "held in memory" in str(rec.error)
    text = str(err.value)
    assert str(path) in text and "Not a directory" in text and "0 samples on disk, 2019 held in memory" in text
    assert rec.buffered == 2019 and not rec.closed
    blocked.restore()
    _publish(state, 50)  # after the block: not part of this run
    summary = rec.close()
    run = read_run(path)
    assert summary.samples == run.samples == 2019 and summary.gaps == 0
    assert run.metadata.trajectory == "hold" and run.metadata.backend == "sim"


def test_a_directory_writable_again_while_recording_loses_nothing(state, tmp_path):
    """A write failure in the middle shows in recorder.error, is retried, and clears once the directory is back."""
    path = tmp_path / "flaky.parquet"
    with record(FakeClient(state), path, poll_interval=0.01, flush_interval=0.02) as rec:
        _publish(state, 1000)
        _wait(lambda: rec.samples == 1000)
        blocked = _Blocked(path)
        blocked.block()
        _publish(state, 1000)
        _wait(lambda: rec.error is not None)
        blocked.restore()
        _wait(lambda: rec.error is None and rec.samples == 2000)
        _publish(state, 500)
    run = read_run(path)
    assert run.samples == 2500 and np.array_equal(run["index"], np.arange(2500)) and rec.gaps == 0


def test_an_error_in_the_block_is_not_hidden_by_the_recording(state, tmp_path):
    """The block's own exception propagates, carrying the recording's failure as a note."""
    path = tmp_path / "both.parquet"
    with pytest.raises(KeyError) as err, record(FakeClient(state), path, poll_interval=0.01, flush_interval=0.02):
        _Blocked(path).block()
        _publish(state, 10)
        raise KeyError("operator's mistake")
    assert any("recording failed" in note for note in err.value.__notes__)


def test_controller_switches_and_gain_changes_are_dated(state, tmp_path):
    """A switch is dated at its first sample; a gain change alone when the status showed it."""
    client = FakeClient(state)
    path = tmp_path / "gains.parquet"
    with record(client, path, poll_interval=0.01, status_interval=0.05) as rec:
        _publish(state, 1000)
        _wait(lambda: rec.behind == 0)
        client.controller, client.gains = "pid", {"kp": [1.0] * 3, "ki": [2.0] * 3}
        _publish(state, 1000, controller=1)  # switch at index 1000, t = 1.0 s
        _wait(lambda: len(rec.metadata.gain_changes) == 1)
        client.gains = {"kp": [5.0] * 3, "ki": [2.0] * 3}
        _publish(state, 500, controller=1)
        _wait(lambda: len(rec.metadata.gain_changes) == 2)
    changes = read_run(path).metadata.gain_changes
    assert changes[0] == GainChange(1.0, "pid", {"kp": [1.0] * 3, "ki": [2.0] * 3})
    assert changes[1].controller == "pid" and changes[1].gains["kp"] == [5.0] * 3 and changes[1].t >= 1.0


def _synthetic_loop(name: str, total: int, rate: float, seed: int) -> None:
    """A control process stand-in: publishes ``total`` samples at ``rate`` [1/s] in 1 ms batches."""
    st = SharedState.attach(name)
    batch = max(1, int(rate / 1000))
    data = _batch(0, batch, seed)
    start = time.monotonic()
    sent = 0
    while sent < total:
        n = min(batch, total - sent)
        st.publish_many(data[:n])
        sent += n
        delay = start + sent / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    st.close()


@pytest.mark.slow
def test_long_run_loses_no_sample(state, tmp_path):
    """600 000 samples (10 min at 1 kHz) published at 60 kHz by another process: every one recorded."""
    total = 600_000
    path = tmp_path / "long.parquet"
    rec = Recorder(state, path, META, flush_interval=1.0)
    writer = CTX.Process(target=_synthetic_loop, args=(state.name, total, 60_000.0, 5))
    writer.start()
    deadline = time.monotonic() + 60
    while (writer.is_alive() or rec.behind) and time.monotonic() < deadline:
        rec.poll()
        time.sleep(0.01)
    writer.join(timeout=10)
    summary = rec.close()
    assert writer.exitcode == 0
    assert summary.samples == total and summary.lost == 0 and summary.gaps == 0
    run = read_run(path)
    assert run.samples == total and np.array_equal(run["index"], np.arange(total))
