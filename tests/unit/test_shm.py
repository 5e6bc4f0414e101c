"""Shared state: layout, seqlock snapshot never torn, ring without loss, heartbeat, attach/unlink."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import uuid
from multiprocessing import shared_memory

import numpy as np
import pytest

from server.control.link.shm import FIELD_UNITS, RECORD_DTYPE, SharedState
from server.errors import SharedStateError

CTX = mp.get_context("spawn")


@pytest.fixture()
def name():
    n = f"prs3_test_{uuid.uuid4().hex[:10]}"
    yield n
    try:
        s = shared_memory.SharedMemory(n)
        s.close()
        s.unlink()
    except FileNotFoundError:
        pass


def _values(k: int, scale: float) -> dict:
    """Every float field of sample k equal to k·scale: a torn copy mixes two samples' values."""
    x = k * scale
    v = [x, x, x]
    return dict(t=x, period=x, compute=x, late=x, slider_ref=v, pose_ref=v, sliders=v, slider_velocity=v, pose=v,
                forces=v, volts=v, overruns=k % 2**32, controller=k % 30000, state=k % 7, flags=k % 256)


def _float_fields(rec) -> np.ndarray:
    return np.concatenate([np.atleast_1d(rec[f]).astype(float) for f in RECORD_DTYPE.names
                           if RECORD_DTYPE.fields[f][0].base.kind == "f"])


def _writer(name: str, seconds: float, scale: float, done=None) -> None:
    """Publish at full speed for ``seconds``, or until ``done`` is set when given (at most 30 s)."""
    st = SharedState.attach(name)
    end = time.monotonic() + (30.0 if done is not None else seconds)
    k = 0
    while time.monotonic() < end and not (done is not None and done.is_set()):
        for _ in range(100):
            k += 1
            st.publish(**_values(k, scale))
    st.close()


MIN_READS = 300
"""Snapshots the reader takes at least (for up to READ_LIMIT s): a starved reader on a loaded
CI runner took 76 in its first second."""
READ_LIMIT = 10.0


def _reader(name: str, seconds: float, scale: float, out) -> None:
    """Snapshot for ``seconds`` and until MIN_READS were taken (at most READ_LIMIT s)."""
    st = SharedState.attach(name)
    while st.written == 0:  # the all-zero block before the first publish is no sample
        time.sleep(0.001)
    start = time.monotonic()
    end, limit = start + seconds, start + READ_LIMIT
    reads = torn = 0
    while (time.monotonic() < end or reads < MIN_READS) and time.monotonic() < limit:
        rec = st.snapshot(timeout=1.0)
        f = _float_fields(rec)
        k = int(rec["index"]) + 1
        reads += 1
        if not (np.all(f == f[0]) and f[0] == k * scale and rec["state"] == k % 7):
            torn += 1
    out.put((reads, torn))
    st.close()


def test_layout_is_defined_once_and_valid():
    """The record is 8-byte aligned, every field has a unit, and 3-vectors are float64 triples."""
    assert RECORD_DTYPE.itemsize % 8 == 0 and set(FIELD_UNITS) == set(RECORD_DTYPE.names)
    for field in ("slider_ref", "pose_ref", "sliders", "slider_velocity", "pose", "forces", "volts"):
        assert RECORD_DTYPE.fields[field][0].shape == (3,) and RECORD_DTYPE.fields[field][0].base == np.float64


def test_publish_and_snapshot_round_trip(name):
    """A published cycle comes back field by field through an attached reader."""
    with SharedState.create(name, capacity=16) as w, SharedState.attach(name) as r:
        i = w.publish(**_values(7, 0.5))
        rec = r.snapshot()
        assert i == 0 and rec["index"] == 0 and rec["t"] == 3.5 and list(rec["volts"]) == [3.5] * 3
        assert rec["controller"] == 7 and rec["state"] == 0 and rec["flags"] == 7


@pytest.mark.parametrize("seed", [11])
def test_snapshot_is_never_torn_under_concurrent_writes(name, seed):
    """A writer process publishing at full speed and a reader process copying snapshots: no torn copy."""
    scale = float(np.random.default_rng(seed).uniform(0.5, 2.0))
    with SharedState.create(name, capacity=64):
        out = CTX.Queue()
        done = CTX.Event()  # the writer runs until the reader is done
        procs = [CTX.Process(target=_writer, args=(name, 0.0, scale, done)),
                 CTX.Process(target=_reader, args=(name, 1.0, scale, out))]
        for p in procs:
            p.start()
        reads, torn = out.get(timeout=30)
        done.set()
        for p in procs:
            p.join(timeout=30)
        assert all(p.exitcode == 0 for p in procs)
    # The read count only shows the reader really overlapped the writer (it reads until the
    # writer stops); on a loaded 2-core machine its rate varies a lot. The property is torn == 0.
    assert reads >= MIN_READS and torn == 0


