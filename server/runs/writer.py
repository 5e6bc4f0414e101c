"""Crash-safe writer of one run file (the recorder's and the experiments' one writer).

Each :meth:`RunWriter.flush` writes the buffered samples as a complete, closed Parquet file
``<run>.parts/part-NNNNNN.parquet`` (written to a temporary name, then renamed), so a crash
of the writing process loses at most the samples since the last flush: a Parquet file is
readable only once its footer is written, and row groups of one open file would all be lost.
Every part names the first and last index it holds and the samples lost so far
(:func:`~server.runs.schema.part_metadata`), which is where a resumed recording continues.
:meth:`RunWriter.close` merges the parts into ``<run>.parquet`` and removes them.

A write that fails (directory unwritable, disk full) loses nothing: the samples stay in
memory, every later flush tries again, :attr:`RunWriter.error` says what failed meanwhile,
and :meth:`RunWriter.close` raises :class:`~server.errors.RunFileError` (path, OS error,
samples on disk and in memory) until the run could be written; it may be called again.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from server.errors import RunFileError
from server.runs.schema import (
    META_KEY,
    RunMetadata,
    RunSummary,
    arrow_schema,
    part_metadata,
    table_from_records,
)

__all__ = ["RunWriter", "part_files", "parts_dir", "write_run"]


def parts_dir(path: str | Path) -> Path:
    """Directory of the closed parts of a run being written at ``path``."""
    p = Path(path)
    return p.with_name(p.name + ".parts")


def part_files(path: str | Path) -> list[Path]:
    """The complete part files of the run at ``path``, in writing order."""
    return sorted(parts_dir(path).glob("part-*.parquet"))


def _os_reason(exc: OSError) -> str:
    return f"{exc.strerror or exc} (errno {exc.errno})" if exc.errno else str(exc)


class RunWriter:
    """Writes the samples of one run into a run file through crash-safe parts.

    Args:
        path: the run file (``.parquet``); neither it nor its parts may exist.
        metadata: the run's metadata (stored in every part and in the merged file).
        overwrite: replace an existing run file (and stale parts) instead of refusing.

    Raises:
        RunFileError: the run exists already, or its parts directory cannot be made.
    """

    def __init__(self, path: str | Path, metadata: RunMetadata, *, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.parts = parts_dir(self.path)
        if overwrite:
            self.path.unlink(missing_ok=True)
            shutil.rmtree(self.parts, ignore_errors=True)
        elif self.path.exists() or self.parts.exists():
            raise RunFileError(f"run file {self.path} (or its parts) exists already: choose a new name")
        try:
            self.parts.mkdir(parents=True)
        except OSError as exc:
            raise RunFileError(f"cannot record into {self.path}: making {self.parts} failed: "
                               f"{_os_reason(exc)}") from None
        self._init(metadata)

    def _init(self, metadata: RunMetadata) -> None:
        self.metadata = metadata
        self._buffer: list[npt.NDArray[Any]] = []
        self.buffered = 0
        """Samples held in memory, not on disk yet."""
        self.samples = 0
        """Samples on disk (in parts, or in the merged file once closed)."""
        self.gaps = 0
        """Indices missing between consecutive samples."""
        self.first_index = -1
        self.last_index = -1
        self.lost = 0
        """Samples the producer lost before they reached the writer (it says how many, :meth:`note_lost`)."""
        self.error: RunFileError | None = None
        """The latest write failure while it lasts (``None`` once the samples are on disk)."""
        self.closed = False
        self._part = 0

    @classmethod
    def resume(cls, path: str | Path) -> RunWriter:
        """Continue an unclosed run from its parts (its metadata from the latest part).

        Raises:
            RunFileError: the run is closed already, or has no part to continue from.
        """
        self = cls.__new__(cls)
        self.path = Path(path)
        self.parts = parts_dir(self.path)
        if self.path.exists():
            raise RunFileError(f"run {self.path} is closed already: nothing to resume")
        files = part_files(self.path)
        if not files:
            raise RunFileError(f"run {self.path} has no part in {self.parts} to resume from")
        for stale in self.parts.glob("*.tmp"):
            stale.unlink(missing_ok=True)  # a part whose writer died before the rename
        schema = pq.read_schema(files[-1])
        self._init(RunMetadata.from_json((schema.metadata or {})[META_KEY], source=str(files[-1])))
        for f in files:
            self._account(pq.read_table(f, columns=["index"]).column("index").to_numpy())
            self.samples += pq.read_metadata(f).num_rows
        last = part_metadata(schema) or {}
        self.lost = int(last.get("lost", 0))
        self._part = int(files[-1].stem.split("-")[1]) + 1
        return self

    def append(self, records: npt.NDArray[Any]) -> None:
        """Buffer :data:`~server.control.link.shm.RECORD_DTYPE` records (written at the next flush)."""
        if self.closed:
            raise RunFileError(f"run {self.path} is closed: no more samples can be added")
        if len(records):
            self._account(records["index"])
            self._buffer.append(records)
            self.buffered += len(records)

    def note_lost(self, lost: int) -> None:
        """The producer's count of samples lost so far (stored with every part)."""
        self.lost = int(lost)

    def flush(self) -> bool:
        """Write the buffered samples as one part; False (and :attr:`error` set) if that failed."""
        if not self.buffered:
            return True
        records = np.concatenate(self._buffer) if len(self._buffer) > 1 else self._buffer[0]
        self._buffer = [records]
        final = self.parts / f"part-{self._part:06d}.parquet"
        tmp = final.with_suffix(".tmp")
        info = {"first_index": int(records["index"][0]), "last_index": int(records["index"][-1]),
                "rows": len(records), "lost": self.lost}
        try:
            pq.write_table(table_from_records(records, arrow_schema(self.metadata, info)), tmp, compression="zstd")
            os.replace(tmp, final)  # a part exists only once it is complete
        except OSError as exc:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
            self.error = RunFileError(
                f"run {self.path}: writing {final.name} into {self.parts} failed: {_os_reason(exc)}; "
                f"{self.samples} samples on disk, {self.buffered} held in memory (retried at every flush)")
            return False
        self._buffer, self.buffered = [], 0
        self._part += 1
        self.samples += len(records)
        self.error = None
        return True

    def close(self, *, stopped_unix: float | None = None) -> RunSummary:
        """Flush, merge the parts into the run file (with its summary) and remove them.

        Raises:
            RunFileError: the samples could not all be written (path, OS error, samples on
                disk and in memory named); nothing is lost, and ``close`` may be called again.
        """
        summary = RunSummary(self.samples + self.buffered, self.lost, self.gaps, self.first_index, self.last_index)
        if self.closed:
            return summary
        if not self.flush():
            raise RunFileError(f"recording {self.path} not closed: {self.error}; make {self.parts.parent} "
                               f"writable and close it again")
        final = replace(self.metadata, summary=summary,
                        stopped_unix=time.time() if stopped_unix is None else stopped_unix)
        try:
            _merge(part_files(self.path), self.path, final)
        except OSError as exc:
            self.error = RunFileError(
                f"recording {self.path} not closed: merging its parts failed: {_os_reason(exc)}; "
                f"{self.samples} samples on disk in {self.parts}, 0 in memory; close it again")
            raise self.error from None
        shutil.rmtree(self.parts, ignore_errors=True)  # the run file is complete: a leftover part is a duplicate
        self.metadata, self.closed, self.error = final, True, None
        return summary

    def _account(self, index: npt.NDArray[np.uint64]) -> None:
        idx = index.astype(np.int64)
        if not idx.size:
            return
        if self.first_index < 0:
            self.first_index = int(idx[0])
        elif int(idx[0]) != self.last_index + 1:
            self.gaps += max(0, int(idx[0]) - self.last_index - 1)
        steps = np.diff(idx)
        if steps.size and not np.all(steps == 1):
            self.gaps += int(np.sum(steps[steps > 1] - 1))
        self.last_index = int(idx[-1])


