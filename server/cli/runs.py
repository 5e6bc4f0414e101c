"""``prs3 runs list|show|export|compare|rm|tag|note|pin|unpin``: the runs catalog from the command line.

Every sub-command takes ``--data-dir DIR`` (default ``$PRS3_DATA_DIR``, else the user's data
directory: where ``prs3 serve`` catalogues its runs) and ``--json``. An unknown run id is one
line naming it and exit code 1.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
from collections.abc import Sequence
from typing import Any

from server.cli._common import ARGUMENT_ERROR, emit, fail

__all__ = ["add_data_dir_argument", "catalogue_files", "register"]

_OUTCOMES = ("finished", "stopped", "estop", "fault", "interrupted", "recording", "failed")
_KINDS = ("motion", "experiment", "identification", "twin", "session")


def add_data_dir_argument(parser: argparse.ArgumentParser) -> None:
    """``--data-dir DIR``: the data directory whose catalog a command reads or adds to."""
    parser.add_argument("--data-dir", metavar="DIR", default=None,
                        help="data directory of the runs catalog (default $PRS3_DATA_DIR, else the user's data "
                             "directory, where prs3 serve records)")


def _common(p: argparse.ArgumentParser, *, json_help: str = "print JSON") -> None:
    add_data_dir_argument(p)
    p.add_argument("--json", action="store_true", help=json_help)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("runs", help="list, show, export, compare and manage the recorded runs (the runs catalog)",
                       description="The runs catalog: every motion prs3 serve recorded, the experiments' and "
                                   "identification's runs.")
    rs = p.add_subparsers(dest="runs_command", metavar="ACTION", required=True)

    q = rs.add_parser("list", help="list runs, newest first (filters combine)")
    q.add_argument("--controller", default=None, help="only runs of this law (registry name)")
    q.add_argument("--outcome", choices=_OUTCOMES, default=None, help="only runs that ended so")
    q.add_argument("--tag", default=None, help="only runs with this tag")
    q.add_argument("--kind", choices=_KINDS, default=None, help="only runs of this kind")
    q.add_argument("--since", metavar="YYYY-MM-DD", default=None, help="only runs started on or after (local time)")
    q.add_argument("--until", metavar="YYYY-MM-DD", default=None, help="only runs started on or before (local time)")
    q.add_argument("--text", default=None, help="only runs whose id, trajectory, note, reason or tag contain TEXT")
    q.add_argument("--limit", type=int, default=50, help="at most this many (default 50)")
    _common(q)
    q.set_defaults(func=_list)

    s = rs.add_parser("show", help="one run: what ran, how it ended, its error figures and gain history")
    s.add_argument("id", help="run id (prs3 runs list)")
    _common(s)
    s.set_defaults(func=_show)

    e = rs.add_parser("export", help="write a run as CSV (exact) or Parquet")
    e.add_argument("id", help="run id")
    group = e.add_mutually_exclusive_group(required=True)
    group.add_argument("--csv", metavar="FILE", default=None, help="CSV file to write")
    group.add_argument("--parquet", metavar="FILE", default=None, help="Parquet run file to write")
    _common(e)
    e.set_defaults(func=_export)

    c = rs.add_parser("compare", help="the error tables of two or more runs side by side (mm)")
    c.add_argument("ids", nargs="+", metavar="ID", help="two or more run ids")
    _common(c)
    c.set_defaults(func=_compare)

    r = rs.add_parser("rm", help="remove runs (their files too, if in the data directory)")
    r.add_argument("ids", nargs="+", metavar="ID", help="run ids")
    r.add_argument("--keep-file", action="store_true", help="remove the catalog row only")
    _common(r)
    r.set_defaults(func=_rm)

    t = rs.add_parser("tag", help="add tags to a run")
    t.add_argument("id", help="run id")
    t.add_argument("tags", nargs="+", metavar="TAG", help="tags to add")
    t.add_argument("--remove", action="store_true", help="remove these tags instead")
    _common(t)
    t.set_defaults(func=_tag)

    n = rs.add_parser("note", help="set a run's note")
    n.add_argument("id", help="run id")
    n.add_argument("text", help="the note ('' clears it)")
    _common(n)
    n.set_defaults(func=_note)

    for name, pinned in (("pin", True), ("unpin", False)):
        pp = rs.add_parser(name, help=("keep a run from retention" if pinned else "let retention remove a run again"))
        pp.add_argument("id", help="run id")
        _common(pp)
        pp.set_defaults(func=_pin, pinned=pinned)


def _catalog(args: argparse.Namespace) -> Any:
    from server.runs.catalog import Catalog

    return Catalog(args.data_dir)


def _mm(values: Any) -> str:
    return " ".join(f"{1e3 * v:8.4f}" for v in values)


def _when(unix: float | None) -> str:
    if unix is None or not math.isfinite(unix):
        return "-"
    return dt.datetime.fromtimestamp(unix).strftime("%Y-%m-%d %H:%M:%S")


def _list(args: argparse.Namespace) -> int:
    from server.errors import Prs3Error

    if not 1 <= args.limit <= 100_000:
        return fail(f"--limit = {args.limit} must be an integer in [1, 100000]", as_json=args.json,
                    reason="argument", code=ARGUMENT_ERROR)
    try:
        with _catalog(args) as catalog:
            entries = catalog.query(controller=args.controller, outcome=args.outcome, tag=args.tag, kind=args.kind,
                                    since=args.since, until=args.until, text=args.text, limit=args.limit)
            where = str(catalog.file)
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    lines = [f"{'id':24} {'started':19} {'kind':14} {'controller':22} {'outcome':11} {'RMS s1..s3 [mm]':29} "
             "trajectory"]
    for e in entries:
        rms = _mm(e.errors.rms) if e.errors is not None else "-"
        tags = f"  [{', '.join(e.tags)}]" if e.tags else ""
        pin = " (pinned)" if e.pinned else ""
        lines.append(f"{e.id:24} {_when(e.started_unix):19} {e.kind:14} {(e.controller or '-')[:22]:22} "
                     f"{e.outcome:11} {rms:29} {e.trajectory[:50]}{tags}{pin}")
    if not entries:
        lines = [f"no runs in {where}" + (" matching the filters" if _filtered(args) else "")]
    emit({"catalog": where, "runs": [e.to_dict() for e in entries]}, as_json=args.json, text="\n".join(lines))
    return 0


def _filtered(args: argparse.Namespace) -> bool:
    return any(getattr(args, k) is not None for k in ("controller", "outcome", "tag", "kind", "since", "until", "text"))


def _get(catalog: Any, run_id: str) -> Any:
    return catalog.get(run_id)


def _show(args: argparse.Namespace) -> int:
    from server.errors import NotFoundError, Prs3Error

    try:
        with _catalog(args) as catalog:
            e = _get(catalog, args.id)
    except NotFoundError as exc:
        return fail(str(exc), as_json=args.json, reason="not_found")
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    lines = [f"run {e.id} ({e.kind}): {e.outcome}" + (f" - {e.reason}" if e.reason else ""),
             f"file: {e.path}",
             f"started {_when(e.started_unix)}, stopped {_when(e.stopped_unix)}"
             + (f" ({e.duration:.3f} s)" if e.duration is not None else ""),
             f"robot: {e.robot or 'default'}; model: {e.model or 'nominal'}; backend: {e.backend or '-'}; "
             f"period: {e.period if e.period is not None else '-'} s",
             f"trajectory: {e.trajectory or '-'}" + (f" (key {e.trajectory_key})" if e.trajectory_key else ""),
             f"controller: {e.controller or '-'} {e.gains}"]
    for change in e.gain_changes:
        lines.append(f"  t = {change['t']:.3f} s: {change['controller']} {change['gains']}")
    lines.append(f"samples: {e.samples}; size: {e.size_bytes} bytes")
    if e.errors is not None:
        f = e.errors
        lines += [f"error figures over {f.samples} samples, per slider s1 s2 s3 [mm]:",
                  f"  Σe      {_mm(f.sum_error)}", f"  √Σe²    {_mm(f.rss)}", f"  RMS     {_mm(f.rms)}",
                  f"  max|e|  {_mm(f.max_abs)}", f"peak |V|: {f.peak_volts:.4g} V; saturated: {f.saturated_s:.4g} s"]
    if e.tags:
        lines.append(f"tags: {', '.join(e.tags)}")
    if e.note:
        lines.append(f"note: {e.note}")
    if e.pinned:
        lines.append("pinned: kept by retention")
    emit(e.to_dict(), as_json=args.json, text="\n".join(lines))
    return 0


def _export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from server.cli._common import writable_file
    from server.errors import NotFoundError, Prs3Error
    from server.runs.export import export_csv, export_parquet

    target = Path(args.csv or args.parquet)
    problem = writable_file("--csv" if args.csv else "--parquet", target)
    if problem:
        return fail(problem, as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    try:
        with _catalog(args) as catalog:
            e = _get(catalog, args.id)
        if args.csv:
            out = export_csv(e.path, target, run_id=e.id)
        else:
            out = export_parquet(e.path, target)
    except NotFoundError as exc:
        return fail(str(exc), as_json=args.json, reason="not_found")
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__)
    fmt = "csv" if args.csv else "parquet"
    emit({"id": e.id, "format": fmt, "file": str(out), "samples": e.samples}, as_json=args.json,
         text=f"run {e.id}: {e.samples} samples written to {out} ({fmt})")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from server.errors import NotFoundError, Prs3Error
    from server.runs.compare import compare_rows, compare_table

    if len(args.ids) < 2:
        return fail(f"compare needs 2 or more run ids, got {len(args.ids)}", as_json=args.json, reason="argument",
                    code=ARGUMENT_ERROR)
    try:
        with _catalog(args) as catalog:
            entries = [_get(catalog, i) for i in args.ids]
    except NotFoundError as exc:
        return fail(str(exc), as_json=args.json, reason="not_found")
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    emit({"runs": [e.to_dict() for e in entries], "rows": compare_rows(entries)}, as_json=args.json,
         text=compare_table(entries))
    return 0


def _rm(args: argparse.Namespace) -> int:
    from server.errors import NotFoundError, Prs3Error

    try:
        with _catalog(args) as catalog:
            missing = [i for i in args.ids if i not in catalog]
            if missing:
                return fail(f"no run {', '.join(repr(i) for i in missing)} in the catalog {catalog.file}: nothing "
                            "removed", as_json=args.json, reason="not_found")
            for run_id in args.ids:
                catalog.remove(run_id, delete_file=not args.keep_file)
    except NotFoundError as exc:
        return fail(str(exc), as_json=args.json, reason="not_found")
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__)
    emit({"removed": list(args.ids)}, as_json=args.json, text=f"removed {', '.join(args.ids)}")
    return 0


def _change(args: argparse.Namespace, **change: Any) -> int:
    from server.errors import NotFoundError, Prs3Error

    try:
        with _catalog(args) as catalog:
            if "add_tags" in change:
                current = list(_get(catalog, args.id).tags)
                tags = change.pop("add_tags")
                if change.pop("remove"):
                    change["tags"] = [t for t in current if t not in {x.strip() for x in tags}]
                else:
                    change["tags"] = current + [t for t in tags if t not in current]
            e = catalog.update(args.id, **change)
    except NotFoundError as exc:
        return fail(str(exc), as_json=args.json, reason="not_found")
    except Prs3Error as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__, code=ARGUMENT_ERROR)
    text = (f"run {e.id}: tags [{', '.join(e.tags)}]; note {e.note!r}; "
            f"{'pinned' if e.pinned else 'not pinned'}")
    emit(e.to_dict(), as_json=args.json, text=text)
    return 0


def _tag(args: argparse.Namespace) -> int:
    return _change(args, add_tags=args.tags, remove=args.remove)


def _note(args: argparse.Namespace) -> int:
    return _change(args, note=args.text)


def _pin(args: argparse.Namespace) -> int:
    return _change(args, pinned=args.pinned)


def catalogue_files(data_dir: str | None, files: Sequence[tuple[str, str, str, Sequence[str]]], *,
                    kind: str) -> tuple[list[str], str]:
    """Add run files to the catalog of ``data_dir`` (for ``prs3 experiment`` and ``prs3 identify``).

    Args:
        files: (path, conditions for the trajectory key, note, tags) per run file; the key is
            that of the conditions and the run's own trajectory text without the law's name
            (same experiment, conditions and trajectory: same key, whatever the law).
        kind: the catalog kind (``"experiment"``, ``"identification"``).

    Returns:
        The ids added and "" (or the ids added so far and why the rest failed: the command's
        own outputs are written whatever the catalog does).
    """
    from server.errors import Prs3Error
    from server.runs.catalog import Catalog, trajectory_key

    ids: list[str] = []
    try:
        with Catalog(data_dir) as catalog:
            for path, spec, note, tags in files:
                entry = catalog.add(path, kind=kind, note=note, tags=tags)
                same = entry.trajectory.replace(entry.controller, "") if entry.controller else entry.trajectory
                catalog.set_trajectory(entry.id, entry.trajectory, trajectory_key(f"{spec} {same}"))
                ids.append(entry.id)
    except (Prs3Error, OSError) as exc:
        return ids, f"not all runs catalogued: {exc}"
    return ids, ""
