"""``prs3 serve``: the operator console (FastAPI + viser) on the virtual or the real robot.

The console arrives with its own issue; until then the command says so and exits non-zero,
so that nobody mistakes it for a running console.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the operator console (not yet available)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    print("prs3 serve: the operator console is not part of this release yet; "
          "see the README for what runs today", file=sys.stderr)
    return 3
