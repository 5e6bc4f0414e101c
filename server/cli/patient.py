"""``prs3 patient list|show|add|visits|chart``: the ankle platform's patients.

A patient (:class:`server.scripts.patients.PatientProfile`) is one foot's range of motion per
direction (dorsiflexion, plantarflexion, inversion, eversion, degrees from neutral), the
fastest the exercises may move it [deg/s] and the estimated resistance that stops an
exercise [N]; stored in ``<data dir>/patients/<id>.json`` with its visits (one therapy log per
run of an ankle script that names the patient: ``prs3 script run``).

- ``list``: id, name, foot, range, visits.
- ``show ID``: the profile and the last visit.
- ``add --id ID --name N --foot left|right --dorsi-deg .. --plantar-deg .. --inversion-deg ..
  --eversion-deg .. [--max-speed-dps ..] [--force-threshold-n ..] [--heave-m ..]``: every value
  checked (the flag, its unit and bound named) and the range checked against the robot's
  workspace at the exercise heave (each direction, and the circumduction through the four
  ends): a range the robot cannot reach is refused with the largest reachable angle. An
  existing id is replaced (its visits kept) only with ``--replace``.
- ``visits ID``: the therapy logs, oldest first.
- ``chart ID OUT.png``: the range reached per direction across the visits.

Exit codes: 0 done, 1 not found (or no visits to chart), 2 a bad argument or a range refused.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from server.cli._common import ARGUMENT_ERROR, add_robot_argument, check_number, emit, fail, writable_file

__all__ = ["RANGE_FLAGS", "register"]

RANGE_FLAGS: dict[str, tuple[str, str]] = {
    "dorsiflexion": ("--dorsi-deg", "dorsi_deg"),
    "plantarflexion": ("--plantar-deg", "plantar_deg"),
    "inversion": ("--inversion-deg", "inversion_deg"),
    "eversion": ("--eversion-deg", "eversion_deg"),
}
"""Per direction: its ``prs3 patient add`` flag and the profile's key (degrees from neutral)."""


class _Bad(Exception):
    """A bad argument: its one-line message."""


def _common(p: argparse.ArgumentParser, *, as_json: bool = True) -> None:
    if as_json:
        p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--data-dir", metavar="DIR", default=None,
                   help="data directory of the patients (default: $PRS3_DATA_DIR or the user's data directory)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("patient", help="ankle patients: list, show, add, visits, range-of-motion chart")
    patient = p.add_subparsers(dest="patient_command", metavar="list|show|add|visits|chart", required=True)
    ls = patient.add_parser("list", help="the stored patients: id, name, foot, range of motion, visits")
    _common(ls)
    ls.set_defaults(func=_list)
    sh = patient.add_parser("show", help="one patient's profile and last visit")
    sh.add_argument("id", metavar="ID")
    _common(sh)
    sh.set_defaults(func=_show)
    add = patient.add_parser("add", help="store a patient (range checked against the robot's workspace)")
    add.add_argument("--id", required=True, metavar="ID", help="the patient's id (1-64 of A-Z a-z 0-9 _ -)")
    add.add_argument("--name", default=None, metavar="N", help="how the console shows the patient (default: ID)")
    add.add_argument("--foot", required=True, choices=("left", "right"), help="the foot on the platform")
    for direction, (flag, _) in RANGE_FLAGS.items():
        add.add_argument(flag, type=float, required=True, metavar="DEG",
                         help=f"range of {direction} from neutral [deg], in [0, 60]")
    add.add_argument("--max-speed-dps", type=float, default=10.0, metavar="DPS",
                     help="fastest angular rate of any exercise [deg/s], in (0, 120] (default 10)")
    add.add_argument("--force-threshold-n", type=float, default=40.0, metavar="N",
                     help="estimated resistance that stops an exercise [N], in (0, 10000] (default 40; keep it "
                          "above the sliders' static friction)")
    add.add_argument("--heave-m", type=float, default=None, metavar="M",
                     help="the exercise heave the range is checked at [m] (default: the robot's home heave)")
    add.add_argument("--notes", default="", metavar="TEXT", help="free text")
    add.add_argument("--replace", action="store_true", help="replace a stored patient of that id (visits kept)")
    add_robot_argument(add)
    _common(add)
    add.set_defaults(func=_add)
    vs = patient.add_parser("visits", help="a patient's therapy logs, oldest first")
    vs.add_argument("id", metavar="ID")
    _common(vs)
    vs.set_defaults(func=_visits)
    ch = patient.add_parser("chart", help="the range reached per direction across a patient's visits (PNG)")
    ch.add_argument("id", metavar="ID")
    ch.add_argument("out", metavar="OUT.png")
    _common(ch)
    ch.set_defaults(func=_chart)


