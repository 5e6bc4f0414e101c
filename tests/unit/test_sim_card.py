"""The simulated card's output registers in shared memory (server.io.sim_card)."""

from __future__ import annotations

import uuid
from multiprocessing import shared_memory

import numpy as np
import pytest

from server.errors import HardwareError
from server.io.sim_card import SimCard, card_name


def test_registers_are_shared_and_make_safe_zeroes_them():
    """Writes through the creator are seen by an attached reader; make_safe: 0 V, off, brakes on."""
    name = card_name(f"t_{uuid.uuid4().hex[:8]}")
    card = SimCard.create(name)
    try:
        assert card.brakes_engaged and not card.enable and np.all(card.volts == 0.0)
        card.volts[:] = (1.0, -2.0, 3.0)
        card.enable, card.brakes_engaged = True, False
        card.toggle_watchdog()
        other = SimCard.attach(name)
        assert other.volts.tolist() == [1.0, -2.0, 3.0] and other.enable and not other.brakes_engaged
        assert (other.watchdog, other.watchdog_count) == (1, 1)
        other.make_safe()
        other.close()
        assert card.volts.tolist() == [0.0, 0.0, 0.0] and not card.enable and card.brakes_engaged
    finally:
        card.close()
    with pytest.raises(HardwareError, match="no simulated card block"):
        SimCard.attach(name)


def test_a_stale_block_is_replaced_and_a_foreign_block_refused():
    """create() replaces a block a dead loop left; attach() refuses a block that is not a card."""
    name = card_name(f"t_{uuid.uuid4().hex[:8]}")
    stale = SimCard.create(name)
    stale.volts[:] = 5.0
    fresh = SimCard.create(name)
    assert np.all(fresh.volts == 0.0)
    fresh.close()
    stale.close(unlink=False)
    foreign = shared_memory.SharedMemory(name, create=True, size=64)
    try:
        with pytest.raises(HardwareError, match="not a version-1 simulated card block"):
            SimCard.attach(name)
    finally:
        foreign.close()
        shared_memory.SharedMemory(name).unlink()  # attach() took the tracker's entry: a fresh one
