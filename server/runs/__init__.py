"""Runs: one run format for every run prs3 makes, recorded from the loop or offline.

- :mod:`server.runs.schema`: the columns (from the history record), their units and the
  typed :class:`RunMetadata`;
- :mod:`server.runs.writer`: the one crash-safe writer (:class:`RunWriter`, :func:`write_run`);
- :mod:`server.runs.recorder`: the loop's history ring into a run file (:func:`record`,
  :class:`Recorder`), and a dead recorder's run continued from the ring (:func:`recover`);
- :mod:`server.runs.reader`: the one reader (:func:`read_run` -> :class:`Run`).
"""

from server.runs.reader import Run, read_run
from server.runs.recorder import (
    LoopHandle,
    Recorder,
    metadata_from_status,
    record,
    recover,
)
from server.runs.schema import (
    COLUMNS,
    SCHEMA_VERSION,
    Column,
    GainChange,
    RunMetadata,
    RunSummary,
    column_units,
    parse_gains,
)
from server.runs.writer import RunWriter, part_files, parts_dir, write_run

__all__ = [
    "COLUMNS",
    "Column",
    "GainChange",
    "LoopHandle",
    "Recorder",
    "Run",
    "RunMetadata",
    "RunSummary",
    "RunWriter",
    "SCHEMA_VERSION",
    "column_units",
    "metadata_from_status",
    "parse_gains",
    "part_files",
    "parts_dir",
    "read_run",
    "record",
    "recover",
    "write_run",
]
