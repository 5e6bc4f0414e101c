"""The loop process reports its start-up steps to the starter (LoopClient.start(on_progress=...))."""

from __future__ import annotations

from uuid import uuid4

from server.control.link.client import LoopClient
from server.control.link.launcher import StartupProgress
from server.control.link.options import LoopOptions
from server.control.registry import available_controllers


def test_startup_reports_every_step_in_order() -> None:
    """Steps arrive in order, one per law among them, with a fixed total, before start returns."""
    seen: list[StartupProgress] = []
    client = LoopClient.start(LoopOptions(name=f"t_{uuid4().hex[:8]}", realtime=False), on_progress=seen.append)
    try:
        assert client.status().state is not None
    finally:
        client.stop()
    assert seen, "no start-up step reported"
    totals = {step.total for step in seen}
    assert len(totals) == 1
    total = totals.pop()
    dones = [step.done for step in seen]
    assert dones == sorted(dones) and dones[0] == 0 and dones[-1] == total - 1
    assert sorted({step.done for step in seen}) == list(range(total))  # no step skipped
    laws = [step.message for step in seen if step.stage == "law"]
    assert len(set(laws)) == len(available_controllers())
    assert {"robot", "plant", "loop", "realtime"} <= {step.stage for step in seen}
