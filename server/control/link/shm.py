"""State shared by the control process and the front end (multiprocessing.shared_memory).

One named block holds:

1. a header (magic, layout version and hash, capacity) that :meth:`SharedState.attach`
   validates, so a front end never misreads a block of another prs3 version;
2. the latest **snapshot**, one :data:`RECORD_DTYPE` record under a sequence lock: the
   writer makes ``seq`` odd, writes, makes it even again; a reader copies the record between
   two reads of the same even ``seq`` and retries otherwise, so it never keeps a torn state;
3. the full-rate **history ring** of ``capacity`` records and the count of records written;
   a :class:`RingReader` (the recorder) copies every record it has not seen, and counts as
   lost whatever the writer overwrote before it got there;
4. a **heartbeat** slot the operator's front end stamps with its monotonic clock (the loop
   parks the platform when it grows old);
5. the **e-stop word**: any process that can attach may request an emergency stop by writing
   a cause and bumping a counter (:meth:`SharedState.request_estop`); the loop compares the
   counter at the start of every period (:meth:`SharedState.estop_requests`), so no command
   queue delays an e-stop and no argument can refuse one;
6. the loop's **liveness stamp**: the monotonic time [ns] of its latest publish, so a reader
   tells a dead or frozen loop from a quiet one (:meth:`SharedState.loop_age`).

The control process creates the block (:meth:`SharedState.create`) and writes one record a
cycle (:meth:`SharedState.publish`, about 2 µs); any number of readers attach by name,
also after a restart. Ordering: the seqlock relies on stores and loads not being reordered
with each other, which x86-64 guarantees (each numpy store/copy is a separate C call).
"""

from __future__ import annotations

import os
import re
import struct
import time
import zlib
from collections.abc import Mapping
from multiprocessing import resource_tracker, shared_memory
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from server.errors import SharedStateError

__all__ = ["DEFAULT_CAPACITY", "DEFAULT_NAME", "ESTOP_CAUSE_BYTES", "ESTOP_DTYPE", "FIELD_UNITS", "HEARTBEAT_DTYPE",
           "LAYOUT_VERSION", "NAME_RULE", "RECORD_DTYPE", "RingReader", "SharedState", "check_name", "layout_hash",
           "pid_alive"]

DEFAULT_NAME = "prs3_state"
NAME_RULE = "1 to 30 characters from A-Z, a-z, 0-9 and _"
"""What a shared-state name may be (it names the command socket too, whose path is short)."""
_NAME = re.compile(r"[A-Za-z0-9_]{1,30}")


def check_name(name: object) -> str:
    """``name`` if it follows :data:`NAME_RULE`, else a SharedStateError naming it and the rule."""
    if not isinstance(name, str) or _NAME.fullmatch(name) is None:
        raise SharedStateError(f"shared-state name {name!r} must be {NAME_RULE}")
    return name

DEFAULT_CAPACITY = 1 << 15
"""History records kept: 32.8 s at 1 kHz (about 7 MB)."""
LAYOUT_VERSION = 2

_V3 = (3,)
RECORD_DTYPE = np.dtype([
    ("index", "<u8"),          # sample number since the loop started
    ("t", "<f8"),              # loop time of the cycle [s]
    ("period", "<f8"),         # measured period [s]
    ("compute", "<f8"),        # compute time of the cycle [s]
    ("late", "<f8"),           # wake-up lateness against the deadline [s]
    ("slider_ref", "<f8", _V3),  # slider references [m]
    ("pose_ref", "<f8", _V3),  # pose reference heave [m], roll, pitch [rad]
    ("sliders", "<f8", _V3),   # measured slider heights [m]
    ("slider_velocity", "<f8", _V3),  # estimated slider velocities [m/s]
    ("pose", "<f8", _V3),      # measured pose (FK) heave [m], roll, pitch [rad]
    ("forces", "<f8", _V3),    # controller forces [N]
    ("volts", "<f8", _V3),     # volts sent to the DAC [V]
    ("overruns", "<u4"),       # overruns since the loop started
    ("controller", "<i2"),     # controller id (the run's metadata names them)
    ("state", "<i1"),          # SafetyState.code
    ("flags", "<u1"),          # bit 0..2: slider i saturated; bit 7: late cycle
])
"""One control cycle: the snapshot and every history record (defined here only)."""

