"""The paper's own figures (Vallés et al. 2012, §5), kept as data with their source, and our
figures beside them.

Source: M. Vallés, M. Díaz-Rodríguez, Á. Valera, V. Mata, Á. Page, "Mechatronic development
and dynamic control of a 3-DOF parallel manipulator", Mechanics Based Design of Structures and
Machines 40(4):434-452 (2012), doi:10.1080/15397734.2012.687292; §5 "Results" (the text in
``../shared/seed/000_7c05125bbb6fafd4.txt``, lines 371-395: Tables 5 and 6 and the paragraph
on Fig. 10; that text has no page numbers, so none is given). On the prototype, at
T = 10 ms (§4.3: "The sampling period ... is 10 ms", computation under 4 ms).

Fig. 10 itself is a plot whose points the text does not give: what the paper states in
numbers is its set-up (10 heave-sine frequencies from 1/1.3 to 1/0.5 Hz, PID against
Paden-Panja) and that PID's RMS error is worse at every frequency with a slope "twice as big"
as Paden-Panja's. Its per-law slopes are therefore ``None`` here (not stated), not guesses.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FIG10", "PAPER_PERIOD", "PaperRow", "SOURCE", "TABLE5", "TABLE6", "markdown",
           "sweep_beside_paper", "table_beside_paper"]

SOURCE = ("Vallés et al. 2012, Mech. Based Des. Struct. Mach. 40(4):434-452, §5 Results "
          "(../shared/seed/000_7c05125bbb6fafd4.txt)")
"""Where the numbers below come from."""

PAPER_PERIOD = 0.010
"""The paper's control period [s] (§4.3)."""


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table 5 or 6: the paper's name of the law and its per-joint figures.

    Attributes:
        title: the law as the paper names it.
        sum_error: Σe per joint q1, q6, q8 [m] (the paper's run length is not stated: compare
            the sign and the order of magnitude only).
        root: √(Σe²) (Table 5) or √(Σe²/n), the RMS (Table 6), per joint [m].
    """

    title: str
    sum_error: tuple[float, float, float]
    root: tuple[float, float, float]


TABLE5: dict[str, PaperRow] = {
    "pd-g": PaperRow("PD+G", (-0.00111, -0.00117, -0.00108), (0.01126, 0.01325, 0.01364)),
    "pid": PaperRow("PID", (-0.00124, -0.00046, -0.00124), (0.00856, 0.00949, 0.00965)),
    "inverse-dynamics": PaperRow("Inv. Dynamics", (-0.00233, -0.00142, -0.00177), (0.01016, 0.00925, 0.01030)),
}
"""Table 5 (§5): point-to-point control, Σe and √(Σe²) [m], by our registry name of the law."""

TABLE6: dict[str, PaperRow] = {
    "inverse-dynamics-tracking": PaperRow("Inv. Dynamics", (-0.00239, -0.00145, -0.00186),
                                          (0.00343, 0.00300, 0.00234)),
    "paden-panja": PaperRow("Passivity-based", (-0.00061, -0.00057, -0.00059), (0.00080, 0.00099, 0.00075)),
}
"""Table 6 (§5): tracking control, Σe and RMS √(Σe²/n) [m], by our registry name of the law."""

FIG10: dict[str, Any] = {
    "source": f"{SOURCE}, Fig. 10 and the paragraph before it",
    "frequencies_hz": [1.0 / 1.3, 1.0 / 0.5],
    "points": 10,
    "laws": {"pid": "PID", "paden-panja": "Paden"},
    "slope_m_per_hz": {"pid": None, "paden-panja": None},
    "slope_ratio_pid_to_paden": 2.0,
    "pid_worse_at_every_frequency": True,
}
"""Fig. 10 (§5): what the text states of the sweep (its plotted points are not in the text:
the per-law slopes are ``None``); the PID/Paden slope ratio is "twice"."""

_TABLES = {"table5": TABLE5, "table6": TABLE6}
_BAND = (0.5, 2.0)
"""Ours within this factor of the paper's (the issue's band for Table 6's Paden-Panja RMS)."""


def table_beside_paper(kind: str, rows: dict[str, tuple[list[float], list[float]]], period: float) -> dict[str, Any]:
    """Our Table 5/6 figures beside the paper's, for the laws both have.

    Args:
        kind: ``"table5"`` or ``"table6"``.
        rows: by registry name, our (Σe, root) per joint [m].
        period: our control period [s] (the paper's is 10 ms).

    Returns:
        ``source``, ``period_s`` (the paper's), ``same_period``, and per law: ``paper`` (title,
        sum_error, root), ``ours`` (sum_error, root), ``ratio`` (ours / paper, per joint),
        ``within_0.5_to_2x``; and ``same_ranking`` (the laws ordered alike by their mean root).
    """
    table = _TABLES[kind]
    laws: dict[str, Any] = {}
    for name, paper in table.items():
        if name not in rows:
            continue
        total, root = rows[name]
        ratio = [float(o / p) for o, p in zip(root, paper.root, strict=True)]
        laws[name] = {"paper": {"title": paper.title, "sum_error": list(paper.sum_error), "root": list(paper.root)},
                      "ours": {"sum_error": [float(v) for v in total], "root": [float(v) for v in root]},
                      "ratio": ratio, "within_0.5_to_2x": all(_BAND[0] <= r <= _BAND[1] for r in ratio)}
    out: dict[str, Any] = {"source": f"{SOURCE}, Table {kind[-1]}", "period_s": PAPER_PERIOD,
                           "same_period": bool(abs(period - PAPER_PERIOD) < 1e-12), "laws": laws}
    if len(laws) >= 2:
        ours = sorted(laws, key=lambda n: float(np.mean(laws[n]["ours"]["root"])))
        theirs = sorted(laws, key=lambda n: float(np.mean(laws[n]["paper"]["root"])))
        out["same_ranking"] = ours == theirs
    return out


