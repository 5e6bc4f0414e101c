"""Ask the OS for real-time treatment: SCHED_FIFO, CPU affinity, locked memory, no GC pauses.

Each request may be refused (no CAP_SYS_NICE, a container, a one-CPU machine); each outcome
is reported in one log line and the loop runs regardless.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import sys
from dataclasses import dataclass

__all__ = ["RealtimeReport", "configure_realtime", "disable_transparent_hugepages", "numba_cache_counts",
           "release_code_pages", "resident_memory"]

log = logging.getLogger("prs3.realtime")

_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4
_EINVAL = 22
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_PR_SET_THP_DISABLE = 41
_MADV_DONTNEED = 4
MMAP_THRESHOLD = 128 * 1024
"""Blocks at least this large [bytes] get their own mapping, returned to the OS when freed."""


@dataclass(frozen=True)
class RealtimeReport:
    """What the OS granted: each field True when granted, with the reason when not."""

    fifo: bool
    affinity: bool
    memory_locked: bool
    gc_disabled: bool
    notes: tuple[str, ...]


def configure_realtime(*, priority: int = 80, cpu: int | None = None, lock_memory: bool = True,
                       disable_gc: bool = True) -> RealtimeReport:
    """Apply the real-time settings to the calling process.

    Args:
        priority: SCHED_FIFO priority (1–99).
        cpu: CPU to pin to; ``None``: the last CPU, leaving CPU 0 to the front end.
        lock_memory: mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT): every page the process
            has touched, or touches later, stays in RAM, so no page is swapped out under the
            loop. MCL_ONFAULT (Linux >= 4.4) locks pages as they are touched instead of
            populating every mapping: without it the kernel faults in every page of every
            mapped library (numba's LLVM alone is hundreds of MB) and resident memory more
            than doubles. Where the kernel refuses the flag (EINVAL), plain
            MCL_CURRENT | MCL_FUTURE is used, and the report says so. The loop touches its
            working set (warm-up, a prefaulted history ring) before the deadlines start.
        disable_gc: gc.freeze() then gc.disable(): the loop's steady state allocates only
            short-lived objects that reference counting frees; a collector pass would be a
            multi-millisecond pause.
    """
    notes: list[str] = []
    fifo = affinity = locked = False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        fifo = True
        notes.append(f"SCHED_FIFO priority {priority}")
    except (PermissionError, OSError, AttributeError) as exc:
        notes.append(f"SCHED_FIFO refused ({exc}); running under the default scheduler")
    try:
        cpus = sorted(os.sched_getaffinity(0))
        target = cpus[-1] if cpu is None else cpu
        if len(cpus) > 1 or cpu is not None:
            os.sched_setaffinity(0, {target})
            affinity = True
            notes.append(f"pinned to CPU {target}")
        else:
            notes.append("one CPU available; not pinned")
    except (OSError, AttributeError, ValueError) as exc:
        notes.append(f"CPU affinity refused ({exc})")
    if lock_memory:
        libc_name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(libc_name, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0:
                locked = True
                notes.append("memory locked as touched (mlockall MCL_CURRENT|MCL_FUTURE|MCL_ONFAULT)")
            elif ctypes.get_errno() == _EINVAL and libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
                locked = True
                notes.append("memory locked (mlockall MCL_CURRENT|MCL_FUTURE; MCL_ONFAULT refused by this "
                             "kernel: every mapped page is resident)")
            else:
                notes.append(f"mlockall refused (errno {ctypes.get_errno()})")
        except OSError as exc:
            notes.append(f"mlockall unavailable ({exc})")
    if lock_memory:
        # glibc raises its mmap threshold each time a large block is freed, so that later large
        # blocks (a trajectory's arrays, the pickle it came in) land in the heap, whose top is
        # kept: resident memory creeps up to a few times the largest trajectory and stays there.
        # Fixed thresholds give each large block its own mapping, unmapped when it is freed.
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            if libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) and libc.mallopt(_M_TRIM_THRESHOLD, 2 * MMAP_THRESHOLD):
                notes.append(f"malloc: blocks >= {MMAP_THRESHOLD // 1024} KiB mapped on their own and unmapped "
                             "when freed")
        except (OSError, AttributeError):
            pass
    if disable_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        notes.append("garbage collector frozen and disabled")
    for n in notes:
        log.info("realtime: %s", n)
    return RealtimeReport(fifo, affinity, locked, disable_gc, tuple(notes))


def disable_transparent_hugepages() -> bool:
    """prctl(PR_SET_THP_DISABLE): this process's anonymous memory uses 4 KiB pages only.

    Where the system's transparent huge pages are ``always``, every touched 2 MiB stretch of
    heap, thread arena or Python arena becomes resident whole (tens of MB more for the
    loop), and khugepaged's compaction adds latency. Call it first thing in a new process,
    before the big imports allocate. Returns False where the kernel refuses (logged).
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if libc.prctl(_PR_SET_THP_DISABLE, 1, 0, 0, 0) == 0:
            return True
        log.info("realtime: transparent huge pages left on (prctl errno %d)", ctypes.get_errno())
    except (OSError, AttributeError) as exc:
        log.info("realtime: transparent huge pages left on (%s)", exc)
    return False


def resident_memory(pid: int | None = None) -> dict[str, float]:
    """Resident memory [MB] of this process (or ``pid``): ``rss`` = ``anon`` + ``file`` + ``shmem``
    (NaN without /proc, or once the process is gone)."""
    keys = {"VmRSS:": "rss", "RssAnon:": "anon", "RssFile:": "file", "RssShmem:": "shmem"}
    out = dict.fromkeys(keys.values(), float("nan"))
    try:
        with open(f"/proc/{'self' if pid is None else int(pid)}/status") as f:
            for line in f:
                key = keys.get(line.split(":", 1)[0] + ":")
                if key is not None:
                    out[key] = int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return out


_DISPATCHERS: tuple[int, list] = (-1, [])


def numba_cache_counts() -> tuple[int, int]:
    """(kernels loaded from numba's disk cache, kernels compiled) in this process so far.

    Counts the dispatchers of the ``server`` package (found once per change of the set of
    imported modules, so that calling it between control periods stays cheap).
    """
    global _DISPATCHERS
    try:
        from numba.core.registry import CPUDispatcher
    except ImportError:  # pragma: no cover - numba is a dependency
        return 0, 0
    if _DISPATCHERS[0] != len(sys.modules):
        found = {id(value): value for name, module in list(sys.modules.items())
                 if name.startswith("server.") and module is not None
                 for value in list(vars(module).values()) if isinstance(value, CPUDispatcher)}
        _DISPATCHERS = (len(sys.modules), list(found.values()))
    hits = compiled = 0
    for dispatcher in _DISPATCHERS[1]:
        stats = dispatcher.stats
        hits += sum(stats.cache_hits.values())
        compiled += sum(stats.cache_misses.values())
    return hits, compiled


def release_code_pages() -> float:
    """Unmap this process's resident read-only library pages; returns the memory freed [MB].

    Start-up runs code the control loop never runs again: above all LLVM, which numba uses
    to link its cached kernels (tens of MB of its code and tables become resident). How much
    of a library stays mapped after that depends on the page cache, not on us: a library
    installed a minute ago is cached whole and every fault maps its neighbours too (seen:
    LLVM 69 MB resident from an older install, 108 MB from a fresh one). This drops, with
    ``madvise(MADV_DONTNEED)``, every file-backed read-only mapping (``r-xp``, ``r--p``) that
    holds no page of its own (smaps ``Anonymous: 0``; a relocated RELRO segment does, and is
    kept): such pages were never written, stay in the page cache, and whatever the loop runs
    afterwards faults back in at once (a minor fault, no disk read). Call it after start-up,
    then run a warm-up pass, then ``mlockall``. Data and anonymous mappings are left alone.
    Returns 0.0 where /proc or madvise is missing.
    """
    before = resident_memory()["rss"]
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        libc.madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
        with open("/proc/self/smaps") as f:
            lines = f.read().splitlines()
    except (OSError, AttributeError):
        return 0.0
    candidates: list[tuple[int, int]] = []
    span: tuple[int, int] | None = None
    for line in lines:
        parts = line.split(maxsplit=5)
        if parts and not parts[0].endswith(":"):  # a mapping's header line
            readonly = len(parts) == 6 and parts[1] in ("r-xp", "r--p") and parts[5].startswith("/")
            span = tuple(int(x, 16) for x in parts[0].split("-")) if readonly else None  # type: ignore[assignment]
        elif span is not None and parts[0] == "Anonymous:":
            if int(parts[1]) == 0:
                candidates.append(span)
            span = None
    for start, end in candidates:
        libc.madvise(start, end - start, _MADV_DONTNEED)
    return max(0.0, before - resident_memory()["rss"])