def _merge(parts: list[Path], path: Path, metadata: RunMetadata, *, rows_per_group: int = 1 << 16) -> None:
    schema = arrow_schema(metadata)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with pq.ParquetWriter(tmp, schema, compression="zstd") as writer:
            pending: list[pa.Table] = []
            rows = 0
            for part in parts:
                table = pq.read_table(part).replace_schema_metadata(schema.metadata)
                pending.append(table)
                rows += table.num_rows
                if rows >= rows_per_group:
                    writer.write_table(pa.concat_tables(pending), row_group_size=rows_per_group)
                    pending, rows = [], 0
            if pending or not parts:
                writer.write_table(pa.concat_tables(pending) if pending else schema.empty_table(),
                                   row_group_size=rows_per_group)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise


def write_run(path: str | Path, records: npt.NDArray[Any], metadata: RunMetadata, *,
              overwrite: bool = False) -> RunSummary:
    """Write a whole run at once (an offline run) through :class:`RunWriter`.

    Raises:
        RunFileError: the run exists (and not ``overwrite``), or cannot be written.
    """
    writer = RunWriter(path, metadata, overwrite=overwrite)
    writer.append(records)
    try:
        return writer.close()
    except RunFileError:
        shutil.rmtree(writer.parts, ignore_errors=True)  # an offline run can be run again: no half file
        raise
