"""The runs catalog: every run prs3 made, in one SQLite file beside the run files.

::

    catalog = Catalog()                                   # $PRS3_DATA_DIR or the user's data directory
    for entry in catalog.query(controller="pd-gravity", outcome="finished", since="2026-12-01"):
        print(entry.id, entry.trajectory, entry.errors.rms)
    catalog.update(entry.id, tags=["baseline"], pinned=True)

One row per run (:class:`RunEntry`): where its file is, what ran (robot, model, backend,
controller, gains and every change of them, the trajectory in words and its canonical key),
how it ended (``outcome`` and ``reason``), its error figures (:class:`~server.runs.metrics.ErrorFigures`),
and the operator's tags, note and pin. The catalog is the stdlib's ``sqlite3`` in WAL mode
(a second process, a CLI beside a console, reads while the console writes), its layout
versioned in the table ``schema_version``.

A run being recorded is ``begin``-ed (outcome ``"recording"``, with the writer's pid) and
``finish``-ed once its file is closed. A writer that dies in between (a SIGKILLed console)
leaves a row ``"recording"`` and the run's crash-safe parts: :meth:`Catalog.reconcile`
(at every console start) closes such a run from its parts and marks it ``"interrupted"``,
with the time of its last sample.

Run files of the catalog live in ``<data_dir>/runs/<YYYY>/<MM>/<id>.parquet``
(:meth:`Catalog.new_run_path`); files added from elsewhere (an experiment's ``--out``) stay
where they are, and removing their row never deletes them.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import hashlib
import json
import math
import os
import secrets
import shutil
import socket
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.link.shm import pid_alive
from server.control.safety.supervisor import SafetyState
from server.errors import ConfigError, InputTypeError, NotFoundError, RunFileError
from server.runs.metrics import ErrorFigures, error_figures
from server.runs.paths import CATALOG_FILE, RUNS_SUBDIR, default_data_dir
from server.runs.reader import Run, read_run
from server.runs.schema import RunMetadata
from server.runs.writer import RunWriter, part_files, parts_dir

__all__ = ["CATALOG_SCHEMA", "Catalog", "ErrorFigures", "KINDS", "OUTCOMES", "RunEntry", "trajectory_key"]

CATALOG_SCHEMA = 1
"""Version of the catalog's tables; a catalog of a newer prs3 is refused, not misread."""
KINDS = ("motion", "experiment", "identification", "twin", "session")
"""What made a run: a motion of the loop, an offline experiment, an identification, the twin, a whole session."""
OUTCOMES = ("finished", "stopped", "estop", "fault", "interrupted", "recording", "failed")
"""How a run ended (``"recording"``: it is being written)."""
_MAX_TAG = 64
_MAX_LIMIT = 100_000

_TABLES = """
CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    path TEXT NOT NULL,
    kind TEXT NOT NULL,
    started_unix REAL NOT NULL,
    stopped_unix REAL,
    robot TEXT,
    model TEXT,
    backend TEXT NOT NULL DEFAULT '',
    period REAL,
    controller TEXT NOT NULL DEFAULT '',
    gains TEXT NOT NULL DEFAULT '{}',
    gain_changes TEXT NOT NULL DEFAULT '[]',
    trajectory TEXT NOT NULL DEFAULT '',
    trajectory_key TEXT NOT NULL DEFAULT '',
    trajectory_start_t REAL,
    outcome TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT '',
    samples INTEGER NOT NULL DEFAULT 0,
    size_bytes INTEGER NOT NULL DEFAULT 0,
    errors TEXT,
    note TEXT NOT NULL DEFAULT '',
    pinned INTEGER NOT NULL DEFAULT 0,
    writer_pid INTEGER,
    writer_host TEXT,
    writer_start INTEGER
);
CREATE TABLE IF NOT EXISTS tags (
    run_id TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    tag TEXT NOT NULL,
    PRIMARY KEY (run_id, tag)
);
CREATE INDEX IF NOT EXISTS runs_started ON runs(started_unix);
CREATE INDEX IF NOT EXISTS runs_controller ON runs(controller);
CREATE INDEX IF NOT EXISTS runs_outcome ON runs(outcome);
CREATE INDEX IF NOT EXISTS runs_key ON runs(trajectory_key);
CREATE INDEX IF NOT EXISTS runs_path ON runs(path);
CREATE INDEX IF NOT EXISTS tags_tag ON tags(tag);
"""

