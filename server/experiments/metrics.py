"""Error figures of the paper's experiments (§5, Tables 5 and 6, Fig. 10).

:class:`ErrorRow` and :func:`error_row` are defined once, in :mod:`server.runs.metrics` (the
runs catalog computes the same figures), and re-exported here.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from server.runs.metrics import ErrorRow, error_row

__all__ = ["ErrorRow", "error_row", "slope"]


def slope(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Least-squares slope dy/dx of a line through the points (Fig. 10's comparison)."""
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if xa.size < 2:
        return math.nan
    return float(np.polyfit(xa, ya, 1)[0])
