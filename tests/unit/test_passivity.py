"""Passivity-based laws (paper eqs. 19-20, Tables 2-3): hand-computed outputs, closed loops."""

from __future__ import annotations

import numpy as np
import pytest

from server.control import PDG, PDG0, PID, JointReference, JointState, PadenPanja, SadeghHorowitz, SlotineLi
from server.model import load_params
from tests._plant import S0, FakeModel, simulate

PARAMS = load_params()


class HandModel:
    """M, C constant, G(q) = (10, 20, 30) + 100·q: numbers small enough to work by hand."""

    M = np.array([[2.0, 1.0, 0.0], [1.0, 3.0, 0.0], [0.0, 0.0, 4.0]])
    C = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.5]])

    def gravity(self, s, *, pose=None):
        return np.array([10.0, 20.0, 30.0]) + 100.0 * np.asarray(s)

    def friction(self, sd):
        return np.zeros(3)

    def terms(self, s, sd, *, pose=None):
        from tests._plant import Terms

        return Terms(self.M, self.C, self.gravity(s), self.friction(sd))


STATE = JointState(np.array([0.10, 0.20, 0.30]), np.array([1.0, -2.0, 0.5]))
REF = JointReference(np.array([0.12, 0.18, 0.30]), np.array([0.5, -1.0, 0.0]), np.array([2.0, 0.0, -1.0]))
GAINS = {"kp": [100.0, 200.0, 300.0], "kd": [10.0, 20.0, 30.0], "lambda": [2.0, 3.0, 4.0],
         "ki": [1000.0, 2000.0, 0.0]}

# e = (−0.02, 0.02, 0), ė = (0.5, −1, 0.5), G(q) = (20, 40, 60), G(q_d) = (22, 38, 60).
HAND = {
    PDG: [12.0, 76.0, 45.0],                 # G(q) − Kp·e − Kd·q̇
    PDG0: [14.0, 74.0, 45.0],                # G(q_d) − Kp·e − Kd·q̇
    PID: [-7.8, 35.6, -15.0],                # −Kp·e − Kd·q̇ − Ki·e·dt (dt = 0.01 s, one step)
    PadenPanja: [20.0, 57.5, 41.0],          # M q̈_d + C q̇_d + G − Kp e − Kd ė
    SlotineLi: [19.34, 68.26, 33.0],         # q̇_r = (0.54, −1.06, 0), q̈_r = (1, 3, −3), v2 = (0.46, −0.94, 0.5)
    SadeghHorowitz: [21.34, 64.26, 33.0],    # Slotine–Li − Kp·e
}


@pytest.mark.parametrize("cls", list(HAND), ids=lambda c: c.name)
def test_output_matches_hand_computed_case(cls):
    """Each law's force equals the value worked out by hand from its Table 2/3 row."""
    gains = {k: v for k, v in GAINS.items() if k in {s.name for s in cls.gain_specs}}
    law = cls(HandModel(), PARAMS, gains)
    np.testing.assert_allclose(law.update(0.0, 0.01, STATE, REF), HAND[cls], rtol=0, atol=1e-12)


def test_pdg0_caches_gravity_at_a_fixed_set_point():
    """PD+G0 calls G(q_d) once per set point, not once per period."""
    calls = []

    class Counting(HandModel):
        def gravity(self, s, *, pose=None):
            calls.append(1)
            return super().gravity(s)

    law = PDG0(Counting(), PARAMS)
    for k in range(5):
        law.update(k * 1e-3, 1e-3, STATE, REF)
    law.update(0.005, 1e-3, STATE, JointReference.hold(STATE.position))
    assert len(calls) == 2


GOAL = S0 + np.array([0.01, -0.01, 0.005])