FIELD_UNITS: dict[str, str] = {
    "index": "", "t": "s", "period": "s", "compute": "s", "late": "s", "slider_ref": "m",
    "pose_ref": "m,rad,rad", "sliders": "m", "slider_velocity": "m/s", "pose": "m,rad,rad", "forces": "N",
    "volts": "V", "overruns": "", "controller": "", "state": "", "flags": "",
}
"""Unit of every record field (for run files and the console)."""

HEARTBEAT_DTYPE = np.dtype([("t", "<f8"), ("count", "<u8"), ("pid", "<u8")])
ESTOP_CAUSE_BYTES = 96
"""Longest e-stop cause kept (UTF-8 bytes; a longer one is cut, never refused)."""
ESTOP_DTYPE = np.dtype([("count", "<u8"), ("pid", "<u8"), ("t", "<f8"), ("cause", f"S{ESTOP_CAUSE_BYTES}")])

_STRUCT_CODES = {"<u8": "Q", "<f8": "d", "<u4": "I", "<i2": "h", "<i1": "b", "|i1": "b", "<u1": "B", "|u1": "B"}
_MAGIC = b"PRS3SHM\0"
_HEADER = struct.Struct("<8sIIQQdQ")  # magic, version, record size, capacity, layout hash, created, pid
_SEQ_AT, _SNAP_AT, _HB_AT, _WIDX_AT, _STAMP_AT, _ESTOP_AT, _RING_AT = 64, 128, 384, 448, 456, 512, 640


def _struct_format(dtype: np.dtype) -> str:
    parts = []
    fields: Mapping[str, tuple[Any, ...]] = dtype.fields or {}
    for name in dtype.names or ():
        sub = fields[name][0]
        base, shape = (sub.subdtype if sub.subdtype else (sub, ()))
        count = int(np.prod(shape)) if shape else 1
        parts.append(f"{count if count > 1 else ''}{_STRUCT_CODES[base.str]}")
    return "<" + "".join(parts)


def layout_hash() -> int:
    """Fingerprint of the record and heartbeat layouts (attach refuses another one)."""
    text = repr(RECORD_DTYPE.descr) + repr(HEARTBEAT_DTYPE.descr) + repr(ESTOP_DTYPE.descr) + repr(
        (_SEQ_AT, _SNAP_AT, _HB_AT, _WIDX_AT, _STAMP_AT, _ESTOP_AT, _RING_AT))
    return zlib.crc32(text.encode())


_RECORD = struct.Struct(_struct_format(RECORD_DTYPE))
if _RECORD.size != RECORD_DTYPE.itemsize or RECORD_DTYPE.itemsize % 8 or _SNAP_AT + RECORD_DTYPE.itemsize > _HB_AT:
    raise SharedStateError("RECORD_DTYPE and its struct layout disagree")  # pragma: no cover


def _items(x: Any) -> Any:
    # Unpacking a numpy array makes a numpy scalar per item (~10x a float); tolist() does not.
    return x.tolist() if isinstance(x, np.ndarray) else x


def _open_untracked(name: str) -> shared_memory.SharedMemory:
    """Attach without registering with the resource tracker.

    Before Python 3.13 every attach registers the block, and the tracker unlinks it when the
    attaching process exits (bpo-39959): a front end that exits would destroy the loop's block.
    """
    try:
        # typeshed knows ``track`` only from Python 3.13 on (mypy checks against 3.11)
        return shared_memory.SharedMemory(name, track=False)  # type: ignore[call-arg]
    except TypeError:
        pass
    register = resource_tracker.register
    resource_tracker.register = lambda *args, **kwargs: None
    try:
        return shared_memory.SharedMemory(name)
    finally:
        resource_tracker.register = register


