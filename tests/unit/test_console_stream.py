"""The stream hub: sample frames from shared memory, bounded per-client queues (server.console.stream)."""

from __future__ import annotations

import asyncio
import json

import numpy as np

from server.console.stream import StreamHub, sample_frame
from server.control.link.shm import RECORD_DTYPE
from tests._async import run_async

KEYS = {"type", "index", "t", "published", "pose", "pose_ref", "sliders", "slider_ref", "errors", "velocity", "volts",
        "state", "controller", "flags", "saturated", "late_cycle"}


def _record(index: int) -> np.void:
    rec = np.zeros(1, RECORD_DTYPE)[0]
    rec["index"], rec["t"] = index, index * 1e-3
    rec["sliders"], rec["slider_ref"] = (0.2, 0.3, 0.4), (0.1, 0.1, 0.1)
    rec["state"], rec["controller"], rec["flags"] = 2, 1, 1 | 128
    return rec


class FakeState:
    """Shared state whose snapshot advances by one record per read."""

    def __init__(self) -> None:
        self.index = 0

    def loop_age(self) -> float:
        return 0.002

    def snapshot(self) -> np.void:
        self.index += 1
        return _record(self.index)


class FakeSource:
    def __init__(self) -> None:
        self.client = type("Client", (), {"state": FakeState()})()

    def controller_names(self) -> tuple[str, ...]:
        return ("pd-g", "pid")


def test_sample_frame_has_the_contract_keys():
    """A record becomes the contract's sample frame: errors = sliders - ref, names decoded, flags split."""
    frame = sample_frame(_record(7), 123.0, ("pd-g", "pid"))
    assert set(frame) == KEYS and frame["index"] == 7 and frame["published"] == 123.0
    assert np.allclose(frame["errors"], [0.1, 0.2, 0.3])
    assert frame["state"] == "ready" and frame["controller"] == "pid"
    assert frame["saturated"] == [True, False, False] and frame["late_cycle"] is True
    json.dumps(frame, allow_nan=False)


def test_hub_delivers_and_a_slow_client_keeps_only_the_newest():
    """Frames reach every client; a client that never reads keeps a bounded queue of the newest frames."""

    async def scenario() -> tuple[list[dict], list[dict]]:
        hub = StreamHub(FakeSource(), lambda: {"phase": "ready"}, rate=200.0, queue_frames=4)
        fast, slow = hub.subscribe(), hub.subscribe()
        hub.start(asyncio.get_running_loop())
        got = [json.loads(await asyncio.wait_for(fast.get(), 5.0)) for _ in range(20)]
        await asyncio.sleep(0.2)
        hub.close()
        await asyncio.sleep(0.05)
        kept = [json.loads(slow.get_nowait()) for _ in range(slow.qsize())]
        return got, kept

    got, kept = run_async(scenario())
    samples = [f for f in got if f["type"] == "sample"]
    assert samples and any(f["type"] == "status" for f in got)
    assert len(kept) == 4
    newest = max(f["index"] for f in kept if f["type"] == "sample")
    assert newest > max(f["index"] for f in samples)
