"""One law, one reference, one closed-loop run on the virtual robot (shared by the experiments)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from server.control.controller import Controller, JointReference
from server.control.registry import create_controller
from server.control.runtime.runner import OnViolation, RunLog, run_closed_loop
from server.experiments.conditions import Setup
from server.experiments.tuning import GainChoice, bandwidth, choose_gains

__all__ = ["build_controller", "gain_choices", "run_law"]


def gain_choices(setup: Setup, names: Iterable[str]) -> dict[str, GainChoice]:
    """The experiment gains of each law for the setup's period (:mod:`server.experiments.tuning`)."""
    bw = bandwidth(setup.robot, setup.model, setup.period)
    return {name: choose_gains(name, bw) for name in names}


def build_controller(setup: Setup, choice: GainChoice, *, files: Sequence[str | Path] = ()) -> Controller:
    """The law with its experiment gains and friction mode, on the setup's model."""
    return create_controller(choice.controller, setup.model, setup.robot.params, choice.gains, files=files,
                             period=setup.period, friction_compensation=choice.friction_compensation)


def run_law(setup: Setup, controller: Controller, references: Callable[[int, float], JointReference],
            steps: int, start: np.ndarray, *, run: int = 0, on_violation: OnViolation = "raise") -> RunLog:
    """Run ``controller`` for ``steps`` periods from rest at ``start`` [m] on a fresh virtual robot.

    Args:
        setup: model, plant and conditions.
        controller: the law in charge.
        references: (k, t) -> the joint reference of period k.
        steps: control periods.
        start: slider heights where the robot powers up and is homed [m].
        run: run index (seeds the plant's noise differently per run).
        on_violation: what a broken safety limit does (``run_closed_loop``): stop the run
            (``"raise"``) or be listed in ``RunLog.violations`` (``"record"``).
    """
    hardware = setup.hardware(start, run=run)
    meta = {"conditions": setup.describe(), "controller": controller.name, "robot": setup.robot.params.name,
            "gains": {k: np.asarray(v, dtype=float).reshape(-1).tolist() for k, v in controller.gains.items()}}
    return run_closed_loop(setup.robot, hardware, controller, references, steps, period=setup.period,
                           start=start, meta=meta, on_violation=on_violation)
