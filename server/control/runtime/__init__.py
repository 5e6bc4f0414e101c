"""The real-time runtime: the loop, its command handlers, timing, real-time setup, the process.

- :mod:`~server.control.runtime.loop`: :class:`ControlLoop`, the per-period path.
- :mod:`~server.control.runtime.timing`: the periodic timer and the timing statistics.
- :mod:`~server.control.runtime.realtime`: SCHED_FIFO, affinity, locked memory, GC.
- :mod:`~server.control.runtime.process`: the loop as an OS process (``python -m``).
- :mod:`~server.control.runtime.runner`: offline closed-loop runs (experiments, identification).
"""

from server.control.runtime.loop import ControlLoop
from server.control.runtime.runner import RunLog, run_closed_loop

__all__ = ["ControlLoop", "RunLog", "run_closed_loop"]
