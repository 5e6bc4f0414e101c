"""Velocity estimation from encoder positions (server.control.velocity)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.velocity import VelocityEstimator


def test_raw_difference_is_exact_on_a_ramp():
    """Without the filter a constant-speed ramp gives its speed exactly."""
    est = VelocityEstimator(None)
    est.reset([0.0, 0.0, 0.0])
    for k in range(1, 5):
        v = est.update(np.array([0.01, -0.02, 0.0]) * k * 1e-3, 1e-3)
    assert np.allclose(v, [0.01, -0.02, 0.0])


def test_filter_tracks_a_sine_with_small_lag_and_smooths_quantisation():
    """With 1 µm quantisation the filtered estimate of a 1 Hz sine stays within 10% and is smoother than raw."""
    t = np.arange(0, 2, 1e-3)
    s = 0.01 * np.sin(2 * math.pi * t)
    q = np.round(s * 1e6) / 1e6
    filt, raw = VelocityEstimator(50.0), VelocityEstimator(None)
    for e in (filt, raw):
        e.reset([q[0]] * 3, [0.01 * 2 * math.pi] * 3)
    vf, vr = [], []
    for k in range(1, t.size):
        vf.append(filt.update(np.full(3, q[k]), 1e-3)[0])
        vr.append(raw.update(np.full(3, q[k]), 1e-3)[0])
    exact = 0.01 * 2 * math.pi * np.cos(2 * math.pi * t[1:])
    assert np.abs(np.array(vf) - exact).max() < 0.1 * 0.01 * 2 * math.pi
    assert np.std(np.diff(vf)) < np.std(np.diff(vr))


def test_bad_cutoff_refused():
    """A non-positive cutoff is refused with its unit."""
    with pytest.raises(ValueError, match="Hz"):
        VelocityEstimator(0.0)
