"""``prs3 identify``: dynamic parameter identification on the virtual robot."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from server.cli._common import (
    ARGUMENT_ERROR,
    add_robot_argument,
    check_integer,
    check_number,
    fail,
    load_robot_arg,
    writable_file,
)
from server.cli.runs import add_data_dir_argument

__all__ = ["PLANT_CHOICES", "add_plant_argument", "register"]


PLANT_CHOICES = ("ideal", "prototype")
"""The ``--plant`` presets: the keys of ``server.model.params.SIM_PRESETS`` (not imported here: the
command line starts without the model package)."""


def add_plant_argument(parser: argparse.ArgumentParser) -> None:
    """``--plant ideal|prototype``: the virtual robot's [sim] preset (default: the robot file's [sim])."""
    parser.add_argument("--plant", choices=PLANT_CHOICES, default=None,
                        help="the virtual robot: 'ideal' (the model, every [sim] effect off) or 'prototype' "
                             "(as imperfect as the paper's prototype); default: the robot file's [sim]")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="identify the dynamic base parameters on the virtual robot")
    add_robot_argument(p)
    p.add_argument("--out", metavar="FILE", default="model.toml", help="identified model file to write (TOML)")
    p.add_argument("--seed", type=int, default=0, help="seed of the excitation search, plant and noise")
    p.add_argument("--periods", type=int, default=12, help="excitation periods to run")
    p.add_argument("--force-noise", type=float, default=None,
                   help="relative drive-force noise (0.01 = 1%%); default: 1%% on an ideal plant, else the "
                        "plant's [sim] noise")
    add_plant_argument(p)
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    add_data_dir_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    problem = (check_integer("--periods", args.periods, 1, 200) or check_integer("--seed", args.seed, 0, 2 ** 32 - 1)
               or check_number("--force-noise", args.force_noise, "", 0.0, 0.5)
               or writable_file("--out", Path(args.out)))  # before the identification, not after it
    if problem:
        return fail(problem, as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    from server.experiments.identification import identify
    from server.experiments.plant import is_ideal, with_plant

    robot = load_robot_arg(args)
    plant = with_plant(robot.params, args.plant)
    noise = args.force_noise if args.force_noise is not None else 0.01 if is_ideal(plant.sim) else None
    res = identify(robot, seed=args.seed, periods=args.periods, force_noise=noise,
                   plant=None if plant == robot.params else plant)
    out = res.save(Path(args.out), robot)
    s = res.settings
    ids, problem = _catalogue(args, res, out)
    if args.json:
        print(json.dumps({
            "model_file": str(out), "catalog": ids, "condition_number": res.estimate.condition,
            "validation_force_rms_percent": res.validation_error_percent, "settings": s,
            "parameters": [{"name": r.name, "combination": r.combination, "true": r.true, "estimate": r.estimate,
                            "std": r.std, "relative_error": r.relative_error, "share": r.contribution,
                            "identified": r.identified} for r in res.rows]}, indent=2))
        return 0
    print(res.table())
    effects = ", ".join(f"{k} = {v}" for k, v in s["plant_effects"].items()) or "every [sim] effect off"
    print(f"\nplant: {s['plant']} ({effects})")
    if s["unmodelled_effects"]:
        print("not in the model, so the weakly excited parameters absorb them (errors beyond 5% there are "
              "expected): " + "; ".join(s["unmodelled_effects"]))
    print(f"{s['identified']} of {res.base.count} base parameters identified from {s['rows']} equations "
          f"({s['periods']} periods of a {s['harmonics']}-harmonic Fourier excitation "
          f"at {s['base_frequency_hz']:g} Hz, "
          f"{100 * s['force_noise_relative']:g}% force noise, 1/{s['encoder_counts_per_metre']:g} m encoder quantum, "
          f"{s['dac_bits']}-bit DAC)")
    print(f"condition number (weighted, column-scaled): {res.estimate.condition:.4g}; planned excitation "
          f"over all {res.base.count}: {res.planned_condition:.4g}")
    print(f"validation on another trajectory: force RMS error {res.validation_rms_error:.4g} N = "
          f"{res.validation_error_percent:.3f}% of the RMS force {res.validation_rms_force:.4g} N")
    print(f"model written to {out}")
    print(f"runs catalogued: {', '.join(ids) or 'none'}" + (f" ({problem})" if problem else ""))
    return 0


def _catalogue(args: argparse.Namespace, res, model_file: Path) -> tuple[list[str], str]:
    """The excitation and validation runs as run files in the runs catalog (kind identification)."""
    from server.errors import Prs3Error
    from server.experiments.output import write_log
    from server.runs.catalog import Catalog, trajectory_key

    ids: list[str] = []
    s = res.settings
    spec = (f"identification seed={s['seed']} periods={s['periods']} harmonics={s['harmonics']} "
            f"base_frequency={s['base_frequency_hz']!r} period={s['period_s']!r}")
    try:
        with Catalog(args.data_dir) as catalog:
            for name, log in res.runs.items():
                run_id, path = catalog.new_run_path()
                text = f"identification {name} run ({spec.removeprefix('identification ')})"
                write_log(log, path, trajectory=text)
                entry = catalog.add(path, kind="identification", run_id=run_id,
                                    trajectory_key=trajectory_key(f"{spec} {name}"),
                                    note=f"prs3 identify --out {model_file}", tags=("identification",))
                ids.append(entry.id)
    except (Prs3Error, OSError) as exc:
        print(f"warning: not all identification runs catalogued: {exc}", file=sys.stderr)
        return ids, str(exc)
    return ids, ""
