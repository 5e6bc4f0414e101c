"""Writing an experiment's outcome into a directory: logs, figures, the Markdown table, JSON.

Layout of ``--out DIR``::

    table.md                 the table with the conditions and gains
    result.json              the ``--json`` output
    logs/<run>.parquet       every run's full log, one row per control period (RunLog.columns)
    fig*.png                 figures like the paper's Figs. 7-10
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from server.control.runtime.runner import RunLog
from server.experiments import plots
from server.experiments.result import ExperimentResult

__all__ = ["write_log", "write_outputs"]

_PAPER_PAIR = ("inverse-dynamics-tracking", "paden-panja")
"""The two laws of the paper's Fig. 9 and Table 6."""


def write_log(log: RunLog, path: Path) -> Path:
    """One run's log as Parquet (SI units; the run's controller and period in the metadata)."""
    table = pa.table(log.columns())
    meta = {b"controller": log.controller.encode(), b"period_s": repr(log.period).encode(),
            b"conditions": json.dumps(log.meta.get("conditions", {}), default=str).encode()}
    pq.write_table(table.replace_schema_metadata({**(table.schema.metadata or {}), **meta}), path)
    return path


def _figures(result: ExperimentResult, out: Path) -> list[Path]:
    logs, refs = result.logs, result.task_reference
    period_ms = f"T = {result.conditions['period_s'] * 1e3:g} ms"
    files: list[Path] = []
    if result.experiment in ("point-to-point", "tracking"):
        pair = {k: v for k, v in logs.items() if k in _PAPER_PAIR} if result.experiment == "tracking" else logs
        pair = pair or logs
        ref = refs[next(iter(pair))]
        kind = "point-to-point problem (Fig. 8)" if result.experiment == "point-to-point" \
            else "tracking problem (Fig. 9)"
        number = 8 if result.experiment == "point-to-point" else 9
        files.append(plots.joint_figure(pair, out / f"fig{number}_joints.png", title=f"{kind}, {period_ms}"))
        files.append(plots.task_space_figure(pair, ref, out / "fig7_task_space.png",
                                             title=f"heave, roll and pitch response (Fig. 7), {period_ms}"))
        files.append(plots.error_figure(logs, out / "errors.png", title=f"joint errors, {period_ms}"))
    else:
        s = result.summary
        titles = {r.name: r.errors.controller for r in result.rows}
        files.append(plots.sweep_figure(s["frequencies_hz"], s["rms_m"], s["slope_m_per_hz"], titles,
                                        out / "fig10_rms_vs_frequency.png"))
        top = max(s["frequencies_hz"])
        fast = {r.name: logs[r.log] for r in result.rows if r.frequency == top}
        files.append(plots.joint_figure(fast, out / "sweep_highest_frequency_joints.png",
                                        title=f"heave sine at {top:.3g} Hz, {period_ms}"))
    return files


def write_outputs(result: ExperimentResult, out: str | Path, *, figures: bool = True) -> dict[str, list[str]]:
    """Write logs, figures, ``table.md`` and ``result.json`` into ``out`` (created).

    Returns:
        The files written by kind (``logs``, ``figures``, ``table``, ``json``).
    """
    root = Path(out)
    (root / "logs").mkdir(parents=True, exist_ok=True)
    logs = [write_log(log, root / "logs" / f"{key}.parquet") for key, log in result.logs.items()]
    figs = _figures(result, root) if figures else []
    table = root / "table.md"
    table.write_text(result.markdown())
    data = root / "result.json"
    data.write_text(json.dumps(result.as_dict(), indent=2, default=str))
    return {"logs": [str(p) for p in logs], "figures": [str(p) for p in figs], "table": [str(table)],
            "json": [str(data)]}
