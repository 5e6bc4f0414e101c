"""The guardian process and the watchdog output, through a real loop process on the sim backend
(server.control.runtime.guardian; run under flock /tmp/prs3-rt.lock)."""

from __future__ import annotations

import os
import signal
import time
import uuid

import pytest

from server.control.link.client import LoopClient
from server.control.link.options import LoopOptions
from server.errors import HardwareError
from server.io.sim_card import SimCard, card_name


def _guardian_pids(card: str) -> list[int]:
    """Pids of live guardian processes watching ``card`` (a /proc scan)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmdline = f.read().split(b"\0")
            with open(f"/proc/{entry}/stat") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if b"server.control.runtime.guardian" in cmdline and card.encode() in cmdline and state != "Z":
            found.append(int(entry))
    return found


def _wait(predicate, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


@pytest.fixture()
def loop():
    name = f"t_{uuid.uuid4().hex[:8]}"
    client = LoopClient.start(LoopOptions(name=name, heartbeat_timeout=10.0))
    card = SimCard.attach(card_name(name))
    yield client, card, name
    card.close(unlink=False)
    if client.process.is_alive():
        client.stop()
    client.close()
    try:
        SimCard.attach(card_name(name)).close(unlink=True)  # left by a killed loop, like a card's registers
    except HardwareError:
        pass


def test_watchdog_output_toggles_once_per_period_while_the_loop_runs(loop):
    """The card's watchdog counter advances with the published periods (one toggle each), its bit
    alternating; a guardian watches the loop."""
    client, card, name = loop
    assert len(_guardian_pids(card_name(name))) == 1
    i0, n0 = client.snapshot().index, card.watchdog_count
    time.sleep(0.5)
    i1, n1 = client.snapshot().index, card.watchdog_count
    assert i1 - i0 > 100
    assert abs((n1 - n0) - (i1 - i0)) <= 5  # read a few periods apart, not atomically
    assert card.watchdog == card.watchdog_count % 2


def test_kill_9_of_the_loop_leaves_0_V_amplifiers_off_brakes_on_and_the_watchdog_stops(loop):
    """With the amplifiers on and volts out, SIGKILL of the loop process: within 0.5 s the guardian has
    put the card at 0 V, enable off, brakes engaged; the watchdog stops; the guardian exits."""
    client, card, name = loop
    assert client.home().accepted and client.enable().accepted
    assert _wait(lambda: card.enable and not card.brakes_engaged and any(card.volts), 2.0)
    guardian = _guardian_pids(card_name(name))
    os.kill(client.state.owner_pid, signal.SIGKILL)
    assert _wait(lambda: not card.enable and card.brakes_engaged and not any(card.volts), 0.5)
    count = card.watchdog_count
    time.sleep(0.1)
    assert card.watchdog_count == count
    assert _wait(lambda: not _guardian_pids(card_name(name)), 5.0), guardian
    with pytest.raises(HardwareError, match="no simulated card block"):  # its name went with the loop
        SimCard.attach(card_name(name))


def test_a_loop_stopped_normally_takes_its_guardian_with_it(loop):
    """SIGTERM: the loop's own shutdown makes the outputs safe and removes the card block; the guardian
    then exits by itself without touching anything."""
    client, card, name = loop
    assert len(_guardian_pids(card_name(name))) == 1
    assert client.stop() == 0
    assert not card.enable and card.brakes_engaged and not any(card.volts)
    assert _wait(lambda: not _guardian_pids(card_name(name)), 5.0)
    with pytest.raises(HardwareError, match="no simulated card block"):
        SimCard.attach(card_name(name))
