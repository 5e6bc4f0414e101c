"""The one run schema: columns, units and typed metadata of every run file prs3 writes.

A run is a Parquet file with one row per control period. Its columns come from the history
record :data:`~server.control.link.shm.RECORD_DTYPE` (the one definition of a sample): a
scalar field is one column of its name, a 3-vector field ``f`` three columns ``f_1..f_3``
(slider or axis 1, 2, 3; ``pose`` is heave [m], roll, pitch [rad]). Each column's unit (from
:data:`~server.control.link.shm.FIELD_UNITS`) is in its field metadata under ``unit``.

The schema metadata key ``prs3`` holds the run's :class:`RunMetadata` as JSON: robot and
model files, the controller and gains at the start and every change with its time, backend,
period, the trajectory or script, the prs3 version, start and stop time and, once the run is
closed, its :class:`RunSummary`. The part files of a recording in progress also carry
``prs3_part``: the first and last index they hold (:func:`part_metadata`).

Both producers write this schema: the recorder (the loop's history ring) and the offline
experiments (their fields the offline run has no value for are documented where they are
converted, :func:`server.experiments.output.log_records`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import pyarrow as pa

import server
from server.control.link.shm import FIELD_UNITS, RECORD_DTYPE
from server.errors import InputTypeError, RunFileError

__all__ = [
    "COLUMNS",
    "Column",
    "GainChange",
    "META_KEY",
    "PART_KEY",
    "Producer",
    "RunMetadata",
    "RunSummary",
    "SCHEMA_VERSION",
    "arrow_schema",
    "column_units",
    "parse_gains",
    "part_metadata",
    "records_from_table",
    "table_from_records",
]

SCHEMA_VERSION = 1
"""Version of the run schema (columns and metadata); a reader refuses another one."""
META_KEY = b"prs3"
"""Schema metadata key of the run's :class:`RunMetadata` (JSON)."""
PART_KEY = b"prs3_part"
"""Schema metadata key of a part file's first and last index (JSON)."""

Producer = Literal["recorder", "experiment"]
Gains = dict[str, list[float]]


class Column(NamedTuple):
    """One run-file column: its name, the record field and item it holds (-1: scalar), unit, dtype."""

    name: str
    field: str
    item: int
    unit: str
    dtype: np.dtype


def _columns() -> tuple[Column, ...]:
    out: list[Column] = []
    for name in RECORD_DTYPE.names or ():
        sub = RECORD_DTYPE[name]
        if sub.subdtype:
            base, shape = sub.subdtype
            units = FIELD_UNITS[name].split(",")
            for k in range(shape[0]):
                out.append(Column(f"{name}_{k + 1}", name, k, units[k] if len(units) > 1 else units[0], base))
        else:
            out.append(Column(name, name, -1, FIELD_UNITS[name], sub))
    return tuple(out)


COLUMNS: tuple[Column, ...] = _columns()
"""Every column of a run file, in file order."""


def column_units() -> dict[str, str]:
    """Unit of every column by name ("" for counts, ids and codes)."""
    return {c.name: c.unit for c in COLUMNS}


@dataclass(frozen=True)
class GainChange:
    """The controller in charge and its gains from loop time ``t`` [s] on.

    Attributes:
        t: loop time of the change (or when the recorder first saw it) [s].
        controller: registry name of the law.
        gains: gain name -> per-slider values (units of the law's gain table).
    """

    t: float
    controller: str
    gains: Gains


@dataclass(frozen=True)
class RunSummary:
    """What a closed run holds.

    Attributes:
        samples: rows in the file. lost: samples the ring overwrote before the recorder read
        them. gaps: indices missing between consecutive rows (``lost`` included).
        first_index, last_index: index of the first and last row (-1 for an empty run).
    """

    samples: int
    lost: int
    gaps: int
    first_index: int
    last_index: int


