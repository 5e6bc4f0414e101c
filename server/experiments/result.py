"""What an experiment produces: the table rows, the logs, the conditions; JSON and Markdown forms."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.runtime.runner import RunLog
from server.errors import NotFoundError
from server.experiments import paper as paper_figures
from server.experiments.metrics import ErrorRow

__all__ = ["ExperimentResult", "Row"]

Array = npt.NDArray[np.float64]

_TITLES = {
    "table5": ("Σe", "√(Σe²)", ("Robot position errors (sum and root of the sum of squares) for point-to-point "
                                "control (the paper's Table 5)")),
    "table6": ("Σe", "√(Σe²/n)", "Robot position errors (sum and RMS) for tracking control (the paper's Table 6)"),
}


@dataclass(frozen=True)
class Row:
    """One row of an experiment's table: a law (and a sweep frequency) with its error figures.

    Attributes:
        name: the law's registry name. errors: the Table 5/6 figures per joint [m].
        log: key of the run's log in :attr:`ExperimentResult.logs`.
        frequency: the sweep's sine frequency [Hz] (``None`` outside the sweep).
    """

    name: str
    errors: ErrorRow
    log: str
    frequency: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """The JSON row: ``controller``, per-joint ``sum_error`` and ``rms`` [m], and more."""
        out: dict[str, Any] = {"controller": self.errors.controller, "name": self.name,
                               "sum_error": list(self.errors.sum_error), "rms": list(self.errors.rms),
                               "max_abs": list(self.errors.max_abs), "kind": self.errors.kind, "log": self.log}
        if self.frequency is not None:
            out["frequency_hz"] = self.frequency
        return out


@dataclass(frozen=True)
class ExperimentResult:
    """One experiment's outcome.

    Attributes:
        experiment: ``"point-to-point"``, ``"tracking"`` or ``"sweep"``.
        kind: ``"table5"`` or ``"table6"`` (which error figures the rows carry).
        rows: the table, in run order.
        conditions: the stated conditions (:meth:`Setup.describe`).
        gains: the gains of each law (:meth:`GainChoice.as_dict`).
        logs: every run's full log by key.
        task_reference: the task-space reference of each log, (N, 3) [m, rad].
        summary: experiment-specific figures (the sweep's slopes...).
        paper: the paper's figures beside ours (:mod:`server.experiments.paper`; empty: none).
    """

    experiment: str
    kind: str
    rows: tuple[Row, ...]
    conditions: dict[str, Any]
    gains: tuple[dict[str, Any], ...]
    logs: dict[str, RunLog] = field(repr=False, default_factory=dict)
    task_reference: dict[str, Array] = field(repr=False, default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    paper: dict[str, Any] = field(default_factory=dict)

    @property
    def plant(self) -> str:
        """The plant the runs were on, in a few words (:meth:`Setup.describe`'s ``plant``)."""
        return str(self.conditions.get("plant", "virtual robot"))

    def row(self, name: str, frequency: float | None = None) -> Row:
        """The row of a law (and, in the sweep, a frequency [Hz]); KeyError naming the valid ones."""
        for r in self.rows:
            if r.name == name and (frequency is None or r.frequency == frequency):
                return r
        raise NotFoundError(f"no row for {name!r} (rows: {', '.join(sorted({r.name for r in self.rows}))})")

    def as_dict(self) -> dict[str, Any]:
        """The JSON form (``--json``): metadata and the rows (errors in metres)."""
        return {"experiment": self.experiment, "table": self.kind, "units": "m",
                "plant": self.plant, "rows": [r.as_dict() for r in self.rows], "summary": self.summary,
                "paper": self.paper, "conditions": self.conditions, "gains": list(self.gains)}

    def markdown(self) -> str:
        """The table as Markdown, headed by the conditions (figures in metres, like the paper)."""
        sum_head, rms_head, title = _TITLES[self.kind]
        if self.experiment == "sweep":  # its rows are Table 6's figures, per frequency, for Fig. 10
            title = "Robot position errors (sum and RMS) on heave sines, per frequency (the paper's Fig. 10)"
        c = self.conditions
        lines = [f"# Experiment: {self.experiment} on the {self.plant} plant", "", f"{title}.", "",
                 f"Plant: {self.plant}: {_fmt(c.get('plant_effects', {})) or 'every [sim] effect off'}.", ""]
        freq = any(r.frequency is not None for r in self.rows)
        head = ["Controller"] + (["f [Hz]"] if freq else [])
        head += [f"{sum_head} q{j} [m]" for j in (1, 6, 8)] + [f"{rms_head} q{j} [m]" for j in (1, 6, 8)]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in self.rows:
            e = r.errors
            cells = [e.controller] + ([f"{r.frequency:.4g}"] if freq else [])
            cells += [f"{v:.4g}" for v in e.sum_error] + [f"{v:.4g}" for v in e.rms]
            lines.append("| " + " | ".join(cells) + " |")
        if self.summary:
            lines += ["", "## Summary", ""]
            lines += [f"- {k}: {_fmt(v)}" for k, v in self.summary.items()]
        lines += paper_figures.markdown(self.paper, self.kind)
        lines += ["", "## Conditions", ""]
        lines += [f"- {k}: {_fmt(v)}" for k, v in c.items()]
        lines += ["", "## Gains", ""]
        for g in self.gains:
            gains = ", ".join(f"{k} = {_fmt(v)}" for k, v in g["gains"].items()) or "defaults"
            lines.append(f"- {g['controller']}: {gains}; friction compensation: {g['friction_compensation']}"
                         + (f" ({g['note']})" if g.get("note") else ""))
        lines += ["", ("q1, q6, q8 are the paper's names of the slider heights s1, s2, s3; "
                       "e = q − q_d per control period.")]
        return "\n".join(lines) + "\n"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        if len(value) == 3 and all(isinstance(v, float) and v == value[0] for v in value):
            return _fmt(value[0])  # a per-joint gain that is the same on every joint
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return ", ".join(f"{k} {_fmt(v)}" for k, v in value.items())
    return str(value)
