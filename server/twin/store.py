"""Saved gain sweeps, in the runs catalog's SQLite file (its own tables ``sweeps`` and ``sweep_rows``).

:func:`save_sweep` writes the best candidate's twin run as a run file of the catalog
(``Catalog.new_run_path``, kind ``"twin"``, tagged ``sweep`` and the sweep's id) and the
sweep (its spec, the best and the defaults' objective, every ranked row) into the catalog's
file (``<data_dir>/catalog.sqlite``), through :meth:`Catalog.transaction` so that the two
share its locking and WAL. :func:`get_sweep` and :func:`list_sweeps` read them back.
"""

from __future__ import annotations

import json
import secrets
import time
from dataclasses import dataclass
from typing import Any

from server.errors import NotFoundError
from server.runs.metrics import ErrorFigures
from server.runs.schema import RunMetadata, parse_gains
from server.runs.writer import write_run

__all__ = ["SWEEP_TABLES", "SweepEntry", "get_sweep", "list_sweeps", "save_sweep"]

SWEEP_TABLES = """
CREATE TABLE IF NOT EXISTS sweeps (
    id TEXT PRIMARY KEY,
    created_unix REAL NOT NULL,
    controller TEXT NOT NULL,
    kind TEXT NOT NULL,
    objective TEXT NOT NULL,
    trajectory TEXT NOT NULL DEFAULT '',
    trajectory_key TEXT NOT NULL DEFAULT '',
    jobs INTEGER NOT NULL,
    wall_s REAL NOT NULL,
    workers INTEGER NOT NULL,
    best_label TEXT NOT NULL,
    best_value REAL NOT NULL,
    best_gains TEXT NOT NULL,
    defaults_value REAL,
    best_run_id TEXT,
    spec TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS sweep_rows (
    sweep_id TEXT NOT NULL REFERENCES sweeps(id) ON DELETE CASCADE,
    rank INTEGER NOT NULL,
    label TEXT NOT NULL,
    gains TEXT NOT NULL,
    value REAL NOT NULL,
    rms_m REAL NOT NULL,
    errors TEXT NOT NULL,
    violations TEXT NOT NULL,
    wall_s REAL NOT NULL,
    PRIMARY KEY (sweep_id, rank)
);
CREATE INDEX IF NOT EXISTS sweeps_created ON sweeps(created_unix);
CREATE INDEX IF NOT EXISTS sweeps_key ON sweeps(trajectory_key);
"""
"""The sweep tables (created if missing in the catalog's file)."""


@dataclass(frozen=True)
class SweepEntry:
    """A saved sweep.

    Attributes:
        id: ``"s-YYYYMMDD-HHMMSS-xxxx"``. created_unix: when it was saved [s since the epoch].
        controller, kind (``"grid"``/``"random"``), objective, trajectory, trajectory_key: the sweep's.
        jobs: candidates run (the defaults included). wall_s [s], workers: how it ran.
        best_label, best_value, best_gains: the best row. defaults_value: the base gains' objective.
        best_run_id: the catalog run of the best candidate (kind ``"twin"``).
        spec: the spec as saved. rows: the ranked rows (:meth:`SweepRow.to_dict` form), when read with them.
    """

    id: str
    created_unix: float
    controller: str
    kind: str
    objective: str
    trajectory: str
    trajectory_key: str
    jobs: int
    wall_s: float
    workers: int
    best_label: str
    best_value: float
    best_gains: dict[str, list[float]]
    defaults_value: float | None
    best_run_id: str | None
    spec: dict[str, Any]
    rows: tuple[dict[str, Any], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "created_unix": self.created_unix, "controller": self.controller, "kind": self.kind,
                "objective": self.objective, "trajectory": self.trajectory, "trajectory_key": self.trajectory_key,
                "jobs": self.jobs, "wall_s": self.wall_s, "workers": self.workers, "best_label": self.best_label,
                "best_value": self.best_value, "best_gains": self.best_gains, "defaults_value": self.defaults_value,
                "best_run_id": self.best_run_id, "spec": self.spec, "rows": list(self.rows)}


def _tables(catalog: Any) -> None:
    with catalog.transaction() as db:
        for statement in SWEEP_TABLES.split(";"):
            if statement.strip():
                db.execute(statement)


def _metadata(result: Any, sweep_id: str) -> RunMetadata:
    best = result.best_result
    spec = result.spec
    job = spec.base
    return RunMetadata(producer="experiment", robot=job.robot_file, model=job.model_file, controller=best.controller,
                       gains=parse_gains(best.gains), controllers=(best.controller,),
                       states=_states(), backend="sim", period=best.period,
                       trajectory=job.trajectory or "twin sweep trajectory",
                       started_unix=result.started_unix, stopped_unix=result.started_unix + result.wall_s,
                       notes={"twin": {"sweep": sweep_id, "label": best.job_label, "objective": spec.objective,
                                       "mismatch": best.mismatch.to_dict(), "speed": best.speed}})