def sweep_beside_paper(slopes: dict[str, float], curves: dict[str, list[float]], period: float) -> dict[str, Any]:
    """Our Fig. 10 figures beside the paper's statements.

    Args:
        slopes: each law's least-squares slope of the RMS error vs frequency [m/Hz].
        curves: each law's RMS error per frequency [m].
        period: our control period [s].

    Returns:
        ``source``, ``period_s`` (the paper's), ``same_period``; ``slope_m_per_hz`` per law
        (``ours``, ``paper``: None, not in the text), ``slope_ratio_pid_to_paden`` (ours and
        the paper's 2), ``pid_worse_at_every_frequency`` (ours and the paper's).
    """
    fig = FIG10
    out: dict[str, Any] = {"source": fig["source"], "period_s": PAPER_PERIOD,
                           "same_period": bool(abs(period - PAPER_PERIOD) < 1e-12),
                           "frequencies_hz": {"paper": fig["frequencies_hz"], "points": fig["points"]},
                           "slope_m_per_hz": {n: {"ours": float(s), "paper": fig["slope_m_per_hz"].get(n)}
                                              for n, s in slopes.items()}}
    if "pid" in slopes and "paden-panja" in slopes:
        ratio = slopes["pid"] / slopes["paden-panja"] if slopes["paden-panja"] != 0.0 else float("nan")
        out["slope_ratio_pid_to_paden"] = {"ours": float(ratio), "paper": fig["slope_ratio_pid_to_paden"]}
        worse = all(p > q for p, q in zip(curves["pid"], curves["paden-panja"], strict=True))
        out["pid_worse_at_every_frequency"] = {"ours": bool(worse), "paper": fig["pid_worse_at_every_frequency"]}
    return out


def markdown(paper: dict[str, Any], kind: str) -> list[str]:
    """The ``## Beside the paper`` section of an experiment's Markdown (empty if nothing to show)."""
    if not paper:
        return []
    lines = ["", "## Beside the paper", "", f"Source: {paper['source']}; the paper at T = "
             f"{paper['period_s'] * 1e3:g} ms" + ("" if paper["same_period"] else " (this run at another period)")
             + ".", ""]
    if "laws" in paper:
        root = "√(Σe²)" if kind == "table5" else "RMS"
        head = ["Controller (paper)"] + [f"{root} q{j} ours / paper [mm]" for j in (1, 6, 8)] + ["ours/paper",
                                                                                                 "in 0.5–2×"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for name, law in paper["laws"].items():
            cells = [f"{name} ({law['paper']['title']})"]
            cells += [f"{o * 1e3:.3g} / {p * 1e3:.3g}" for o, p in zip(law["ours"]["root"], law["paper"]["root"],
                                                                      strict=True)]
            cells += [", ".join(f"{r:.2g}" for r in law["ratio"]), "yes" if law["within_0.5_to_2x"] else "no"]
            lines.append("| " + " | ".join(cells) + " |")
        if "same_ranking" in paper:
            lines += ["", f"- the laws ranked as in the paper (by mean {root}): "
                          f"{'yes' if paper['same_ranking'] else 'no'}"]
        lines.append("- the paper's Σe per joint is a sum over a run of unstated length: in result.json only")
        return lines
    lines += ["| Law | slope ours [mm/Hz] | slope paper [mm/Hz] |", "|---|---|---|"]
    for name, s in paper["slope_m_per_hz"].items():
        theirs = "not stated (a plot)" if s["paper"] is None else f"{s['paper'] * 1e3:.3g}"
        lines.append(f"| {name} | {s['ours'] * 1e3:.3g} | {theirs} |")
    if "slope_ratio_pid_to_paden" in paper:
        r, w = paper["slope_ratio_pid_to_paden"], paper["pid_worse_at_every_frequency"]
        lines += ["", f"- slope ratio PID / Paden–Panja: ours {r['ours']:.3g}, the paper's {r['paper']:g} "
                      "(\"twice as big\")",
                  f"- PID's RMS error above Paden–Panja's at every frequency: ours "
                  f"{'yes' if w['ours'] else 'no'}, the paper's {'yes' if w['paper'] else 'no'}"]
    f = paper["frequencies_hz"]
    lines.append(f"- the paper's frequencies: {f['points']} from {f['paper'][0]:.3g} to {f['paper'][1]:.3g} Hz")
    return lines