@dataclass(frozen=True)
class RunMetadata:
    """Everything a run file says about its run besides the samples.

    Attributes:
        producer: ``"recorder"`` (the real-time loop's history) or ``"experiment"`` (offline).
        robot: robot file (``None``: the default robot file).
        model: identified-model file or description of the model the laws used (``None``: nominal).
        controller: the law in charge at the start; gains: its gains then.
        gain_changes: every later change of law or gains, in time order.
        controllers: law names by the id in the ``controller`` column.
        states: safety-state names by the code in the ``state`` column.
        backend: I/O backend (``"sim"``, ``"comedi"``). period: control period [s] (``None``: unknown).
        trajectory: the trajectory or motion script run, in words.
        prs3_version: the prs3 that wrote the file.
        started_unix, stopped_unix: wall-clock start and stop [s since the epoch]
            (``stopped_unix`` is ``None`` until the run is closed).
        summary: set when the run is closed.
        shared_state: name and creation time [s since the epoch] of the loop's shared state
            (a resumed recording checks it is the same loop); ``None`` offline.
        notes: anything else (operator's notes, an experiment's conditions), JSON-able.
    """

    producer: Producer = "recorder"
    robot: str | None = None
    model: str | None = None
    controller: str = ""
    gains: Gains = field(default_factory=dict)
    gain_changes: tuple[GainChange, ...] = ()
    controllers: tuple[str, ...] = ()
    states: tuple[str, ...] = ()
    backend: str = ""
    period: float | None = None
    trajectory: str = ""
    prs3_version: str = server.__version__
    started_unix: float | None = None
    stopped_unix: float | None = None
    summary: RunSummary | None = None
    shared_state: tuple[str, float] | None = None
    notes: dict[str, Any] = field(default_factory=dict)

    def with_change(self, change: GainChange) -> RunMetadata:
        """A copy with ``change`` appended to :attr:`gain_changes`."""
        return replace(self, gain_changes=(*self.gain_changes, change))

    def gains_at(self, t: float) -> tuple[str, Gains]:
        """The controller in charge and its gains at loop time ``t`` [s]."""
        controller, gains = self.controller, self.gains
        for change in self.gain_changes:
            if change.t <= t:
                controller, gains = change.controller, change.gains
        return controller, gains

    def to_json(self) -> str:
        """The JSON text stored in a run file (with the schema version)."""
        return json.dumps({"schema": SCHEMA_VERSION, **asdict(self)}, default=_plain)

    @classmethod
    def from_json(cls, text: str | bytes, *, source: str = "run file") -> RunMetadata:
        """Parse :meth:`to_json` text.

        Raises:
            RunFileError: not JSON, another schema version, or a field of the wrong type
                (the field named).
        """
        try:
            raw = json.loads(text)
        except ValueError as exc:
            raise RunFileError(f"{source}: metadata '{META_KEY.decode()}' is not JSON ({exc})") from None
        if not isinstance(raw, dict):
            raise RunFileError(f"{source}: metadata '{META_KEY.decode()}' must be a JSON object")
        version = raw.pop("schema", None)
        if version != SCHEMA_VERSION:
            raise RunFileError(f"{source}: run schema version {version!r}; this prs3 reads version "
                               f"{SCHEMA_VERSION} (a file of an older prs3, or not a run file)")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise RunFileError(f"{source}: unknown metadata field(s) {', '.join(unknown)}")
        try:
            return cls(**_typed(raw))
        except (RunFileError, TypeError, ValueError, KeyError) as exc:
            raise RunFileError(f"{source}: malformed metadata: {exc}") from None


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def parse_gains(value: Any, where: str = "gains") -> Gains:
    """Gains as stored: name -> per-slider floats (RunFileError naming ``where`` otherwise)."""
    if not isinstance(value, Mapping):
        raise InputTypeError(f"{where} must be an object of gain name -> values, got {type(value).__name__}")
    out: Gains = {}
    for k, v in value.items():
        values = v if isinstance(v, (list, tuple)) else [v]
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in values):
            raise InputTypeError(f"{where}[{k!r}] must be numbers, got {v!r}")
        out[str(k)] = [float(x) for x in values]
    return out


