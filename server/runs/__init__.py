"""Runs: one run format for every run prs3 makes, recorded from the loop or offline, and their catalog.

- :mod:`server.runs.schema`: the columns (from the history record), their units and the
  typed :class:`RunMetadata`;
- :mod:`server.runs.writer`: the one crash-safe writer (:class:`RunWriter`, :func:`write_run`);
- :mod:`server.runs.recorder`: the loop's history ring into a run file (:func:`record`,
  :class:`Recorder`), and a dead recorder's run continued from the ring (:func:`recover`);
- :mod:`server.runs.motion`: every motion of the loop into its own catalogued run
  (:class:`MotionRecorder`);
- :mod:`server.runs.reader`: the one reader (:func:`read_run` -> :class:`Run`);
- :mod:`server.runs.catalog`: the runs catalog in SQLite (:class:`Catalog`, :class:`RunEntry`);
- :mod:`server.runs.metrics`: error figures (:class:`ErrorFigures`, Tables 5-6);
- :mod:`server.runs.export`, :mod:`server.runs.compare`: CSV/Parquet out, runs side by side;
- :mod:`server.runs.paths`: the data directory (:func:`default_data_dir`).
"""

from server.runs.catalog import CATALOG_SCHEMA, KINDS, OUTCOMES, Catalog, RunEntry, trajectory_key
from server.runs.compare import aligned, compare_rows, compare_table
from server.runs.export import export_csv, export_parquet, read_csv_run
from server.runs.metrics import ErrorFigures, ErrorRow, error_figures, error_row
from server.runs.motion import MotionRecorder
from server.runs.paths import default_data_dir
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
    "CATALOG_SCHEMA",
    "COLUMNS",
    "Catalog",
    "Column",
    "ErrorFigures",
    "ErrorRow",
    "GainChange",
    "KINDS",
    "LoopHandle",
    "MotionRecorder",
    "OUTCOMES",
    "Recorder",
    "Run",
    "RunEntry",
    "RunMetadata",
    "RunSummary",
    "RunWriter",
    "SCHEMA_VERSION",
    "aligned",
    "column_units",
    "compare_rows",
    "compare_table",
    "default_data_dir",
    "error_figures",
    "error_row",
    "export_csv",
    "export_parquet",
    "metadata_from_status",
    "parse_gains",
    "part_files",
    "parts_dir",
    "read_csv_run",
    "read_run",
    "record",
    "recover",
    "trajectory_key",
    "write_run",
]
