"""The runs catalog (server.runs.catalog): adding, queries, tags, pins, retention, reconcile, a second reader."""

from __future__ import annotations

import datetime as dt
import json
import os
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from server.console.config import ConsoleConfig
from server.control.link.shm import RECORD_DTYPE
from server.control.safety.supervisor import SafetyState
from server.errors import ConfigError, NotFoundError, RunFileError
from server.runs import Catalog, RunMetadata, RunWriter, default_data_dir, error_figures, read_run, write_run
from server.runs.catalog import CATALOG_SCHEMA, trajectory_key
from server.runs.paths import DATA_DIR_ENV

DAY = 86400.0
T0 = dt.datetime(2026, 12, 1, 12, 0, 0).timestamp()  # local noon, 1 December 2026


def records(n: int = 500, *, seed: int = 0, offset: float = 0.0, state: SafetyState = SafetyState.RUNNING):
    rng = np.random.default_rng(seed)
    r = np.zeros(n, RECORD_DTYPE)
    r["index"] = np.arange(n)
    r["t"] = 10.0 + np.arange(n) * 1e-3
    r["period"] = 1e-3
    r["slider_ref"] = 0.2 + rng.normal(scale=1e-2, size=(n, 3))
    r["sliders"] = r["slider_ref"] + offset + rng.normal(scale=1e-4, size=(n, 3))
    r["volts"] = rng.uniform(-3, 3, size=(n, 3))
    r["state"] = state.code
    return r


def make_run(catalog: Catalog, started: float, *, controller: str = "pd-gravity", trajectory: str = "sine",
             offset: float = 0.0, n: int = 500, seed: int = 0, **add):
    run_id, path = catalog.new_run_path(started)
    write_run(path, records(n, seed=seed, offset=offset),
              RunMetadata(controller=controller, trajectory=trajectory, started_unix=started,
                          gains={"kp": [1.0, 2.0, 3.0]}, backend="sim", period=1e-3))
    return catalog.add(path, kind=add.pop("kind", "motion"), run_id=run_id, **add)


@pytest.fixture
def catalog(tmp_path):
    c = Catalog(tmp_path / "data")
    yield c
    c.close()


def test_default_data_dir_is_the_environment_variable(tmp_path, monkeypatch):
    """$PRS3_DATA_DIR names the data directory (the suite's own is a temporary one), and the console's
    default data directory is the same."""
    monkeypatch.setenv(DATA_DIR_ENV, str(tmp_path / "here"))
    assert default_data_dir() == tmp_path / "here"
    assert ConsoleConfig().data_path == tmp_path / "here"
    monkeypatch.delenv(DATA_DIR_ENV)
    assert default_data_dir().name == "prs3"


def test_run_ids_and_paths_are_sortable_and_dated(catalog):
    """Ids are r-YYYYMMDD-HHMMSS-xxxx (UTC start) and files live in runs/<YYYY>/<MM>/."""
    run_id, path = catalog.new_run_path(T0)
    stamp = time.gmtime(T0)
    assert run_id.startswith(time.strftime("r-%Y%m%d-%H%M%S-", stamp)) and len(run_id) == 22
    assert path == catalog.runs_dir / time.strftime("%Y/%m", stamp) / f"{run_id}.parquet"
    ids = {catalog.new_run_path(T0)[0] for _ in range(50)}
    assert len(ids) == 50


