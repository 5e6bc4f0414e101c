"""Inverse-dynamics laws (paper eq. 24, Table 4): hand-computed outputs, closed loops."""

from __future__ import annotations

import numpy as np
import pytest

from server.control import InverseDynamics, InverseDynamicsIntegral, InverseDynamicsTracking, JointReference
from server.model import load_params
from tests._plant import S0, FakeModel, simulate
from tests.unit.test_passivity import GOAL, REF, STATE, HandModel, _sine

PARAMS = load_params()
GAINS = {"kp": [100.0, 200.0, 300.0], "kd": [10.0, 20.0, 30.0], "ki": [1000.0, 2000.0, 0.0]}

# e = (−0.02, 0.02, 0), ė = (0.5, −1, 0.5); C·q̇ = (−2, −1, 0.25), G(q) = (20, 40, 60).
HAND = {
    InverseDynamics: [38.0, 139.0, 0.25],           # v = −Kd q̇ − Kp e = (−8, 36, −15)
    InverseDynamicsTracking: [32.0, 86.0, -3.75],   # v = q̈_d − Kd ė − Kp e = (−1, 16, −16)
    InverseDynamicsIntegral: [32.0, 85.0, -3.75],   # v − Ki·e·dt = (−0.8, 15.6, −16), dt = 0.01 s
}


@pytest.mark.parametrize("cls", list(HAND), ids=lambda c: c.name)
def test_output_matches_hand_computed_case(cls):
    """Each law's force equals M·v + C·q̇ + G worked out by hand from its Table 4 row."""
    gains = {k: v for k, v in GAINS.items() if k in {s.name for s in cls.gain_specs}}
    law = cls(HandModel(), PARAMS, gains)
    np.testing.assert_allclose(law.update(0.0, 0.01, STATE, REF), HAND[cls], rtol=0, atol=1e-12)


def test_exact_model_gives_the_linear_error_dynamics():
    """With an exact model and no friction the error obeys ë + K_d·ė + K_p·e = 0 (eq. 23)."""
    plant = FakeModel(viscous=0.0)
    law = InverseDynamics(plant, PARAMS, {"kp": 400.0, "kd": 40.0})
    t, s, *_ = simulate(law, lambda t: JointReference.hold(GOAL), s0=S0, duration=0.5, substeps=20, plant=plant)
    # critically damped double pole at −20 rad/s: e(t) = e0·(1 + 20t)·exp(−20t)
    e0 = S0 - GOAL
    expected = e0 * ((1 + 20 * t) * np.exp(-20 * t))[:, None]
    assert np.abs(s - GOAL - expected).max() < 1e-2 * np.abs(e0).max()  # 1 ms zero-order hold


def test_point_to_point_converges_on_the_plant():
    """Inverse dynamics drives a 1 cm step to the goal on the plant (viscous friction uncompensated)."""
    law = InverseDynamics(FakeModel(), PARAMS)
    _, s, sd, _, _ = simulate(law, lambda t: JointReference.hold(GOAL), s0=S0, duration=2.0)
    assert np.abs(s[-1] - GOAL).max() < 1e-9 and np.abs(sd[-1]).max() < 1e-6


@pytest.mark.parametrize("cls", [InverseDynamicsTracking, InverseDynamicsIntegral], ids=lambda c: c.name)
def test_tracking_law_tracks_a_sine_with_bounded_error(cls):
    """A 1 cm, 1 Hz sine on every joint is tracked within 0.3 mm RMS and 1 mm peak."""
    _, s, _, _, q = simulate(cls(FakeModel(), PARAMS), _sine, s0=S0, duration=2.0)
    e = s - q
    assert np.sqrt((e[1000:] ** 2).mean(axis=0)).max() < 3e-4 and np.abs(e).max() < 1e-3


def test_integral_action_removes_the_offset_of_a_wrong_gravity_model():
    """With G 30 % too small, tracking ID holds a set point off; the integral variant reaches it."""
    model = FakeModel(gravity_scale=0.7)
    ref = lambda t: JointReference.hold(GOAL)  # noqa: E731
    _, s_plain, *_ = simulate(InverseDynamicsTracking(model, PARAMS), ref, s0=S0, duration=2.0, plant=FakeModel())
    _, s_int, *_ = simulate(InverseDynamicsIntegral(model, PARAMS), ref, s0=S0, duration=2.0, plant=FakeModel())
    assert np.abs(s_plain[-1] - GOAL).max() > 5e-4  # ≈ 0.3·G/(M·K_p)
    assert np.abs(s_int[-1] - GOAL).max() < 1e-6
