"""Identification numerics (server.model.estimation, server.model.excitation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.model.estimation import IllConditionedError, filtered_states, weighted_least_squares
from server.model.excitation import FourierExcitation, column_scaled_condition


def test_filtered_states_recover_derivatives_of_a_quantised_sine():
    """Zero-phase filtering of 1 µm-quantised positions gives ṡ and s̈ within 1% of the exact ones."""
    t = np.arange(0.0, 10.0, 1e-3)
    w = 2 * math.pi * 0.7
    s = 0.02 * np.sin(w * t)[:, None] * np.ones(3)
    q = np.round(s * 1e6) / 1e6
    f = 100 * np.cos(w * t)[:, None] * np.ones(3)
    _, fsd, fsdd, ff = filtered_states(t, q, f, cutoff=10.0)
    inner = slice(500, -500)
    assert np.abs(fsd[inner, 0] - 0.02 * w * np.cos(w * t[inner])).max() < 0.01 * 0.02 * w
    assert np.abs(fsdd[inner, 0] + 0.02 * w * w * np.sin(w * t[inner])).max() < 0.01 * 0.02 * w * w
    assert np.abs(ff[inner, 0] - f[inner, 0]).max() < 1e-3 * 100  # zero phase: no lag


def test_filtered_states_refuse_bad_cutoff():
    """A cutoff above Nyquist is refused with the bound in Hz."""
    t = np.arange(0, 1, 1e-3)
    with pytest.raises(ValueError, match=r"cutoff must be in \(0, 500\) Hz"):
        filtered_states(t, np.zeros((t.size, 3)), np.zeros((t.size, 3)), cutoff=600.0)


def test_weighted_least_squares_recovers_parameters_and_their_spread():
    """WLS on noisy data recovers Φ within 3σ, and σ matches the spread over repeated draws."""
    rng = np.random.default_rng(11)
    phi = np.array([2.0, -0.5, 10.0, 0.03])
    k = rng.normal(size=(3000, 4)) * [1.0, 3.0, 0.1, 20.0]
    joint = np.tile([0, 1, 2], 1000)
    noise_sd = np.array([0.1, 0.5, 0.2])[joint]
    estimates, stds = [], []
    for _ in range(30):
        est = weighted_least_squares(k, k @ phi + rng.normal(size=3000) * noise_sd, joint)
        estimates.append(est.values)
        stds.append(est.std)
    estimates = np.array(estimates)
    assert np.all(np.abs(estimates.mean(axis=0) - phi) < 3 * np.mean(stds, axis=0))
    assert np.allclose(estimates.std(axis=0), np.mean(stds, axis=0), rtol=0.35)
    assert np.allclose(est.joint_sigma, [0.1, 0.5, 0.2], rtol=0.15)


def test_ill_conditioned_data_are_refused():
    """Two proportional columns (or too few rows) raise IllConditionedError naming the number."""
    rng = np.random.default_rng(12)
    a = rng.normal(size=(600, 1))
    k = np.hstack([a, 2 * a + 1e-9 * rng.normal(size=(600, 1)), rng.normal(size=(600, 1))])
    with pytest.raises(IllConditionedError, match=r"condition number .* > bound"):
        weighted_least_squares(k, k.sum(axis=1), np.tile([0, 1, 2], 200))
    with pytest.raises(IllConditionedError, match="too few"):
        weighted_least_squares(k[:5], k[:5].sum(axis=1), np.array([0, 1, 2, 0, 1]))


def test_fourier_excitation_starts_at_home_at_rest_and_is_periodic():
    """x(0) = home, ẋ(0) = ẍ(0) = 0, x(T) = x(0), and the rates are the derivatives."""
    rng = np.random.default_rng(13)
    exc = FourierExcitation.from_free(0.2, (0.45, 0.0, 0.0), rng.normal(0, 0.02, 24), 5)
    p, v, a = exc.sample([0.0, exc.period])
    assert np.allclose(p[0], [0.45, 0, 0], atol=1e-15) and np.allclose(v[0], 0, atol=1e-15)
    assert np.allclose(a[0], 0, atol=1e-14) and np.allclose(p[1], p[0], atol=1e-12)
    t = np.linspace(1.0, 1.001, 3)
    p, v, a = exc.sample(t)
    assert np.allclose((p[2] - p[0]) / 0.001, v[1], rtol=1e-5, atol=1e-9)
    assert np.allclose((v[2] - v[0]) / 0.001, a[1], rtol=1e-5, atol=1e-9)


def test_column_scaled_condition_ignores_units():
    """Scaling a column (a change of units) leaves the scaled condition number unchanged."""
    rng = np.random.default_rng(14)
    k = rng.normal(size=(100, 3))
    assert column_scaled_condition(k) == pytest.approx(column_scaled_condition(k * [1.0, 1e4, 1e-3]))
    assert column_scaled_condition(np.zeros((10, 2))) == math.inf
