"""``prs3 controllers``: the control laws available, with their gains (name, unit, default, bounds).

Each gain of a built-in law also shows its stability bound: the largest value for which the
sampled closed loop stays stable with margin at the robot's control period (or ``--period``),
the other gains at their defaults (:mod:`server.control.stability`, the bound ``set_gains``
enforces).
"""

from __future__ import annotations

import argparse

from server.cli._common import (
    ARGUMENT_ERROR,
    add_robot_argument,
    check_number,
    emit,
    fail,
    load_robot_arg,
)

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("controllers", help="list the control laws and their gains (built-in, entry points, files)")
    p.add_argument("--controller-file", metavar="PATH", action="append", default=[],
                   help="also load the controller classes in this Python file (repeatable)")
    add_robot_argument(p)
    p.add_argument("--period", type=float, default=None, metavar="S",
                   help="control period for the stability bounds [s] (default: the robot file's)")
    p.add_argument("--json", action="store_true", help="print JSON: a list of controllers with their gains")
    p.set_defaults(func=_run)


def _bounds(g: dict) -> str:
    low = f"> {max(g['lower'], 0.0):g}" if g["positive"] and g["lower"] <= 0.0 else f">= {g['lower']:g}"
    return low if g["upper"] is None else f"{low}, <= {g['upper']:g}"


def _default(value) -> str:
    return f"{value:g}" if isinstance(value, (int, float)) else "[" + ", ".join(f"{v:g}" for v in value) + "]"


def _stable_text(g: dict) -> str:
    bound = g.get("stable_upper")
    if bound is None:
        return "stable: -"
    return "stable: any" if bound == g["upper"] else f"stable <= {bound:.4g}"


def _text(rows: list[dict], period: float) -> str:
    lines = [f"stability bounds at period {period:g} s (largest stable value, the other gains at their defaults)", ""]
    for c in rows:
        model = "uses the dynamic model" if c["needs_model"] else "model-free"
        kind = "tracking" if c["tracking"] else "set point"
        lines.append(f"{c['name']}  ({c['title']}; {c['family']}; {c['equation'] or 'external'}; {kind}, {model})")
        if c["summary"]:
            lines.append(f"    {c['summary']}")
        for g in c["gains"]:
            lines.append(f"    {g['name']:<9} [{g['unit']}]".ljust(28) + f"default {_default(g['default']):<12} "
                         f"{_bounds(g):<22} {_stable_text(g):<20} {g['description']}")
        lines.append("")
    return "\n".join(lines).rstrip()


def _run(args: argparse.Namespace) -> int:
    from server.control.registry import describe_controllers
    from server.model.params import PERIOD_RANGE

    problem = check_number("--period", args.period, "s", *PERIOD_RANGE)
    if problem:
        return fail(problem, as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    robot = load_robot_arg(args)
    period = robot.params.control.period if args.period is None else float(args.period)
    rows = describe_controllers(robot.params, period, args.controller_file)
    payload = {"period": period, "controllers": rows}
    emit(payload, as_json=args.json, text=_text(rows, period))
    return 0
