"""Run recorder: every sample of the shared history ring into a Parquet run file.

While recording, each flush (at least every ``flush_interval``, default 1 s) writes the
buffered samples as a complete, closed Parquet file ``<run>.parts/part-NNNNNN.parquet``
(written to a temporary name, then renamed), so a crash of the front end loses at most the
samples since the last flush: a Parquet file is readable only once its footer is written,
and row groups of one open file would all be lost. :meth:`Recorder.close` merges the parts
into ``<run>.parquet`` and removes them; :func:`read_run` reads either (a run whose recorder
died is read from its parts).

Columns: each :data:`~server.control.link.shm.RECORD_DTYPE` field; 3-vectors as ``<field>_1..3``
(slider or axis 1, 2, 3), each with its unit in the field metadata. The schema metadata
key ``prs3`` holds JSON: the run's metadata (robot file, model, controller, gains,
trajectory, prs3 version, ...) and, in the merged file, a summary (samples, lost, gaps).
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

import server
from server.control.link.shm import FIELD_UNITS, RECORD_DTYPE, SharedState
from server.errors import RunFileError

__all__ = ["Recorder", "Run", "RunSummary", "parts_dir", "read_run"]

_META_KEY = b"prs3"


def parts_dir(path: str | Path) -> Path:
    """Directory of the closed parts of a run being recorded at ``path``."""
    p = Path(path)
    return p.with_name(p.name + ".parts")


def _columns() -> list[tuple[str, str, int]]:
    """(column, record field, item) for every column; item -1 for a scalar field."""
    out = []
    for name in RECORD_DTYPE.names:
        sub = RECORD_DTYPE.fields[name][0]
        if sub.shape:
            out += [(f"{name}_{k + 1}", name, k) for k in range(sub.shape[0])]
        else:
            out.append((name, name, -1))
    return out


_COLUMNS = _columns()


def _schema(metadata: dict[str, Any]) -> pa.Schema:
    fields = []
    for column, name, item in _COLUMNS:
        base = RECORD_DTYPE.fields[name][0]
        base = base.subdtype[0] if base.subdtype else base
        unit = FIELD_UNITS[name].split(",")[item] if item >= 0 and "," in FIELD_UNITS[name] else FIELD_UNITS[name]
        fields.append(pa.field(column, pa.from_numpy_dtype(base), nullable=False, metadata={"unit": unit}))
    return pa.schema(fields, metadata={_META_KEY: json.dumps(metadata, default=str).encode()})


def _table(records: npt.NDArray[Any], schema: pa.Schema) -> pa.Table:
    arrays = [records[name] if item < 0 else np.ascontiguousarray(records[name][:, item])
              for _, name, item in _COLUMNS]
    return pa.Table.from_arrays(arrays, schema=schema)


@dataclass(frozen=True)
class RunSummary:
    """What a recording holds: samples written, samples the ring lost, index gaps found."""

    path: Path
    samples: int
    lost: int
    gaps: int
    first_index: int
    last_index: int


class Recorder:
    """Drains a :class:`SharedState` history ring into a run file.

    Args:
        state: the attached shared state.
        path: run file to write (``.parquet``).
        metadata: JSON-able description of the run (robot file, model, controller, gains,
            trajectory...); the prs3 version and the start time are added.
        flush_interval: longest time between two flushes to disk [s].
        start: record from the next sample written ("latest") or the oldest still held.
    """

    def __init__(self, state: SharedState, path: str | Path, metadata: dict[str, Any] | None = None, *,
                 flush_interval: float = 1.0, start: str = "latest") -> None:
        if not flush_interval > 0.0:
            raise ValueError(f"flush_interval must be > 0 [s], got {flush_interval!r}")
        self.path = Path(path)
        self._parts = parts_dir(self.path)
        if self.path.exists() or self._parts.exists():
            raise RunFileError(f"run file {self.path} (or its parts) exists already: choose a new name")
        self._parts.mkdir(parents=True)
        self.metadata = {**(metadata or {}), "prs3_version": server.__version__,
                         "started_unix": time.time(), "record_layout": RECORD_DTYPE.descr}
        self._schema = _schema(self.metadata)
        self._reader = state.reader(start)  # type: ignore[arg-type]
        self._buffer: list[npt.NDArray[Any]] = []
        self._buffered = 0
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._part = 0
        self._expected = -1
        self.samples = 0
        """Samples written to disk."""
        self.gaps = 0
        """Missing indices found between consecutive samples."""
        self._first = -1
        self._last = -1
        self._closed = False

    @property
    def lost(self) -> int:
        """Samples the ring overwrote before the recorder read them."""
        return self._reader.lost

    def poll(self) -> int:
        """Drain the ring; flush if ``flush_interval`` has passed. Returns the samples drained."""
        records = self._reader.drain()
        if len(records):
            self._account(records["index"])
            self._buffer.append(records)
            self._buffered += len(records)
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()
        return len(records)

    def flush(self) -> None:
        """Write the buffered samples as one closed part file."""
        self._last_flush = time.monotonic()
        if not self._buffered:
            return
        records = np.concatenate(self._buffer) if len(self._buffer) > 1 else self._buffer[0]
        self._buffer, self._buffered = [], 0
        final = self._parts / f"part-{self._part:06d}.parquet"
        tmp = final.with_suffix(".tmp")
        pq.write_table(_table(records, self._schema), tmp, compression="zstd")
        os.replace(tmp, final)  # a part exists only once it is complete
        self._part += 1
        self.samples += len(records)

    def run(self, stop: threading.Event, *, poll_interval: float = 0.05) -> RunSummary:
        """Poll until ``stop`` is set, then close (for a recorder thread)."""
        while not stop.wait(poll_interval):
            self.poll()
        self.poll()
        return self.close()

    def close(self) -> RunSummary:
        """Flush, merge the parts into the run file and remove them."""
        if not self._closed:
            self.flush()
            summary = {"samples": self.samples, "lost": self.lost, "gaps": self.gaps,
                       "first_index": self._first, "last_index": self._last, "stopped_unix": time.time()}
            _merge(self._parts, self.path, {**self.metadata, "summary": summary})
            self._closed = True
        return RunSummary(self.path, self.samples, self.lost, self.gaps, self._first, self._last)

    def _account(self, index: npt.NDArray[np.uint64]) -> None:
        idx = index.astype(np.int64)
        if self._first < 0:
            self._first = int(idx[0])
        elif int(idx[0]) != self._expected:
            self.gaps += int(idx[0]) - self._expected
        steps = np.diff(idx)
        if steps.size and not np.all(steps == 1):
            self.gaps += int(np.sum(steps[steps != 1] - 1))
        self._last = int(idx[-1])
        self._expected = self._last + 1


def _part_files(parts: Path) -> list[Path]:
    return sorted(parts.glob("part-*.parquet"))


def _merge(parts: Path, path: Path, metadata: dict[str, Any], *, rows_per_group: int = 1 << 16) -> None:
    schema = _schema(metadata)
    tmp = path.with_name(path.name + ".tmp")
    with pq.ParquetWriter(tmp, schema, compression="zstd") as writer:
        pending: list[pa.Table] = []
        rows = 0
        for part in _part_files(parts):
            table = pq.read_table(part).replace_schema_metadata(schema.metadata)
            pending.append(table)
            rows += table.num_rows
            if rows >= rows_per_group:
                writer.write_table(pa.concat_tables(pending), row_group_size=rows_per_group)
                pending, rows = [], 0
        if pending:
            writer.write_table(pa.concat_tables(pending), row_group_size=rows_per_group)
    os.replace(tmp, path)
    shutil.rmtree(parts)


@dataclass(frozen=True)
class Run:
    """A recorded run: one array per record field ((N, 3) for 3-vectors) and the metadata."""

    columns: dict[str, npt.NDArray[Any]]
    metadata: dict[str, Any]
    complete: bool
    """False if read from the parts of a recording that was never closed (a crash)."""

    @property
    def samples(self) -> int:
        return len(self.columns["index"])

    def __getitem__(self, field: str) -> npt.NDArray[Any]:
        return self.columns[field]


def read_run(path: str | Path) -> Run:
    """Read a run file, or the parts a crashed recorder left.

    Raises:
        RunFileError: neither exists, or the file is not a prs3 recording.
    """
    p = Path(path)
    parts = parts_dir(p)
    if p.exists():
        table, complete = pq.read_table(p), True
    elif parts.exists() and _part_files(parts):
        table, complete = pa.concat_tables([pq.read_table(f) for f in _part_files(parts)]), False
    else:
        raise RunFileError(f"no run file {p} (and no parts in {parts})")
    raw = (table.schema.metadata or {}).get(_META_KEY)
    if raw is None:
        raise RunFileError(f"{p} is not a prs3 recording (no '{_META_KEY.decode()}' metadata)")
    columns: dict[str, npt.NDArray[Any]] = {}
    for name in RECORD_DTYPE.names:
        sub = RECORD_DTYPE.fields[name][0]
        if sub.shape:
            columns[name] = np.column_stack([table.column(f"{name}_{k + 1}").to_numpy() for k in range(sub.shape[0])])
        else:
            columns[name] = table.column(name).to_numpy()
    return Run(columns, json.loads(raw), complete)
