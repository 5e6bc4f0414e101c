"""Planned trajectories through shared memory: arrays of a declared shape, never a pickle.

A front end writes a planned :class:`~server.control.trajectories.JointTrajectory` into a
new POSIX shared-memory segment (:func:`write_plan`) and sends
``RunTrajectory(plan=<segment name>)``; the loop process's command thread reads it back
(:func:`read_plan`). Segment layout (little-endian)::

    offset  0  magic b"PRS3PLAN", u32 version (1), u32 array count (6), u64 samples N,
               f8 period T [s], u32 dtype code (1: <f8), zero padding to 64 bytes
    offset 64  six (N, 3) <f8 arrays, one after the other: slider position [m], velocity
               [m/s], acceleration [m/s^2]; task pose (heave [m], roll, pitch [rad]), its
               rate [m/s, rad/s] and acceleration [m/s^2, rad/s^2]

The reader checks the header and the segment's size and owner before it reads a sample,
copies the samples into memory of its own (the sender could change the segment after the
check) in chunks, then checks the copy chunk by chunk (chunks overlap by two samples so a
derivative check sees every pair and triple), pausing between chunks: each numpy call holds
the GIL for tens of microseconds at most, so the loop's thread never waits on it longer.
The reader unlinks the segment once it has its copy; the writer unlinks it too (whichever
comes first), and a segment only ever opens read-only on the loop's side.

A peer of the same user could shrink the segment while it is mapped (the read would then
fault): that peer could as well signal the loop process, which is why the command socket
admits only the loop's own user (:mod:`server.control.link.channel`).
"""

from __future__ import annotations

import mmap
import os
import re
import stat
import struct
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple, Self

import numpy as np
import numpy.typing as npt

from server.control.trajectories import JointTrajectory, TaskSamples
from server.errors import CommandError

__all__ = ["CHUNK", "HEADER_SIZE", "MAGIC", "MAX_SAMPLES", "PlanChunk", "PlanSegment", "check_plan_name", "read_plan",
           "write_plan"]

Array = npt.NDArray[np.float64]
MAGIC = b"PRS3PLAN"
VERSION = 1
HEADER_SIZE = 64
MAX_SAMPLES = 3_600_000
"""Longest plan [samples]: one hour at 1 kHz (518 MB of samples)."""
CHUNK = 1024
"""Samples copied or checked per numpy call (96 KiB of one array)."""
_HEADER = struct.Struct("<8sIIQdI")
_ARRAYS = 6
_DTYPE_F8 = 1
_NAME = re.compile(r"prs3_plan_[0-9a-f]{8,32}")
_SHM_DIR = Path("/dev/shm")


class PlanChunk(NamedTuple):
    """Samples ``offset`` .. ``offset + len(position) - 1`` of a plan, for a check function
    (duck-compatible with what :meth:`ControlLoop.check_plan` reads of a JointTrajectory)."""

    period: float
    position: Array
    velocity: Array
    acceleration: Array
    offset: int


