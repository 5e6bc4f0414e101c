"""Runs side by side: the error table of two or more runs, and a run's time axis from its trajectory start.

::

    print(compare_table([catalog.get(a), catalog.get(b)]))
    t = aligned(read_run(entry.path), entry)      # [s] from the trajectory's first sample
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError
from server.runs.catalog import RunEntry
from server.runs.reader import Run

__all__ = ["FIGURES", "aligned", "compare_rows", "compare_table"]

FIGURES = (("sum_error", "Σe"), ("rss", "√Σe²"), ("rms", "RMS"), ("max_abs", "max|e|"))
"""The per-joint figures compared (attribute of :class:`~server.runs.metrics.ErrorFigures`, label)."""


def compare_rows(entries: Sequence[RunEntry]) -> list[dict[str, Any]]:
    """The comparison as rows: ``{"figure", "joint", "unit": "mm", "values": [one per run or None]}``
    (per-joint figures in mm), then ``peak_volts`` [V], ``saturated_s`` [s] and ``samples``.

    Raises:
        ConfigError: fewer than two runs.
    """
    if len(entries) < 2:
        raise ConfigError(f"compare needs 2 or more runs, got {len(entries)}")
    rows: list[dict[str, Any]] = []
    for attr, label in FIGURES:
        for j in range(3):
            values = [None if e.errors is None else 1e3 * getattr(e.errors, attr)[j] for e in entries]
            rows.append({"figure": attr, "label": label, "joint": f"s{j + 1}", "unit": "mm", "values": values})
    for attr, label, unit in (("peak_volts", "peak |V|", "V"), ("saturated_s", "saturated", "s"),
                              ("samples", "samples", "")):
        values = [None if e.errors is None else getattr(e.errors, attr) for e in entries]
        rows.append({"figure": attr, "label": label, "joint": "", "unit": unit, "values": values})
    return rows


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return str(value)
    return f"{value:.4g}"


def compare_table(entries: Sequence[RunEntry]) -> str:
    """The error table of 2+ runs side by side (per joint Σe, √Σe², RMS, max|e| in mm), as text.

    Raises:
        ConfigError: fewer than two runs.
    """
    rows = compare_rows(entries)
    head = ["figure", *[e.id for e in entries]]
    lines = [["controller", *[e.controller or "-" for e in entries]],
             ["trajectory", *[(e.trajectory or "-")[:40] for e in entries]],
             ["outcome", *[e.outcome for e in entries]]]
    for row in rows:
        unit = f" [{row['unit']}]" if row["unit"] else ""
        name = f"{row['label']} {row['joint']}{unit}".replace("  ", " ")
        lines.append([name, *[_cell(v) for v in row["values"]]])
    table = [head, *lines]
    widths = [max(len(r[k]) for r in table) for k in range(len(head))]
    out = ["  ".join(cell.ljust(w) if k == 0 else cell.rjust(w) for k, (cell, w) in enumerate(zip(r, widths,
                                                                                                   strict=True)))
           for r in table]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


def aligned(run: Run, entry: RunEntry) -> npt.NDArray[np.float64]:
    """The run's loop time from its trajectory start [s] (negative in the pre-roll), one per sample.

    Aligned at ``entry.trajectory_start_t``, else at the run's first sample.
    """
    t = np.asarray(run.records["t"], dtype=np.float64)
    start = entry.trajectory_start_t
    if start is None:
        start = float(t[0]) if t.size else 0.0
    return t - start
