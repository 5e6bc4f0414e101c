"""Helpers shared by the sub-commands: robot loading, JSON output, error objects, argument checks.

Every argument is checked before the command's long work starts (an identification, an
experiment): a bad one is a one-line error and exit code 2, never a traceback or a hang.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["ARGUMENT_ERROR", "add_robot_argument", "check_integer", "check_number", "emit", "fail",
           "load_robot_arg", "writable_dir", "writable_file"]

ARGUMENT_ERROR = 2
"""Exit code of a bad argument (as argparse's own usage errors)."""


def add_robot_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", metavar="FILE", default=None,
                        help="robot file (TOML); default: the robot that ships with prs3")


def load_robot_arg(args: argparse.Namespace):
    from server.model import load_robot

    return load_robot(args.robot)


def emit(payload: dict[str, Any], *, as_json: bool, text: str) -> None:
    """Print ``payload`` as JSON (``--json``) or ``text`` for people."""
    if as_json:
        from server.model.params import json_safe

        print(json.dumps(json_safe(payload), indent=2))
    else:
        print(text)


def fail(message: str, *, as_json: bool, reason: str = "error", code: int = 1) -> int:
    """Report a failure as one line on stderr (and a JSON error object with ``--json``)."""
    if as_json:
        print(json.dumps({"error": message, "reason": reason}))
    print(f"error: {message}", file=sys.stderr)
    return code


def check_number(flag: str, value: float | None, unit: str, low: float, high: float, *,
                 low_open: bool = False, high_open: bool = False) -> str | None:
    """None if ``value`` (None: not given) is a finite number in the range, else the message."""
    if value is None:
        return None
    span = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    unit_text = f" [{unit}]" if unit else ""
    if not math.isfinite(value):
        return f"{flag} = {value:g}{unit_text} must be finite, in {span}"
    if value < low or (low_open and value == low) or value > high or (high_open and value == high):
        return f"{flag} = {value:g}{unit_text} must be in {span}"
    return None


def check_integer(flag: str, value: int | None, low: int, high: int) -> str | None:
    """None if ``value`` (None: not given) is an integer in [low, high], else the message."""
    if value is None or low <= value <= high:
        return None
    return f"{flag} = {value} must be an integer in [{low}, {high}]"


def _probe(directory: Path) -> str | None:
    try:
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as exc:
        return f"cannot write into {directory}: {exc.strerror or exc}"
    return None


def writable_dir(flag: str, path: Path) -> str | None:
    """Create ``path`` (with its parents) and check a file can be written there; None or the message."""
    if path.exists() and not path.is_dir():
        return f"{flag} {path} exists and is not a directory"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"{flag} {path}: cannot create the directory: {exc.strerror or exc}"
    problem = _probe(path)
    return None if problem is None else f"{flag} {path}: {problem}"


def writable_file(flag: str, path: Path) -> str | None:
    """Check that ``path`` can be written (its directory exists and takes a file); None or the message."""
    if path.is_dir():
        return f"{flag} {path} is a directory, not a file"
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        return f"{flag} {path}: directory {parent} does not exist"
    if path.exists() and not os.access(path, os.W_OK):
        return f"{flag} {path}: the file is not writable"
    problem = _probe(parent)
    return None if problem is None else f"{flag} {path}: {problem}"
