"""``prs3 controllers``: the control laws available, with their gains (name, unit, default, bounds)."""

from __future__ import annotations

import argparse

from server.cli._common import emit

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("controllers", help="list the control laws and their gains (built-in, entry points, files)")
    p.add_argument("--controller-file", metavar="PATH", action="append", default=[],
                   help="also load the controller classes in this Python file (repeatable)")
    p.add_argument("--json", action="store_true", help="print JSON: a list of controllers with their gains")
    p.set_defaults(func=_run)


def _bounds(g: dict) -> str:
    low = f"> {max(g['lower'], 0.0):g}" if g["positive"] and g["lower"] <= 0.0 else f">= {g['lower']:g}"
    return low if g["upper"] is None else f"{low}, <= {g['upper']:g}"


def _default(value) -> str:
    return f"{value:g}" if isinstance(value, (int, float)) else "[" + ", ".join(f"{v:g}" for v in value) + "]"


def _text(rows: list[dict]) -> str:
    lines = []
    for c in rows:
        model = "uses the dynamic model" if c["needs_model"] else "model-free"
        kind = "tracking" if c["tracking"] else "set point"
        lines.append(f"{c['name']}  ({c['title']}; {c['family']}; {c['equation'] or 'external'}; {kind}, {model})")
        if c["summary"]:
            lines.append(f"    {c['summary']}")
        for g in c["gains"]:
            lines.append(f"    {g['name']:<9} [{g['unit']}]".ljust(28) + f"default {_default(g['default']):<12} "
                         f"{_bounds(g):<22} {g['description']}")
        lines.append("")
    return "\n".join(lines).rstrip()


def _run(args: argparse.Namespace) -> int:
    from server.control import available_controllers

    registry = available_controllers(args.controller_file)
    rows = []
    for name, cls in registry.items():
        d = cls.describe()
        d["source"] = cls.__module__
        rows.append(d)
    payload = {"controllers": rows}
    emit(payload, as_json=args.json, text=_text(rows))
    return 0