def _states() -> tuple[str, ...]:
    from server.control.safety.supervisor import SafetyState

    return tuple(s.value for s in SafetyState)


def save_sweep(catalog: Any, result: Any) -> SweepEntry:
    """Save a :class:`~server.twin.sweep.SweepResult`: the best run's file into the catalog
    (kind ``"twin"``), then the sweep and its rows.

    Raises:
        RunFileError: the run file cannot be written or catalogued.
    """
    _tables(catalog)
    now = time.time()
    sweep_id = f"s-{time.strftime('%Y%m%d-%H%M%S', time.gmtime(now))}-{secrets.token_hex(2)}"
    spec, best = result.spec, result.best
    run_id, path = catalog.new_run_path(result.started_unix)
    write_run(path, result.best_result.records, _metadata(result, sweep_id))
    catalog.add(path, kind="twin", run_id=run_id, trajectory_key=spec.base.trajectory_key,
                tags=("sweep", sweep_id), note=f"best of twin sweep {sweep_id} ({spec.kind} search, "
                                               f"{len(result.rows)} runs, objective {spec.objective})")
    defaults = result.defaults
    with catalog.transaction() as db:
        db.execute("INSERT INTO sweeps (id, created_unix, controller, kind, objective, trajectory, trajectory_key, "
                   "jobs, wall_s, workers, best_label, best_value, best_gains, defaults_value, best_run_id, spec) "
                   "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                   (sweep_id, now, spec.controller, spec.kind, spec.objective, spec.base.trajectory,
                    spec.base.trajectory_key, len(result.rows), result.wall_s, result.workers, best.label,
                    best.value, json.dumps(best.gains), None if defaults is None else defaults.value, run_id,
                    json.dumps(spec.to_dict())))
        db.executemany("INSERT INTO sweep_rows (sweep_id, rank, label, gains, value, rms_m, errors, violations, "
                       "wall_s) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                       [(sweep_id, r.rank, r.label, json.dumps(r.gains), r.value, r.rms_m,
                         json.dumps(r.errors.to_dict()), json.dumps(r.violations), r.wall_s) for r in result.rows])
    return get_sweep(catalog, sweep_id)


def _entry(row: Any, rows: tuple[dict[str, Any], ...] = ()) -> SweepEntry:
    return SweepEntry(row["id"], row["created_unix"], row["controller"], row["kind"], row["objective"],
                      row["trajectory"], row["trajectory_key"], row["jobs"], row["wall_s"], row["workers"],
                      row["best_label"], row["best_value"], json.loads(row["best_gains"]), row["defaults_value"],
                      row["best_run_id"], json.loads(row["spec"]), rows)


def get_sweep(catalog: Any, sweep_id: str) -> SweepEntry:
    """A saved sweep with its ranked rows.

    Raises:
        NotFoundError: no sweep of that id in the catalog.
    """
    _tables(catalog)
    with catalog.transaction() as db:
        row = db.execute("SELECT * FROM sweeps WHERE id = ?", (sweep_id,)).fetchone()
        found = db.execute("SELECT * FROM sweep_rows WHERE sweep_id = ? ORDER BY rank", (sweep_id,)).fetchall()
    if row is None:
        raise NotFoundError(f"no sweep {sweep_id!r} in the catalog {catalog.file}")
    rows = tuple({"rank": r["rank"], "label": r["label"], "gains": json.loads(r["gains"]), "value": r["value"],
                  "rms_m": r["rms_m"], "errors": ErrorFigures.from_dict(json.loads(r["errors"])).to_dict(),
                  "violations": json.loads(r["violations"]), "wall_s": r["wall_s"]} for r in found)
    return _entry(row, rows)


def list_sweeps(catalog: Any, *, controller: str | None = None, trajectory_key: str | None = None,
                limit: int = 100) -> list[SweepEntry]:
    """Saved sweeps, newest first (without their rows)."""
    _tables(catalog)
    where, args = [], []
    if controller:
        where.append("controller = ?")
        args.append(controller)
    if trajectory_key:
        where.append("trajectory_key = ?")
        args.append(trajectory_key)
    sql = "SELECT * FROM sweeps" + (f" WHERE {' AND '.join(where)}" if where else "") + \
        " ORDER BY created_unix DESC LIMIT ?"
    with catalog.transaction() as db:
        found = db.execute(sql, (*args, max(1, int(limit)))).fetchall()
    return [_entry(r) for r in found]