def _buffer(shm: shared_memory.SharedMemory) -> memoryview:
    """The block's bytes (typeshed types ``SharedMemory.buf`` as optional: None once closed)."""
    buf = shm.buf
    if buf is None:
        raise SharedStateError(f"shared block {shm.name!r} is closed")
    return buf


def _header_pid(shm: shared_memory.SharedMemory) -> int | None:
    """The creator's pid in a prs3 block's header (None: not a prs3 block)."""
    if shm.size < _HEADER.size:
        return None
    magic, *_, pid = _HEADER.unpack_from(_buffer(shm), 0)
    return int(pid) if magic == _MAGIC else None


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (another user's process counts as existing)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: it lives
        return True
    return True


class SharedState:
    """The shared block; use :meth:`create` (control process) or :meth:`attach` (readers)."""

    def __init__(self, shm: shared_memory.SharedMemory, *, owner: bool) -> None:
        self._shm: shared_memory.SharedMemory | None = shm
        self.owner = owner
        self.name = shm.name
        buf = _buffer(shm)
        _, _, _, capacity, _, created, pid = _HEADER.unpack_from(buf, 0)  # magic etc. checked by attach
        self.capacity = int(capacity)
        self.created = created
        self.owner_pid = int(pid)
        self._buf = buf
        self._seq = np.ndarray((1,), "<u8", buf, _SEQ_AT)
        self._snap = np.ndarray((1,), RECORD_DTYPE, buf, _SNAP_AT)
        self._hb = np.ndarray((1,), HEARTBEAT_DTYPE, buf, _HB_AT)
        self._widx = np.ndarray((1,), "<u8", buf, _WIDX_AT)
        self._ring = np.ndarray((self.capacity,), RECORD_DTYPE, buf, _RING_AT)
        self._size = RECORD_DTYPE.itemsize
        # Word views for the writer's hot path (a memoryview item store is ~10x cheaper than numpy's).
        self._seq_word = buf[_SEQ_AT:_SEQ_AT + 8].cast("Q")
        self._widx_word = buf[_WIDX_AT:_WIDX_AT + 8].cast("Q")
        self._stamp_word = buf[_STAMP_AT:_STAMP_AT + 8].cast("Q")
        self._estop = np.ndarray((1,), ESTOP_DTYPE, buf, _ESTOP_AT)
        self._estop_word = buf[_ESTOP_AT:_ESTOP_AT + 8].cast("Q")

    # -- lifetime ----------------------------------------------------------------------------
    @classmethod
    def create(cls, name: str = DEFAULT_NAME, *, capacity: int = DEFAULT_CAPACITY,
               replace: bool = False) -> SharedState:
        """Create the block (control process). ``replace`` unlinks a stale block of that name first.

        Raises:
            SharedStateError: the name is taken (another loop runs) and ``replace`` is False.
        """
        check_name(name)
        if capacity < 2:
            raise SharedStateError(f"capacity must be >= 2 records, got {capacity}")
        size = _RING_AT + capacity * RECORD_DTYPE.itemsize
        if replace:
            try:
                stale = _open_untracked(name)
            except FileNotFoundError:
                pass
            else:
                pid = _header_pid(stale)
                if pid is not None and pid != os.getpid() and pid_alive(pid):
                    stale.close()
                    raise SharedStateError(f"loop {name!r} already runs as pid {pid}: its shared state is not "
                                           "stale and is not replaced")
                stale.close()
                stale.unlink()
        try:
            shm = shared_memory.SharedMemory(name, create=True, size=size)
        except FileExistsError:
            raise SharedStateError(f"shared state {name!r} exists: another control loop runs "
                                   f"(or a crashed one left it; create(..., replace=True))") from None
        buf = _buffer(shm)
        buf[:_RING_AT] = bytes(_RING_AT)
        _HEADER.pack_into(buf, 0, _MAGIC, LAYOUT_VERSION, RECORD_DTYPE.itemsize, capacity, layout_hash(),
                          time.time(), os.getpid())
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str = DEFAULT_NAME) -> SharedState:
        """Attach to a running loop's block by name and check its layout.

        Raises:
            SharedStateError: no such block, or not a prs3 block of this layout.
        """
        check_name(name)
        try:
            shm = _open_untracked(name)
        except FileNotFoundError:
            raise SharedStateError(f"no shared state {name!r}: is the control loop running?") from None
        try:
            cls._validate(shm)
        except SharedStateError:
            shm.close()
            raise
        return cls(shm, owner=False)

    @staticmethod
    def _validate(shm: shared_memory.SharedMemory) -> None:
        if shm.size < _RING_AT:
            raise SharedStateError(f"shared block {shm.name!r} is {shm.size} bytes: not a prs3 state block")
        magic, version, size, capacity, lhash, _, _ = _HEADER.unpack_from(_buffer(shm), 0)
        if magic != _MAGIC:
            raise SharedStateError(f"shared block {shm.name!r} is not a prs3 state block (magic {magic!r})")
        if version != LAYOUT_VERSION or size != RECORD_DTYPE.itemsize or lhash != layout_hash():
            raise SharedStateError(f"shared block {shm.name!r} has layout version {version} (record {size} bytes, "
                                   f"hash {lhash:#x}); this prs3 expects version {LAYOUT_VERSION} "
                                   f"({RECORD_DTYPE.itemsize} bytes, hash {layout_hash():#x}): run loop and front "
                                   f"end from the same prs3")
        if shm.size < _RING_AT + capacity * size:
            raise SharedStateError(f"shared block {shm.name!r} is shorter than its {capacity} records")

    def close(self) -> None:
        """Detach (the owner also unlinks the block)."""
        if self._shm is None:
            return
        self._seq = self._snap = self._hb = self._widx = self._ring = self._estop = None  # type: ignore[assignment]
        for word in (self._seq_word, self._widx_word, self._stamp_word, self._estop_word):
            word.release()
        self._buf = None  # type: ignore[assignment]
        shm, self._shm = self._shm, None
        shm.close()
        if self.owner:
            try:
                shm.unlink()
            except FileNotFoundError:
                pass

    def __del__(self) -> None:
        # Release the views before the SharedMemory object is collected (else BufferError noise).
        try:
            self.close()
        except Exception:
            pass

    def __enter__(self) -> SharedState:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer (control process) ---------------------------------------------------------------
    @property
    def written(self) -> int:
        """Records written since the block was created."""
        return self._widx_word[0]

    def publish(self, *, t: float, period: float, compute: float, late: float, slider_ref: Any, pose_ref: Any,
                sliders: Any, slider_velocity: Any, pose: Any, forces: Any, volts: Any, overruns: int,
                controller: int, state: int, flags: int = 0) -> int:
        """Write one cycle into the ring and the snapshot; returns its index.

        3-vector arguments are any length-3 sequences (numpy arrays included), units as in
        :data:`FIELD_UNITS`.
        """
        i = self._widx_word[0]
        at = _RING_AT + (i % self.capacity) * self._size
        _RECORD.pack_into(self._buf, at, i, t, period, compute, late, *_items(slider_ref), *_items(pose_ref),
                          *_items(sliders), *_items(slider_velocity), *_items(pose), *_items(forces), *_items(volts),
                          overruns, controller, state, flags)
        self._commit(i, at)
        return i

    def publish_record(self, record: np.void | npt.NDArray[Any]) -> int:
        """Write one :data:`RECORD_DTYPE` record (its ``index`` is replaced); returns the index."""
        i = int(self._widx[0])
        slot = i % self.capacity
        self._ring[slot] = record
        self._ring["index"][slot] = i
        self._commit(i, _RING_AT + slot * self._size)
        return i

    def publish_many(self, records: npt.NDArray[Any]) -> int:
        """Write a batch of records (indices replaced); the snapshot is the last one. Returns the next index."""
        n = len(records)
        if n == 0:
            return self.written
        if n > self.capacity:
            raise SharedStateError(f"batch of {n} records exceeds the ring's capacity {self.capacity}")
        i = int(self._widx[0])
        cap = self.capacity
        first = i % cap
        head = min(n, cap - first)
        self._ring[first:first + head] = records[:head]
        self._ring[first:first + head]["index"] = np.arange(i, i + head, dtype=np.uint64)
        if head < n:
            self._ring[:n - head] = records[head:]
            self._ring[:n - head]["index"] = np.arange(i + head, i + n, dtype=np.uint64)
        last = (i + n - 1) % cap
        self._commit(i + n - 1, _RING_AT + last * self._size)
        return i + n

    def _commit(self, i: int, at: int) -> None:
        seq = self._seq_word
        s = seq[0]
        seq[0] = s + 1  # odd: snapshot being written
        buf = self._buf
        buf[_SNAP_AT:_SNAP_AT + self._size] = buf[at:at + self._size]
        seq[0] = s + 2  # even: snapshot consistent
        self._widx_word[0] = i + 1  # publish the ring record last
        self._stamp_word[0] = time.monotonic_ns()

    # -- readers ----------------------------------------------------------------------------------
    def snapshot(self, *, timeout: float = 0.1) -> np.void:
        """A consistent copy of the latest record (never torn).

        Raises:
            SharedStateError: no consistent copy within ``timeout`` [s] (a writer stuck mid-write).
        """
        seq, snap = self._seq_word, self._snap
        deadline = None
        while True:
            s1 = seq[0]
            if not s1 & 1:
                copy = snap.copy()
                if seq[0] == s1:
                    return copy[0]
            if deadline is None:
                deadline = time.monotonic() + timeout
            elif time.monotonic() > deadline:
                raise SharedStateError(f"no consistent snapshot within {timeout:g} s: writer stuck mid-write")

    def beat(self, now: float | None = None) -> None:
        """Front end: stamp the heartbeat with the monotonic clock [s]."""
        hb = self._hb
        hb["t"][0] = time.monotonic() if now is None else now
        hb["pid"][0] = os.getpid()
        hb["count"][0] += 1

    def heartbeat(self) -> tuple[float, int]:
        """(time of the last beat [s, monotonic], number of beats); (0.0, 0) before the first."""
        hb = self._hb
        return float(hb["t"][0]), int(hb["count"][0])

    def beat_count(self) -> int:
        """Beats so far (the loop compares it every period: cheaper than :meth:`heartbeat`)."""
        return int(self._hb["count"][0])

    def prefault(self) -> None:
        """Touch every page of the history ring now (the owner, before the loop starts).

        Otherwise the ring's pages become resident one by one as the writer first reaches them
        (capacity x record size, 7 MB by default): page faults inside the loop's periods and a
        resident size that climbs for the first capacity x T seconds of a run. The ring is all
        zeros yet: no reader is misled.
        """
        if not self.owner:
            raise SharedStateError(f"only the loop that created {self.name!r} may prefault its ring")
        self._ring.view(np.uint8)[:] = 0

    def heartbeat_age(self, now: float | None = None) -> float:
        """Seconds since the last beat (inf before the first)."""
        t, count = self.heartbeat()
        if count == 0:
            return float("inf")
        return (time.monotonic() if now is None else now) - t

    def loop_age(self, now_ns: int | None = None) -> float:
        """Seconds since the loop last published (inf before its first publish).

        A running loop publishes every period; an age of many periods means it is frozen or
        dead, whatever its last snapshot says.
        """
        stamp = self._stamp_word[0]
        if stamp == 0:
            return float("inf")
        return ((time.monotonic_ns() if now_ns is None else now_ns) - stamp) * 1e-9

    # -- e-stop word (any process) ----------------------------------------------------------------
    def request_estop(self, cause: object = "operator") -> int:
        """Request an emergency stop; the loop latches it at the start of its next period.

        Never refused: any ``cause`` is turned into text (``""`` or ``None`` become
        ``"operator"``) and cut to :data:`ESTOP_CAUSE_BYTES` UTF-8 bytes. Returns the request
        count after this one.
        """
        text = "operator" if cause is None or cause == "" else str(cause)
        raw = text.encode("utf-8", "replace")[:ESTOP_CAUSE_BYTES]
        slot = self._estop
        slot["cause"][0] = raw
        slot["pid"][0] = os.getpid()
        slot["t"][0] = time.monotonic()
        word = self._estop_word
        count = word[0] + 1
        word[0] = count  # last: the loop sees the cause written before the count moves
        return count

    def estop_requests(self) -> int:
        """How many e-stops were requested through the word (the loop compares it every period)."""
        return self._estop_word[0]

    def estop_cause(self) -> str:
        """The cause of the latest e-stop request ("" before the first)."""
        return bytes(self._estop["cause"][0]).decode("utf-8", "replace")

    def reader(self, start: Literal["oldest", "latest"] | int = "latest") -> RingReader:
        """A :class:`RingReader` from the oldest record still held, the next one written, or an index."""
        return RingReader(self, start=start)


