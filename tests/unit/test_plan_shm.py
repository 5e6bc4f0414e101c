"""Plans through shared memory: exact copies, header and size checked first, chunked checks that see every pair."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest

from server.control.link.plan_shm import (
    HEADER_SIZE,
    MAGIC,
    PlanChunk,
    check_plan_name,
    read_plan,
    write_plan,
)
from server.control.trajectories import PointToPoint, plan
from server.errors import CommandError
from server.model import load_robot

ROBOT = load_robot()
JOINT = plan(ROBOT, PointToPoint((0.45, 0.0, 0.0), (0.47, 0.03, -0.02), 1.5), period=1e-3)
SHM = Path("/dev/shm")


def accept(chunk: PlanChunk) -> str:
    return ""


def test_a_plan_comes_back_equal_and_read_only_and_the_segment_is_removed():
    """Every array of the plan is copied exactly, read-only, and the segment is unlinked once read."""
    segment = write_plan(JOINT)
    assert (SHM / segment.name).exists() and (os.stat(SHM / segment.name).st_mode & 0o777) == 0o600
    copy = read_plan(segment.name, check=accept, chunk=100)
    assert not (SHM / segment.name).exists()
    for a, b in ((copy.position, JOINT.position), (copy.velocity, JOINT.velocity),
                 (copy.acceleration, JOINT.acceleration), (copy.task.pose, JOINT.task.pose),
                 (copy.task.rate, JOINT.task.rate), (copy.task.accel, JOINT.task.accel)):
        assert np.array_equal(a, b) and not a.flags.writeable
    assert copy.period == JOINT.period and np.allclose(copy.t, JOINT.t, rtol=0, atol=1e-12)
    segment.close()  # already gone: no error


def test_chunks_overlap_so_every_consecutive_pair_and_triple_is_checked():
    """The check sees every sample, and every pair (k, k+1) and triple inside one chunk."""
    seen: set[int] = set()
    pairs: set[int] = set()
    triples: set[int] = set()

    def record(chunk: PlanChunk) -> str:
        k = np.arange(chunk.offset, chunk.offset + len(chunk.position))
        seen.update(k.tolist())
        pairs.update(k[:-1].tolist())
        triples.update(k[:-2].tolist())
        return ""

    with write_plan(JOINT) as segment:
        read_plan(segment.name, check=record, chunk=64)
    n = len(JOINT)
    assert seen == set(range(n)) and pairs == set(range(n - 1)) and triples == set(range(n - 2))


def test_a_failed_check_names_the_sample_range():
    """The check's reason comes back with the samples of the chunk that failed."""
    def refuse_late(chunk: PlanChunk) -> str:
        return "too fast" if chunk.offset + len(chunk.position) > 1000 else ""

    with write_plan(JOINT) as segment, pytest.raises(CommandError, match=r"samples \d+\.\.\d+ of 1501: too fast"):
        read_plan(segment.name, check=refuse_late, chunk=256)


def _forge(name: str, header: bytes, size: int) -> None:
    fd = os.open(SHM / name, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.ftruncate(fd, size)
        os.pwrite(fd, header, 0)
    finally:
        os.close(fd)


@pytest.mark.parametrize(("header", "size", "message"), [
    (struct.pack("<8sIIQdI", b"NOTAPLAN", 1, 6, 10, 1e-3, 1), 2000, "not a prs3 plan"),
    (struct.pack("<8sIIQdI", MAGIC, 1, 6, 10**9, 1e-3, 1), 2000, "declares 1000000000 samples"),
    (struct.pack("<8sIIQdI", MAGIC, 1, 6, 100, 1e-3, 1), HEADER_SIZE + 100, "hold fewer than"),
    (struct.pack("<8sIIQdI", MAGIC, 1, 6, 10, float("nan"), 1), 2000, "period must be"),
    (struct.pack("<8sIIQdI", MAGIC, 1, 4, 10, 1e-3, 1), 2000, "expected 6 of <f8"),
    (b"", 10, "less than its 64-byte header"),
])
def test_bad_headers_and_sizes_are_refused_before_any_sample_is_read(header, size, message):
    """A foreign magic, too many samples, a short segment, a NaN period or another shape is refused by name."""
    name = f"prs3_plan_{os.urandom(8).hex()}"
    _forge(name, header, size)
    try:
        with pytest.raises(CommandError, match=message):
            read_plan(name, check=accept)
    finally:
        (SHM / name).unlink(missing_ok=True)


def test_names_other_than_plan_segments_are_refused():
    """Only prs3_plan_<hex> names are opened (not the loop's own state block, not a path)."""
    for bad in ("prs3_state", "../etc/passwd", "prs3_plan_XYZ", "", 5):
        with pytest.raises(CommandError, match="prs3_plan_"):
            check_plan_name(bad)
    with pytest.raises(CommandError, match="no shared-memory segment"):
        read_plan("prs3_plan_00000000", check=accept)


@pytest.mark.skipif(os.getuid() != 0, reason="changing a file's owner needs root")
def test_a_segment_of_another_user_is_refused():
    """A segment owned by another uid is refused and left in place."""
    with write_plan(JOINT) as segment:
        os.chown(SHM / segment.name, 65534, 65534)
        with pytest.raises(CommandError, match="owned by uid 65534"):
            read_plan(segment.name, check=accept)
        assert (SHM / segment.name).exists()


def test_the_reader_cap_on_samples_is_enforced_on_the_header():
    """A plan longer than the reader's max_samples is refused before it is copied."""
    with write_plan(JOINT) as segment, pytest.raises(CommandError, match="a plan holds 2 to 100 samples"):
        read_plan(segment.name, check=accept, max_samples=100)
