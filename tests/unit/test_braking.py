"""The braking reference of a category-1 stop (server.control.trajectories.braking)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.control.trajectories.braking import BrakingSource
from server.errors import TrajectoryError

slider_velocity = st.floats(-0.5, 0.5, allow_nan=False)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(v=st.tuples(slider_velocity, slider_velocity, slider_velocity), a=st.floats(0.5, 50.0))
def test_each_slider_stops_at_v_squared_over_2a_with_continuous_velocity(v, a):
    """Every slider rests at s0 + v|v|/2a after |v|/a; the speed falls at a and never reverses."""
    s0 = np.array([0.1, 0.2, 0.3])
    src = BrakingSource(s0, v, a, t0=1.0)
    dt = 1e-4
    prev = np.array(v)
    for k in range(int(src.stop_time / dt) + 3):
        ref = src.step(1.0 + k * dt, dt)
        assert np.all(np.abs(ref.velocity - prev) <= a * dt * (1 + 1e-9) + 1e-15)
        assert np.all(ref.velocity * np.sign(v) >= -1e-15)
        prev = ref.velocity.copy()
    assert src.done
    np.testing.assert_allclose(ref.position, s0 + np.array(v) * np.abs(v) / (2 * a), atol=1e-12)
    np.testing.assert_array_equal(ref.velocity, 0.0)
    assert src.stop_time == pytest.approx(max(abs(x) for x in v) / a)


def test_non_finite_speed_counts_as_rest_and_bad_inputs_are_refused():
    """A NaN speed estimate brakes nothing on that slider; a bad deceleration or height is refused."""
    src = BrakingSource((0.1, 0.1, 0.1), (math.nan, 0.1, math.inf), 10.0, 0.0)
    np.testing.assert_allclose(src.rest, (0.1, 0.1005, 0.1))
    with pytest.raises(TrajectoryError, match=r"deceleration must be finite and > 0 \[m/s\^2\]"):
        BrakingSource((0.1, 0.1, 0.1), (0.0, 0.0, 0.0), 0.0, 0.0)
    with pytest.raises(TrajectoryError, match=r"finite slider heights \[m\]"):
        BrakingSource((0.1, math.nan, 0.1), (0.0, 0.0, 0.0), 1.0, 0.0)
