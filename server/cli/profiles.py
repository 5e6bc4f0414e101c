"""``prs3 script profiles list|show|save|export`` and ``prs3 script compare``: driving profiles.

A driving profile is the classical washout's parameters (a driving script's ``[parameters]``;
keys, units and bounds: :data:`server.scripts.driving_profile.PROFILE_KEYS`). Saved profiles
live in ``<data dir>/profiles/driving/<name>.toml``; ``default`` is the built-in one.

- ``profiles list``: ``default`` and the saved profiles (name, path).
- ``profiles show NAME``: every key with its value, unit, default and bounds.
- ``profiles save NAME --from FILE.toml``: FILE is a profile table (the keys at the top level)
  or a driving script (its ``[parameters]``); validated (line, key, unit, bound named); an
  existing profile is replaced only with ``--replace``.
- ``profiles export NAME OUT.toml``: every key of the profile into OUT (``save --from OUT``
  reads it back).
- ``compare SOURCE --profile NAME_OR_FILE ...``: SOURCE (a telemetry CSV, a driving script, or a
  listed script's name) is one telemetry log; it is cued through ``default``, the script's own
  parameters (named ``script``) and each ``--profile`` (a saved name, ``default`` or a TOML file
  as for ``save --from``) and each cue is scored by the vestibular model
  (:func:`server.scripts.vestibular.compare_profiles`): the rms error between the vehicle's and
  the platform's perceived specific force (x, y, z) and roll and pitch rate, the total (each
  error over its perception threshold, averaged: lower is better) and the share of the
  workspace the cue used, ranked. ``--png`` plots the perceived signals of the vehicle and of
  the platform under each profile.

Exit codes: 0 done, 1 not found, 2 a bad argument, file or profile.
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path
from typing import Any

from server.cli._common import ARGUMENT_ERROR, add_robot_argument, check_number, emit, fail, writable_file

__all__ = ["DEFAULT_COMPARE_PERIOD", "register"]

DEFAULT_COMPARE_PERIOD = 0.01
"""Cue and score period of ``prs3 script compare`` [s] (``--period``). The washout's filters are
exact for an input linear between samples, so a 10 ms cue scores within about 0.1 % of the
1 ms one the loop runs (measured on a 12 s launch-and-braking log: total 2.4884 against 2.4902)
at a tenth of the time."""
_SCRIPT_KEYS = ("application", "segments", "parameters", "name")


class _Bad(Exception):
    """A bad argument: its one-line message."""


def _data_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data-dir", metavar="DIR", default=None,
                   help="data directory of the saved profiles (default: $PRS3_DATA_DIR or the user's data directory)")


def register(script: argparse._SubParsersAction) -> None:
    """Add ``profiles`` and ``compare`` to ``prs3 script``'s sub-commands."""
    p = script.add_parser("profiles", help="driving profiles: list, show, save, export")
    sub = p.add_subparsers(dest="profiles_command", metavar="list|show|save|export", required=True)
    ls = sub.add_parser("list", help="the built-in default and the saved driving profiles")
    ls.add_argument("--json", action="store_true", help="print the list as JSON")
    _data_dir(ls)
    ls.set_defaults(func=_list)
    sh = sub.add_parser("show", help="a profile's keys: value, unit, default, bounds")
    sh.add_argument("name", metavar="NAME", help="a saved profile's name, or default")
    sh.add_argument("--json", action="store_true", help="print the profile as JSON")
    _data_dir(sh)
    sh.set_defaults(func=_show)
    sv = sub.add_parser("save", help="save a profile from a profile table or a driving script's [parameters]")
    sv.add_argument("name", metavar="NAME", help="the profile's name (letters, digits, _ - .; not default)")
    sv.add_argument("--from", dest="source", metavar="FILE", required=True,
                    help="a TOML profile table, or a driving script whose [parameters] is the profile")
    sv.add_argument("--replace", action="store_true", help="replace a saved profile of that name")
    sv.add_argument("--json", action="store_true", help="print the saved profile as JSON")
    _data_dir(sv)
    sv.set_defaults(func=_save)
    ex = sub.add_parser("export", help="write every key of a profile into a TOML file")
    ex.add_argument("name", metavar="NAME", help="a saved profile's name, or default")
    ex.add_argument("out", metavar="OUT", help="the TOML file to write")
    ex.add_argument("--json", action="store_true", help="print the result as JSON")
    _data_dir(ex)
    ex.set_defaults(func=_export)
    cp = script.add_parser("compare", help="replay one telemetry log through several driving profiles, "
                                           "scored by a vestibular model and ranked")
    cp.add_argument("source", metavar="SOURCE", help="telemetry CSV, driving script, or a listed script's name")
    cp.add_argument("--profile", action="append", default=[], metavar="NAME_OR_FILE",
                    help="a saved profile's name, default, or a TOML file (repeatable; default is always compared)")
    cp.add_argument("--period", type=float, default=DEFAULT_COMPARE_PERIOD, metavar="S",
                    help=f"cue and score period [s] (default {DEFAULT_COMPARE_PERIOD:g})")
    cp.add_argument("--png", metavar="OUT", default=None,
                    help="plot the perceived vehicle and platform signals per profile into OUT")
    cp.add_argument("--json", action="store_true", help="print the ranking as JSON")
    add_robot_argument(cp)
    _data_dir(cp)
    cp.set_defaults(func=_compare)


