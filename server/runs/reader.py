"""The one reader of run files: every run prs3 made, recorded or offline, closed or not."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from server.errors import NotFoundError, RunFileError
from server.runs.schema import (
    COLUMNS,
    META_KEY,
    RunMetadata,
    RunSummary,
    records_from_table,
)
from server.runs.writer import part_files, parts_dir

__all__ = ["Run", "read_run"]


@dataclass(frozen=True)
class Run:
    """A run read from its file.

    Attributes:
        records: every sample as a :data:`~server.control.link.shm.RECORD_DTYPE` record.
        metadata: the run's typed metadata.
        units: unit of every record field (``"m,rad,rad"`` for the pose fields).
        complete: False if read from the parts of a recording never closed (a crash).
        path: the run file.
    """

    records: npt.NDArray[Any]
    metadata: RunMetadata
    units: dict[str, str]
    complete: bool
    path: Path

    @property
    def samples(self) -> int:
        """Rows in the run."""
        return len(self.records)

    @property
    def fields(self) -> tuple[str, ...]:
        """The record fields, in file order."""
        return tuple(self.records.dtype.names or ())

    @property
    def summary(self) -> RunSummary:
        """The stored summary of a closed run; computed from the rows for an unclosed one."""
        if self.metadata.summary is not None:
            return self.metadata.summary
        idx = self.records["index"].astype(np.int64)
        if not idx.size:
            return RunSummary(0, 0, 0, -1, -1)
        gaps = int(idx[-1] - idx[0] + 1 - idx.size)
        return RunSummary(idx.size, 0, gaps, int(idx[0]), int(idx[-1]))

    def __getitem__(self, field: str) -> npt.NDArray[Any]:
        """One field's values: (N,) for a scalar, (N, 3) for a 3-vector (units in :attr:`units`).

        Raises:
            RunFileError: no such field (the fields are listed).
        """
        if field not in self.fields:
            raise NotFoundError(f"no field {field!r} in a run (fields: {', '.join(self.fields)})")
        return self.records[field]


def _units(schema: pa.Schema) -> dict[str, str]:
    units: dict[str, list[str]] = {}
    for c in COLUMNS:
        meta = schema.field(c.name).metadata or {}
        units.setdefault(c.field, []).append(meta.get(b"unit", b"").decode())
    return {k: v[0] if len(set(v)) == 1 else ",".join(v) for k, v in units.items()}


def read_run(path: str | Path) -> Run:
    """Read a run file, or the parts a recorder left when it died before closing the run.

    Raises:
        RunFileError: neither exists, the file is not a prs3 run, or not of this run schema
            (missing columns, another schema version, malformed metadata: each named).
    """
    p = Path(path)
    parts = parts_dir(p)
    try:
        if p.exists():
            table, complete = pq.read_table(p), True
            meta_schema = table.schema
        elif part_files(p):
            files = part_files(p)
            table = pa.concat_tables([pq.read_table(f).replace_schema_metadata(None) for f in files])
            complete = False
            meta_schema = pq.read_schema(files[-1])  # the latest metadata (gain changes so far)
        else:
            raise RunFileError(f"no run file {p} (and no parts in {parts})")
    except (pa.ArrowInvalid, OSError) as exc:
        raise RunFileError(f"{p} cannot be read as a Parquet run file: {exc}") from None
    raw = (meta_schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise RunFileError(f"{p} is not a prs3 run (no '{META_KEY.decode()}' metadata): written by "
                           f"another program, or by a prs3 before the one run schema")
    metadata = RunMetadata.from_json(raw, source=str(p))
    records = records_from_table(table, source=str(p))
    records.setflags(write=False)
    return Run(records, metadata, _units(table.schema), complete, p)
