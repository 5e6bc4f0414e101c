"""Where twin jobs run: Dask distributed worker processes, on this machine or a cluster.

:class:`TwinEngine` sends :class:`~server.twin.job.TwinJob` s to Dask workers and gets
:class:`~server.twin.job.TwinResult` s back; the code path is the same for a local cluster
(this machine's cores) and a remote scheduler (``address="tcp://host:8786"``), so a lab that
outgrows one machine points the engine at a scheduler and nothing else changes.

Why Dask distributed and not Ray: its wheels are pure Python (no native raylet, no object
store daemon, no GCS server), a :class:`distributed.LocalCluster` of worker processes starts
in about 2 s on a 2-core machine with a small memory footprint, and the same ``Client`` API
talks to a remote scheduler that dask-jobqueue (SLURM, PBS), dask-ssh or dask-kubernetes
start, which is how labs usually get a cluster.

The local cluster: one worker process per CPU the control loop does not use, one thread
each (a twin run is single-threaded Python and numba), every worker pinned to those CPUs
(:func:`os.sched_setaffinity`, by a worker plugin for the worker's threads and again at the
start of every task), so that a sweep never competes with the real-time loop for its CPU
(the loop pins itself to the last CPU: :func:`server.control.runtime.realtime.configure_realtime`).
The scheduler and the workers listen on the loopback only and no dashboard is started.

Errors: a job's own error (a refused gain, an unreachable trajectory, a bad model file)
comes back as the same :class:`~server.errors.Prs3Error` subclass with the job's label in the
message; a worker that dies or a scheduler that cannot be reached is a :class:`Prs3Error`
(:class:`ConfigError` for an address that does not answer) saying so.

Cost, measured on the shared 2-core VM (``prs3 bench twin``): a local cluster of 2 workers
starts in 2.6-4 s; each fresh worker imports prs3 and loads the numba kernels from the disk
cache on its first job, 3.3-4 s (:meth:`warm` does it up front; about 2 s of it is matplotlib,
imported with :func:`server.experiments.output.log_records`); a result with the samples of a
3 s trajectory at 1 kHz is ~0.5 MB, a job ~0.3 MB (:meth:`map` keeps a bounded number on the
cluster).
"""

from __future__ import annotations

import contextlib
import logging
import os
import traceback
import uuid
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from server.errors import ConfigError, Prs3Error
from server.twin.job import TwinJob, TwinResult, run_twin

__all__ = ["TwinEngine", "TwinFuture", "pin", "twin_cpus"]

log = logging.getLogger("prs3.twin")

Outcome = tuple[Any, ...]
"""What a worker sends back: ("ok", TwinResult) or ("error", class name, message) or
("crash", exception type, message, traceback)."""


def twin_cpus(loop_cpu: int | None = None) -> list[int]:
    """The CPUs twin workers may use: those this process may run on, less the loop's.

    Args:
        loop_cpu: the real-time loop's CPU (None: the last CPU, where
            :func:`~server.control.runtime.realtime.configure_realtime` pins it). On a
            machine with one CPU that CPU is shared.
    """
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))
    loop = cpus[-1] if loop_cpu is None else int(loop_cpu)
    rest = [c for c in cpus if c != loop]
    return rest or cpus


def pin(cpus: Sequence[int] | None, *, every_thread: bool) -> None:
    """Pin this thread (or every thread of this process) to ``cpus``; a refusal is ignored."""
    if not cpus or not hasattr(os, "sched_setaffinity"):
        return
    target = set(cpus)
    if not every_thread:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, target)
        return
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ():
        with contextlib.suppress(OSError, ValueError):
            os.sched_setaffinity(int(tid), target)


def _execute(job: TwinJob, cpus: Sequence[int] | None) -> Outcome:
    """Run one job in a worker; errors travel back as plain values (any class unpickles)."""
    pin(cpus, every_thread=False)
    try:
        return ("ok", run_twin(job))
    except Prs3Error as exc:
        return ("error", type(exc).__name__, str(exc))
    except Exception as exc:  # a bug, or a library's error: reported with its traceback
        return ("crash", type(exc).__name__, str(exc), traceback.format_exc(limit=8))