def test_add_reads_the_file_and_computes_the_figures(catalog):
    """add() stores the metadata and the error figures of an independent computation from the records."""
    e = make_run(catalog, T0, offset=2e-3, tags=["baseline", "a"], note="first")
    r = read_run(e.path)
    err = r["sliders"] - r["slider_ref"]
    assert e.samples == 500 and e.controller == "pd-gravity" and e.gains == {"kp": [1.0, 2.0, 3.0]}
    assert e.started_unix == T0 and e.outcome == "finished" and e.tags == ("a", "baseline") and e.note == "first"
    np.testing.assert_allclose(e.errors.sum_error, err.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(e.errors.rss, np.sqrt((err ** 2).sum(axis=0)), rtol=1e-12)
    np.testing.assert_allclose(e.errors.rms, np.sqrt((err ** 2).mean(axis=0)), rtol=1e-12)
    np.testing.assert_allclose(e.errors.max_abs, np.abs(err).max(axis=0), rtol=1e-12)
    assert e.errors.peak_volts == np.abs(r["volts"]).max()
    assert e.size_bytes == os.path.getsize(e.path) and e.trajectory_start_t == 10.0
    assert json.loads(json.dumps(e.to_dict()))["errors"]["rms"] == list(e.errors.rms)


def test_figures_use_the_running_samples_and_count_saturation():
    """Only running samples with a finite reference count; saturation time is the saturated periods."""
    r = records(1000)
    r["state"][:300] = SafetyState.READY.code
    r["sliders"][:300] += 1.0  # a huge error while not running: not counted
    r["slider_ref"][300:310] = np.nan
    r["flags"][500:750] = 0b010
    f = error_figures(r)
    assert f.samples == 690 and max(f.max_abs) < 1e-2 and f.saturated_s == pytest.approx(0.25)


def test_readding_a_file_refreshes_its_row(catalog, tmp_path):
    """An experiment run again into the same file keeps one row (same id, tags kept)."""
    path = tmp_path / "log.parquet"
    write_run(path, records(100), RunMetadata(controller="pid", started_unix=T0))
    first = catalog.add(path, kind="experiment", tags=["x"])
    write_run(path, records(200), RunMetadata(controller="pid", started_unix=T0 + 5), overwrite=True)
    again = catalog.add(path, kind="experiment")
    assert again.id == first.id and again.samples == 200 and again.tags == ("x",) and len(catalog) == 1


def test_queries_filter_and_order_newest_first(catalog):
    """Every filter, alone and combined; newest first; limit and offset."""
    a = make_run(catalog, T0, controller="pd-gravity", trajectory="sine heave 1 Hz", tags=["baseline"])
    b = make_run(catalog, T0 + DAY, controller="pid", trajectory="chirp", outcome="stopped")
    c = make_run(catalog, T0 + 2 * DAY, controller="pd-gravity", trajectory="point to point", kind="experiment",
                 tags=["baseline", "new"], trajectory_key="k1")
    d = make_run(catalog, T0 + 3 * DAY, controller="paden-panja", trajectory="sine roll", outcome="estop",
                 reason="operator pressed e-stop")
    ids = lambda es: [e.id for e in es]  # noqa: E731
    assert ids(catalog.query()) == [d.id, c.id, b.id, a.id]
    assert ids(catalog.query(controller="pd-gravity")) == [c.id, a.id]
    assert ids(catalog.query(outcome="stopped")) == [b.id]
    assert ids(catalog.query(tag="baseline")) == [c.id, a.id]
    assert ids(catalog.query(tag="baseline", kind="motion")) == [a.id]
    assert ids(catalog.query(trajectory_key="k1")) == [c.id]
    assert ids(catalog.query(text="SINE")) == [d.id, a.id]
    assert ids(catalog.query(text="e-stop")) == [d.id]
    assert ids(catalog.query(text="new")) == [c.id]  # a tag
    assert ids(catalog.query(text="50%")) == []  # LIKE wildcards are literal
    assert ids(catalog.query(limit=2)) == [d.id, c.id] and ids(catalog.query(limit=2, offset=2)) == [b.id, a.id]


def test_date_range(catalog):
    """since/until by date (local; an until date includes its day), datetime or Unix time."""
    runs = [make_run(catalog, T0 + k * DAY) for k in range(4)]  # 1..4 December, noon
    ids = lambda es: sorted(e.id for e in es)  # noqa: E731
    assert ids(catalog.query(since="2026-12-02")) == sorted(e.id for e in runs[1:])
    assert ids(catalog.query(until="2026-12-02")) == sorted(e.id for e in runs[:2])
    assert ids(catalog.query(since="2026-12-02", until="2026-12-03")) == sorted(e.id for e in runs[1:3])
    assert ids(catalog.query(since=dt.date(2026, 12, 4))) == [runs[3].id]
    assert ids(catalog.query(since=T0 + DAY, until=T0 + DAY + 1)) == [runs[1].id]
    assert ids(catalog.query(since="2026-12-02T13:00")) == sorted(e.id for e in runs[2:])
    with pytest.raises(ConfigError, match="since"):
        catalog.query(since="yesterday")


def test_bad_filters_and_unknown_ids_are_refused(catalog):
    """Unknown outcome/kind, a bad limit and an unknown id are errors naming what was wrong."""
    with pytest.raises(ConfigError, match="outcome 'great'"):
        catalog.query(outcome="great")
    with pytest.raises(ConfigError, match="limit"):
        catalog.query(limit=0)
    for call in (lambda: catalog.get("r-nope"), lambda: catalog.update("r-nope", note="x"),
                 lambda: catalog.remove("r-nope")):
        with pytest.raises(NotFoundError, match="r-nope"):
            call()
    e = make_run(catalog, T0)
    with pytest.raises(ConfigError, match="tag"):
        catalog.update(e.id, tags=["a,b"])


def test_update_tags_note_pin(catalog):
    """Tags are replaced (deduplicated, trimmed), the note and the pin are set."""
    e = make_run(catalog, T0, tags=["x"])
    e = catalog.update(e.id, tags=[" b ", "a", "b"], note="gains from the sweep", pinned=True)
    assert e.tags == ("a", "b") and e.note == "gains from the sweep" and e.pinned
    assert [r.id for r in catalog.query(pinned=True)] == [e.id]
    assert catalog.query(tag="x") == []
    assert not catalog.update(e.id, pinned=False).pinned


def test_retention_removes_the_oldest_unpinned_first(catalog):
    """By count and by bytes, oldest first; pinned runs are kept (and counted); files are deleted."""
    runs = [make_run(catalog, T0 + k * 60) for k in range(6)]
    catalog.update(runs[0].id, pinned=True)
    removed = catalog.apply_retention(max_runs=4, max_bytes=None)
    assert removed == [runs[1].id, runs[2].id]
    assert not os.path.exists(runs[1].path) and os.path.exists(runs[0].path)
    assert sorted(e.id for e in catalog.query()) == sorted([runs[0].id, *[r.id for r in runs[3:]]])
    size = runs[0].size_bytes + runs[5].size_bytes
    removed = catalog.apply_retention(max_runs=None, max_bytes=size)
    assert removed == [runs[3].id, runs[4].id]
    assert catalog.apply_retention(max_runs=0, max_bytes=None) == [runs[5].id]  # the pinned one stays
    assert [e.id for e in catalog.query()] == [runs[0].id]
    with pytest.raises(ConfigError, match="max_runs"):
        catalog.apply_retention(max_runs=-1, max_bytes=None)


def test_remove_keeps_files_outside_the_data_dir(catalog, tmp_path):
    """Removing an experiment's row never deletes its file in the experiment's --out."""
    path = tmp_path / "out" / "log.parquet"
    path.parent.mkdir()
    write_run(path, records(50), RunMetadata(started_unix=T0))
    e = catalog.add(path, kind="experiment")
    catalog.remove(e.id)
    assert path.exists() and e.id not in catalog


def test_begin_finish_and_a_live_recording_is_not_removed(catalog):
    """A begun run is 'recording' (not removable while its writer lives), finished with its samples."""
    run_id, path = catalog.new_run_path()
    meta = RunMetadata(controller="pid", trajectory="sine", started_unix=time.time())
    e = catalog.begin(run_id, path, meta, kind="motion", trajectory_key="k")
    assert e.outcome == "recording" and e.samples == 0 and e.stopped_unix is None
    writer = RunWriter(path, meta)
    writer.append(records(300))
    writer.flush()
    with pytest.raises(RunFileError, match="being recorded"):
        catalog.remove(run_id)
    assert catalog.reconcile() == []  # this process writes it
    writer.close()
    e = catalog.finish(run_id, outcome="stopped", reason="stop at t = 1 s")
    assert (e.outcome, e.reason, e.samples, e.trajectory_key) == ("stopped", "stop at t = 1 s", 300, "k")
    assert e.errors is not None and e.stopped_unix is not None


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_reconcile_closes_a_dead_writers_run_from_its_parts(catalog):
    """A 'recording' row whose writer died: its parts merged, 'interrupted', the last sample named."""
    run_id, path = catalog.new_run_path()
    meta = RunMetadata(controller="pid", started_unix=time.time())
    catalog.begin(run_id, path, meta, kind="motion")
    writer = RunWriter(path, meta)
    recs = records(1000)
    writer.append(recs[:600])
    writer.flush()
    writer.append(recs[600:])  # never flushed: lost with the writer
    with sqlite3.connect(catalog.file) as db:  # as if another process, now dead, wrote it
        db.execute("UPDATE runs SET writer_pid = ? WHERE id = ?", (_dead_pid(), run_id))
    from server.runs import catalog as catalog_module

    catalog_module._ACTIVE.discard(run_id)
    fixed = catalog.reconcile()
    assert [e.id for e in fixed] == [run_id]
    e = catalog.get(run_id)
    assert e.outcome == "interrupted" and e.samples == 600
    assert f"t = {recs['t'][599]:.3f} s" in e.reason and "index 599" in e.reason and "died" in e.reason
    run = read_run(path)
    assert run.complete and np.array_equal(run.records, recs[:600])
    assert catalog.reconcile() == []


def test_reconcile_catalogues_orphan_parts(catalog):
    """Parts in the run directory without a row (untouched for orphan_age) are closed and catalogued."""
    run_id, path = catalog.new_run_path()
    writer = RunWriter(path, RunMetadata(controller="pid", started_unix=time.time()))
    writer.append(records(200))
    writer.flush()
    assert catalog.reconcile() == []  # fresh parts: a writer may be at work
    fixed = catalog.reconcile(orphan_age=0.0)
    assert [e.id for e in fixed] == [run_id] and fixed[0].outcome == "interrupted" and fixed[0].samples == 200


def test_a_second_process_reads_while_this_one_writes(catalog):
    """WAL: another process lists the catalog while this one holds it open and adds runs."""
    make_run(catalog, T0)
    code = ("import json, sys; from server.runs import Catalog; c = Catalog(sys.argv[1]); "
            "print(json.dumps([e.id for e in c.query()]))")
    with catalog.transaction():  # a write in progress here does not block the reader
        out = subprocess.run([sys.executable, "-c", code, str(catalog.data_dir)], capture_output=True, text=True,
                             timeout=120, check=True).stdout
    assert json.loads(out) == [e.id for e in catalog.query()]
    with sqlite3.connect(catalog.file) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert db.execute("SELECT version FROM schema_version").fetchone()[0] == CATALOG_SCHEMA


def test_a_newer_catalog_is_refused(tmp_path):
    """A catalog of a newer schema is refused with both versions named, not misread."""
    Catalog(tmp_path).close()
    with sqlite3.connect(tmp_path / "catalog.sqlite") as db:
        db.execute("UPDATE schema_version SET version = ?", (CATALOG_SCHEMA + 1,))
    with pytest.raises(RunFileError, match=f"version {CATALOG_SCHEMA + 1}"):
        Catalog(tmp_path)


def test_trajectory_key_is_canonical():
    """The same spec gives the same key whatever the key order; another spec another key."""
    a = trajectory_key({"kind": "sine", "axis": "heave", "amplitude": 0.005, "frequency_hz": 1.0})
    b = trajectory_key({"frequency_hz": 1.0, "amplitude": 0.005, "axis": "heave", "kind": "sine"})
    assert a == b and len(a) == 16 and a != trajectory_key({"kind": "sine", "axis": "roll"})
    assert trajectory_key({}) == "" == trajectory_key("  ")


def test_console_config_retention_is_validated():
    """retention_runs / retention_bytes: None or integers above their bound, named otherwise."""
    assert ConsoleConfig(retention_runs=10, retention_bytes=1 << 30).retention_runs == 10
    for kwargs, text in (({"retention_runs": 0}, "retention_runs"), ({"retention_runs": 2.5}, "retention_runs"),
                         ({"retention_bytes": 10}, r"retention_bytes = 10 \[bytes\]")):
        with pytest.raises(ConfigError, match=text):
            ConsoleConfig(**kwargs)
