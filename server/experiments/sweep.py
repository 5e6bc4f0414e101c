"""The frequency sweep (paper §5, Fig. 10): PID against Paden–Panja on heave sines.

A heave sine at 10 frequencies from 1/1.3 Hz to 2 Hz; for each, PID (point-to-point) and
Paden–Panja (tracking); the RMS error per frequency (Table 6's √(Σe²/n), mean over the
three joints) and the least-squares slope of each curve. The paper finds PID's slope about
twice Paden's.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from server.experiments.conditions import Setup
from server.experiments.metrics import error_row, slope
from server.experiments.paper import sweep_beside_paper
from server.experiments.references import sweep_frequencies, sweep_sine
from server.experiments.result import ExperimentResult, Row
from server.experiments.runs import build_controller, gain_choices, run_law

__all__ = ["SWEEP_LAWS", "run_sweep"]

SWEEP_LAWS: tuple[str, ...] = ("pid", "paden-panja")
"""Fig. 10's point-to-point and trajectory laws."""


def run_sweep(setup: Setup, *, frequencies: Sequence[float] | npt.NDArray[np.float64] | None = None,
              cycles: float = 6.0, amplitude: float = 0.015, laws: Sequence[str] = SWEEP_LAWS,
              files: Sequence[str | Path] = ()) -> ExperimentResult:
    """Run each law on a heave sine at each frequency (Fig. 10).

    Args:
        setup: model, plant and conditions.
        frequencies: sine frequencies [Hz] (default: 10 from 1/1.3 to 2 Hz).
        cycles: sine periods per run (the first and last faded in and out).
        amplitude: heave amplitude [m].
        laws: registry names of the laws to compare.
        files: controller files the names may come from.
    """
    freqs = [float(f) for f in (sweep_frequencies() if frequencies is None else frequencies)]
    choices = gain_choices(setup, laws)
    rows, logs, task_refs = [], {}, {}
    curves: dict[str, list[float]] = {name: [] for name in laws}
    run = 0
    for f in freqs:
        traj = sweep_sine(setup.robot, setup.period, f, amplitude=amplitude, cycles=cycles)
        for name in laws:
            controller = build_controller(setup, choices[name], files=files)
            # Sweeping up to where tracking fails breaks the following-error limit by design:
            # the run lists the violations instead of stopping at the first.
            log = run_law(setup, controller, lambda k, t: traj.at(k), len(traj), traj.position[0], run=run,  # noqa: B023  # run now
                          on_violation="record")
            run += 1
            key = f"{name}-{f:.3f}hz"
            logs[key], task_refs[key] = log, traj.task.pose
            errors = error_row(log.controller, log.error, kind="table6")
            rows.append(Row(name, errors, key, f))
            curves[name].append(float(np.mean(errors.rms)))
    slopes = {name: slope(freqs, curves[name]) for name in laws}
    summary: dict[str, object] = {"frequencies_hz": freqs, "amplitude_m": amplitude, "cycles": cycles,
                                  "rms_m": curves, "slope_m_per_hz": slopes}
    if "pid" in slopes and "paden-panja" in slopes and slopes["paden-panja"] != 0.0:
        summary["slope_ratio_pid_to_paden"] = slopes["pid"] / slopes["paden-panja"]
    paper = sweep_beside_paper(slopes, curves, setup.period)
    return ExperimentResult("sweep", "table6", tuple(rows), setup.describe(),
                            tuple(c.as_dict() for c in choices.values()), logs, task_refs, summary, paper)
