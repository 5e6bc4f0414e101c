"""``prs3 config``: print the resolved robot parameters."""

from __future__ import annotations

import argparse
import json

from server.cli._common import add_robot_argument

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print the resolved robot parameters (SI units)")
    add_robot_argument(p)
    p.add_argument("--json", action="store_true", help="print JSON (the only format; kept for symmetry)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from server.model import load_params

    params = load_params(args.robot)
    print(json.dumps(params.to_dict(), indent=2))
    return 0