def check_plan_name(name: object) -> str:
    """``name`` if it is a plan segment's name (``prs3_plan_`` + 8-32 hex digits), else CommandError."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise CommandError(f"trajectory.plan must be a plan segment name prs3_plan_<8-32 hex digits>, got "
                           f"{str(name)[:80]!r}")
    return name


class PlanSegment:
    """A plan written into shared memory by the front end; :meth:`close` unlinks it."""

    def __init__(self, name: str) -> None:
        self.name = name

    def close(self) -> None:
        """Unlink the segment (if the loop has not done it already)."""
        try:
            os.unlink(_SHM_DIR / self.name)
        except FileNotFoundError:
            pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_plan(joint: JointTrajectory) -> PlanSegment:
    """Write ``joint`` into a new segment (mode 0600) and return it (front end side).

    Raises:
        CommandError: more than :data:`MAX_SAMPLES` samples or fewer than 2.
    """
    n = len(joint)
    if not 2 <= n <= MAX_SAMPLES:
        raise CommandError(f"trajectory has {n} samples; a plan holds 2 to {MAX_SAMPLES} samples")
    arrays = (joint.position, joint.velocity, joint.acceleration, joint.task.pose, joint.task.rate, joint.task.accel)
    name = f"prs3_plan_{uuid.uuid4().hex}"
    size = HEADER_SIZE + _ARRAYS * n * 24
    fd = os.open(_SHM_DIR / name, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    segment = PlanSegment(name)
    try:
        os.ftruncate(fd, size)
        with mmap.mmap(fd, size) as mm:
            mm[:_HEADER.size] = _HEADER.pack(MAGIC, VERSION, _ARRAYS, n, float(joint.period), _DTYPE_F8)
            data = np.frombuffer(mm, dtype="<f8", count=_ARRAYS * n * 3, offset=HEADER_SIZE).reshape(_ARRAYS, n, 3)
            for k, a in enumerate(arrays):
                data[k] = np.asarray(a, dtype=np.float64).reshape(n, 3)
            del data
    except BaseException:
        segment.close()
        raise
    finally:
        os.close(fd)
    return segment


def read_plan(name: str, *, check: Callable[[PlanChunk], str], max_samples: int = MAX_SAMPLES, chunk: int = CHUNK,
              pause: float = 0.0, unlink: bool = True) -> JointTrajectory:
    """Copy and check the plan in segment ``name`` (loop side, on a command thread).

    Args:
        name: the segment (``RunTrajectory.plan``).
        check: returns "" for a good chunk, else the reason (e.g. ``ControlLoop.check_plan``).
        max_samples: longest plan accepted [samples].
        chunk: samples per numpy call.
        pause: sleep between chunks [s] (0 still hands the GIL over to a waiting thread).
        unlink: remove the segment once copied.

    Raises:
        CommandError: no such segment, not ours, a bad header or size, or the check's reason
            (with the sample range).
    """
    check_plan_name(name)
    path = _SHM_DIR / name
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        raise CommandError(f"trajectory.plan: no shared-memory segment {name!r}") from None
    except OSError as exc:
        raise CommandError(f"trajectory.plan: segment {name!r} cannot be opened: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid():
            raise CommandError(f"trajectory.plan: segment {name!r} is owned by uid {st.st_uid}, not by the loop's "
                               f"user (uid {os.getuid()})")
        if st.st_size < HEADER_SIZE:
            raise CommandError(f"trajectory.plan: segment {name!r} has {st.st_size} bytes, less than its "
                               f"{HEADER_SIZE}-byte header")
        with mmap.mmap(fd, st.st_size, prot=mmap.PROT_READ) as mm:
            n, period = _header(bytes(mm[:_HEADER.size]), st.st_size, max_samples, name)
            src = np.frombuffer(mm, dtype="<f8", count=_ARRAYS * n * 3, offset=HEADER_SIZE).reshape(_ARRAYS, n, 3)
            try:
                copy = _copy(src, chunk, pause)
            finally:
                del src
    finally:
        os.close(fd)
    if unlink:
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
    _check(copy, period, check, chunk, pause)
    t = np.empty(n)
    for k0 in range(0, n, chunk):
        k1 = min(n, k0 + chunk)
        t[k0:k1] = np.arange(k0, k1) * period
        time.sleep(pause)
    for a in (t, *copy):
        a.setflags(write=False)
    return JointTrajectory(period, t, copy[0], copy[1], copy[2], TaskSamples(t, copy[3], copy[4], copy[5]))


def _header(raw: bytes, size: int, max_samples: int, name: str) -> tuple[int, float]:
    magic, version, arrays, n, period, dtype = _HEADER.unpack(raw)
    where = f"trajectory.plan {name!r}"
    if magic != MAGIC or version != VERSION:
        raise CommandError(f"{where}: not a prs3 plan segment of version {VERSION} "
                           f"(magic {magic!r}, version {version})")
    if arrays != _ARRAYS or dtype != _DTYPE_F8:
        raise CommandError(f"{where}: declares {arrays} arrays of dtype code {dtype}; "
                           f"expected {_ARRAYS} of <f8 (code 1)")
    if not 2 <= n <= max_samples:
        raise CommandError(f"{where}: declares {n} samples; a plan holds 2 to {max_samples} samples")
    if not (np.isfinite(period) and period > 0.0):
        raise CommandError(f"{where}: period must be a finite number > 0 [s], got {period!r}")
    need = HEADER_SIZE + _ARRAYS * n * 24
    if size < need:
        raise CommandError(f"{where}: {size} bytes hold fewer than the {need} bytes that {n} samples need")
    return int(n), float(period)


def _copy(src: Array, chunk: int, pause: float) -> list[Array]:
    n = src.shape[1]
    out = [np.empty((n, 3)) for _ in range(_ARRAYS)]
    for k, dst in enumerate(out):
        for k0 in range(0, n, chunk):
            k1 = min(n, k0 + chunk)
            dst[k0:k1] = src[k, k0:k1]
            time.sleep(pause)
    return out


def _check(arrays: list[Array], period: float, check: Callable[[PlanChunk], str], chunk: int, pause: float) -> None:
    n = arrays[0].shape[0]
    step = max(1, chunk - 2)  # consecutive chunks share two samples
    for k0 in range(0, max(1, n - 2), step):
        k1 = min(n, k0 + chunk)
        part = PlanChunk(period, arrays[0][k0:k1], arrays[1][k0:k1], arrays[2][k0:k1], k0)
        why = check(part)
        if why:
            raise CommandError(f"trajectory.plan samples {k0}..{k1 - 1} of {n}: {why}")
        time.sleep(pause)