@pytest.mark.parametrize("cls, tol", [(PDG, 1e-9), (PDG0, 1e-9), (PID, 1e-6)], ids=["pd-g", "pd-g0", "pid"])
def test_point_to_point_law_converges_on_the_plant(cls, tol):
    """Each set-point law drives a 1 cm step on the rigid plant to the goal and stops there."""
    law = cls(FakeModel(), PARAMS)
    _, s, sd, _, _ = simulate(law, lambda t: JointReference.hold(GOAL), s0=S0, duration=2.0)
    assert np.abs(s[-1] - GOAL).max() < tol
    assert np.abs(sd[-1]).max() < 1e3 * tol
    assert np.abs(s[:, 0] - GOAL[0]).max() <= 0.0101  # no overshoot beyond the step size


def test_pid_removes_the_offset_pdg_leaves_under_a_gravity_model_error():
    """With G under-estimated by 20 %, PD+G keeps ≈ 0.2·G/K_p of error; PID's integral removes it."""
    model = FakeModel(gravity_scale=0.8)
    ref = lambda t: JointReference.hold(GOAL)  # noqa: E731
    _, s_pd, *_ = simulate(PDG(model, PARAMS), ref, s0=S0, duration=2.0)
    _, s_pid, *_ = simulate(PID(model, PARAMS), ref, s0=S0, duration=2.0)
    offset = np.abs(s_pd[-1] - GOAL).max()
    assert offset > 2e-4
    assert np.abs(s_pid[-1] - GOAL).max() < 1e-6


def _sine(t, amp=0.01, f=1.0):
    w = 2 * np.pi * f
    d = np.array([1.0, -1.0, 0.5])
    return JointReference(S0 + amp * np.sin(w * t) * d, amp * w * np.cos(w * t) * d, -amp * w * w * np.sin(w * t) * d)


def _rms_tracking(law, duration=2.0):
    _, s, _, forces, q = simulate(law, _sine, s0=S0, duration=duration)
    e = s - q
    return np.sqrt((e[len(e) // 2:] ** 2).mean(axis=0)), np.abs(e).max(), np.abs(forces).max()


@pytest.mark.parametrize("cls", [PadenPanja, SlotineLi, SadeghHorowitz], ids=lambda c: c.name)
def test_tracking_law_tracks_a_sine_with_bounded_error(cls):
    """A 1 cm, 1 Hz sine on every joint is tracked within 0.3 mm RMS (error bounded, < 1 mm)."""
    rms, peak, fmax = _rms_tracking(cls(FakeModel(), PARAMS))
    assert rms.max() < 3e-4 and peak < 1e-3 and fmax < 500.0


@pytest.mark.parametrize("cls", [PadenPanja, SlotineLi, SadeghHorowitz], ids=lambda c: c.name)
def test_tracking_law_beats_pdg_on_a_trajectory(cls):
    """On a trajectory every tracking law's RMS error is < 1/3 of PD+G's (the paper's ordering)."""
    rms_track, *_ = _rms_tracking(cls(FakeModel(), PARAMS))
    rms_pd, *_ = _rms_tracking(PDG(FakeModel(), PARAMS))
    assert np.all(rms_track < rms_pd / 3.0)


def test_tracking_stays_bounded_with_a_mass_and_gravity_mismatch():
    """Paden–Panja with M and G 25 % off still tracks within 1 mm (bounded, not exact)."""
    law = PadenPanja(FakeModel(mass_scale=0.75, gravity_scale=1.25), PARAMS)
    _, s, _, _, q = simulate(law, _sine, s0=S0, duration=2.0, plant=FakeModel())
    assert np.abs(s - q).max() < 1e-3


def test_reference_friction_compensation_reduces_tracking_error():
    """Friction compensation at q̇_d (opt-in) lowers Paden–Panja's RMS error on a viscous plant."""
    plain, *_ = _rms_tracking(PadenPanja(FakeModel(), PARAMS))
    comp, *_ = _rms_tracking(PadenPanja(FakeModel(), PARAMS, friction_compensation="reference"))
    assert np.all(comp < plain / 2.0)
