"""Error figures of the paper's experiments (§5, Tables 5 and 6, Fig. 10)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError

__all__ = ["ErrorRow", "error_row", "slope"]

Array = npt.NDArray[np.float64]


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
    sum_error: tuple[float, float, float]
    rms: tuple[float, float, float]
    kind: str
    max_abs: tuple[float, float, float]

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
    def t(a: Array) -> tuple[float, float, float]:
        return (float(a[0]), float(a[1]), float(a[2]))
    return ErrorRow(controller, t(e.sum(axis=0)), t(rms), kind, t(np.abs(e).max(axis=0)))


def slope(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Least-squares slope dy/dx of a line through the points (Fig. 10's comparison)."""
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if xa.size < 2:
        return math.nan
    return float(np.polyfit(xa, ya, 1)[0])