def _str(value: Any, where: str, *, optional: bool = False) -> Any:
    if value is None and optional:
        return None
    if not isinstance(value, str):
        raise InputTypeError(f"{where} must be a string, got {value!r}")
    return value


def _float(value: Any, where: str) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise InputTypeError(f"{where} must be a number, got {value!r}")
    return float(value)


def _typed(raw: dict[str, Any]) -> dict[str, Any]:
    """The JSON object's fields as the dataclass's types (RunFileError naming a bad field)."""
    out = dict(raw)
    for key in ("robot", "model"):
        if key in out:
            out[key] = _str(out[key], key, optional=True)
    for key in ("controller", "backend", "trajectory", "prs3_version"):
        if key in out:
            out[key] = _str(out[key], key)
    if out.get("producer", "recorder") not in ("recorder", "experiment"):
        raise RunFileError(f"producer must be 'recorder' or 'experiment', got {out['producer']!r}")
    if "gains" in out:
        out["gains"] = parse_gains(out["gains"], "gains")
    if "gain_changes" in out:
        out["gain_changes"] = tuple(
            GainChange(_float(c["t"], "gain_changes.t"), _str(c["controller"], "gain_changes.controller"),
                       parse_gains(c["gains"], "gain_changes.gains")) for c in out["gain_changes"])
    for key in ("controllers", "states"):
        if key in out:
            out[key] = tuple(_str(v, key) for v in out[key])
    for key in ("period", "started_unix", "stopped_unix"):
        if out.get(key) is not None:
            out[key] = _float(out[key], key)
    if out.get("summary") is not None:
        s = out["summary"]
        out["summary"] = RunSummary(**{f.name: int(s[f.name]) for f in fields(RunSummary)})
    if out.get("shared_state") is not None:
        name, created = out["shared_state"]
        out["shared_state"] = (_str(name, "shared_state.name"), _float(created, "shared_state.created"))
    if "notes" in out and not isinstance(out["notes"], dict):
        raise InputTypeError(f"notes must be an object, got {out['notes']!r}")
    return out


def arrow_schema(metadata: RunMetadata, part: Mapping[str, int] | None = None) -> pa.Schema:
    """The Parquet schema of a run file (or of a part file with its ``part`` index range)."""
    cols = [pa.field(c.name, pa.from_numpy_dtype(c.dtype), nullable=False, metadata={"unit": c.unit})
            for c in COLUMNS]
    meta = {META_KEY: metadata.to_json().encode()}
    if part is not None:
        meta[PART_KEY] = json.dumps(dict(part)).encode()
    return pa.schema(cols, metadata=meta)


def part_metadata(schema: pa.Schema) -> dict[str, int] | None:
    """A part file's ``{"first_index", "last_index", "rows"}`` (``None`` if not a part file)."""
    raw = (schema.metadata or {}).get(PART_KEY)
    return None if raw is None else {k: int(v) for k, v in json.loads(raw).items()}


def table_from_records(records: npt.NDArray[Any], schema: pa.Schema) -> pa.Table:
    """A table of :data:`RECORD_DTYPE` records under ``schema`` (one column per :data:`COLUMNS`)."""
    arrays = [records[c.field] if c.item < 0 else np.ascontiguousarray(records[c.field][:, c.item]) for c in COLUMNS]
    return pa.Table.from_arrays(arrays, schema=schema)


def records_from_table(table: pa.Table, *, source: str = "run file") -> npt.NDArray[Any]:
    """The :data:`RECORD_DTYPE` records of a run table.

    Raises:
        RunFileError: a column of the schema is missing (named).
    """
    missing = [c.name for c in COLUMNS if c.name not in table.column_names]
    if missing:
        raise RunFileError(f"{source} lacks the run column(s) {', '.join(missing)}: not a run of this schema")
    out = np.zeros(table.num_rows, RECORD_DTYPE)
    for c in COLUMNS:
        values = table.column(c.name).to_numpy()
        if c.item < 0:
            out[c.field] = values
        else:
            out[c.field][:, c.item] = values
    return out