def _store(args: argparse.Namespace) -> Any:
    from server.scripts.patients import PatientStore

    return PatientStore(args.data_dir)


def _rom(profile: Any) -> str:
    r = profile.rom
    return (f"dorsi {r.dorsi_deg:g}, plantar {r.plantar_deg:g}, inversion {r.inversion_deg:g}, "
            f"eversion {r.eversion_deg:g} deg")


def _failed(exc: Exception, as_json: bool) -> int:
    from server.errors import NotFoundError

    if isinstance(exc, NotFoundError):
        return fail(str(exc), as_json=as_json, reason="not_found")
    if isinstance(exc, _Bad):
        return fail(str(exc), as_json=as_json, reason="argument", code=ARGUMENT_ERROR)
    return fail(str(exc), as_json=as_json, reason=type(exc).__name__, code=ARGUMENT_ERROR)


def _list(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error

    try:
        store = _store(args)
        rows = [(p, len(store.visits(p.id))) for p in store.list()]
    except Prs3Error as exc:
        return _failed(exc, args.json)
    width = max([len(p.id) for p, _ in rows] + [2])
    text = [f"{'id':<{width}}  {'foot':<5}  {'visits':>6}  name; range of motion"]
    text += [f"{p.id:<{width}}  {p.foot:<5}  {n:>6}  {p.name}; {_rom(p)}" for p, n in rows]
    emit({"patients": [{**p.to_dict(), "visits": n} for p, n in rows]}, as_json=args.json,
         text="\n".join(text) if rows else f"no patients in {store.root}")
    return 0


def _log_line(i: int, log: Any) -> str:
    from server.scripts.ankle import DIRECTIONS

    reached = "  ".join(f"{log.range_reached_deg.get(d, 0.0):7.2f}" for d in DIRECTIONS)
    stopped = f"  stopped: {log.stopped}" if log.stopped else ""
    reps = f"{log.repetitions_done:>3}/{log.repetitions_planned:<3}"
    return (f"{i:>3}  {log.when[:19]:<19}  {log.exercise[:24]:<24}  {reps}"
            f"  {reached}  {log.peak_force_n:8.2f}  {log.duration_s:8.2f}{stopped}")


_LOG_HEADER = (f"{'#':>3}  {'when (UTC)':<19}  {'exercise':<24}  {'reps':>7}  {'dorsi':>7}  {'plantar':>7}  "
               f"{'invers.':>7}  {'evers.':>7}  {'peak F':>8}  {'duration':>8}\n"
               f"{'':>3}  {'':<19}  {'':<24}  {'':>7}  {'deg':>7}  {'deg':>7}  {'deg':>7}  {'deg':>7}  {'N':>8}  "
               f"{'s':>8}")


def _show(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error

    try:
        store = _store(args)
        profile = store.get(args.id)
        visits = store.visits(args.id)
    except Prs3Error as exc:
        return _failed(exc, args.json)
    text = [f"patient {profile.id}: {profile.name}, {profile.foot} foot",
            f"range of motion: {_rom(profile)}",
            f"max speed {profile.max_speed_dps:g} deg/s, force threshold {profile.force_threshold_n:g} N, heave "
            + ("the robot's home" if profile.heave_m is None else f"{profile.heave_m:g} m"),
            f"visits: {len(visits)}"]
    if profile.notes:
        text.append(f"notes: {profile.notes}")
    if visits:
        text += ["last visit:", _LOG_HEADER, _log_line(len(visits), visits[-1])]
    emit({"patient": profile.to_dict(), "visits": len(visits),
          "last_visit": visits[-1].to_dict() if visits else None}, as_json=args.json, text="\n".join(text))
    return 0


def _checked(args: argparse.Namespace) -> list[str]:
    """Messages of the flags out of their bounds (flag, unit, bound named)."""
    from server.scripts.ankle import MAX_ANGLE_DEG, MAX_SPEED_DPS

    problems = [check_number(flag, getattr(args, key), "deg", 0.0, MAX_ANGLE_DEG)
                for flag, key in RANGE_FLAGS.values()]
    problems += [check_number("--max-speed-dps", args.max_speed_dps, "deg/s", 0.0, MAX_SPEED_DPS, low_open=True),
                 check_number("--force-threshold-n", args.force_threshold_n, "N", 0.0, 1e4, low_open=True),
                 check_number("--heave-m", args.heave_m, "m", 0.0, 10.0, low_open=True)]
    return [p for p in problems if p]


def _workspace(profile: Any, robot: Any) -> None:
    """Refuse a direction's range the robot cannot reach, naming its flag, the value and the largest reachable."""
    from server.scripts.ankle import motion_limit_deg

    heave = robot.params.geometry.home_heave if profile.heave_m is None else profile.heave_m
    for direction, (flag, _) in RANGE_FLAGS.items():
        value = profile.rom.of(direction)
        limit, reason = motion_limit_deg(robot, heave, direction, profile.foot, up_to_deg=value)
        if reason and math.isnan(limit):  # not even the level pose at that heave
            low, high = robot.params.workspace.heave_range
            raise _Bad(f"--heave-m = {heave:g} m: the level pose there is outside the robot's workspace (limit: "
                       f"{reason}); the heave range is [{low:g}, {high:g}] m")
        if reason:
            raise _Bad(f"{flag} = {value:g} deg is outside the robot's workspace: at heave {heave:g} m the largest "
                       f"reachable {direction} of a {profile.foot} foot is {limit:.4g} deg (limit: {reason})")


def _add(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error
    from server.scripts.ankle import RangeOfMotion
    from server.scripts.patients import PatientProfile

    try:
        problems = _checked(args)
        if problems:
            raise _Bad("; ".join(problems))
        rom = RangeOfMotion(**{key: getattr(args, key) for _, key in RANGE_FLAGS.values()})
        profile = PatientProfile(args.id, args.name or args.id, args.foot, rom, args.max_speed_dps,
                                 args.force_threshold_n, args.heave_m, args.notes)
        store = _store(args)
        exists = args.id in store.ids()
        if exists and not args.replace:
            raise _Bad(f"patient {args.id!r} is stored already; add --replace to replace its profile (visits kept)")
        from server.cli._common import load_robot_arg

        robot = load_robot_arg(args)
        _workspace(profile, robot)
        path = store.save(profile, robot=robot)
    except (_Bad, Prs3Error) as exc:
        return _failed(exc, args.json)
    verb = "replaced" if exists else "added"
    emit({"patient": profile.to_dict(), "path": str(path), "replaced": exists}, as_json=args.json,
         text=f"{verb} patient {profile.id} ({profile.name}, {profile.foot} foot; {_rom(profile)}) as {path}")
    return 0


def _visits(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error

    try:
        store = _store(args)
        profile = store.get(args.id)
        visits = store.visits(args.id)
    except Prs3Error as exc:
        return _failed(exc, args.json)
    text = [f"patient {profile.id} ({profile.name}, {profile.foot} foot): {len(visits)} visit(s); "
            f"range of motion {_rom(profile)}"]
    if visits:
        text += [_LOG_HEADER, *(_log_line(i, v) for i, v in enumerate(visits, start=1))]
    emit({"patient": profile.id, "visits": [v.to_dict() for v in visits]}, as_json=args.json, text="\n".join(text))
    return 0


def _chart(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error

    try:
        out = Path(args.out).expanduser()
        problem = writable_file("OUT.png", out)
        if problem:
            raise _Bad(problem)
        store = _store(args)
        if not store.visits(args.id):  # NotFoundError first if there is no such patient
            return fail(f"patient {args.id} has no visits to chart (run an ankle script that names it: "
                        "prs3 script run)", as_json=args.json, reason="no_visits")
        path = store.rom_chart(args.id, out)
    except (_Bad, Prs3Error) as exc:
        return _failed(exc, args.json)
    emit({"patient": args.id, "path": str(path)}, as_json=args.json,
         text=f"range-of-motion chart of patient {args.id} written to {path}")
    return 0
