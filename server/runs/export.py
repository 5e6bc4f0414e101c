"""A run out of prs3: CSV (exact: ``read_csv_run`` gives back every bit) and Parquet (the run format).

CSV layout::

    # prs3 run r-20261221-174501-0a1b
    # metadata {"schema": 1, "producer": "recorder", ...}
    index,t,period,...,flags
    0,0.001,0.001,...,0

Line 1 names the run, line 2 holds its :class:`~server.runs.schema.RunMetadata` as JSON,
line 3 the column names of :data:`~server.runs.schema.COLUMNS` (units: :func:`~server.runs.column_units`,
all SI), then one row per sample. Floats are written with ``repr`` (the shortest text that
reads back to the same double), integers as integers, so the round trip is bit-exact (NaN
and ±inf included).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from server.control.link.shm import FIELD_UNITS, RECORD_DTYPE
from server.errors import RunFileError
from server.runs.reader import Run, read_run
from server.runs.schema import COLUMNS, RunMetadata, arrow_schema, table_from_records

__all__ = ["export_csv", "export_parquet", "read_csv_run"]

_MAGIC = "# prs3 run "
_META = "# metadata "


def _run(run: Run | str | Path) -> Run:
    return run if isinstance(run, Run) else read_run(run)


@contextlib.contextmanager
def _atomic(out: Path, what: str) -> Iterator[Path]:
    """A temporary file beside ``out``, renamed to ``out`` once the block wrote it (RunFileError
    naming ``what`` and the OS error otherwise, and no half file left)."""
    tmp = out.with_name(out.name + ".tmp")
    try:
        yield tmp
        os.replace(tmp, out)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise RunFileError(f"cannot write {what} {out}: {exc.strerror or exc}") from None


def export_csv(run: Run | str | Path, path: str | Path, *, run_id: str | None = None) -> Path:
    """Write ``run`` (a :class:`~server.runs.Run` or a run file) as CSV at ``path``; returns the path.

    Args:
        run_id: the id on the first line (default: the run file's name without ``.parquet``).

    Raises:
        RunFileError: the run cannot be read, or ``path`` cannot be written (OS error named).
    """
    r = _run(run)
    out = Path(path)
    columns: list[list[str]] = []
    for c in COLUMNS:
        values = r.records[c.field] if c.item < 0 else r.records[c.field][:, c.item]
        if c.dtype.kind == "f":
            columns.append([repr(v) for v in values.astype(np.float64).tolist()])
        else:
            columns.append([str(v) for v in values.tolist()])
    with _atomic(out, "CSV") as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as f:
        f.write(f"{_MAGIC}{run_id or r.path.name.removesuffix('.parquet')}\n")
        f.write(f"{_META}{r.metadata.to_json()}\n")
        f.write(",".join(c.name for c in COLUMNS) + "\n")
        for row in zip(*columns, strict=True):
            f.write(",".join(row))
            f.write("\n")
    return out


def read_csv_run(path: str | Path) -> Run:
    """Read :func:`export_csv`'s file back as a :class:`~server.runs.Run` (bit-exact samples, metadata).

    Raises:
        RunFileError: not a prs3 CSV run (missing header lines or columns, a bad value: line named).
    """
    p = Path(path)
    try:
        with open(p, encoding="utf-8") as f:
            head = f.readline()
            meta_line = f.readline()
            header = f.readline().rstrip("\n").split(",")
            lines = f.read().splitlines()
    except OSError as exc:
        raise RunFileError(f"cannot read CSV {p}: {exc.strerror or exc}") from None
    if not head.startswith(_MAGIC) or not meta_line.startswith(_META):
        raise RunFileError(f"{p} is not a prs3 CSV run (line 1 must be '{_MAGIC}<id>', line 2 '{_META}{{...}}')")
    metadata = RunMetadata.from_json(meta_line[len(_META):], source=str(p))
    names = [c.name for c in COLUMNS]
    if header != names:
        missing = sorted(set(names) - set(header))
        raise RunFileError(f"{p}: line 3 must name the run columns {','.join(names)}"
                           + (f" (missing {', '.join(missing)})" if missing else ""))
    records = np.zeros(len(lines), RECORD_DTYPE)
    cells = [line.split(",") for line in lines]
    for k, row in enumerate(cells):
        if len(row) != len(names):
            raise RunFileError(f"{p} line {k + 4}: {len(row)} values, expected {len(names)}")
    by_column = list(zip(*cells, strict=True)) if cells else [() for _ in names]
    for c, values in zip(COLUMNS, by_column, strict=True):
        try:
            if c.dtype.kind == "f":
                array = np.array([float(v) for v in values], dtype=np.float64)
            else:
                array = np.array([int(v) for v in values], dtype=c.dtype)
        except ValueError as exc:
            raise RunFileError(f"{p}: column {c.name}: {exc}") from None
        if c.item < 0:
            records[c.field] = array
        else:
            records[c.field][:, c.item] = array
    records.setflags(write=False)
    return Run(records, metadata, dict(FIELD_UNITS), True, p)


def export_parquet(run: Run | str | Path, path: str | Path) -> Path:
    """Write ``run`` as a run file (the one run schema, closed) at ``path``; returns the path.

    Raises:
        RunFileError: the run cannot be read, or ``path`` cannot be written.
    """
    r = _run(run)
    out = Path(path)
    with _atomic(out, "Parquet") as tmp:
        pq.write_table(table_from_records(r.records, arrow_schema(r.metadata)), tmp, compression="zstd")
    return out