# -- profiles from files and names ------------------------------------------------------------
def _from_file(path: Path, data_dir: str | None) -> Any:
    """The profile of a TOML file: a profile table, or a driving script's ``[parameters]``.

    Raises:
        ScriptError: not TOML, not a driving script, or a key unknown or out of bounds (the
            file, the line and the key named).
    """
    from server.errors import ScriptError
    from server.scripts._toml_lines import KeyLines, syntax_error_line
    from server.scripts.driving_profile import DrivingProfile

    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScriptError(f"{path}: cannot read the file: {exc}") from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        line = syntax_error_line(str(exc))
        raise ScriptError(f"{path}: not valid TOML: {exc}", line=line) from None
    if any(k in table for k in _SCRIPT_KEYS):
        from server.scripts.script import load_script

        script = load_script(path)
        if script.application != "driving":
            raise ScriptError(f"{path}: a {script.application!r} script has no driving profile; give a driving "
                              f"script or a profile table", key="application", line=script.line_of("application"))
        try:
            return DrivingProfile.from_dict(script.parameters, where="parameters", data_dir=data_dir)
        except ScriptError as exc:
            line = script.line_of(exc.key) if exc.key else None
            raise ScriptError(f"{path}{f', line {line}' if line else ''}: {exc}", line=line, key=exc.key) from None
    try:
        return DrivingProfile.from_dict(table, where="", data_dir=data_dir)
    except ScriptError as exc:
        line = KeyLines(text).line(exc.key) if exc.key else None
        raise ScriptError(f"{path}{f', line {line}' if line else ''}: {exc}", line=line, key=exc.key) from None


def _named(name: str, data_dir: str | None) -> tuple[Any, Path | None]:
    """The profile ``name`` (``default``: built in) and its file (None for the default)."""
    from server.scripts.driving_profile import DEFAULT_PROFILE, load_profile, profiles_dir

    if name == "default":
        return DEFAULT_PROFILE, None
    profile = load_profile(name, data_dir)
    return profile, profiles_dir(data_dir) / f"{name}.toml"


def _name_or_file(spec: str, data_dir: str | None) -> tuple[str, Any]:
    """``--profile``'s value: a TOML file (named by its stem) or a profile's name."""
    path = Path(spec).expanduser()
    if path.is_file() or spec.endswith(".toml"):
        if not path.is_file():
            raise _Bad(f"--profile {spec}: no such file")
        return path.stem, _from_file(path, data_dir)
    return spec, _named(spec, data_dir)[0]


