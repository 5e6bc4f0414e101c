"""The digital twin: a law and its gains tried on the virtual robot before the robot feels them.

- :mod:`server.twin.job`: one twin run (:class:`TwinJob` -> :func:`run_twin` -> :class:`TwinResult`),
  the loop's control path on the loop's sim backend, optionally with a plant that differs
  from the model (:class:`Mismatch`);
- :mod:`server.twin.engine`: where jobs run (:class:`TwinEngine`: Dask worker processes on the
  cores the loop does not use, or a cluster's scheduler);
- :mod:`server.twin.sweep`: grid and random searches over a law's gains, ranked by an objective
  (:class:`SweepSpec`, :func:`run_sweep`, :class:`SweepResult`);
- :mod:`server.twin.store`: saved sweeps in the runs catalog's SQLite file.
"""

from server.twin.engine import TwinEngine, TwinFuture, twin_cpus
from server.twin.job import Mismatch, TwinJob, TwinResult, run_twin
from server.twin.sweep import OBJECTIVES, SweepResult, SweepRow, SweepSpec, run_sweep, sweep_jobs

__all__ = [
    "Mismatch",
    "OBJECTIVES",
    "SweepResult",
    "SweepRow",
    "SweepSpec",
    "TwinEngine",
    "TwinFuture",
    "TwinJob",
    "TwinResult",
    "run_sweep",
    "run_twin",
    "sweep_jobs",
    "twin_cpus",
]
