"""The one run writer: crash-safe parts, resume from them, whole offline runs, failures kept and retried."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from server.control.link.shm import RECORD_DTYPE
from server.errors import RunFileError
from server.runs import (
    RunMetadata,
    RunWriter,
    part_files,
    parts_dir,
    read_run,
    write_run,
)
from server.runs.schema import part_metadata


def _records(start: int, n: int) -> np.ndarray:
    rec = np.zeros(n, RECORD_DTYPE)
    rec["index"] = np.arange(start, start + n)
    rec["t"] = rec["index"] * 1e-3
    return rec


def test_parts_name_their_index_range_and_resume_continues_them(tmp_path):
    """Each part says its first and last index and the loss so far; a resumed writer continues the numbering."""
    path = tmp_path / "r.parquet"
    w = RunWriter(path, RunMetadata(controller="pd-g"))
    for k in range(3):
        w.append(_records(100 * k, 100))
        w.note_lost(k)
        assert w.flush()
    (parts_dir(path) / "part-000003.tmp").write_bytes(b"half a part")  # its writer died mid-write
    info = part_metadata(pq.read_schema(part_files(path)[-1]))
    assert info == {"first_index": 200, "last_index": 299, "rows": 100, "lost": 2}
    again = RunWriter.resume(path)
    assert (again.samples, again.last_index, again.lost, again.gaps) == (300, 299, 2, 0)
    again.append(_records(305, 10))  # five indices never seen
    summary = again.close()
    run = read_run(path)
    assert summary.samples == run.samples == 310 and summary.gaps == 5 and run.metadata.controller == "pd-g"
    assert run.metadata.summary == summary and run.metadata.stopped_unix is not None


def test_write_run_replaces_only_when_asked(tmp_path):
    """write_run refuses an existing run unless overwrite; an empty run is a valid, closed run."""
    path = tmp_path / "o.parquet"
    write_run(path, _records(0, 5), RunMetadata(producer="experiment"))
    with pytest.raises(RunFileError, match="exists already"):
        write_run(path, _records(0, 5), RunMetadata(producer="experiment"))
    write_run(path, _records(0, 0), RunMetadata(producer="experiment"), overwrite=True)
    run = read_run(path)
    assert run.samples == 0 and run.summary.first_index == -1 and run.complete


def test_a_directory_that_cannot_be_made_is_named(tmp_path):
    """A run under a path that is a file: RunFileError naming the path and the OS error, before any sample."""
    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(RunFileError, match=r"cannot record into .*file/r.parquet: making .* failed: Not a directory"):
        RunWriter(tmp_path / "file" / "r.parquet", RunMetadata())


def test_a_closed_run_takes_no_more_samples(tmp_path):
    """Appending to a closed run is refused; closing again returns the same summary."""
    w = RunWriter(tmp_path / "c.parquet", RunMetadata())
    w.append(_records(0, 3))
    first = w.close()
    assert w.close() == first
    with pytest.raises(RunFileError, match="is closed"):
        w.append(_records(3, 1))