# -- list, show, save, export -----------------------------------------------------------------
def _list(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error
    from server.scripts.driving_profile import list_profiles, profiles_dir

    try:
        names = list_profiles(args.data_dir)
        folder = profiles_dir(args.data_dir)
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    rows: list[dict[str, Any]] = [{"name": "default", "path": None, "builtin": True}]
    rows += [{"name": n, "path": str(folder / f"{n}.toml"), "builtin": False} for n in names]
    width = max(len(str(r["name"])) for r in rows)
    text = [f"{'name':<{width}}  path"] + [f"{r['name']:<{width}}  {r['path'] or '(built in)'}" for r in rows]
    emit({"profiles": rows, "directory": str(folder)}, as_json=args.json, text="\n".join(text))
    return 0


def _rows(profile: Any) -> list[dict[str, Any]]:
    from server.scripts.driving_profile import DEFAULT_PROFILE, PROFILE_KEYS

    default = DEFAULT_PROFILE.to_dict()
    out = []
    for key, value in profile.to_dict().items():
        unit, low, high, meaning = PROFILE_KEYS[key]
        out.append({"key": key, "value": value, "unit": unit, "default": default[key],
                    "low": None if unit == "bool" else low, "high": None if unit == "bool" else high,
                    "meaning": meaning})
    return out


def _value(v: Any) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else f"{v:g}"


def _show(args: argparse.Namespace) -> int:
    from server.errors import NotFoundError, Prs3Error

    try:
        profile, path = _named(args.name, args.data_dir)
    except NotFoundError as exc:
        return fail(str(exc), as_json=args.json, reason="not_found")
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    rows = _rows(profile)
    changed = [r["key"] for r in rows if r["value"] != r["default"]]
    width = max(len(r["key"]) for r in rows)
    text = [f"driving profile {args.name} ({path or 'built in'}): {len(changed)} key(s) differ from default "
            "(marked *)",
            f"  {'key':<{width}}  {'value':>10}  {'unit':<6} {'default':>10}  bounds"]
    for r in rows:
        bounds = "true|false" if r["unit"] == "bool" else f"[{r['low']:g}, {r['high']:g}]"
        mark = "*" if r["key"] in changed else " "
        text.append(f"{mark} {r['key']:<{width}}  {_value(r['value']):>10}  {r['unit']:<6} "
                    f"{_value(r['default']):>10}  {bounds}")
    emit({"name": args.name, "path": None if path is None else str(path), "builtin": path is None,
          "profile": profile.to_dict(), "keys": rows, "changed": changed}, as_json=args.json, text="\n".join(text))
    return 0


def _save(args: argparse.Namespace) -> int:
    from server.errors import NotFoundError, Prs3Error
    from server.scripts.driving_profile import DEFAULT_PROFILE, list_profiles, save_profile

    try:
        if args.name == "default":
            raise _Bad("default is the built-in profile and cannot be replaced; give another NAME")
        source = Path(args.source).expanduser()
        if not source.is_file():
            raise _Bad(f"--from {args.source}: no such file")
        profile = _from_file(source, args.data_dir)
        exists = args.name in list_profiles(args.data_dir)
        if exists and not args.replace:
            raise _Bad(f"a driving profile {args.name!r} is saved already; add --replace to replace it")
        path = save_profile(args.name, profile, args.data_dir)
    except _Bad as exc:
        return fail(str(exc), as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    except NotFoundError as exc:  # a base profile = "<name>" that is not saved
        return fail(str(exc), as_json=args.json, reason="not_found", code=ARGUMENT_ERROR)
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    default = DEFAULT_PROFILE.to_dict()
    changed = [k for k, v in profile.to_dict().items() if v != default[k]]
    verb = "replaced" if exists else "saved"
    emit({"name": args.name, "path": str(path), "replaced": exists, "profile": profile.to_dict(), "changed": changed},
         as_json=args.json, text=f"{verb} driving profile {args.name} as {path} ({len(changed)} key(s) differ from "
                                 f"default{': ' + ', '.join(changed) if changed else ''})")
    return 0


def _export(args: argparse.Namespace) -> int:
    import tomli_w

    from server.errors import NotFoundError, Prs3Error

    try:
        out = Path(args.out).expanduser()
        problem = writable_file("OUT", out)
        if problem:
            raise _Bad(problem)
        profile, _ = _named(args.name, args.data_dir)
    except _Bad as exc:
        return fail(str(exc), as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    except NotFoundError as exc:
        return fail(str(exc), as_json=args.json, reason="not_found")
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    header = (f"# prs3 driving profile {args.name!r}: every key (units, bounds: prs3 script profiles show default);\n"
              f"# read back with: prs3 script profiles save NAME --from {out.name}\n")
    out.write_text(header + tomli_w.dumps(profile.to_dict()), encoding="utf-8")
    emit({"name": args.name, "path": str(out)}, as_json=args.json,
         text=f"exported driving profile {args.name} to {out}")
    return 0


# -- compare ----------------------------------------------------------------------------------
def _candidates(script: Any, specs: list[str], data_dir: str | None) -> dict[str, Any]:
    from server.scripts.driving_profile import DEFAULT_PROFILE, DrivingProfile

    profiles: dict[str, Any] = {"default": DEFAULT_PROFILE}
    if script.parameters:
        profiles["script"] = DrivingProfile.from_dict(script.parameters, where="parameters", data_dir=data_dir)
    for spec in specs:
        name, profile = _name_or_file(spec, data_dir)
        if name in profiles:
            if profiles[name] == profile:
                continue
            name = spec
            if name in profiles:
                raise _Bad(f"--profile {spec}: given twice with different keys")
        profiles[name] = profile
    return profiles


def _compare(args: argparse.Namespace) -> int:
    from server.errors import NotFoundError, Prs3Error
    from server.scripts.script import load_script
    from server.scripts.telemetry import driving_segments_to_telemetry
    from server.scripts.vestibular import compare_profiles

    try:
        problem = check_number("--period", args.period, "s", 1e-4, 0.1)
        if args.png and not problem:
            problem = writable_file("--png", Path(args.png))
        if problem:
            raise _Bad(problem)
        from server.cli.script import _Bad as _ScriptBad
        from server.cli.script import _resolve

        try:
            script = load_script(_resolve(args.source, args.data_dir))
        except _ScriptBad as exc:
            raise _Bad(str(exc)) from None
        if script.application != "driving":
            raise _Bad(f"{args.source}: a {script.application!r} script; compare needs telemetry (a CSV or a "
                       "driving script)")
        telemetry = driving_segments_to_telemetry(script.segments, script.base_dir)
        profiles = _candidates(script, args.profile, args.data_dir)
        from server.cli._common import load_robot_arg

        robot = load_robot_arg(args)
        scores = compare_profiles(telemetry, profiles, robot, args.period, score_period=args.period)
    except _Bad as exc:
        return fail(str(exc), as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    except NotFoundError as exc:
        return fail(str(exc), as_json=args.json, reason="not_found")
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    if args.png:
        _plot(Path(args.png), telemetry, profiles, scores, robot, args.period, script.name)
    rows = [{"rank": i, **s.to_dict()} for i, s in enumerate(scores, start=1)]
    source = str(script.path) if script.path is not None else args.source
    payload = {"source": source, "script": script.name, "samples": len(telemetry), "duration_s": telemetry.duration,
               "period_s": args.period, "model": "Telban & Cardullo (2005) otolith and semicircular canals",
               "scores": rows}
    emit(payload, as_json=args.json, text="\n".join(_table(payload)))
    return 0


def _table(payload: dict[str, Any]) -> list[str]:
    rows = payload["scores"]
    width = max([len(r["name"]) for r in rows] + [7])
    lines = [f"{payload['script']}: {payload['samples']} telemetry samples, {payload['duration_s']:.2f} s, cued and "
             f"scored every {payload['period_s']:g} s; rms error of the perceived motion (platform - vehicle)",
             f"{'rank':>4}  {'profile':<{width}}  {'f_x':>7}  {'f_y':>7}  {'f_z':>7}  {'roll':>7}  {'pitch':>7}  "
             f"{'total':>7}  {'space':>6}",
             f"{'':>4}  {'':<{width}}  {'m/s^2':>7}  {'m/s^2':>7}  {'m/s^2':>7}  {'deg/s':>7}  {'deg/s':>7}  "
             f"{'-':>7}  {'%':>6}"]
    for r in rows:
        e = r["rms_error"]
        lines.append(f"{r['rank']:>4}  {r['name']:<{width}}  {e['specific_force_x_mps2']:7.4f}  "
                     f"{e['specific_force_y_mps2']:7.4f}  {e['specific_force_z_mps2']:7.4f}  "
                     f"{e['roll_rate_dps']:7.4f}  "
                     f"{e['pitch_rate_dps']:7.4f}  {r['total']:7.4f}  {100 * r['motion_space_used']:6.1f}")
    lines.append("total: the mean of the errors over their perception thresholds (0.17, 0.17, 0.28 m/s^2, 3, 3 deg/s; "
                 "lower is better); space: the largest share of the workspace reach the cue used")
    return lines


def _plot(path: Path, telemetry: Any, profiles: dict[str, Any], scores: list[Any], robot: Any, period: float,
          title: str) -> None:
    """The perceived specific force (x, y, z) and roll and pitch rates: the vehicle's and each profile's platform."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from server.scripts.vestibular import perception_pair
    from server.scripts.washout import cue

    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(10, 10))
    labels = ("perceived f_x [m/s^2]", "perceived f_y [m/s^2]", "perceived f_z [m/s^2]", "perceived roll rate [deg/s]",
              "perceived pitch rate [deg/s]")
    vehicle_drawn = False
    for k, s in enumerate(scores):
        result = cue(telemetry, profiles[s.name], robot, period)
        vehicle, platform = perception_pair(telemetry, result.t, result.pose, robot=robot, period=period)
        series = [(vehicle.specific_force[:, j], platform.specific_force[:, j]) for j in range(3)]
        series += [(np.degrees(vehicle.angular_rate[:, j]), np.degrees(platform.angular_rate[:, j])) for j in range(2)]
        for ax, (v, p) in zip(axes, series, strict=True):
            if not vehicle_drawn:
                ax.plot(vehicle.t, v, color="black", lw=2.0, label="vehicle")
            ax.plot(platform.t, p, color=f"C{k % 10}", lw=1.1, label=f"{s.name} (total {s.total:.3f})")
        vehicle_drawn = True
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"{title}: perceived motion, vehicle and platform per profile (Telban & Cardullo 2005)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
