"""The simulated I/O backend (server.io.sim): same interface, real encoder and DAC chains."""

from __future__ import annotations

import numpy as np
import pytest

from server.io.hardware import Lifecycle, Status
from server.io.sim import SimHardware
from server.model import load_robot

ROBOT = load_robot()


def _hw(**kw) -> SimHardware:
    hw = SimHardware(ROBOT.params, seed=3, **kw)
    hw.configure()
    hw.home_to(ROBOT.home.sliders)
    return hw


def test_encoders_give_the_true_sliders_after_homing():
    """After homing at the true pose the encoder positions track the plant to one count."""
    hw = _hw()
    hw.activate()
    for k in range(200):
        assert hw.read(k * 1e-3, 1e-3) is Status.OK
        hw.set_command([0.3, 0.2, 0.25])
        assert hw.write(k * 1e-3, 1e-3) is Status.OK
    hw.read(0.2, 1e-3)
    true = hw.plant.true_state.sliders
    assert np.abs(hw.positions - true).max() <= 1.0 / ROBOT.params.drive.counts_per_metre
    assert np.abs(true - ROBOT.home.sliders).max() > 1e-4  # it moved


def test_inactive_or_disabled_drives_give_no_force():
    """Configured but inactive, commands are not applied: the platform sinks under gravity only."""
    hw = _hw(friction=False)
    for k in range(100):
        hw.read(k * 1e-3, 1e-3)
        hw.set_command([5.0, 5.0, 5.0])  # would lift it hard if applied
        hw.write(k * 1e-3, 1e-3)
    assert hw.state is Lifecycle.INACTIVE and np.all(hw.output == 0.0)
    assert np.all(hw.plant.true_state.sliders < ROBOT.home.sliders)


def test_a_card_that_stops_answering_is_a_status_not_an_exception():
    """An injected read or write fault returns ERROR with the reason and never raises."""
    hw = _hw()
    hw.activate()
    hw.inject_fault("read")
    assert hw.read(0.0, 1e-3) is Status.ERROR and "does not answer" in hw.last_error
    hw.inject_fault("write")
    assert hw.write(0.0, 1e-3) is Status.ERROR and "does not answer" in hw.last_error
    with pytest.raises(ValueError, match="fault must be"):
        hw.inject_fault("smoke")


def test_raw_counts_are_the_cards_values():
    """raw_counts are the plant's 32-bit counter readings, not positions."""
    hw = _hw()
    hw.read(0.0, 1e-3)
    assert hw.raw_counts == tuple(int(c) for c in hw.plant.read_encoders())
    assert all(0 <= c < 2**32 for c in hw.raw_counts)
