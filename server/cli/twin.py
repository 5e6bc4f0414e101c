"""``prs3 twin run|sweep``: a law and its gains on the digital twin before the robot feels them.

``prs3 twin run`` runs one trajectory on the twin (the virtual robot through the loop's
control path, :mod:`server.twin`) in this process, or on a Dask scheduler's workers with
``--scheduler``, and prints the predicted tracking error per joint (Σe, √Σe², RMS, max |e|),
the peak voltage, the time saturated and every limit the run would hit.

``prs3 twin sweep`` searches a law's gains on a grid (``--grid kp=a,b,c``, every
combination) or at random (``--random kp=lo:hi --samples N``, log-uniform, ``--seed``),
runs the candidates in parallel (a local cluster of ``--workers`` processes on the CPUs the
real-time loop does not use, or ``--scheduler ADDR``), ranks them by ``--objective`` and saves
the sweep and its best run into the runs catalog of ``--data-dir`` (``--no-save``: not).
Every candidate is checked against the law's gain bounds and its stability bound first.

Trajectories start at the robot's home pose: ``--sine AXIS AMP FREQ CYCLES`` (AMP in m for
heave, in degrees for roll and pitch; FREQ [Hz]) or ``--to HEAVE ROLL PITCH DURATION``
(m, deg, deg, s).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from server.cli._common import ARGUMENT_ERROR, add_robot_argument, check_integer, check_number, emit, fail

__all__ = ["register"]

_AXES = ("heave", "roll", "pitch")
_WORKERS = (1, 256)


def _trajectory_args(p: argparse.ArgumentParser) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument("--sine", nargs=4, metavar=("AXIS", "AMP", "FREQ", "CYCLES"),
                       help="a sine about the home pose: axis heave|roll|pitch, amplitude [m for heave, deg for "
                            "roll/pitch], frequency [Hz], whole cycles (default: heave 0.01 1 3)")
    group.add_argument("--to", nargs=4, type=float, metavar=("HEAVE", "ROLL", "PITCH", "DURATION"),
                       help="a rest-to-rest move from the home pose to heave [m], roll [deg], pitch [deg] "
                            "in DURATION [s]")


def _common_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", required=True, metavar="NAME", help="the law (prs3 controllers lists them)")
    p.add_argument("--gain", action="append", default=[], metavar="K=V[,V,V]",
                   help="a gain: one value for every joint or three (repeatable; the others: the law's defaults)")
    _trajectory_args(p)
    add_robot_argument(p)
    p.add_argument("--model", metavar="FILE", default=None, help="identified model the laws use (prs3 identify)")
    p.add_argument("--period", type=float, default=None, metavar="S", help="control period [s] (default: the robot's)")
    p.add_argument("--payload-mismatch", type=float, default=0.0, metavar="KG",
                   help="payload on the platform the model does not know [kg]")
    p.add_argument("--friction-scale", type=float, default=1.0, metavar="X",
                   help="the plant's friction times X (the model keeps the robot file's)")
    p.add_argument("--plant-seed", type=int, default=0, metavar="N", help="seed of the virtual robot")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="run on the workers of this Dask scheduler (tcp://host:port; they need prs3 installed)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("twin", help="try a law and its gains on the digital twin: one run, or a gain sweep")
    twin = p.add_subparsers(dest="twin_command", metavar="run|sweep", required=True)
    run = twin.add_parser("run", help="one trajectory on the twin: predicted tracking error, peak volts, limits hit")
    _common_args(run)
    run.set_defaults(func=_run)
    sweep = twin.add_parser("sweep", help="grid or random search over a law's gains on the twin, ranked, catalogued")
    _common_args(sweep)
    how = sweep.add_mutually_exclusive_group(required=True)
    how.add_argument("--grid", action="append", default=None, metavar="K=A,B,C",
                     help="values of one gain (repeatable: every combination is a candidate)")
    how.add_argument("--random", action="append", default=None, metavar="K=LO:HI",
                     help="bounds of one gain for a log-uniform random search (repeatable)")
    sweep.add_argument("--samples", type=int, default=None, metavar="N", help="random search: candidates (default 20)")
    sweep.add_argument("--seed", type=int, default=0, metavar="N", help="random search: seed")
    sweep.add_argument("--objective", choices=("rms", "peak_volts", "saturation"), default="rms",
                       help="what the ranking minimises (default rms)")
    sweep.add_argument("--workers", type=int, default=None, metavar="N",
                       help="local worker processes (default: one per CPU the loop does not use)")
    sweep.add_argument("--top", type=int, default=10, metavar="N", help="rows printed (default 10)")
    sweep.add_argument("--data-dir", metavar="DIR", default=None, help="the runs catalog's directory "
                       "(default: $PRS3_DATA_DIR or the user's data directory)")
    sweep.add_argument("--no-save", action="store_true", help="do not save the sweep into the catalog")
    sweep.set_defaults(func=_sweep)


class _Bad(Exception):
    """A bad argument: its one-line message."""


def _floats(text: str, flag: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise _Bad(f"{flag} {text!r}: values must be numbers separated by commas") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise _Bad(f"{flag} {text!r}: give finite numbers separated by commas")
    return values


def _pair(text: str, flag: str) -> tuple[str, str]:
    name, sep, rest = text.partition("=")
    if not sep or not name.strip() or not rest.strip():
        raise _Bad(f"{flag} {text!r}: write NAME=VALUES (e.g. kp=1e4)")
    return name.strip(), rest.strip()


def _gains(items: list[str]) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for item in items:
        name, rest = _pair(item, "--gain")
        values = _floats(rest, f"--gain {name}")
        if len(values) not in (1, 3):
            raise _Bad(f"--gain {name}: give one value (every joint) or three (one per joint), got {len(values)}")
        out[name] = values if len(values) == 3 else values * 3
    return out


def _trajectory(robot: Any, args: argparse.Namespace) -> tuple[Any, str, dict[str, Any]]:
    """(task trajectory, in words, the spec its catalog key is made of) from --sine / --to."""
    from server.control.trajectories import PointToPoint, Sine

    z = robot.params.geometry.home_heave
    home = (z, 0.0, 0.0)
    if args.to is not None:
        heave, roll, pitch, duration = args.to
        for flag, value, unit, low, high in (("--to HEAVE", heave, "m", 0.0, 5.0),
                                             ("--to ROLL", roll, "deg", -90.0, 90.0),
                                             ("--to PITCH", pitch, "deg", -90.0, 90.0),
                                             ("--to DURATION", duration, "s", 0.0, 600.0)):
            problem = check_number(flag, value, unit, low, high, low_open=flag.endswith("DURATION"))
            if problem:
                raise _Bad(problem)
        goal = (heave, math.radians(roll), math.radians(pitch))
        words = f"move to heave {heave:g} m, roll {roll:g} deg, pitch {pitch:g} deg in {duration:g} s"
        spec: dict[str, Any] = {"kind": "point_to_point", "heave_m": heave, "roll_deg": roll, "pitch_deg": pitch,
                                "duration_s": duration, "max_speed_mps": None}
        return PointToPoint(home, goal, duration), words, spec
    axis, amp_text, freq_text, cycles_text = args.sine or ("heave", "0.01", "1", "3")
    if axis not in _AXES:
        raise _Bad(f"--sine AXIS {axis!r} must be one of {', '.join(_AXES)}")
    try:
        amp, freq = float(amp_text), float(freq_text)
        cycles = int(cycles_text)
    except ValueError:
        raise _Bad(f"--sine {' '.join(args.sine)}: AMP and FREQ must be numbers, CYCLES a whole number") from None
    unit = "m" if axis == "heave" else "deg"
    for problem in (check_number("--sine AMP", amp, unit, 0.0, 0.5 if axis == "heave" else 90.0, low_open=True),
                    check_number("--sine FREQ", freq, "Hz", 0.0, 50.0, low_open=True),
                    check_integer("--sine CYCLES", cycles, 1, 10000)):
        if problem:
            raise _Bad(problem)
    duration = cycles / freq
    scale = 1.0 if axis == "heave" else math.radians(1.0)
    words = f"sine on {axis}, amplitude {amp:g} {unit}, {freq:g} Hz, {cycles} cycles"
    spec = {"kind": "sine", "axis": axis, "amplitude": amp, "frequency_hz": freq, "cycles": cycles, "offset": 0.0}
    sine = Sine(home, axis, amp * scale, freq, cycles=cycles, fade=min(duration / 4.0, 1.0))  # type: ignore[arg-type]
    return sine, words, spec


def _job(args: argparse.Namespace) -> Any:
    """The twin job of the arguments (robot, model, law, gains, trajectory, mismatch), checked."""
    from server.model import load_robot
    from server.runs.catalog import trajectory_key
    from server.twin import Mismatch, TwinJob

    problem = (check_number("--period", args.period, "s", 1e-4, 0.1)
               or check_number("--payload-mismatch", args.payload_mismatch, "kg", 0.0, 1000.0)
               or check_number("--friction-scale", args.friction_scale, "", 0.0, 10.0)
               or check_integer("--plant-seed", args.plant_seed, 0, 2 ** 32 - 1))
    if problem:
        raise _Bad(problem)
    gains = _gains(args.gain)
    robot = load_robot(args.robot)
    trajectory, words, spec = _trajectory(robot, args)
    mismatch = Mismatch(args.payload_mismatch, args.friction_scale, args.plant_seed)
    return TwinJob.from_trajectory(robot, trajectory, controller=args.controller, gains=gains,
                                   start=robot.home.sliders, period=args.period, robot_file=args.robot,
                                   model_file=args.model, mismatch=mismatch, label="cli", trajectory=words,
                                   trajectory_key=trajectory_key(spec))


def _mm(values: Any) -> str:
    return "  ".join(f"{1e3 * v:9.4f}" for v in values)


def _figures_text(summary: dict[str, Any]) -> list[str]:
    e = summary["errors"]
    lines = [f"{'per joint [mm]':<22} {'s1':>9}  {'s2':>9}  {'s3':>9}",
             f"{'sum e':<22} {_mm(e['sum_error'])}", f"{'sqrt(sum e^2)':<22} {_mm(e['rss'])}",
             f"{'RMS sqrt(sum e^2 / n)':<22} {_mm(e['rms'])}", f"{'max |e|':<22} {_mm(e['max_abs'])}",
             f"peak |V| {summary['peak_volts']:.3f} V, saturated {summary['saturated_s']:.3f} s, "
             f"{e['samples']} samples"]
    violations = summary["violations"]
    lines.append("limits hit: " + ("none" if not violations else
                                    "; ".join(f"t = {v['t_s']:.3f} s {v['message']}" for v in violations)))
    return lines


def _run(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error

    try:
        job = _job(args)
    except _Bad as exc:
        return fail(str(exc), as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    try:
        if args.scheduler:
            from server.twin import TwinEngine

            with TwinEngine(address=args.scheduler) as engine:
                result = engine.run(job)
        else:
            from server.twin import run_twin

            result = run_twin(job)
    except Prs3Error as exc:
        code = ARGUMENT_ERROR if type(exc).__name__ in ("InvalidGain", "ControllerError", "ConfigError") else 1
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=code)
    summary = result.summary()
    text = [f"twin: {result.controller} on {job.trajectory} ({result.sim_s:g} s at {1e3 * job.period:g} ms), "
            f"plant mismatch: {job.mismatch.describe()}",
            "gains: " + ", ".join(f"{k}={_vector(v)}" for k, v in result.gains.items()),
            *_figures_text(summary),
            f"ran in {result.wall_s:.2f} s ({result.speed:.1f}x real time)"]
    emit(summary, as_json=args.json, text="\n".join(text))
    return 0


def _vector(values: list[float]) -> str:
    return f"{values[0]:g}" if len(set(values)) == 1 else "[" + ", ".join(f"{v:g}" for v in values) + "]"


def _sweep_spec(args: argparse.Namespace, job: Any) -> Any:
    from server.twin import SweepSpec

    if args.grid is not None:
        if args.samples is not None:
            raise _Bad("--samples applies to --random, not --grid")
        grid: dict[str, list[float]] = {}
        for item in args.grid:
            name, rest = _pair(item, "--grid")
            grid[name] = _floats(rest, f"--grid {name}")
        return SweepSpec(args.controller, job, grid=grid, objective=args.objective)
    bounds: dict[str, tuple[float, float]] = {}
    for item in args.random:
        name, rest = _pair(item, "--random")
        lo, sep, hi = rest.partition(":")
        try:
            pair = (float(lo), float(hi))
        except ValueError:
            raise _Bad(f"--random {item!r}: write NAME=LOW:HIGH with two numbers") from None
        if not sep:
            raise _Bad(f"--random {item!r}: write NAME=LOW:HIGH")
        bounds[name] = pair
    samples = 20 if args.samples is None else args.samples
    problem = check_integer("--samples", samples, 1, 10_000) or check_integer("--seed", args.seed, 0, 2 ** 63 - 1)
    if problem:
        raise _Bad(problem)
    return SweepSpec(args.controller, job, random=bounds, samples=samples, seed=args.seed, objective=args.objective)


def _progress(done: int, total: int) -> None:
    if sys.stderr.isatty():
        print(f"\rsweep: {done}/{total} runs", end="" if done < total else "\n", file=sys.stderr, flush=True)


def _sweep(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error
    from server.twin import TwinEngine, run_sweep, sweep_jobs

    try:
        problem = check_integer("--workers", args.workers, *_WORKERS) or check_integer("--top", args.top, 1, 10_000)
        if problem:
            raise _Bad(problem)
        if args.scheduler and args.workers is not None:
            raise _Bad("--workers applies to a local cluster, not to --scheduler")
        job = _job(args)
        spec = _sweep_spec(args, job)
        jobs = len(sweep_jobs(spec))  # every candidate checked before any worker starts
        catalog = None
        if not args.no_save:
            from server.runs.catalog import Catalog

            catalog = Catalog(args.data_dir)
    except _Bad as exc:
        return fail(str(exc), as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    try:
        if args.scheduler:
            engine = TwinEngine(address=args.scheduler)
        else:
            engine = TwinEngine(workers=args.workers)
        with engine:
            result = run_sweep(engine, spec, progress=_progress)
        saved = None if catalog is None else result.save(catalog)
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=1)
    finally:
        if catalog is not None:
            catalog.close()
    payload = result.to_dict()
    payload["saved"] = None if saved is None else {"sweep": saved.id, "best_run": saved.best_run_id,
                                                   "data_dir": str(args.data_dir or "")}
    unit = payload["objective_unit"]
    scale, shown = (1e3, "mm") if unit == "m" else (1.0, unit)
    lines = [f"twin sweep: {spec.controller}, {spec.kind} search, {jobs} runs ({jobs - 1} candidates and the "
             f"defaults) on {job.trajectory}; objective {spec.objective} [{shown}]",
             f"ran in {result.wall_s:.1f} s on {result.workers} worker(s): {result.runs_per_minute:.0f} runs/min",
             f"{'rank':>4} {'label':>9} {'objective':>11} {'RMS [mm]':>9} {'peak V':>7} {'limits':>6}  swept gains"]
    for row in result.rows[:args.top]:
        swept = ", ".join(f"{k}={v:.4g}" for k, v in row.swept.items())
        lines.append(f"{row.rank:>4} {row.label:>9} {row.value * scale:>11.4g} {row.rms_m * 1e3:>9.4f} "
                     f"{row.errors.peak_volts:>7.3f} {len(row.violations):>6}  {swept}")
    d = result.defaults
    if d is not None:
        gain = "" if result.improvement is None else f" ({result.improvement:.2f}x better than the defaults)"
        lines.append(f"best {result.best.label}: {result.best.value * scale:.4g} {shown}{gain}; "
                     f"defaults (rank {d.rank}): {d.value * scale:.4g} {shown}")
    if saved is not None:
        where = catalog.file if catalog is not None else ""
        lines.append(f"saved: sweep {saved.id}, best run {saved.best_run_id} in {where}")
    emit(payload, as_json=args.json, text="\n".join(lines))
    return 0
