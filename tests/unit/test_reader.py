"""The one reader: a recorder's run and an experiment's run read alike; foreign and damaged files refused."""

from __future__ import annotations

import dataclasses
import uuid

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from server.control.link.shm import RECORD_DTYPE, SharedState
from server.control.runtime.runner import RunLog
from server.errors import RunFileError
from server.experiments.output import log_records, write_log
from server.runs import COLUMNS, Recorder, RunMetadata, read_run


def _log(n: int = 400, seed: int = 0) -> RunLog:
    rng = np.random.default_rng(seed)

    def v() -> np.ndarray:
        return rng.standard_normal((n, 3))

    sat = rng.random((n, 3)) > 0.9
    return RunLog(np.arange(n) * 1e-3, v(), v(), v(), v(), v(), v(), v(), sat, rng.integers(0, 9, (n, 3)),
                  np.ones(n, dtype=np.int64), rng.random(n) * 50.0, "PD+G", 1e-3,
                  {"controller": "pd-g", "robot": "prs3 default", "gains": {"kp": [1.0, 2.0, 3.0]},
                   "conditions": {"model": "nominal", "seed": 0}})


def _recorded(tmp_path, n: int = 400):
    with SharedState.create(f"t_{uuid.uuid4().hex[:8]}", capacity=1024) as st:
        rec = Recorder(st, tmp_path / "rec.parquet", RunMetadata(controller="pd-g", period=1e-3))
        data = np.zeros(n, RECORD_DTYPE)
        data["t"] = np.arange(n) * 1e-3
        st.publish_many(data)
        rec.poll()
        rec.close()
    return read_run(tmp_path / "rec.parquet")


def test_both_producers_read_alike(tmp_path):
    """A recording and an experiment's run: the same fields, dtypes, units and metadata types."""
    recorded = _recorded(tmp_path)
    write_log(_log(), tmp_path / "exp.parquet", trajectory="tracking experiment, run pd-g")
    offline = read_run(tmp_path / "exp.parquet")
    assert recorded.records.dtype == offline.records.dtype == RECORD_DTYPE
    assert recorded.units == offline.units and recorded.complete and offline.complete
    assert pq.read_schema(tmp_path / "exp.parquet").names == pq.read_schema(tmp_path / "rec.parquet").names \
        == [c.name for c in COLUMNS]
    for f in dataclasses.fields(RunMetadata):
        a, b = getattr(recorded.metadata, f.name), getattr(offline.metadata, f.name)
        assert a is None or b is None or type(a) is type(b), f.name
    assert (recorded.metadata.producer, offline.metadata.producer) == ("recorder", "experiment")


def test_an_experiments_run_keeps_its_values(tmp_path):
    """The experiment's run file holds the log's values; the fields it has none for are 0 as documented."""
    log = _log(seed=4)
    pose_ref = np.random.default_rng(1).random((len(log.t), 3))
    write_log(log, tmp_path / "e.parquet", pose_reference=pose_ref)
    run = read_run(tmp_path / "e.parquet")
    assert np.array_equal(run["sliders"], log.sliders) and np.array_equal(run["slider_ref"], log.reference)
    assert np.array_equal(run["forces"], log.forces) and np.array_equal(run["pose_ref"], pose_ref)
    assert np.allclose(run["compute"], log.compute_us * 1e-6) and np.all(run["period"] == 1e-3)
    assert np.all(run["late"] == 0) and np.all(run["overruns"] == 0) and np.all(run["controller"] == 0)
    sat = (run["flags"][:, None] >> np.arange(3)) & 1
    assert np.array_equal(sat.astype(bool), log.saturated)
    meta = run.metadata
    assert meta.controllers == ("pd-g",) and meta.gains == {"kp": [1.0, 2.0, 3.0]} and meta.robot == "prs3 default"
    assert meta.states[int(run["state"][0])] == "running" and meta.notes["controller_title"] == "PD+G"
    assert run.summary.samples == len(log.t) and run.summary.gaps == 0
    assert np.isnan(log_records(log)["pose_ref"]).all()  # no task reference given: unknown, not 0


def test_reader_refuses_missing_foreign_and_old_files(tmp_path):
    """read_run names a missing run, a foreign Parquet file, an old-format log and a damaged file."""
    with pytest.raises(RunFileError, match="no run file"):
        read_run(tmp_path / "none.parquet")
    pq.write_table(pa.table({"x": [1, 2]}), tmp_path / "other.parquet")
    with pytest.raises(RunFileError, match="not a prs3 run"):
        read_run(tmp_path / "other.parquet")
    old = pa.table({"t": [0.0], "q1": [0.1]}).replace_schema_metadata({b"controller": b"PD+G"})
    pq.write_table(old, tmp_path / "old.parquet")
    with pytest.raises(RunFileError, match="before the one run schema"):
        read_run(tmp_path / "old.parquet")
    (tmp_path / "bad.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(RunFileError, match="cannot be read as a Parquet run file"):
        read_run(tmp_path / "bad.parquet")


def test_a_run_missing_a_column_is_refused_naming_it(tmp_path):
    """A run file whose schema lost a column: RunFileError naming the column."""
    run = _recorded(tmp_path)
    table = pq.read_table(run.path)
    pq.write_table(table.drop_columns(["volts_3"]), tmp_path / "cut.parquet")
    with pytest.raises(RunFileError, match="volts_3"):
        read_run(tmp_path / "cut.parquet")


def test_run_fields_are_read_only_and_named(tmp_path):
    """A Run's values cannot be changed by a reader; an unknown field is a KeyError listing the fields."""
    run = _recorded(tmp_path)
    with pytest.raises(ValueError):
        run["t"][0] = 1.0
    with pytest.raises(KeyError, match="fields: index, t"):
        run["q1"]
