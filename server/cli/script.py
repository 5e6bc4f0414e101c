"""``prs3 script list|preview|run``: motion scripts (driving cueing, ankle exercises) offline.

``prs3 script list`` lists the shipped scripts, the user's (``<data dir>/scripts/*.toml``)
and those of ``--dir``: name, application, path. ``prs3 script preview FILE`` validates a
script (errors name the line, key, unit and bound), samples its whole run (approach from
neutral, the script, the end move) and checks it against the workspace and the slider speed
and acceleration limits; ``--png`` plots it, ``--csv`` writes ``time_s,heave_m,roll_deg,pitch_deg``.
``prs3 script run FILE`` runs it closed-loop on the virtual robot (a progress bar on stderr),
prints the error table and saves the run into the runs catalog (kind ``motion``); a script
that leaves a limit is refused before motion, naming the first time, axis, value and bound.
An ankle script's run ends with its therapy log (exercise, repetitions, range reached per
direction, peak estimated force, duration), added to the visits of the patient it names
(unless ``--no-save``). ``prs3 script profiles ...`` and ``prs3 script compare`` (driving
profiles): :mod:`server.cli.profiles`.

FILE is a script file, a telemetry CSV (cued with the default driving profile) or the name
(or file stem) of a listed script. Exit codes: 0 done, 1 refused / not ok / failed, 2 a bad
argument or script.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path
from typing import Any

from server.cli._common import ARGUMENT_ERROR, add_robot_argument, check_number, emit, fail, writable_file

__all__ = ["DEFAULT_CONTROLLER", "register"]

DEFAULT_CONTROLLER = "sadegh-horowitz"
"""Law of ``prs3 script run`` unless ``--controller``: a tracking law (paper Table 3), since a
script is a tracking task (the loop's default, PD+G, is a set-point law). Of the tracking laws
at their default gains it had the smallest max |e| on the shipped scripts (0.5-0.6 mm against
about 1.1 mm for Paden-Panja and 1.0-1.4 mm for inverse dynamics with integral action)."""
_BAR = 30


def _data_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data-dir", metavar="DIR", default=None,
                   help="data directory: user scripts, patients, the runs catalog "
                        "(default: $PRS3_DATA_DIR or the user's data directory)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("script", help="motion scripts (driving cueing, ankle exercises): list, preview, run; "
                                      "driving profiles")
    script = p.add_subparsers(dest="script_command", metavar="list|preview|run|profiles|compare", required=True)
    ls = script.add_parser("list", help="the shipped and the user's scripts: name, application, path")
    ls.add_argument("--dir", action="append", default=[], metavar="DIR", help="also list the scripts of DIR")
    ls.add_argument("--json", action="store_true", help="print the list as JSON")
    _data_dir(ls)
    ls.set_defaults(func=_list)
    pv = script.add_parser("preview", help="validate a script and check its motion against the limits")
    pv.add_argument("file", metavar="FILE", help="script (TOML), telemetry CSV, or a listed script's name")
    pv.add_argument("--png", metavar="OUT", default=None, help="plot heave, roll and pitch over time into OUT")
    pv.add_argument("--csv", metavar="OUT", default=None, help="write time_s,heave_m,roll_deg,pitch_deg into OUT")
    pv.add_argument("--points", type=int, default=600, metavar="N", help="samples kept (default 600)")
    pv.add_argument("--json", action="store_true", help="print the preview as JSON")
    add_robot_argument(pv)
    _data_dir(pv)
    pv.set_defaults(func=_preview)
    run = script.add_parser("run", help="run a script on the virtual robot: progress, error table, catalogued")
    run.add_argument("file", metavar="FILE", help="script (TOML), telemetry CSV, or a listed script's name")
    run.add_argument("--controller", default=DEFAULT_CONTROLLER, metavar="NAME",
                     help=f"the law (prs3 controllers lists them; default {DEFAULT_CONTROLLER})")
    run.add_argument("--gain", action="append", default=[], metavar="K=V[,V,V]",
                     help="a gain: one value for every joint or three (repeatable)")
    run.add_argument("--seconds-max", type=float, default=None, metavar="S",
                     help="refuse a script whose run lasts longer than S [s]")
    run.add_argument("--no-save", action="store_true",
                     help="do not save the run into the catalog, nor its therapy log into the patient's visits")
    run.add_argument("--json", action="store_true", help="print the result as JSON")
    add_robot_argument(run)
    _data_dir(run)
    run.set_defaults(func=_run)
    from server.cli import profiles

    profiles.register(script)


class _Bad(Exception):
    """A bad argument: its one-line message."""


def _list(args: argparse.Namespace) -> int:
    from server.scripts.script import list_scripts

    found = list_scripts(args.dir, data_dir=args.data_dir)
    rows = [s.to_dict() for s in found]
    width = max([len(s.name) for s in found] + [4])
    text = [f"{'name':<{width}}  {'application':<11}  path"]
    text += [f"{s.name:<{width}}  {s.application or '?':<11}  {s.path}{f'  ({s.error})' if s.error else ''}"
             for s in found]
    emit({"scripts": rows}, as_json=args.json, text="\n".join(text) if found else "no scripts found")
    return 0


def _resolve(name: str, data_dir: str | None) -> Path:
    path = Path(name).expanduser()
    if path.exists():
        return path
    from server.scripts.script import list_scripts

    for info in list_scripts(data_dir=data_dir):
        if name in (info.name, info.path.stem, info.path.name):
            return info.path
    raise _Bad(f"{name}: no such file, and no listed script of that name (prs3 script list)")


def _load(args: argparse.Namespace) -> Any:
    from server.scripts.script import load_script

    return load_script(_resolve(args.file, args.data_dir))


def _context(args: argparse.Namespace) -> Any:
    from server.scripts.script import ScriptContext

    return ScriptContext(None if args.data_dir is None else Path(args.data_dir))


def _preview(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error
    from server.scripts.script import preview

    try:
        for flag in ("png", "csv"):
            out = getattr(args, flag)
            problem = writable_file(f"--{flag}", Path(out)) if out else None
            if problem:
                raise _Bad(problem)
        if not 2 <= args.points <= 1_000_000:
            raise _Bad(f"--points = {args.points} must be an integer in [2, 1000000]")
        script = _load(args)
        from server.cli._common import load_robot_arg

        robot = load_robot_arg(args)
        result = preview(script, robot, context=_context(args), points=args.points)
    except _Bad as exc:
        return fail(str(exc), as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    if args.csv:
        _write_csv(Path(args.csv), result)
    if args.png:
        _plot(Path(args.png), result)
    text = [f"{result.name} ({result.application}): {result.description}",
            f"duration {result.duration_s:.3f} s; peak slider speed {result.peak_slider_speed_mps:.4f} m/s "
            f"(limit {result.limits.speed_mps:.4g}), peak slider acceleration {result.peak_slider_accel_mps2:.4f} "
            f"m/s^2 (limit {result.limits.accel_mps2:.4g})",
            *(f"  {s['t0_s']:8.3f} - {s['t1_s']:8.3f} s  {s['label']}" for s in result.segments),
            "ok: inside the workspace and the slider limits" if result.ok else
            "NOT OK: " + "; ".join(v.message for v in result.violations)]
    emit(result.to_dict(), as_json=args.json, text="\n".join(text))
    return 0 if result.ok else 1


def _write_csv(path: Path, result: Any) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time_s", "heave_m", "roll_deg", "pitch_deg"])
        for t, (z, r, p) in zip(result.t_s, result.pose, strict=True):
            w.writerow([f"{t:.6f}", f"{z:.9g}", f"{math.degrees(r):.9g}", f"{math.degrees(p):.9g}"])


def _plot(path: Path, result: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 6.5))
    series = ((1e3 * result.pose[:, 0], "heave [mm]"), (np.degrees(result.pose[:, 1]), "roll [deg]"),
              (np.degrees(result.pose[:, 2]), "pitch [deg]"))
    for ax, (y, label) in zip(axes, series, strict=True):
        ax.plot(result.t_s, y, lw=1.2)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        for i, span in enumerate(result.segments):
            if i % 2:
                ax.axvspan(span["t0_s"], span["t1_s"], color="0.9", lw=0)
        for v in result.violations:
            ax.axvline(v.t_s, color="tab:red", lw=1)
    axes[-1].set_xlabel("time [s]")
    state = "ok" if result.ok else f"{len(result.violations)} violation(s)"
    axes[0].set_title(f"{result.name} ({result.application}): {state}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _gains(items: list[str]) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for item in items:
        name, sep, rest = item.partition("=")
        try:
            values = [float(v) for v in rest.split(",") if v.strip()]
        except ValueError:
            values = []
        if not sep or not name.strip() or len(values) not in (1, 3) or not all(math.isfinite(v) for v in values):
            raise _Bad(f"--gain {item!r}: write NAME=V or NAME=V1,V2,V3 with finite numbers")
        out[name.strip()] = values * 3 if len(values) == 1 else values
    return out


class _Bar:
    """A progress bar on stderr: redrawn in place on a terminal, a line every 25 % otherwise."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.tty = sys.stderr.isatty()
        self.next_mark = 0.0

    def __call__(self, t: float, duration: float, label: str) -> None:
        frac = 1.0 if duration <= 0 else min(1.0, t / duration)
        if not self.tty:
            if frac + 1e-9 < self.next_mark:
                return
            self.next_mark = math.floor(frac * 4 + 1e-9) / 4 + 0.25
        full = round(frac * _BAR)
        line = (f"{self.name}: [{'#' * full}{'.' * (_BAR - full)}] {100 * frac:5.1f} %  {t:7.2f}/{duration:.2f} s"
                f"  {label}")
        if self.tty:
            print(f"\r{line[:120]:<120}", end="\n" if frac >= 1.0 else "", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)


def _mm(values: Any) -> str:
    return "  ".join(f"{1e3 * v:9.4f}" for v in values)


def _table(result: Any) -> list[str]:
    e = result.errors
    lines = [f"{'error per joint [mm]':<22} {'s1':>9}  {'s2':>9}  {'s3':>9}",
             f"{'sum e':<22} {_mm(e.sum_error)}", f"{'sqrt(sum e^2)':<22} {_mm(e.rss)}",
             f"{'RMS sqrt(sum e^2 / n)':<22} {_mm(e.rms)}", f"{'max |e|':<22} {_mm(e.max_abs)}",
             f"peak |V| {e.peak_volts:.3f} V, saturated {e.saturated_s:.3f} s, {e.samples} samples"]
    lines.append("limits the law hit: " + ("none" if not result.violations else
                                           "; ".join(v["message"] for v in result.violations)))
    return lines


def _therapy(extras: dict[str, Any]) -> list[str]:
    """The therapy log of an ankle run, and whether it went into the patient's visits."""
    log = extras.get("therapy_log")
    if log is None:
        return [f"therapy log: not made ({extras['summary_error']})"] if "summary_error" in extras else []
    reached = ", ".join(f"{d} {v:.2f}" for d, v in log.range_reached_deg.items())
    lines = [f"therapy log: {log.exercise}: {log.repetitions_done} of {log.repetitions_planned} repetitions, "
             f"{log.duration_s:.2f} s, peak estimated force {log.peak_force_n:.2f} N"
             + (f", stopped: {log.stopped}" if log.stopped else ""),
             f"  range reached [deg]: {reached}"]
    visit = extras.get("visit")
    if visit is not None:
        lines.append(f"  added as visit {visit.visit} of patient {visit.patient}")
    elif "visit_error" in extras:
        lines.append(f"  NOT added to the patient's visits: {extras['visit_error']}")
    elif extras.get("patient_id"):
        lines.append(f"  not added to patient {extras['patient_id']}'s visits (--no-save)")
    else:
        lines.append("  no patient named (parameters.patient): not added to any visits")
    return lines


def _run(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error, TrajectoryError
    from server.scripts.runner import run_script

    try:
        problem = check_number("--seconds-max", args.seconds_max, "s", 0.0, 1e5, low_open=True)
        if problem:
            raise _Bad(problem)
        gains = _gains(args.gain)
        script = _load(args)
        from server.cli._common import load_robot_arg

        robot = load_robot_arg(args)
        catalog = None
        if not args.no_save:
            from server.runs.catalog import Catalog

            catalog = Catalog(args.data_dir)
    except _Bad as exc:
        return fail(str(exc), as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    try:
        result = run_script(script, robot, controller=args.controller, gains=gains, on_progress=_Bar(script.name),
                            catalog=catalog, seconds_max=args.seconds_max, context=_context(args),
                            robot_file=args.robot, visits=not args.no_save)
    except TrajectoryError as exc:
        return fail(str(exc), as_json=args.json, reason="refused", code=1)
    except Prs3Error as exc:
        code = ARGUMENT_ERROR if type(exc).__name__ in ("InvalidGain", "ControllerError", "ConfigError",
                                                         "ScriptError") else 1
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=code)
    finally:
        if catalog is not None:
            catalog.close()
    saved = f"saved as run {result.run_id}" if result.run_id else "not saved"
    text = [f"{result.name} ({result.application}) on the virtual robot under {result.controller}: "
            f"{result.duration_s:.3f} s in {result.wall_s:.2f} s, {saved}",
            *_table(result), f"RMS over the joints {1e3 * result.rms_m:.4f} mm", *_therapy(result.extras)]
    emit(result.to_dict(), as_json=args.json, text="\n".join(text))
    return 0
