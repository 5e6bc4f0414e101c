"""Export and compare (server.runs.export, server.runs.compare): CSV and Parquet round trips bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.link.shm import RECORD_DTYPE
from server.errors import ConfigError, RunFileError
from server.runs import (
    COLUMNS,
    Catalog,
    GainChange,
    RunMetadata,
    aligned,
    compare_rows,
    compare_table,
    export_csv,
    export_parquet,
    read_csv_run,
    read_run,
    write_run,
)


def awkward_records(n: int = 3000, seed: int = 1) -> np.ndarray:
    """Every field filled with values whose text form is hard: random doubles over many magnitudes,
    subnormals, -0.0, ±inf, NaN, the integer fields' extremes."""
    rng = np.random.default_rng(seed)
    raw = rng.integers(0, 256, size=n * RECORD_DTYPE.itemsize, dtype=np.uint8)
    r = np.frombuffer(raw.tobytes(), RECORD_DTYPE).copy()
    for c in COLUMNS:
        if c.dtype.kind == "f":
            col = r[c.field] if c.item < 0 else r[c.field][:, c.item]
            col[np.isnan(col)] = np.nan  # one NaN bit pattern (the loop writes numpy's NaN)
    r["t"][:6] = [0.0, -0.0, 5e-324, np.inf, -np.inf, np.nan]
    r["sliders"][0] = [1 / 3, 0.1 + 0.2, 2.0 ** -1074]
    r["index"][-1] = np.iinfo(np.uint64).max
    r["controller"][-1] = np.iinfo(np.int16).min
    return r


def as_bytes(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


@pytest.fixture
def run_file(tmp_path):
    path = tmp_path / "r-20261221-120000-abcd.parquet"
    meta = RunMetadata(controller="pd-gravity", gains={"kp": [1.5, 2.0, 3.0]}, trajectory="sine, 1 Hz",
                       gain_changes=(GainChange(1.25, "pid", {"ki": [0.1, 0.2, 0.3]}),), backend="sim",
                       period=1e-3, started_unix=1.8e9, notes={"operator": "ab"})
    write_run(path, awkward_records(), meta)
    return path


def test_csv_round_trip_is_bit_exact(run_file, tmp_path):
    """CSV -> read_csv_run: the same bytes in every field (NaN, ±0, ±inf, subnormals), the same metadata."""
    run = read_run(run_file)
    out = export_csv(run, tmp_path / "run.csv")
    lines = out.read_text().splitlines()
    assert lines[0] == "# prs3 run r-20261221-120000-abcd" and lines[2] == ",".join(c.name for c in COLUMNS)
    back = read_csv_run(out)
    assert as_bytes(back.records) == as_bytes(run.records)
    assert back.metadata == run.metadata and back.units == run.units


def test_parquet_export_is_equal(run_file, tmp_path):
    """Parquet export reads back as the same records and metadata."""
    run = read_run(run_file)
    back = read_run(export_parquet(run_file, tmp_path / "copy.parquet"))
    assert as_bytes(back.records) == as_bytes(run.records) and back.metadata == run.metadata and back.complete


def test_bad_csv_is_refused(tmp_path):
    """A CSV without the prs3 header lines is refused, naming what is expected."""
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(RunFileError, match="not a prs3 CSV run"):
        read_csv_run(bad)


def test_compare_table_side_by_side(tmp_path):
    """Two runs' error figures side by side in mm; fewer than two is refused."""
    catalog = Catalog(tmp_path / "data")
    entries = []
    for k, offset in enumerate((1e-3, 3e-3)):
        n = 400
        r = np.zeros(n, RECORD_DTYPE)
        r["t"] = 5.0 + np.arange(n) * 1e-3
        r["state"] = 3
        r["slider_ref"] = 0.2
        r["sliders"] = 0.2 + offset
        run_id, path = catalog.new_run_path()
        write_run(path, r, RunMetadata(controller=f"law{k}", started_unix=1.8e9 + k))
        entries.append(catalog.add(path, kind="motion", run_id=run_id))
    text = compare_table(entries)
    assert entries[0].id in text and entries[1].id in text and "law0" in text
    rms = next(line for line in text.splitlines() if line.startswith("RMS s1"))
    assert rms.split()[-2:] == ["1", "3"]  # mm
    rows = {(r["figure"], r["joint"]): r["values"] for r in compare_rows(entries)}
    assert rows[("rss", "s2")] == pytest.approx([1e3 * 1e-3 * np.sqrt(400), 1e3 * 3e-3 * np.sqrt(400)])
    assert rows[("samples", "")] == [400, 400]
    t = aligned(read_run(entries[0].path), entries[0])
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.399)
    with pytest.raises(ConfigError, match="2 or more"):
        compare_table(entries[:1])
    catalog.close()


def test_an_export_that_cannot_be_written_names_the_file_and_leaves_no_half_file(tmp_path):
    """Export into a directory that does not exist: RunFileError naming the format and the file; no
    temporary file is left; a later export to a good path still works."""
    run_path = tmp_path / "run.parquet"
    write_run(run_path, awkward_records(50), RunMetadata(producer="experiment", controller="pd-g"))
    for export, what in ((export_csv, "CSV"), (export_parquet, "Parquet")):
        bad = tmp_path / "missing" / f"out.{what.lower()}"
        with pytest.raises(RunFileError, match=rf"cannot write {what} .*out\.{what.lower()}"):
            export(run_path, bad)
        assert not bad.parent.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.parquet"]
    assert export_csv(run_path, tmp_path / "ok.csv").exists()
