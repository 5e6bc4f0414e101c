"""Helpers shared by the sub-commands: robot loading, JSON output, error objects."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

__all__ = ["add_robot_argument", "emit", "fail", "load_robot_arg"]


def add_robot_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", metavar="FILE", default=None,
                        help="robot file (TOML); default: the robot that ships with prs3")


def load_robot_arg(args: argparse.Namespace):
    from server.model import load_robot

    return load_robot(args.robot)


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def emit(payload: dict[str, Any], *, as_json: bool, text: str) -> None:
    """Print ``payload`` as JSON (``--json``) or ``text`` for people."""
    if as_json:
        print(json.dumps(_clean(payload), indent=2))
    else:
        print(text)


def fail(message: str, *, as_json: bool, reason: str = "error", code: int = 1) -> int:
    """Report a failure as one line on stderr (and a JSON error object with ``--json``)."""
    if as_json:
        print(json.dumps({"error": message, "reason": reason}))
    print(f"error: {message}", file=sys.stderr)
    return code
