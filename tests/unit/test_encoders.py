"""Encoder arithmetic: wrap-around unwrapping, scaling, signs, homing offsets."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.io.encoders import Encoders, counts_from_positions, unwrap_step


@given(st.integers(0, 2**32 - 1), st.integers(-(2**31) + 1, 2**31 - 1))
def test_unwrap_step_recovers_any_step_below_half_the_modulus(last, step):
    """Any count step |n| < 2^31 is recovered exactly across the 32-bit wrap."""
    raw = (last + step) % 2**32
    assert unwrap_step(raw, last, 32) == step


def test_positions_follow_counts_through_wraparound():
    """Counting down through 0 and up through 2^32−1 gives continuous positions."""
    enc = Encoders(1e6, bits=32)
    enc.start([3, 2**32 - 2, 0])
    enc.update([(3 - 10) % 2**32, 1, 2**32 - 1])
    assert enc.counts == (-10, 3, -1)
    np.testing.assert_allclose(enc.positions, [-10e-6, 3e-6, -1e-6])
    assert enc.max_step == 10


def test_signs_and_offsets_give_homed_positions():
    """home_to makes the current reading the given heights; later motion adds with each sign."""
    enc = Encoders(1e6, bits=32, signs=(1, -1, 1))
    enc.start([100, 100, 100])
    enc.update([1100, 1100, 100])
    enc.home_to([0.02, 0.02, 0.02])
    assert enc.homed
    np.testing.assert_allclose(enc.positions, [0.02, 0.02, 0.02])
    enc.update([2100, 2100, 100 - 500])
    np.testing.assert_allclose(enc.positions, [0.021, 0.019, 0.0195])


def test_restart_clears_homing():
    """A new first reading (reconfigured card) voids the offsets."""
    enc = Encoders(1e6)
    enc.start([0, 0, 0])
    enc.home_to([0.1, 0.1, 0.1])
    enc.start([5, 5, 5])
    assert not enc.homed and enc.offsets == (0.0, 0.0, 0.0)


@given(st.lists(st.floats(0.0, 0.4), min_size=3, max_size=3),
       st.lists(st.integers(0, 2**32 - 1), min_size=3, max_size=3))
def test_counts_from_positions_round_trips(positions, start):
    """The simulator's inverse chain read back by Encoders gives the positions to one count."""
    zero = (0.2, 0.2, 0.2)
    enc = Encoders(1e6, signs=(1, -1, 1))
    enc.start(start)
    enc.home_to(zero)
    enc.update(counts_from_positions(positions, zero, 1e6, (1, -1, 1), 32, start))
    np.testing.assert_allclose(enc.positions, positions, atol=0.51e-6)


def test_positions_view_is_read_only():
    """Measured positions are handed out read-only."""
    enc = Encoders(1e6)
    with pytest.raises(ValueError):
        enc.positions[0] = 1.0


def test_bad_construction_is_refused():
    """Non-positive resolution or signs other than ±1 are refused."""
    with pytest.raises(ValueError, match="counts_per_metre"):
        Encoders(0.0)
    with pytest.raises(ValueError, match="signs"):
        Encoders(1e6, signs=(1, 0, 1))