class RingReader:
    """Copies every history record it has not seen; counts what the writer overwrote first.

    The ring holds ``capacity`` records, but the slot being written is never trusted, so a
    reader loses nothing while it stays less than ``capacity − 1`` records behind.
    """

    def __init__(self, state: SharedState, *, start: Literal["oldest", "latest"] | int = "latest") -> None:
        """``start``: ``"oldest"`` record still held, ``"latest"`` (the next one written), or
        an index (e.g. where a killed recorder stopped): records before the oldest one held
        count as lost at the first :meth:`drain`.

        Raises:
            SharedStateError: an index beyond the records written so far.
        """
        self._state = state
        written = state.written
        if isinstance(start, (int, np.integer)) and not isinstance(start, bool):
            if not 0 <= start <= written:
                raise SharedStateError(f"reader start index {start} must be in [0, {written}] "
                                       f"(records written by loop {state.name!r})")
            self.next = int(start)
        elif start == "oldest":
            self.next = max(0, written - state.capacity + 1)
        elif start == "latest":
            self.next = written
        else:
            raise SharedStateError(f"reader start must be 'oldest', 'latest' or an index, got {start!r}")
        """Index of the next record to read."""
        self.lost = 0
        """Records overwritten before they were read."""
        self.read = 0
        """Records handed out."""

    @property
    def behind(self) -> int:
        """Records written but not read yet."""
        return self._state.written - self.next

    def drain(self, max_records: int | None = None) -> npt.NDArray[Any]:
        """Copy the unread records (at most ``max_records``), oldest first."""
        st = self._state
        cap, ring = st.capacity, st._ring
        w = st.written
        start = self.next
        if w - start > cap - 1:
            self.lost += w - start - (cap - 1)
            start = w - (cap - 1)
        n = w - start if max_records is None else min(w - start, max_records)
        a, b = start % cap, (start + n) % cap
        if n == 0:
            out = ring[:0].copy()
        elif a < b:
            out = ring[a:b].copy()
        else:
            out = np.concatenate((ring[a:], ring[:b]))
        valid_from = st.written - cap + 1  # the slot being written now may be torn
        if start < valid_from:
            drop = min(valid_from - start, n)
            self.lost += drop
            out = out[drop:]
        self.next = start + n
        self.read += len(out)
        return out
