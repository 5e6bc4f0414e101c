"""Error figures of a run: the paper's Tables 5 and 6 (§5), from a table's errors or a run's records.

- :class:`ErrorRow` / :func:`error_row`: one controller's row of Table 5 or 6 from the joint
  errors e = q − q_d (the experiments' tables);
- :class:`ErrorFigures` / :func:`error_figures`: every figure of a recorded run at once (Σe,
  √Σe², RMS, max |e| per joint, peak volts, time saturated), what the runs catalog stores.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.safety.supervisor import SafetyState
from server.errors import ConfigError, InputTypeError

__all__ = ["ErrorFigures", "ErrorRow", "error_figures", "error_row"]

Array = npt.NDArray[np.float64]
Triple = tuple[float, float, float]


def _t(a: Array) -> Triple:
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class ErrorRow:
    """One controller's row of Table 5 or 6, per joint (q1, q6, q8 = s1, s2, s3) [m].

    Attributes:
        controller: the law's title.
        sum_error: Σ_k e_k per joint (the paper's "mean" column: a signed sum) [m].
        rms: Table 5's √(Σ e²) or Table 6's √(Σ e²/n), per ``kind`` [m].
        kind: ``"table5"`` or ``"table6"``.
        max_abs: max |e| per joint [m].
    """

    controller: str
    sum_error: Triple
    rms: Triple
    kind: str
    max_abs: Triple

    def as_dict(self) -> dict[str, object]:
        return {"controller": self.controller, "sum_error": list(self.sum_error), "rms": list(self.rms),
                "kind": self.kind, "max_abs": list(self.max_abs)}


def error_row(controller: str, error: Array, *, kind: str) -> ErrorRow:
    """Table figures from the joint errors e = q − q_d, (N, 3) [m].

    Table 5 (point-to-point) prints Σe and √(Σe²); Table 6 (tracking) Σe and √(Σe²/n).
    """
    e = np.asarray(error, dtype=np.float64)
    if kind == "table5":
        rms = np.sqrt((e ** 2).sum(axis=0))
    elif kind == "table6":
        rms = np.sqrt((e ** 2).mean(axis=0))
    else:
        raise ConfigError(f"kind must be 'table5' or 'table6', got {kind!r}")
    return ErrorRow(controller, _t(e.sum(axis=0)), _t(rms), kind, _t(np.abs(e).max(axis=0)))


@dataclass(frozen=True)
class ErrorFigures:
    """A run's error figures (paper Tables 5 and 6), per joint s1, s2, s3 [m].

    Computed over the samples in state ``running`` with a finite slider reference (all the
    samples with a finite reference if none is running), e = s − s_ref.

    Attributes:
        samples: samples the figures are computed over.
        sum_error: Σe [m].
        rss: √Σe² (Table 5) [m].
        rms: √(Σe²/n) (Table 6) [m].
        max_abs: max |e| [m].
        peak_volts: max |V| over the whole run [V].
        saturated_s: time any slider's command was saturated (flags bits 0..2), whole run [s].
    """

    samples: int
    sum_error: Triple
    rss: Triple
    rms: Triple
    max_abs: Triple
    peak_volts: float
    saturated_s: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (lists for the per-joint figures; SI units)."""
        return {"samples": self.samples, "sum_error": list(self.sum_error), "rss": list(self.rss),
                "rms": list(self.rms), "max_abs": list(self.max_abs), "peak_volts": self.peak_volts,
                "saturated_s": self.saturated_s}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ErrorFigures:
        """Read :meth:`to_dict`'s form back.

        Raises:
            InputTypeError: a figure is missing or not numbers (named).
        """
        try:
            def tri(key: str) -> Triple:
                a, b, c = (float(v) for v in d[key])
                return (a, b, c)

            return cls(int(d["samples"]), tri("sum_error"), tri("rss"), tri("rms"), tri("max_abs"),
                       float(d["peak_volts"]), float(d["saturated_s"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputTypeError(f"error figures malformed ({exc!r}): expected samples, sum_error, rss, rms, "
                                 "max_abs (3 numbers each, [m]), peak_volts [V], saturated_s [s]") from None


def error_figures(records: npt.NDArray[Any], period: float | None = None) -> ErrorFigures:
    """Every :class:`ErrorFigures` of :data:`~server.control.link.shm.RECORD_DTYPE` records.

    Args:
        records: the run's samples.
        period: control period [s] for the saturated time where a record's measured
            ``period`` is not positive (None: the median spacing of ``t``).
    """
    n_all = len(records)
    if n_all == 0:
        zero = (0.0, 0.0, 0.0)
        return ErrorFigures(0, zero, zero, zero, zero, 0.0, 0.0)
    ref = np.asarray(records["slider_ref"], dtype=np.float64)
    finite = np.all(np.isfinite(ref), axis=1) & np.all(np.isfinite(records["sliders"]), axis=1)
    running = finite & (records["state"] == SafetyState.RUNNING.code)
    mask = running if running.any() else finite
    e = np.asarray(records["sliders"], dtype=np.float64)[mask] - ref[mask]
    n = len(e)
    if n:
        sq = (e ** 2).sum(axis=0)
        figures: tuple[Triple, Triple, Triple, Triple] = (_t(e.sum(axis=0)), _t(np.sqrt(sq)), _t(np.sqrt(sq / n)),
                                                          _t(np.abs(e).max(axis=0)))
    else:
        zero = (0.0, 0.0, 0.0)
        figures = (zero, zero, zero, zero)
    volts = np.abs(np.asarray(records["volts"], dtype=np.float64))
    volts = volts[np.isfinite(volts)]
    peak = float(volts.max()) if volts.size else 0.0
    if period is None:
        steps = np.diff(np.asarray(records["t"], dtype=np.float64))
        steps = steps[np.isfinite(steps) & (steps > 0)]
        period = float(np.median(steps)) if steps.size else 0.0
    dt = np.asarray(records["period"], dtype=np.float64)
    dt = np.where(np.isfinite(dt) & (dt > 0), dt, period)
    saturated = (records["flags"] & 0b111) != 0
    sat_s = float(dt[saturated].sum()) if saturated.any() else 0.0
    return ErrorFigures(n, *figures, peak_volts=peak, saturated_s=sat_s if math.isfinite(sat_s) else 0.0)
