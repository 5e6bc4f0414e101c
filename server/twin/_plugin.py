"""The Dask worker plugin that pins a twin worker's threads to the twin CPUs (imported with Dask only)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["PinWorker"]


class PinWorker(WorkerPlugin):
    """At a worker's start (and restart): every thread of its process onto ``cpus``."""

    name = "prs3-pin-cpus"

    def __init__(self, cpus: Sequence[int]) -> None:
        self.cpus = list(cpus)

    def setup(self, worker: Any) -> None:
        from server.twin.engine import pin

        pin(self.cpus, every_thread=True)
