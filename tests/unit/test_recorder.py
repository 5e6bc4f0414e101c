"""Recorder: every sample to Parquet, metadata, crash recovery, no sample lost over a long run."""

from __future__ import annotations

import multiprocessing as mp
import time
import uuid

import numpy as np
import pytest

from server.runs.recorder import Recorder, parts_dir, read_run
from server.control.link.shm import RECORD_DTYPE, SharedState
from server.errors import RunFileError

CTX = mp.get_context("spawn")
META = {"robot_file": "default_robot.toml", "model": "nominal", "controller": "pid",
        "gains": {"kp": [4000.0] * 3}, "trajectory": "sine 1 Hz"}


@pytest.fixture()
def state():
    st = SharedState.create(f"prs3_test_{uuid.uuid4().hex[:10]}", capacity=1 << 15)
    yield st
    st.close()


def _batch(start: int, n: int, seed: int) -> np.ndarray:
    rec = np.zeros(n, RECORD_DTYPE)
    k = np.arange(start, start + n)
    rec["t"] = k * 1e-3
    rec["sliders"] = np.random.default_rng(seed + start).random((n, 3))
    rec["state"] = k % 7
    return rec


def test_samples_fields_and_metadata_round_trip(state, tmp_path):
    """Every published sample is in the run file with its values, units and the run's metadata."""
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
    assert run.metadata["controller"] == "pid" and run.metadata["gains"] == {"kp": [4000.0] * 3}
    assert run.metadata["prs3_version"] and run.metadata["summary"]["samples"] == 5000
    import pyarrow.parquet as pq
    schema = pq.read_schema(tmp_path / "run.parquet")
    assert schema.field("sliders_2").metadata[b"unit"] == b"m" and schema.field("pose_2").metadata[b"unit"] == b"rad"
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
    assert not run.complete and run.samples == 3000 and run.metadata["controller"] == "pid"


def test_reader_refuses_missing_or_foreign_files(tmp_path):
    """read_run names a missing run and a Parquet file that is not a prs3 recording."""
    with pytest.raises(RunFileError, match="no run file"):
        read_run(tmp_path / "none.parquet")
    import pyarrow as pa
    import pyarrow.parquet as pq
    pq.write_table(pa.table({"x": [1, 2]}), tmp_path / "other.parquet")
    with pytest.raises(RunFileError, match="not a prs3 recording"):
        read_run(tmp_path / "other.parquet")


def test_existing_run_is_not_overwritten(state, tmp_path):
    """Recording onto an existing run file is refused."""
    (tmp_path / "run.parquet").write_bytes(b"x")
    with pytest.raises(RunFileError, match="exists already"):
        Recorder(state, tmp_path / "run.parquet")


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
    while (writer.is_alive() or rec._reader.behind) and time.monotonic() < deadline:
        rec.poll()
        time.sleep(0.01)
    writer.join(timeout=10)
    summary = rec.close()
    assert writer.exitcode == 0
    assert summary.samples == total and summary.lost == 0 and summary.gaps == 0
    run = read_run(path)
    assert run.samples == total and np.array_equal(run["index"], np.arange(total))