def _warm_worker(robot_file: str | None) -> float:
    """Load the kernels in a worker (one short job); returns its wall time [s]."""
    import time

    import numpy as np

    from server.twin.job import _robot

    t0 = time.perf_counter()
    home = np.asarray(_robot(robot_file).home.sliders, dtype=np.float64)
    n = 20
    ref = np.tile(home, (n, 1))
    run_twin(TwinJob(robot_file, None, "pd-g", {}, ref, np.zeros((n, 3)), np.zeros((n, 3)),
                     _robot(robot_file).params.control.period, home, label="warm-up", keep_records=False))
    return time.perf_counter() - t0


def _raise(outcome: Outcome, label: str) -> TwinResult:
    """The result of an outcome, or its error raised as a :class:`Prs3Error`."""
    kind = outcome[0]
    if kind == "ok":
        result: TwinResult = outcome[1]
        return result
    import server.errors as errors

    where = f"twin job {label!r}" if label else "twin job"
    if kind == "error":
        _, name, message = outcome
        cls = getattr(errors, name, None)
        if not (isinstance(cls, type) and issubclass(cls, Prs3Error)):
            cls = Prs3Error
        try:
            exc = cls(f"{where}: {message}")
        except TypeError:  # a subclass with required keyword fields
            exc = Prs3Error(f"{where}: {name}: {message}")
        raise exc
    _, name, message, trace = outcome
    log.warning("%s failed on a worker:\n%s", where, trace)
    raise Prs3Error(f"{where} failed on a worker: {name}: {message}")


class TwinFuture:
    """A submitted job: :meth:`result` waits for its :class:`TwinResult` (or raises its error)."""

    def __init__(self, future: Any, job: TwinJob) -> None:
        self.future = future
        """The Dask future (its result is the worker's outcome tuple)."""
        self.job = job

    def done(self) -> bool:
        return bool(self.future.done())

    def cancel(self) -> None:
        self.future.cancel()

    def result(self, timeout: float | None = None) -> TwinResult:
        """Wait up to ``timeout`` [s] (None: for ever).

        Raises:
            Prs3Error: the job's own error (same class), a worker that died, the cluster gone.
            TimeoutError: not done within ``timeout``.
        """
        try:
            outcome = self.future.result(timeout=timeout)
        except TimeoutError:
            raise
        except Prs3Error:
            raise
        except Exception as exc:  # KilledWorker, CommClosedError, CancelledError ...
            label = self.job.label
            raise Prs3Error(f"twin job {label!r} was lost: {type(exc).__name__}: {exc} (a worker died or the "
                            "cluster went away)") from exc
        return _raise(outcome, self.job.label)