_ACTIVE: set[str] = set()
"""Runs ``begin``-ed by this process and not finished (a row of this pid outside it has no writer)."""
_ACTIVE_LOCK = threading.Lock()


def trajectory_key(spec: Mapping[str, Any] | str) -> str:
    """The canonical key of a trajectory or script spec: same spec, same key ("" for an empty spec).

    ``spec`` is a JSON-able mapping (e.g. a console trajectory request's
    ``model_dump(mode="json")``) or a text; the key is 16 hex digits of the SHA-256 of its
    canonical JSON (keys sorted, floats in ``repr``), so a twin run and a real run of the
    same request find each other.
    """
    if isinstance(spec, str):
        text = spec.strip()
    elif isinstance(spec, Mapping):
        text = json.dumps(spec, sort_keys=True, separators=(",", ":"), default=str) if spec else ""
    else:
        raise InputTypeError(f"trajectory spec must be a mapping or a text, got {type(spec).__name__}")
    return hashlib.sha256(text.encode()).hexdigest()[:16] if text else ""


@dataclass(frozen=True)
class RunEntry:
    """One run of the catalog (all SI units: times [s], sizes [bytes]).

    Attributes:
        id: ``"r-YYYYMMDD-HHMMSS-xxxx"`` (UTC start; sortable, unique).
        path: the run file (absolute).
        kind: one of :data:`KINDS`.
        started_unix, stopped_unix: wall-clock start and stop [s since the epoch] (stop None while recording).
        robot, model: robot and model files (None: the default robot, nominal dynamics).
        backend: I/O backend. period: control period [s].
        controller, gains: the law and its gains at the start.
        gain_changes: every later change, ``{"t": loop time [s], "controller", "gains"}``.
        trajectory: what ran, in words. trajectory_key: canonical key of its spec ("" unknown).
        trajectory_start_t: loop time of the motion's first sample [s] (runs are aligned there).
        outcome: one of :data:`OUTCOMES`. reason: the fault or e-stop cause, or why interrupted/failed.
        samples: rows in the run. size_bytes: its file (or parts) on disk.
        errors: the error figures (None while recording or for an empty run).
        tags, note, pinned: the operator's; a pinned run is never removed by retention.
    """

    id: str
    path: str
    kind: str
    started_unix: float
    stopped_unix: float | None
    robot: str | None
    model: str | None
    backend: str
    period: float | None
    controller: str
    gains: dict[str, list[float]]
    gain_changes: list[dict[str, Any]]
    trajectory: str
    trajectory_key: str
    trajectory_start_t: float | None
    outcome: str
    reason: str
    samples: int
    size_bytes: int
    errors: ErrorFigures | None
    tags: tuple[str, ...]
    note: str
    pinned: bool

    @property
    def duration(self) -> float | None:
        """Wall-clock length [s] (None while recording)."""
        return None if self.stopped_unix is None else self.stopped_unix - self.started_unix

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (SI units; ``errors`` as :meth:`ErrorFigures.to_dict`, ``tags`` a list)."""
        out = asdict(self)
        out["errors"] = None if self.errors is None else self.errors.to_dict()
        out["tags"] = list(self.tags)
        out["duration_s"] = self.duration
        return out


def _process_start(pid: int) -> int | None:
    """The start time of process ``pid`` in clock ticks since boot (None if unknown): tells a reused pid."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(text[text.rindex(")") + 2:].split()[19])
    except (ValueError, IndexError):
        return None


def _writer_alive(pid: int | None, host: str | None, start: int | None, run_id: str) -> bool:
    if pid is None:
        return False
    if host and host != socket.gethostname():
        return True  # another machine's writer: not ours to judge
    if pid == os.getpid():
        with _ACTIVE_LOCK:
            return run_id in _ACTIVE
    if not pid_alive(pid):
        return False
    now = _process_start(pid)
    return start is None or now is None or now == start


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return sum(f.stat().st_size for f in part_files(path) if f.exists())


