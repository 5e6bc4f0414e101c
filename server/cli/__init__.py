"""The ``prs3`` command line.

Each sub-command lives in its own module that exposes ``register(subparsers)``; the module
list below is the only place that names them, and modules are imported only when the
command line is built (so ``prs3 --help`` stays quick).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from server import __version__
from server.errors import Prs3Error

__all__ = ["build_parser", "main"]

# Module (under server.cli) per command group, in the order `prs3 --help` lists them.
_COMMAND_MODULES: tuple[str, ...] = ("config", "kinematics", "identify", "controllers", "experiment", "runs", "twin",
                                     "script", "patient", "bench", "serve")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every sub-command registered."""
    parser = argparse.ArgumentParser(
        prog="prs3", description="Control architecture and operator console for 3-PRS parallel manipulators.")
    parser.add_argument("--version", action="version", version=f"prs3 {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _COMMAND_MODULES:
        importlib.import_module(f"server.cli.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``prs3`` script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Prs3Error as exc:
        # Commands that promise JSON print their own error objects; this is the fallback.
        print(f"prs3 {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
