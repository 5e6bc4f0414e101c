"""The loop process's lifetime: it reports its start-up steps to its starter
(LoopClient.start(on_progress=...)) and stops once its starter is gone for good."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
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


_ORPHAN_SCRIPT = """
import os, sys
from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
client = LoopClient.start(LoopOptions(name=sys.argv[1], realtime=False, orphan_timeout=1.0))
print(client.process.pid, flush=True)
os._exit(0)  # the front end dies without a word: no stop, no park command, no close
"""


def test_a_loop_whose_starter_died_stops_by_itself() -> None:
    """A front end that dies leaves no loop running: the loop (at rest) stops after orphan_timeout,
    removing its shared state."""
    name = f"t_{uuid4().hex[:8]}"
    out = subprocess.run([sys.executable, "-c", _ORPHAN_SCRIPT, name], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 30.0
    while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not Path(f"/proc/{pid}").exists(), f"loop {pid} still runs without its starter"
    assert not Path("/dev/shm", name).exists()
