"""``prs3 experiment point-to-point|tracking|sweep``: the paper's experiments (§5) on the virtual robot.

Each runs its laws in closed loop through the simulated I/O backend, prints the table (or
``--json``), and writes the full logs (Parquet), figures like the paper's Figs. 7–10 (PNG)
and the Markdown table into ``--out DIR``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from server.cli._common import (
    ARGUMENT_ERROR,
    add_robot_argument,
    check_integer,
    check_number,
    emit,
    fail,
    load_robot_arg,
    writable_dir,
)
from server.cli.identify import add_plant_argument
from server.cli.runs import add_data_dir_argument, catalogue_files

__all__ = ["register"]

_EXPERIMENTS = {
    "point-to-point": "PD+G, PID, inverse dynamics on set-point steps (Table 5, Fig. 8)",
    "tracking": "tracking laws, PD+G and PID on a heave/roll/pitch multi-sine (Table 6, Figs. 7, 9)",
    "sweep": "PID vs Paden-Panja on heave sines, 1/1.3 to 2 Hz (Fig. 10)",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run one of the paper's experiments on the virtual robot",
                       description="; ".join(f"{k}: {v}" for k, v in _EXPERIMENTS.items()))
    p.add_argument("name", choices=list(_EXPERIMENTS), help="which experiment")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default: ./runs/experiment-<name>)")
    p.add_argument("--json", action="store_true", help="print the table and conditions as JSON")
    p.add_argument("--period", type=float, default=None, metavar="S",
                   help="control period [s] (paper: 0.010; default: the robot's, 0.001)")
    p.add_argument("--model", metavar="FILE", default=None,
                   help="identified-model file (prs3 identify); default: identify on the virtual robot first "
                        "(the model is saved as DIR/identified_model.toml for reuse)")
    p.add_argument("--model-source", choices=("identified", "nominal", "perturbed"), default="identified",
                   help="without --model: identify (default), the nominal model, or nominal with "
                        "seeded parameter errors")
    p.add_argument("--payload-mismatch", type=float, default=0.0, metavar="KG",
                   help="payload on the platform that the model does not know [kg]")
    add_plant_argument(p)
    p.add_argument("--seed", type=int, default=0, help="seed of identification, encoder offsets and noise")
    p.add_argument("--controller-file", metavar="PATH", action="append", default=[],
                   help="also run the controller classes in this Python file (repeatable)")
    p.add_argument("--controllers", metavar="NAMES", default=None,
                   help="comma-separated laws to run instead of the experiment's own")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="tracking: trajectory length [s] (20); point-to-point: hold per set point [s] (2)")
    p.add_argument("--cycles", type=float, default=6.0, help="sweep: sine periods per run (6)")
    p.add_argument("--points", type=int, default=10, help="sweep: number of frequencies (10)")
    add_robot_argument(p)
    add_data_dir_argument(p)
    p.set_defaults(func=_run)


def _laws(args: argparse.Namespace, default: tuple[str, ...]) -> tuple[str, ...]:
    from server.control import load_controller_file

    laws = _named_laws(args) or default
    for path in args.controller_file:
        laws += tuple(n for n in load_controller_file(path) if n not in laws)
    return laws


def _named_laws(args: argparse.Namespace) -> tuple[str, ...]:
    if args.controllers is None:
        return ()
    return tuple(n.strip() for n in args.controllers.split(",") if n.strip())


def _argument_problem(args: argparse.Namespace) -> str | None:
    """The first bad argument's message, checked before the identification and the runs."""
    from server.model.params import PERIOD_RANGE

    problem = (check_number("--period", args.period, "s", *PERIOD_RANGE)
               or check_integer("--seed", args.seed, 0, 2 ** 32 - 1)
               or check_number("--payload-mismatch", args.payload_mismatch, "kg", 0.0, 1e3)
               or check_number("--duration", args.duration, "s", 0.0, 300.0, low_open=True)
               or check_number("--cycles", args.cycles, "", 0.0, 100.0, low_open=True)
               or check_integer("--points", args.points, 1, 50))
    if problem:
        return problem
    if args.controllers is not None:
        from server.control import available_controllers

        names = _named_laws(args)
        if not names:
            return f"--controllers {args.controllers!r} names no controller (comma-separated names)"
        valid = available_controllers(args.controller_file)
        unknown = [n for n in names if n not in valid]
        if unknown:
            return f"--controllers: unknown {', '.join(unknown)} (valid: {', '.join(valid)})"
    return None


def _run(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error

    try:
        out = Path(args.out) if args.out else Path("runs") / f"experiment-{args.name}"
        problem = _argument_problem(args) or writable_dir("--out", out)
        if problem:
            return fail(problem, as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
        from server import experiments as ex
        from server.experiments.references import sweep_frequencies

        robot = load_robot_arg(args)
        period = robot.params.control.period if args.period is None else args.period
        source: ex.ModelSource = "file" if args.model else args.model_source
        conditions = ex.Conditions(period=period, seed=args.seed, model=source, model_file=args.model,
                                   payload_mismatch=args.payload_mismatch, plant=args.plant)
        setup = ex.prepare(robot, conditions)
        files = args.controller_file
        if args.name == "point-to-point":
            result = ex.run_point_to_point(setup, hold=args.duration or 2.0,
                                           laws=_laws(args, ex.POINT_TO_POINT_LAWS), files=files)
        elif args.name == "tracking":
            result = ex.run_tracking(setup, duration=args.duration or 20.0,
                                     laws=_laws(args, ex.TRACKING_LAWS + ex.POINT_TO_POINT_ON_TRACKING),
                                     files=files)
        else:
            result = ex.run_sweep(setup, frequencies=sweep_frequencies(args.points), cycles=args.cycles,
                                  laws=_laws(args, ex.SWEEP_LAWS), files=files)
        written = ex.write_outputs(result, out)
        saved = setup.save_identified_model(out / "identified_model.toml")
        if saved is not None:
            written["model"] = [str(saved)]
    except (Prs3Error, ValueError) as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__)
    spec = f"experiment {args.name} period={period!r} duration={args.duration!r} cycles={args.cycles!r} " \
           f"points={args.points!r} seed={args.seed} plant={result.plant}"
    runs = [(log, spec, f"prs3 experiment {args.name} --out {out}", (f"experiment:{args.name}",))
            for log in written.get("logs", [])]
    ids, problem = catalogue_files(args.data_dir, runs, kind="experiment")
    if problem:
        import sys

        print(f"warning: {problem}", file=sys.stderr)
    payload = {**result.as_dict(), "out": str(out), "files": written, "catalog": ids}
    emit(payload, as_json=args.json, text=_text(result, out) + f"\n{len(ids)} runs added to the runs catalog "
         "(prs3 runs list --kind experiment)")
    return 0


def _text(result, out: Path) -> str:
    lines = [result.markdown().split("\n## Conditions")[0].rstrip(), "",
             f"plant: {result.plant} ({_effects(result.conditions.get('plant_effects', {}))})",
             f"model: {result.conditions['model']}", f"period: {result.conditions['period_s']:g} s",
             f"payload mismatch: {result.conditions['payload_mismatch_kg']:g} kg",
             f"written to {out}/ (table.md, result.json, logs/*.parquet, *.png)"]
    return "\n".join(lines)


def _effects(effects: dict) -> str:
    """The plant's [sim] effects that are on, ``key = value`` (or that every effect is off)."""
    if not effects:
        return "every [sim] effect off"
    return ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in effects.items())
