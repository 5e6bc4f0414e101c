"""``prs3 bench NAME``: benchmarks that print medians and p99 (``--json`` for machines)."""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import platform
import sys

__all__ = ["register"]

# name -> (module under server.bench, help). A benchmark module offers
# run(robot, **options) -> dict and report(dict) -> str.
BENCHMARKS: dict[str, str] = {
    "abuse": "the loop's jitter, late periods and e-stop latency under hostile front ends, against a quiet one",
    "console": "the console's sample-to-browser latency and frame rates, the loop with and without its viewers",
    "control": "one full control step per law (FK, velocities, model, law, volts)",
    "kinematics": "warm FK, single IK, batched IK throughput",
    "loop": "control process jitter, overruns, compute and memory; bare timer loop alongside",
    "sim": "virtual robot x real time at 1 kHz, dynamics per-call costs, MuJoCo alongside",
    "scripts": "one loop period per motion-script reference (planned, streamed, force-guarded, assist), in turns; "
               "the observer's and the live washout's calls",
    "supervision": "per-cycle plumbing: hardware interface, supervisor, workspace check, jog, shared state, commands",
    "twin": "digital twin speed with 1 and all workers, sweep runs per minute, the loop idle and beside sweeps",
}


_SECONDS = (0.5, 3600.0)
"""Bounds of ``--seconds`` [s]: a shorter run measures nothing, a longer one is a mistake."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print its figures")
    p.add_argument("name", choices=sorted(BENCHMARKS), help="; ".join(f"{k}: {v}" for k, v in BENCHMARKS.items()))
    p.add_argument("--robot", metavar="FILE", default=None, help="robot file (TOML)")
    p.add_argument("--seconds", type=float, default=None, help="duration for time-based benchmarks [s]")
    p.add_argument("--rounds", type=int, default=None,
                   help="loop: let the bare timer loop and the two loop phases take turns in this many rounds; "
                        "abuse: run every pattern this many times, order rotating; "
                        "console: let turns with 0 and with --viewers viewers alternate in this many rounds; "
                        "twin: rounds of the twin figures and of the loop's idle and sweep turns; "
                        "scripts: rounds in which the five references take turns")
    p.add_argument("--viewers", type=int, default=None,
                   help="console: WebSocket clients of the stream in a loaded turn, besides the browser (default 10)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=_run)


def _seconds_default(name: str) -> float | None:
    """The default ``seconds`` of a benchmark's run(), None if it is not time-based."""
    parameter = inspect.signature(importlib.import_module(f"server.bench.{name}").run).parameters.get("seconds")
    return None if parameter is None else float(parameter.default)


def _run(args: argparse.Namespace) -> int:
    from server.cli._common import check_number
    from server.model import load_robot

    module = importlib.import_module(f"server.bench.{args.name}")
    if args.seconds is not None:
        if _seconds_default(args.name) is None:
            timed = [n for n in sorted(BENCHMARKS) if _seconds_default(n) is not None]
            print(f"prs3 bench: --seconds applies to the {', '.join(timed)} benchmarks, not {args.name!r} "
                  "(it runs a fixed number of calls)", file=sys.stderr)
            return 2
        problem = check_number("--seconds", args.seconds, "s", _SECONDS[0], _SECONDS[1])
        if problem:
            print(f"prs3 bench: {problem}", file=sys.stderr)
            return 2
    robot = load_robot(args.robot)
    options: dict[str, object] = {} if args.seconds is None else {"seconds": args.seconds}
    if args.viewers is not None:
        if args.name != "console":
            print(f"prs3 bench: --viewers applies to the console benchmark, not {args.name!r}", file=sys.stderr)
            return 2
        if not 1 <= args.viewers <= 100:
            print(f"prs3 bench: --viewers = {args.viewers} must be an integer in [1, 100]", file=sys.stderr)
            return 2
        options["viewers"] = args.viewers
    if args.name == "console":
        options["robot_file"] = args.robot
    if args.rounds is not None:
        if args.name not in ("abuse", "console", "loop", "scripts", "twin"):
            print(f"prs3 bench: --rounds applies to the abuse, console, loop, scripts and twin benchmarks, "
                  f"not {args.name!r}",
                  file=sys.stderr)
            return 2
        if not 1 <= args.rounds <= 100:
            print(f"prs3 bench: --rounds = {args.rounds} must be an integer in [1, 100]", file=sys.stderr)
            return 2
        seconds = args.seconds if args.seconds is not None else _seconds_default(args.name) or 0.0
        if args.name in ("console", "loop", "twin") and seconds / args.rounds < _SECONDS[0]:
            print(f"prs3 bench: --seconds / --rounds = {seconds / args.rounds:g} [s] must be >= {_SECONDS[0]:g} "
                  "(each condition's turn)", file=sys.stderr)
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
