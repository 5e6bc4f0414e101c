"""Gain declarations and sets (server.control.gains): what a gain value may be."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.gains import GainSet, GainSpec
from server.errors import InvalidGain

SPECS = (GainSpec("kp", "N/m", 1.5e4, upper=1e8), GainSpec("kd", "N*s/m", 1e3, upper=1e6))


@pytest.mark.parametrize("value", [True, False, np.bool_(True), [1.0, True, 2.0], np.array([True, True, True]),
                                   "5", ["1", 2.0, 3.0], b"7"])
def test_bool_or_string_gain_is_refused_naming_the_gain(value):
    """set({"kp": True}) is not 1.0: a bool or a string is refused, naming the controller and the gain."""
    gains = GainSet(SPECS, owner="pd-g")
    with pytest.raises(InvalidGain, match=r"pd-g gain 'kp' \[N/m\] must be a number or 3 numbers .* not a bool"):
        gains.set({"kp": value})
    assert gains.target["kp"].tolist() == [1.5e4] * 3


def test_numbers_and_number_vectors_are_accepted():
    """Ints, floats, numpy scalars and 3-vectors of them are valid gains."""
    gains = GainSet(SPECS, owner="pd-g")
    gains.set({"kp": 2, "kd": np.float32(10.0)})
    gains.set({"kp": [1.0, 2, np.int64(3)], "kd": np.array([1.0, 2.0, 3.0])})
    assert gains.target["kp"].tolist() == [1.0, 2.0, 3.0]
