"""Recording through the real loop process: a SIGKILLed recorder resumed from the ring loses nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid

import numpy as np
import pyarrow.parquet as pq
import pytest

from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
from server.runs import part_files, read_run, record
from server.runs.schema import part_metadata


@pytest.fixture(scope="module")
def client():
    c = LoopClient.start(LoopOptions(name=f"t_{uuid.uuid4().hex[:8]}"))
    yield c
    c.stop()


def _recording_child(name: str, path: str) -> subprocess.Popen[str]:
    script = textwrap.dedent(f"""
        import time
        from server.control.link.client import LoopClient
        from server.runs import record
        client = LoopClient.attach({name!r}, heartbeat_interval=None)
        with record(client, {path!r}, {{"trajectory": "idle", "operator": "child"}}, flush_interval=0.3):
            print("recording", flush=True)
            time.sleep(600)
    """)
    return subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)


def test_sigkilled_recorder_resumed_has_no_gap(client, tmp_path):
    """Recorder SIGKILLed between flushes, resumed by another front end: every index once, 0 lost, 0 gaps."""
    path = tmp_path / "killed.parquet"
    child = _recording_child(client.name, str(path))
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "recording"
        deadline = time.monotonic() + 30
        while len(part_files(path)) < 3:
            assert time.monotonic() < deadline, "the child recorder wrote no parts"
            time.sleep(0.02)
        time.sleep(0.15)  # between two flushes: samples only in the child's memory
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    on_disk = part_metadata(pq.read_schema(part_files(path)[-1]))["last_index"]
    killed_at = client.state.written
    assert killed_at > on_disk + 1  # the loop went on past what the dead recorder had written
    with record(client, path, resume=True) as rec:
        client.wait_for(lambda s: s.index > killed_at + 300, timeout=10)
    run = read_run(path)
    idx = run["index"].astype(np.int64)
    assert run.complete and rec.lost == 0 and rec.gaps == 0 and run.summary.gaps == 0
    assert np.all(np.diff(idx) == 1) and idx[0] <= on_disk < killed_at < idx[-1]
    assert run.metadata.notes["operator"] == "child" and run.metadata.backend == "sim"
    assert os.path.exists(path) and not part_files(path)