class TwinEngine:
    """Twin jobs on Dask workers: a local cluster of processes, or a scheduler's address.

    Args:
        address: a running Dask scheduler (``"tcp://host:8786"``); its workers need prs3
            installed. None: start a local cluster.
        workers: local worker processes (default: one per CPU in ``cpus``).
        cpus: CPUs the local workers are pinned to (default :func:`twin_cpus`: every CPU but
            the loop's).
        loop_cpu: the real-time loop's CPU, left to it (default: the last CPU).
        timeout: how long to wait for the scheduler or the cluster to come up [s].

    Raises:
        ConfigError: a bad worker count or CPU list, a scheduler that does not answer.
    """

    def __init__(self, *, address: str | None = None, workers: int | None = None,
                 cpus: Sequence[int] | None = None, loop_cpu: int | None = None, timeout: float = 60.0) -> None:
        from distributed import Client, LocalCluster

        self.address_given = address
        self._cluster: Any = None
        self.cpus: list[int] | None = None
        if address is not None:
            if cpus is not None or workers is not None:
                raise ConfigError("TwinEngine: workers and cpus apply to a local cluster, not to a scheduler address")
            try:
                self.client = Client(address, timeout=timeout, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise ConfigError(f"TwinEngine: Dask scheduler {address!r} does not answer within {timeout:g} s: "
                                  f"{exc}") from exc
            return
        allowed = set(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else set(range(os.cpu_count() or 1))
        chosen = twin_cpus(loop_cpu) if cpus is None else sorted({int(c) for c in cpus})
        bad = [c for c in chosen if c not in allowed]
        if not chosen or bad:
            raise ConfigError(f"TwinEngine cpus = {list(cpus or [])} must be CPUs this process may use "
                              f"({sorted(allowed)})")
        n = len(chosen) if workers is None else workers
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 256:
            raise ConfigError(f"TwinEngine workers = {workers!r} must be an integer in [1, 256]")
        self.cpus = chosen
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               scheduler_port=0, dashboard_address=None, silence_logs=logging.ERROR,
                               memory_limit=0, timeout=timeout,
                               # no dashboard; the scheduler's health/metrics HTTP server on a free loopback port
                               scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
        try:
            self.client = Client(cluster, set_as_default=False, timeout=timeout)
            from server.twin._plugin import PinWorker

            self.client.register_plugin(PinWorker(chosen), name=PinWorker.name)
        except BaseException:
            cluster.close()
            raise
        self._cluster = cluster

    # -- lifetime ---------------------------------------------------------------------------
    @property
    def address(self) -> str:
        """The scheduler's address (a local cluster's on the loopback)."""
        return str(self.client.scheduler_info().get("address", self.address_given or ""))

    @property
    def local(self) -> bool:
        """True for a local cluster this engine started."""
        return self._cluster is not None

    @property
    def workers(self) -> int:
        """Workers connected to the scheduler now."""
        return len(self.client.scheduler_info().get("workers", {}))

    def close(self) -> None:
        """Disconnect (and stop the local cluster)."""
        with contextlib.suppress(Exception):
            self.client.close()
        if self._cluster is not None:
            with contextlib.suppress(Exception):
                self._cluster.close()
            self._cluster = None

    def __enter__(self) -> TwinEngine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def warm(self, robot_file: str | None = None) -> dict[str, float]:
        """Load the kernels in every worker now (one short job each): worker -> its time [s]."""
        try:
            got = self.client.run(_warm_worker, robot_file)
        except Prs3Error:
            raise
        except Exception as exc:
            raise Prs3Error(f"twin workers could not warm up: {type(exc).__name__}: {exc}") from exc
        return {str(k): float(v) for k, v in got.items()}

    # -- jobs -------------------------------------------------------------------------------------
    def submit(self, job: TwinJob) -> TwinFuture:
        """Send one job to a worker; returns at once."""
        if not isinstance(job, TwinJob):
            raise ConfigError(f"TwinEngine.submit needs a TwinJob, got {type(job).__name__}")
        key = f"prs3-twin-{job.label or 'job'}-{uuid.uuid4().hex[:12]}"
        return TwinFuture(self.client.submit(_execute, job, self.cpus, key=key, pure=False), job)

    def run(self, job: TwinJob) -> TwinResult:
        """One job, waited for."""
        return self.submit(job).result()

    def map(self, jobs: Iterable[TwinJob], *, progress: Callable[[int, int], None] | None = None,
            window: int | None = None) -> list[TwinResult]:
        """Every job in parallel; results in the jobs' order.

        At most ``window`` jobs are on the cluster at a time (default: 4 per worker), the next
        one sent as one finishes, so that a long sweep holds a bounded number of jobs (each
        carries its trajectory: ~0.3 MB for 3 s at 1 kHz) in the scheduler's memory.

        Args:
            progress: called with (done, total) as each job finishes (and (0, total) first).

        Raises:
            Prs3Error: the first job's error (the jobs still on the cluster are cancelled).
        """
        from distributed import as_completed

        todo = list(jobs)
        total = len(todo)
        width = max(2, 4 * max(self.workers, 1)) if window is None else max(1, int(window))
        results: list[TwinResult | None] = [None] * total
        inflight: dict[str, tuple[int, TwinFuture]] = {}
        queue = iter(enumerate(todo))
        ready = as_completed(loop=self.client.loop)

        def send() -> None:
            for k, job in queue:
                twin = self.submit(job)
                inflight[twin.future.key] = (k, twin)
                ready.add(twin.future)
                return

        if progress is not None:
            progress(0, total)
        try:
            for _ in range(min(width, total)):
                send()
            for done, future in enumerate(ready, start=1):
                k, twin = inflight.pop(future.key)
                results[k] = TwinFuture(future, twin.job).result()  # raises the job's error
                send()
                if progress is not None:
                    progress(done, total)
        except BaseException:
            for _, twin in inflight.values():
                twin.cancel()
            raise
        return [r for r in results if r is not None]

    def __repr__(self) -> str:
        where = f"local cluster on CPUs {self.cpus}" if self.local else f"scheduler {self.address_given}"
        return f"TwinEngine({where}, {self.workers} workers)"

