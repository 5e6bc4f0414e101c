"""The link between front ends and the control loop process.

- :mod:`~server.control.link.commands`: the commands and the loop's answers (the contract).
- :mod:`~server.control.link.status`: :class:`LoopStatus`, the loop's typed account of itself.
- :mod:`~server.control.link.sample`: :class:`Sample`, one history record as a typed value.
- :mod:`~server.control.link.schema`: pydantic adapters and the JSON schema exported to
  ``web/schema/`` (front end only: the loop process never imports pydantic).
- :mod:`~server.control.link.channel`: the command socket by name (loop and front-end side).
- :mod:`~server.control.link.wire`: the socket's frames (typed, size-capped binary; no pickle).
- :mod:`~server.control.link.plan_shm`: planned trajectories through shared memory (declared shape).
- :mod:`~server.control.link.shm`: the shared state: snapshot, full-rate history ring, heartbeat.
- :mod:`~server.control.link.options`: the settings a loop is started with.
- :mod:`~server.control.link.launcher`: starts the loop process.
- :mod:`~server.control.link.client`: :class:`LoopClient`, a front end's handle on a loop.

Nothing here imports the loop itself (:mod:`server.control.runtime`): a front end reaches it
through the socket and the shared memory only.
"""

from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
from server.control.link.shm import DEFAULT_NAME, RECORD_DTYPE, SharedState

__all__ = ["DEFAULT_NAME", "LoopClient", "LoopOptions", "RECORD_DTYPE", "SharedState"]
