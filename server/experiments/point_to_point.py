"""The point-to-point experiment (paper §5, Fig. 8, Table 5): set-point laws on the same steps.

PD+G, PID and inverse dynamics (point-to-point) each take the robot from home to a
heave/roll/pitch target and back, each set point held until it settles; per joint the
paper's Table 5 figures Σe and √(Σe²) over every control period.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from server.experiments.conditions import Setup
from server.experiments.metrics import error_row
from server.experiments.paper import table_beside_paper
from server.experiments.references import set_points
from server.experiments.result import ExperimentResult, Row
from server.experiments.runs import build_controller, gain_choices, run_law

__all__ = ["POINT_TO_POINT_LAWS", "run_point_to_point"]

POINT_TO_POINT_LAWS: tuple[str, ...] = ("pd-g", "pid", "inverse-dynamics")
"""The laws of the paper's Table 5, in its order."""


def run_point_to_point(setup: Setup, *, hold: float = 2.0, laws: Sequence[str] = POINT_TO_POINT_LAWS,
                       files: Sequence[str | Path] = ()) -> ExperimentResult:
    """Run the set-point schedule with each law (Table 5).

    Args:
        setup: model, plant and conditions (:func:`server.experiments.conditions.prepare`).
        hold: how long each set point is held [s].
        laws: registry names of the laws to compare.
        files: controller files (``--controller-file``) the names may come from.
    """
    schedule = set_points(setup.robot, setup.period, hold=hold)
    refs = schedule.references()
    task = schedule.task()
    choices = gain_choices(setup, laws)
    rows, logs, task_refs = [], {}, {}
    for i, name in enumerate(laws):
        controller = build_controller(setup, choices[name], files=files)
        # The paper's set-point steps break the loop's following-error and slider-speed limits
        # by design: the run lists those violations instead of stopping at the first.
        log = run_law(setup, controller, lambda k, t: refs[k], schedule.steps, schedule.sliders[0], run=i,
                      on_violation="record")
        logs[name], task_refs[name] = log, task
        rows.append(Row(name, error_row(log.controller, log.error, kind="table5"), name))
    summary = {"set_points": [[float(v) for v in p] for p in schedule.poses],
               "hold_s": list(schedule.holds)}
    paper = table_beside_paper("table5", {r.name: (list(r.errors.sum_error), list(r.errors.rms)) for r in rows},
                               setup.period)
    return ExperimentResult("point-to-point", "table5", tuple(rows), setup.describe(),
                            tuple(c.as_dict() for c in choices.values()), logs, task_refs, summary, paper)