def _trajectory_start(records: npt.NDArray[Any]) -> float | None:
    if not len(records):
        return None
    state = records["state"]
    for codes in ((SafetyState.RUNNING.code,), (SafetyState.HOMING.code, SafetyState.PARKING.code)):
        hit = np.flatnonzero(np.isin(state, codes))
        if hit.size:
            return float(records["t"][hit[0]])
    return float(records["t"][0])


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _check_choice(name: str, value: str | None, choices: Sequence[str]) -> None:
    if value is not None and value not in choices:
        raise ConfigError(f"{name} {value!r} must be one of {', '.join(choices)}")


def _tags(tags: Sequence[str] | str) -> tuple[str, ...]:
    if isinstance(tags, str):
        tags = [tags]
    out: list[str] = []
    for tag in tags:
        if not isinstance(tag, str):
            raise InputTypeError(f"tag {tag!r} must be a text")
        t = tag.strip()
        if not t or len(t) > _MAX_TAG or "," in t:
            raise ConfigError(f"tag {tag!r} must be 1 to {_MAX_TAG} characters without ','")
        if t not in out:
            out.append(t)
    return tuple(out)


def _unix(value: float | str | dt.date | None, name: str, *, end_of_day: bool = False) -> float | None:
    """A time bound as Unix time: a number [s], a datetime, a date or an ISO text (local time)."""
    if value is None:
        return None
    if isinstance(value, bool):
        raise InputTypeError(f"{name} must be a Unix time [s], a date or an ISO date text, got {value!r}")
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise ConfigError(f"{name} = {value!r} [s] must be a finite Unix time")
        return float(value)
    if isinstance(value, dt.datetime):
        return value.timestamp()
    if isinstance(value, dt.date):
        day = dt.datetime.combine(value, dt.time())
        return (day + dt.timedelta(days=1) if end_of_day else day).timestamp()
    if isinstance(value, str):
        text = value.strip()
        try:
            if len(text) == 10:
                return _unix(dt.date.fromisoformat(text), name, end_of_day=end_of_day)
            return dt.datetime.fromisoformat(text).timestamp()
        except ValueError:
            raise ConfigError(f"{name} {value!r} must be a date YYYY-MM-DD or YYYY-MM-DDTHH:MM[:SS] "
                              "(local time)") from None
    raise InputTypeError(f"{name} must be a Unix time [s], a date or an ISO date text, got {type(value).__name__}")


