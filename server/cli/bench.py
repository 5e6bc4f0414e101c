"""``prs3 bench NAME``: benchmarks that print medians and p99 (``--json`` for machines)."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys

__all__ = ["register"]

# name -> (module under server.bench, help). A benchmark module offers
# run(robot, **options) -> dict and report(dict) -> str.
BENCHMARKS: dict[str, str] = {
    "control": "one full control step per law (FK, velocities, model, law, volts)",
    "kinematics": "warm FK, single IK, batched IK throughput",
    "loop": "control process jitter, overruns, compute and memory; bare timer loop alongside",
    "sim": "virtual robot x real time at 1 kHz, dynamics per-call costs, MuJoCo alongside",
    "supervision": "per-cycle plumbing: hardware interface, supervisor, workspace check, jog, shared state, commands",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print its figures")
    p.add_argument("name", choices=sorted(BENCHMARKS), help="; ".join(f"{k}: {v}" for k, v in BENCHMARKS.items()))
    p.add_argument("--robot", metavar="FILE", default=None, help="robot file (TOML)")
    p.add_argument("--seconds", type=float, default=None, help="duration for time-based benchmarks [s]")
    p.add_argument("--rounds", type=int, default=None,
                   help="loop: let the bare timer loop and the two loop phases take turns in this many rounds")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from server.model import load_robot

    module = importlib.import_module(f"server.bench.{args.name}")
    robot = load_robot(args.robot)
    options = {} if args.seconds is None else {"seconds": args.seconds}
    if args.rounds is not None:
        if args.name != "loop":
            print(f"prs3 bench: --rounds applies to the loop benchmark, not {args.name!r}", file=sys.stderr)
            return 2
        if args.rounds < 1:
            print(f"prs3 bench: --rounds must be >= 1, got {args.rounds}", file=sys.stderr)
            return 2
        options["rounds"] = args.rounds
    result = module.run(robot, **options)
    result["machine"] = {"python": platform.python_version(), "processor": platform.machine(),
                         "node": platform.node()}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(module.report(result))
    return 0
