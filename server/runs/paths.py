"""Where prs3 keeps its runs: the data directory, the catalog file and the run files' layout.

::

    <data_dir>/catalog.sqlite                  the runs catalog (server.runs.catalog)
    <data_dir>/runs/<YYYY>/<MM>/<id>.parquet   one run file per run (UTC year and month of its start)

The data directory is ``$PRS3_DATA_DIR`` if set, else the user's data directory
(``platformdirs.user_data_dir("prs3")``: ``~/.local/share/prs3`` on Linux).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CATALOG_FILE", "DATA_DIR_ENV", "RUNS_SUBDIR", "catalog_file", "default_data_dir", "runs_dir"]

DATA_DIR_ENV = "PRS3_DATA_DIR"
"""Environment variable that overrides the default data directory."""
CATALOG_FILE = "catalog.sqlite"
"""The catalog's file name in the data directory."""
RUNS_SUBDIR = "runs"
"""The run files' directory in the data directory."""


def default_data_dir() -> Path:
    """``$PRS3_DATA_DIR`` if set (and not empty), else ``platformdirs.user_data_dir("prs3")``."""
    env = os.environ.get(DATA_DIR_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_data_dir("prs3", appauthor=False))


def catalog_file(data_dir: str | Path | None = None) -> Path:
    """The catalog file of ``data_dir`` (None: :func:`default_data_dir`)."""
    return (default_data_dir() if data_dir is None else Path(data_dir)) / CATALOG_FILE


def runs_dir(data_dir: str | Path | None = None) -> Path:
    """The run files' directory of ``data_dir`` (None: :func:`default_data_dir`)."""
    return (default_data_dir() if data_dir is None else Path(data_dir)) / RUNS_SUBDIR
