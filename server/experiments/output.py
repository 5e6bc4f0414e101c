"""Writing an experiment's outcome into a directory: run files, figures, the Markdown table, JSON.

Layout of ``--out DIR``::

    table.md                 the table with the conditions and gains
    result.json              the ``--json`` output
    logs/<run>.parquet       every run in the one run schema (:mod:`server.runs.schema`),
                             read by :func:`server.runs.read_run`
    fig*.png                 figures like the paper's Figs. 7-10
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.link.shm import RECORD_DTYPE
from server.control.runtime.runner import RunLog
from server.control.safety.supervisor import SafetyState
from server.experiments import plots
from server.experiments.result import ExperimentResult
from server.runs import RunMetadata, RunSummary, parse_gains, write_run

__all__ = ["log_metadata", "log_records", "write_log", "write_outputs"]

_PAPER_PAIR = ("inverse-dynamics-tracking", "paden-panja")
"""The two laws of the paper's Fig. 9 and Table 6."""


def log_records(log: RunLog, pose_reference: npt.ArrayLike | None = None) -> npt.NDArray[Any]:
    """An offline run as history records (:data:`~server.control.link.shm.RECORD_DTYPE`), one per period.

    Fields the offline run has no value for: ``late`` and ``overruns`` are 0 (no wall clock);
    ``controller`` is 0 (the run's one law, ``RunMetadata.controllers[0]``); ``state`` is
    ``running`` throughout; ``flags`` carries the saturation bits 0..2 (bit 7, late, never set);
    ``pose_ref`` is the task-space reference when given, else NaN (the joint reference is in
    ``slider_ref``). ``compute`` is the state estimation and the law [s]. The log's reference
    velocity, encoder counts and FK iterations stay in the :class:`RunLog` (not in the schema).

    Args:
        log: the run.
        pose_reference: task-space reference (N, 3) [m, rad].
    """
    n = len(log.t)
    out = np.zeros(n, RECORD_DTYPE)
    out["index"] = np.arange(n, dtype=np.uint64)
    out["t"], out["period"], out["compute"] = log.t, log.period, log.compute_us * 1e-6
    out["pose_ref"] = np.nan if pose_reference is None else np.asarray(pose_reference, dtype=np.float64)
    for field, values in (("slider_ref", log.reference), ("sliders", log.sliders), ("slider_velocity", log.velocity),
                          ("pose", log.pose), ("forces", log.forces), ("volts", log.volts)):
        out[field] = values
    sat = log.saturated.astype(np.uint8)
    out["flags"] = sat[:, 0] | (sat[:, 1] << 1) | (sat[:, 2] << 2)
    out["state"] = SafetyState.RUNNING.code
    return out


def log_metadata(log: RunLog, *, trajectory: str = "") -> RunMetadata:
    """The run-file metadata of an offline run (the law, its gains, the conditions in ``notes``)."""
    conditions = dict(log.meta.get("conditions", {}))
    name = str(log.meta.get("controller", log.controller))
    return RunMetadata(producer="experiment", robot=log.meta.get("robot"), model=conditions.get("model"),
                       controller=name,
                       gains=parse_gains(log.meta.get("gains", {})), controllers=(name,),
                       states=tuple(s.value for s in SafetyState), backend="sim", period=log.period,
                       trajectory=trajectory, notes={"controller_title": log.controller, "conditions": conditions})


def write_log(log: RunLog, path: Path, *, pose_reference: npt.ArrayLike | None = None,
              trajectory: str = "") -> RunSummary:
    """One run as a run file in the one run schema (replacing an existing one)."""
    return write_run(path, log_records(log, pose_reference), log_metadata(log, trajectory=trajectory),
                     overwrite=True)


def _figures(result: ExperimentResult, out: Path) -> list[Path]:
    logs, refs = result.logs, result.task_reference
    period_ms = f"T = {result.conditions['period_s'] * 1e3:g} ms, {result.plant} plant"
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
    logs = []
    for key, log in result.logs.items():
        path = root / "logs" / f"{key}.parquet"
        write_log(log, path, pose_reference=result.task_reference.get(key),
                  trajectory=f"{result.experiment} experiment, run {key}")
        logs.append(path)
    figs = _figures(result, root) if figures else []
    table = root / "table.md"
    table.write_text(result.markdown())
    data = root / "result.json"
    data.write_text(json.dumps(result.as_dict(), indent=2, default=str))
    return {"logs": [str(p) for p in logs], "figures": [str(p) for p in figs], "table": [str(table)],
            "json": [str(data)]}