class Catalog:
    """The runs catalog of one data directory (created on first use).

    Safe to share between threads (one connection behind a lock) and between processes
    (SQLite's WAL mode and locking; a busy database is waited for up to 30 s).

    Args:
        data_dir: the data directory (None: :func:`~server.runs.paths.default_data_dir`).

    Raises:
        RunFileError: the directory cannot be made, the file is not a catalog, or a newer
            prs3's catalog (its schema version named).
    """

    def __init__(self, data_dir: str | Path | None = None) -> None:
        self.data_dir = (default_data_dir() if data_dir is None else Path(data_dir)).expanduser().absolute()
        self.runs_dir = self.data_dir / RUNS_SUBDIR
        self.file = self.data_dir / CATALOG_FILE
        self._lock = threading.RLock()
        try:
            self.runs_dir.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.file, timeout=30.0, check_same_thread=False, isolation_level=None)
        except (OSError, sqlite3.Error) as exc:
            raise RunFileError(f"cannot open the runs catalog {self.file}: {exc}") from None
        try:
            self._db.row_factory = sqlite3.Row
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA foreign_keys=ON")
            if self._version() == CATALOG_SCHEMA:
                return  # made already: a reader never waits for a writer's lock here
            with self.transaction() as db:
                for statement in _TABLES.split(";"):
                    if statement.strip():
                        db.execute(statement)
                row = db.execute("SELECT version FROM schema_version").fetchone()
                if row is None:
                    db.execute("INSERT INTO schema_version (version) VALUES (?)", (CATALOG_SCHEMA,))
                elif int(row[0]) > CATALOG_SCHEMA:
                    raise RunFileError(f"runs catalog {self.file} has schema version {row[0]}; this prs3 knows "
                                       f"versions up to {CATALOG_SCHEMA}: use the prs3 that wrote it")
        except sqlite3.DatabaseError as exc:
            self._db.close()
            raise RunFileError(f"{self.file} is not a usable runs catalog: {exc}") from None
        except BaseException:
            self._db.close()
            raise

    # -- plumbing ----------------------------------------------------------------------------------
    def _version(self) -> int | None:
        try:
            row = self._db.execute("SELECT version FROM schema_version").fetchone()
        except sqlite3.OperationalError:
            return None  # no tables yet
        return None if row is None else int(row[0])

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """The connection inside one write transaction (committed at the end, rolled back on an error).

        For other parts that keep their own tables in the catalog (create them ``IF NOT EXISTS``).
        """
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def _rows(self, sql: str, args: Sequence[Any] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return list(self._db.execute(sql, args).fetchall())

    def close(self) -> None:
        """Close the database (the catalog object is unusable afterwards)."""
        with self._lock:
            self._db.close()

    def __enter__(self) -> Catalog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _entry(self, row: sqlite3.Row, tags: tuple[str, ...]) -> RunEntry:
        errors = None if row["errors"] is None else ErrorFigures.from_dict(json.loads(row["errors"]))
        return RunEntry(id=row["id"], path=row["path"], kind=row["kind"], started_unix=row["started_unix"],
                        stopped_unix=row["stopped_unix"], robot=row["robot"], model=row["model"],
                        backend=row["backend"], period=row["period"], controller=row["controller"],
                        gains=json.loads(row["gains"]), gain_changes=json.loads(row["gain_changes"]),
                        trajectory=row["trajectory"], trajectory_key=row["trajectory_key"],
                        trajectory_start_t=row["trajectory_start_t"], outcome=row["outcome"], reason=row["reason"],
                        samples=row["samples"], size_bytes=row["size_bytes"], errors=errors, tags=tags,
                        note=row["note"], pinned=bool(row["pinned"]))

    def _tags_of(self, ids: Sequence[str]) -> dict[str, tuple[str, ...]]:
        out: dict[str, list[str]] = {i: [] for i in ids}
        for start in range(0, len(ids), 500):
            chunk = list(ids[start:start + 500])
            marks = ",".join("?" * len(chunk))
            for row in self._rows(f"SELECT run_id, tag FROM tags WHERE run_id IN ({marks}) ORDER BY tag", chunk):
                out[row["run_id"]].append(row["tag"])
        return {k: tuple(v) for k, v in out.items()}

    # -- adding runs -------------------------------------------------------------------------------
    def new_run_path(self, started_unix: float | None = None) -> tuple[str, Path]:
        """A new run's id and file path (``runs/<YYYY>/<MM>/<id>.parquet``, UTC; the directory made).

        Raises:
            RunFileError: the run directory cannot be made.
        """
        when = time.time() if started_unix is None else float(started_unix)
        stamp = time.gmtime(when)
        folder = self.runs_dir / time.strftime("%Y", stamp) / time.strftime("%m", stamp)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunFileError(f"cannot make the run directory {folder}: {exc.strerror or exc}") from None
        while True:
            run_id = f"r-{time.strftime('%Y%m%d-%H%M%S', stamp)}-{secrets.token_hex(2)}"
            path = folder / f"{run_id}.parquet"
            if not (path.exists() or parts_dir(path).exists() or self._rows("SELECT 1 FROM runs WHERE id = ?",
                                                                            (run_id,))):
                return run_id, path

    def _values(self, run: Run) -> dict[str, Any]:
        """The columns a run file gives (metadata, samples, figures, size)."""
        meta = run.metadata
        period = _finite(meta.period)
        return {"robot": meta.robot, "model": meta.model, "backend": meta.backend, "period": period,
                "controller": meta.controller, "gains": json.dumps(meta.gains),
                "gain_changes": json.dumps([asdict(c) for c in meta.gain_changes]), "trajectory": meta.trajectory,
                "trajectory_start_t": _trajectory_start(run.records), "samples": run.samples,
                "size_bytes": _size(run.path),
                "errors": json.dumps(error_figures(run.records, period).to_dict()) if run.samples else None}

    def add(self, path: str | Path, *, kind: str, run_id: str | None = None, outcome: str = "finished",
            reason: str = "", trajectory_key: str = "", tags: Sequence[str] = (), note: str = "") -> RunEntry:
        """Catalogue a closed run file (read here: metadata, samples, error figures).

        A file already in the catalog (same path: an experiment run again into the same
        ``--out``) refreshes its row, keeping its id, tags, note and pin.

        Raises:
            RunFileError: the file is not a readable run (see :func:`~server.runs.read_run`),
                or ``run_id`` is taken by another file.
            ConfigError: an unknown kind or outcome, or a bad tag.
        """
        _check_choice("kind", kind, KINDS)
        _check_choice("outcome", outcome, OUTCOMES)
        tag_list = _tags(tags)
        p = Path(path).expanduser().absolute()
        run = read_run(p)
        values = self._values(run)
        started = _finite(run.metadata.started_unix)
        if started is None:
            started = p.stat().st_mtime if p.exists() else time.time()
        values.update(kind=kind, started_unix=started, stopped_unix=_finite(run.metadata.stopped_unix),
                      trajectory_key=trajectory_key, outcome=outcome, reason=reason)
        with self.transaction() as db:
            same = db.execute("SELECT id FROM runs WHERE path = ?", (str(p),)).fetchone()
            if same is not None and run_id in (None, same["id"]):
                run_id = same["id"]
                sets = ", ".join(f"{k} = ?" for k in values)
                db.execute(f"UPDATE runs SET {sets} WHERE id = ?", (*values.values(), run_id))
                if note:
                    db.execute("UPDATE runs SET note = ? WHERE id = ?", (note, run_id))
            else:
                if run_id is None:
                    run_id = self._free_id(started)
                elif db.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone():
                    raise RunFileError(f"run id {run_id!r} is in the catalog already (another file)")
                cols = {"id": run_id, "path": str(p), "note": note, **values}
                db.execute(f"INSERT INTO runs ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                           tuple(cols.values()))
            db.executemany("INSERT OR IGNORE INTO tags (run_id, tag) VALUES (?, ?)", [(run_id, t) for t in tag_list])
        return self.get(run_id)

    def _free_id(self, started: float) -> str:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(started))
        while True:
            run_id = f"r-{stamp}-{secrets.token_hex(2)}"
            if not self._db.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone():
                return run_id

    def begin(self, run_id: str, path: str | Path, metadata: RunMetadata, *, kind: str,
              trajectory_key: str = "") -> RunEntry:
        """Catalogue a run as it starts being written (outcome ``"recording"``, this process its writer).

        Raises:
            RunFileError: the id is in the catalog already.
            ConfigError: an unknown kind.
        """
        _check_choice("kind", kind, KINDS)
        pid = os.getpid()
        cols = {"id": run_id, "path": str(Path(path).expanduser().absolute()), "kind": kind,
                "started_unix": _finite(metadata.started_unix) or time.time(), "robot": metadata.robot,
                "model": metadata.model, "backend": metadata.backend, "period": _finite(metadata.period),
                "controller": metadata.controller, "gains": json.dumps(metadata.gains),
                "gain_changes": json.dumps([asdict(c) for c in metadata.gain_changes]),
                "trajectory": metadata.trajectory, "trajectory_key": trajectory_key, "outcome": "recording",
                "writer_pid": pid, "writer_host": socket.gethostname(), "writer_start": _process_start(pid)}
        with self.transaction() as db:
            if db.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone():
                raise RunFileError(f"run id {run_id!r} is in the catalog already")
            db.execute(f"INSERT INTO runs ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                       tuple(cols.values()))
        with _ACTIVE_LOCK:
            _ACTIVE.add(run_id)
        return self.get(run_id)

    def set_trajectory(self, run_id: str, trajectory: str, trajectory_key: str | None = None) -> RunEntry:
        """Change what a run says it ran (a recording learns it after it started).

        Raises:
            NotFoundError: no such run.
        """
        self.get(run_id)
        with self.transaction() as db:
            db.execute("UPDATE runs SET trajectory = ? WHERE id = ?", (trajectory, run_id))
            if trajectory_key is not None:
                db.execute("UPDATE runs SET trajectory_key = ? WHERE id = ?", (trajectory_key, run_id))
        return self.get(run_id)

    def finish(self, run_id: str, *, outcome: str, reason: str = "") -> RunEntry:
        """Close a ``begin``-ed run's row once its writer closed the file (or gave up: ``"failed"``).

        The samples, figures and gain changes are read from the file (or from its parts,
        for a run whose file could not be closed); a run with neither is kept with 0 samples.

        Raises:
            NotFoundError: no such run. ConfigError: an unknown outcome.
        """
        _check_choice("outcome", outcome, OUTCOMES)
        entry = self.get(run_id)
        values: dict[str, Any] = {"outcome": outcome, "reason": reason, "writer_pid": None}
        try:
            run = read_run(entry.path)
        except RunFileError:
            values.update(samples=0, size_bytes=_size(Path(entry.path)), errors=None)
            stopped: float | None = time.time()
        else:
            values.update(self._values(run))
            stopped = _finite(run.metadata.stopped_unix)
            if stopped is None:  # unclosed: when its last part reached the disk
                files = part_files(entry.path)
                stopped = files[-1].stat().st_mtime if files else time.time()
        values["stopped_unix"] = stopped
        with self.transaction() as db:
            sets = ", ".join(f"{k} = ?" for k in values)
            db.execute(f"UPDATE runs SET {sets} WHERE id = ?", (*values.values(), run_id))
        with _ACTIVE_LOCK:
            _ACTIVE.discard(run_id)
        return self.get(run_id)

    # -- reading -----------------------------------------------------------------------------------
    def get(self, run_id: str) -> RunEntry:
        """The run ``run_id``.

        Raises:
            NotFoundError: no such run (the id and the catalog named).
        """
        rows = self._rows("SELECT * FROM runs WHERE id = ?", (run_id,))
        if not rows:
            raise NotFoundError(f"no run {run_id!r} in the catalog {self.file} (prs3 runs list shows the ids)")
        return self._entry(rows[0], self._tags_of([run_id])[run_id])

    def __contains__(self, run_id: object) -> bool:
        return bool(self._rows("SELECT 1 FROM runs WHERE id = ?", (run_id,)))

    def __len__(self) -> int:
        return int(self._rows("SELECT COUNT(*) FROM runs")[0][0])

    def query(self, *, controller: str | None = None, outcome: str | None = None, tag: str | None = None,
              kind: str | None = None, since: float | str | dt.date | None = None,
              until: float | str | dt.date | None = None, text: str | None = None,
              trajectory_key: str | None = None, pinned: bool | None = None, limit: int = 200,
              offset: int = 0) -> list[RunEntry]:
        """Runs matching every filter given, newest first.

        Args:
            controller, outcome, kind, trajectory_key: equal to.
            tag: carries this tag.
            since, until: started at or after / before (Unix time [s], a datetime, or a date
                or ISO text in local time; a date ``until`` includes that day).
            text: found (case-insensitive) in the id, trajectory, controller, note, reason or a tag.
            pinned: pinned or not.
            limit: at most this many (1 to 100000). offset: skip the first ``offset``.

        Raises:
            ConfigError: an unknown outcome or kind, a bad date, limit or offset.
        """
        _check_choice("outcome", outcome, OUTCOMES)
        _check_choice("kind", kind, KINDS)
        if isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= _MAX_LIMIT:
            raise ConfigError(f"limit = {limit!r} must be an integer in [1, {_MAX_LIMIT}]")
        if isinstance(offset, bool) or not isinstance(offset, int) or offset < 0:
            raise ConfigError(f"offset = {offset!r} must be an integer >= 0")
        where: list[str] = []
        args: list[Any] = []
        for column, value in (("controller", controller), ("outcome", outcome), ("kind", kind),
                              ("trajectory_key", trajectory_key)):
            if value is not None:
                where.append(f"{column} = ?")
                args.append(value)
        if tag is not None:
            where.append("EXISTS (SELECT 1 FROM tags WHERE tags.run_id = runs.id AND tags.tag = ?)")
            args.append(tag.strip())
        low, high = _unix(since, "since"), _unix(until, "until", end_of_day=True)
        if low is not None:
            where.append("started_unix >= ?")
            args.append(low)
        if high is not None:
            where.append("started_unix < ?")
            args.append(high)
        if pinned is not None:
            where.append("pinned = ?")
            args.append(int(bool(pinned)))
        if text:
            like = "%" + text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
            cols = " OR ".join(f"{c} LIKE ? ESCAPE '\\'" for c in ("id", "trajectory", "controller", "note", "reason"))
            where.append(f"({cols} OR EXISTS (SELECT 1 FROM tags WHERE tags.run_id = runs.id "
                         "AND tags.tag LIKE ? ESCAPE '\\'))")
            args += [like] * 6
        sql = "SELECT * FROM runs" + (" WHERE " + " AND ".join(where) if where else "")
        sql += " ORDER BY started_unix DESC, id DESC LIMIT ? OFFSET ?"
        rows = self._rows(sql, (*args, limit, offset))
        tags = self._tags_of([r["id"] for r in rows])
        return [self._entry(r, tags[r["id"]]) for r in rows]

    # -- the operator's --------------------------------------------------------------------------
    def update(self, run_id: str, *, tags: Sequence[str] | None = None, note: str | None = None,
               pinned: bool | None = None) -> RunEntry:
        """Set a run's tags (replacing them), note or pin.

        Raises:
            NotFoundError: no such run. ConfigError: a bad tag. InputTypeError: a note not a text.
        """
        self.get(run_id)
        tag_list = None if tags is None else _tags(tags)
        if note is not None and not isinstance(note, str):
            raise InputTypeError(f"note must be a text, got {type(note).__name__}")
        with self.transaction() as db:
            if tag_list is not None:
                db.execute("DELETE FROM tags WHERE run_id = ?", (run_id,))
                db.executemany("INSERT INTO tags (run_id, tag) VALUES (?, ?)", [(run_id, t) for t in tag_list])
            if note is not None:
                db.execute("UPDATE runs SET note = ? WHERE id = ?", (note, run_id))
            if pinned is not None:
                db.execute("UPDATE runs SET pinned = ? WHERE id = ?", (int(bool(pinned)), run_id))
        return self.get(run_id)

    def remove(self, run_id: str, *, delete_file: bool = True) -> None:
        """Remove a run's row and (``delete_file``) its file and parts.

        Only files inside the data directory are deleted; a file added from elsewhere (an
        experiment's ``--out``) is the user's and stays.

        Raises:
            NotFoundError: no such run.
            RunFileError: the run is being recorded by a live writer, or its file cannot be deleted.
        """
        entry = self.get(run_id)
        row = self._rows("SELECT writer_pid, writer_host, writer_start FROM runs WHERE id = ?", (run_id,))[0]
        if entry.outcome == "recording" and _writer_alive(row[0], row[1], row[2], run_id):
            raise RunFileError(f"run {run_id} is being recorded (writer pid {row[0]}): it can be removed once it ends")
        path = Path(entry.path)
        if delete_file and path.is_relative_to(self.data_dir):
            try:
                path.unlink(missing_ok=True)
            except OSError as exc:
                raise RunFileError(f"cannot delete run file {path}: {exc.strerror or exc}") from None
            shutil.rmtree(parts_dir(path), ignore_errors=True)
        with self.transaction() as db:
            db.execute("DELETE FROM runs WHERE id = ?", (run_id,))

    def apply_retention(self, *, max_runs: int | None, max_bytes: int | None) -> list[str]:
        """Remove the oldest unpinned runs until at most ``max_runs`` runs and ``max_bytes`` bytes remain.

        Pinned runs and runs being recorded count but are never removed (so fewer may be
        removed than needed). None: no bound of that kind. Returns the removed ids, oldest first.

        Raises:
            ConfigError: a bound that is not an integer >= 0.
        """
        for name, value in (("max_runs", max_runs), ("max_bytes", max_bytes)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise ConfigError(f"retention {name} = {value!r} must be None or an integer >= 0")
        if max_runs is None and max_bytes is None:
            return []
        with self._lock:
            total = self._rows("SELECT COUNT(*), COALESCE(SUM(size_bytes), 0) FROM runs")[0]
            count, size = int(total[0]), int(total[1])
            candidates = self._rows("SELECT id, size_bytes FROM runs WHERE pinned = 0 AND outcome != 'recording' "
                                    "ORDER BY started_unix ASC, id ASC")
            removed: list[str] = []
            for row in candidates:
                if (max_runs is None or count <= max_runs) and (max_bytes is None or size <= max_bytes):
                    break
                self.remove(row["id"])
                removed.append(row["id"])
                count -= 1
                size -= int(row["size_bytes"])
        return removed

    # -- crash recovery ------------------------------------------------------------------------
    @contextlib.contextmanager
    def _exclusive(self) -> Iterator[None]:
        """Only one process reconciles a data directory at a time."""
        with open(self.data_dir / "catalog.lock", "a+b") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def reconcile(self, *, orphan_age: float = 10.0) -> list[RunEntry]:
        """Close the runs whose writer died (at start-up): every such run ends ``"interrupted"``.

        - a row ``"recording"`` whose writer process is gone (on this machine): its parts are
          merged into the run file (as the writer's ``close`` would have);
        - a ``*.parquet.parts`` directory in the run directory with no row, untouched for
          ``orphan_age`` seconds: closed the same way and catalogued.

        The reason names the last sample's loop time and index (what the run holds).
        Returns the entries fixed.
        """
        fixed: list[RunEntry] = []
        with self._exclusive():
            rows = self._rows("SELECT id, path, writer_pid, writer_host, writer_start FROM runs "
                              "WHERE outcome = 'recording'")
            for row in rows:
                if _writer_alive(row["writer_pid"], row["writer_host"], row["writer_start"], row["id"]):
                    continue
                why = f"its recorder (pid {row['writer_pid']}) died while recording"
                fixed.append(self._close_dead(row["id"], Path(row["path"]), why))
            known = {r["path"] for r in self._rows("SELECT path FROM runs")}
            now = time.time()
            for parts in sorted(self.runs_dir.rglob("*.parquet.parts")):
                path = parts.with_name(parts.name[:-len(".parts")])
                if str(path) in known or not parts.is_dir():
                    continue
                files = list(parts.iterdir())
                if files and now - max(f.stat().st_mtime for f in files) < orphan_age:
                    continue  # a writer may be at work there
                if not part_files(path) and not path.exists():
                    shutil.rmtree(parts, ignore_errors=True)  # nothing but a torn temporary part
                    continue
                why = "its recorder died before it was catalogued"
                try:
                    closed = self._merge_parts(path)
                    run = read_run(path)
                    kind = "motion" if run.metadata.producer == "recorder" else "experiment"
                    entry = self.add(path, kind=kind, run_id=path.stem, outcome="interrupted",
                                     reason=self._why(why, run, closed))
                except RunFileError:
                    continue
                fixed.append(entry)
        return fixed

    def _merge_parts(self, path: Path) -> str:
        """Merge a dead writer's parts into the run file; "" or why it could not be."""
        parts = parts_dir(path)
        if path.exists():
            shutil.rmtree(parts, ignore_errors=True)  # merged already: the parts are duplicates
            return ""
        if not part_files(path):
            return "no sample reached the disk"
        last = part_files(path)[-1].stat().st_mtime
        try:
            RunWriter.resume(path).close(stopped_unix=last)
        except (RunFileError, OSError) as exc:
            return f"its parts could not be merged ({exc}); read from the parts"
        return ""

    @staticmethod
    def _why(why: str, run: Run | None, closed: str) -> str:
        if run is None or not run.samples:
            return f"{why}; {closed or 'no sample reached the disk'}"
        last = run.records[-1]
        text = (f"{why}; the run holds {run.samples} samples up to loop time t = {float(last['t']):.3f} s "
                f"(index {int(last['index'])}), its last write to disk")
        return f"{text}; {closed}" if closed else text

    def _close_dead(self, run_id: str, path: Path, why: str) -> RunEntry:
        closed = self._merge_parts(path)
        try:
            run: Run | None = read_run(path)
        except RunFileError:
            run = None
        with _ACTIVE_LOCK:
            _ACTIVE.discard(run_id)
        entry = self.finish(run_id, outcome="interrupted", reason=self._why(why, run, closed))
        if run is not None and not part_files(path):
            with self.transaction() as db:  # the merged file's size, not the parts'
                db.execute("UPDATE runs SET size_bytes = ? WHERE id = ?", (_size(path), run_id))
            entry = self.get(run_id)
        return entry

