"""The tracking experiment (paper §5, Figs. 7 and 9, Table 6): every law on the same trajectory.

The tracking laws — inverse dynamics (tracking), Paden–Panja, and the other tracking laws
of Tables 3–4 — and, for the paper's ordering claim, the set-point laws PD+G and PID, follow
a heave/roll/pitch multi-sine faded in and out; per joint the paper's Table 6 figures Σe
and √(Σe²/n).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from server.experiments.conditions import Setup
from server.experiments.metrics import error_row
from server.experiments.paper import table_beside_paper
from server.experiments.references import multisine
from server.experiments.result import ExperimentResult, Row
from server.experiments.runs import build_controller, gain_choices, run_law

__all__ = ["POINT_TO_POINT_ON_TRACKING", "TRACKING_LAWS", "run_tracking"]

TRACKING_LAWS: tuple[str, ...] = ("inverse-dynamics-tracking", "paden-panja", "slotine-li", "sadegh-horowitz",
                                  "inverse-dynamics-integral")
"""The trajectory laws (Table 6 has the first two)."""

POINT_TO_POINT_ON_TRACKING: tuple[str, ...] = ("pd-g", "pid")
"""Set-point laws run on the same trajectory, for the ordering claim."""


def run_tracking(setup: Setup, *, duration: float = 20.0,
                 laws: Sequence[str] = TRACKING_LAWS + POINT_TO_POINT_ON_TRACKING,
                 files: Sequence[str | Path] = ()) -> ExperimentResult:
    """Run the multi-sine with each law (Table 6).

    Args:
        setup: model, plant and conditions.
        duration: length of the trajectory, fades included [s].
        laws: registry names of the laws to compare.
        files: controller files the names may come from.
    """
    traj = multisine(setup.robot, setup.period, duration=duration)
    choices = gain_choices(setup, laws)
    rows, logs, task_refs = [], {}, {}
    for i, name in enumerate(laws):
        controller = build_controller(setup, choices[name], files=files)
        log = run_law(setup, controller, lambda k, t: traj.at(k), len(traj), traj.position[0], run=i)
        logs[name], task_refs[name] = log, traj.task.pose
        rows.append(Row(name, error_row(log.controller, log.error, kind="table6"), name))
    tracking = [r for r in rows if r.name in TRACKING_LAWS]
    setpoint = [r for r in rows if r.name in POINT_TO_POINT_ON_TRACKING]
    summary: dict[str, object] = {"duration_s": duration}
    if tracking and setpoint:
        worst = max(max(r.errors.rms) for r in tracking)
        best = min(min(r.errors.rms) for r in setpoint)
        summary["worst_tracking_rms_m"] = worst
        summary["best_point_to_point_rms_m"] = best
        summary["tracking_beats_point_to_point"] = bool(worst < best)
    paper = table_beside_paper("table6", {r.name: (list(r.errors.sum_error), list(r.errors.rms)) for r in rows},
                               setup.period)
    return ExperimentResult("tracking", "table6", tuple(rows), setup.describe(),
                            tuple(c.as_dict() for c in choices.values()), logs, task_refs, summary, paper)
