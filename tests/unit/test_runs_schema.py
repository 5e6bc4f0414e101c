"""The one run schema: columns from the history record, units, typed metadata and its JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.control.link.shm import FIELD_UNITS, RECORD_DTYPE
from server.errors import RunFileError
from server.runs.schema import (
    COLUMNS,
    SCHEMA_VERSION,
    GainChange,
    RunMetadata,
    RunSummary,
    arrow_schema,
    column_units,
    records_from_table,
    table_from_records,
)


def test_columns_are_the_record_fields_with_their_units():
    """Every record field is a column (3-vectors as _1.._3), in order, with the unit FIELD_UNITS gives."""
    fields = {c.field for c in COLUMNS}
    assert fields == set(RECORD_DTYPE.names)
    assert [c.name for c in COLUMNS][:3] == ["index", "t", "period"]
    units = column_units()
    assert units["sliders_3"] == "m" and units["pose_1"] == "m" and units["pose_2"] == units["pose_3"] == "rad"
    assert units["forces_2"] == "N" and units["volts_1"] == "V"
    assert all(units[c.name] == FIELD_UNITS[c.field] for c in COLUMNS if "," not in FIELD_UNITS[c.field])
    assert len(COLUMNS) == sum(int(np.prod(RECORD_DTYPE.fields[n][0].shape or (1,))) for n in RECORD_DTYPE.names)


def test_records_round_trip_through_a_table():
    """Records -> Arrow table -> records is the identity, and each column carries its unit."""
    rec = np.zeros(50, RECORD_DTYPE)
    rng = np.random.default_rng(3)
    rec["index"] = np.arange(50)
    rec["sliders"] = rng.random((50, 3))
    rec["pose"] = rng.random((50, 3))
    rec["flags"] = rng.integers(0, 255, 50)
    table = table_from_records(rec, arrow_schema(RunMetadata()))
    assert table.schema.field("pose_2").metadata[b"unit"] == b"rad"
    assert np.array_equal(records_from_table(table), rec)
    with pytest.raises(RunFileError, match=r"lacks the run column.*sliders_2"):
        records_from_table(table.drop_columns(["sliders_2"]), source="x.parquet")


_gains = st.dictionaries(st.sampled_from(["kp", "kd", "ki", "lambda"]),
                         st.lists(st.floats(-1e9, 1e9), min_size=1, max_size=3), max_size=3)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(controller=st.text(max_size=12), gains=_gains, period=st.one_of(st.none(), st.floats(1e-5, 0.05)),
       changes=st.lists(st.tuples(st.floats(0, 1e4), st.text(max_size=8), _gains), max_size=4),
       notes=st.dictionaries(st.text(max_size=6), st.integers(), max_size=3))
def test_metadata_round_trips_through_json_with_its_types(controller, gains, period, changes, notes):
    """RunMetadata -> JSON -> RunMetadata is the identity: gain changes, summary and tuples keep their types."""
    meta = RunMetadata(controller=controller, gains=gains, period=period, notes=notes,
                       gain_changes=tuple(GainChange(t, c, g) for t, c, g in changes),
                       controllers=("pd-g", "pid"), states=("idle", "ready"), summary=RunSummary(10, 1, 2, 5, 16),
                       shared_state=("prs3_state", 1.5), started_unix=2.0, stopped_unix=3.0)
    back = RunMetadata.from_json(meta.to_json())
    assert back == meta
    assert all(isinstance(c, GainChange) for c in back.gain_changes) and isinstance(back.summary, RunSummary)


def test_gains_at_follows_the_changes():
    """gains_at gives the law and gains in charge at a time: the start, then each change from its time on."""
    meta = RunMetadata(controller="pd-g", gains={"kp": [1.0]}).with_change(GainChange(2.0, "pd-g", {"kp": [2.0]}))
    meta = meta.with_change(GainChange(5.0, "pid", {"ki": [3.0]}))
    assert meta.gains_at(1.0) == ("pd-g", {"kp": [1.0]})
    assert meta.gains_at(2.0) == ("pd-g", {"kp": [2.0]}) and meta.gains_at(9.0) == ("pid", {"ki": [3.0]})


@pytest.mark.parametrize("change, match", [
    ({"schema": 99}, "schema version 99"),
    ({"period": "fast"}, "period must be a number"),
    ({"gains": {"kp": ["x"]}}, r"gains\['kp'\] must be numbers"),
    ({"producer": "robot"}, "producer must be"),
    ({"colour": 1}, "unknown metadata field.*colour"),
    ({"controller": 3}, "controller must be a string"),
])
def test_malformed_metadata_is_refused_naming_the_field(change, match):
    """Metadata of another schema version or with a field of the wrong type: RunFileError naming it."""
    raw = {**json.loads(RunMetadata().to_json()), **change}
    with pytest.raises(RunFileError, match=match):
        RunMetadata.from_json(json.dumps(raw), source="run.parquet")
    assert SCHEMA_VERSION == 1