def test_torn_copies_are_detectable_without_the_lock(name):
    """Control for the test above: copying the record in two halves while a writer runs does tear."""
    with SharedState.create(name, capacity=64) as st:
        writer = CTX.Process(target=_writer, args=(name, 1.5, 1.0))
        writer.start()
        while st.written == 0:
            time.sleep(0.01)
        snap, torn = st._snap, 0
        end = time.monotonic() + 2.0
        while time.monotonic() < end and torn == 0:
            first = snap["t"].copy()
            time.sleep(0)
            last = snap["volts"].copy()
            torn += int(first[0] != last[0, 2])
        writer.join(timeout=30)
    assert torn > 0


def test_ring_delivers_every_record_in_order(name):
    """Records drained in pieces come out complete and in order, across the wrap-around."""
    with SharedState.create(name, capacity=100) as st:
        reader = st.reader("latest")
        got = []
        for k in range(1000):
            st.publish(**_values(k, 1.0))
            if k % 37 == 0:
                got.append(reader.drain())
        got.append(reader.drain())
        index = np.concatenate(got)["index"]
        assert reader.lost == 0 and np.array_equal(index, np.arange(1000))


def test_overrun_is_counted_exactly(name):
    """A reader more than capacity−1 behind loses exactly the overwritten records and says so."""
    with SharedState.create(name, capacity=100) as st:
        reader = st.reader()
        records = np.zeros(99, RECORD_DTYPE)
        st.publish_many(records)
        assert len(reader.drain()) == 99 and reader.lost == 0
        for _ in range(3):
            st.publish_many(np.zeros(50, RECORD_DTYPE))
        got = reader.drain()
        assert reader.lost == 150 - 99 and len(got) == 99 and got["index"][0] == 99 + 51


def test_heartbeat_age(name):
    """The front end's beat is visible to the loop with its age; none yet reads as infinitely old."""
    with SharedState.create(name) as loop, SharedState.attach(name) as front:
        assert loop.heartbeat_age() == float("inf")
        front.beat(now=100.0)
        assert loop.heartbeat() == (100.0, 1) and loop.heartbeat_age(now=100.25) == pytest.approx(0.25)


def _attach_and_beat(name: str) -> None:
    st = SharedState.attach(name)
    st.beat()
    st.close()


def test_restarted_front_end_reattaches(name):
    """A front end process that exits does not destroy the block; a new one attaches again."""
    with SharedState.create(name) as loop:
        for expected in (1, 2):
            p = CTX.Process(target=_attach_and_beat, args=(name,))
            p.start()
            p.join(timeout=30)
            assert p.exitcode == 0 and loop.heartbeat()[1] == expected


def test_unlink_and_validation_errors(name):
    """After the owner closes, attach fails clearly; a foreign block or a taken name is refused."""
    st = SharedState.create(name)
    with pytest.raises(SharedStateError, match="another control loop"):
        SharedState.create(name)
    SharedState.create(name, replace=True).close()
    st.close()
    with pytest.raises(SharedStateError, match="is the control loop running"):
        SharedState.attach(name)
    foreign = shared_memory.SharedMemory(name, create=True, size=4096)
    try:
        foreign.buf[:8] = b"NOTPRS3!"
        with pytest.raises(SharedStateError, match="not a prs3 state block"):
            SharedState.attach(name)
    finally:
        foreign.close()
        foreign.unlink()
    assert not os.path.exists(f"/dev/shm/{name}")


@pytest.mark.parametrize("bad", ["", "a/b", "x" * 31, "prs3 state", None])
def test_bad_name_is_a_shared_state_error_naming_the_rule(bad):
    """attach and create refuse a name that breaks the rule with a SharedStateError, not a raw OSError."""
    for call in (SharedState.attach, SharedState.create):
        with pytest.raises(SharedStateError, match=r"must be 1 to 30 characters from A-Z, a-z, 0-9 and _"):
            call(bad)
