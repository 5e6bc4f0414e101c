"""The controller interface: gains, output limit, anti-windup, bumpless gain changes and switches."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control import (
    BUILTIN_CONTROLLERS,
    PDG,
    PID,
    GainSpec,
    InverseDynamicsIntegral,
    JointReference,
    JointState,
    LawOutput,
    PadenPanja,
    available_controllers,
    create_controller,
)
from server.errors import ControllerError, InvalidGain
from server.model import load_params
from server.model.drive import force_limit, forces_to_volts
from tests._plant import S0, FakeModel, simulate

PARAMS = load_params()
DT = 1e-3
RNG = np.random.default_rng(7)
STATE = JointState(S0 + np.array([0.004, -0.003, 0.002]), np.array([0.02, -0.05, 0.01]))
REF = JointReference(S0, np.array([0.05, 0.0, -0.02]), np.array([0.3, -0.2, 0.1]))


def _make(cls, **kw):
    return cls(FakeModel(), PARAMS, **kw)


def test_the_nine_laws_are_registered_under_their_names():
    """The registry holds the paper's nine laws with the documented names."""
    names = ["pd-g", "pd-g0", "pid", "paden-panja", "slotine-li", "sadegh-horowitz", "inverse-dynamics",
             "inverse-dynamics-tracking", "inverse-dynamics-integral"]
    assert [c.name for c in BUILTIN_CONTROLLERS] == names
    assert list(available_controllers())[:9] == names


def test_create_controller_accepts_paper_spellings_and_lists_valid_names_on_error():
    """'PD+G' and 'Paden–Panja' resolve; an unknown name's error lists the valid ones."""
    assert type(create_controller("PD+G", FakeModel(), PARAMS)).name == "pd-g"
    assert type(create_controller("Paden–Panja", FakeModel(), PARAMS.drive)).name == "paden-panja"
    with pytest.raises(ControllerError, match="valid: pd-g, pd-g0, pid"):
        create_controller("lqr", FakeModel(), PARAMS)


def test_model_based_law_refuses_a_missing_model():
    """A law that needs the model raises ControllerError without one; PID runs without."""
    with pytest.raises(ControllerError, match="needs a dynamic model"):
        PadenPanja(None, PARAMS)
    PID(None, PARAMS).update(0.0, DT, STATE, REF)


# -- gains ---------------------------------------------------------------------------------
def test_scalar_gain_is_broadcast_to_every_joint():
    """A scalar gain becomes the same value at the three joints."""
    assert _make(PDG, gains={"kp": 2e4}).gains["kp"].tolist() == [2e4] * 3


@pytest.mark.parametrize("value, match", [
    (math.nan, r"PD\+G gain 'kp' \[N/m\] must be finite, got nan at joint 1"),
    ([1e4, -5.0, 1e4], r"PD\+G gain 'kp' \[N/m\] = -5 at joint 2 must be > 0 and <= 1e\+08 \(stability"),
    ([1e4, 1e4], r"PD\+G gain 'kp' \[N/m\] must be a number or 3 numbers \(one per joint\), got 2 values"),
    (2e9, r"= 2e\+09 at joint 1 must be > 0 and <= 1e\+08"),
    ("stiff", r"must be a number or 3 numbers"),
])
def test_bad_gain_is_refused_naming_gain_unit_and_bound(value, match):
    """NaN, negative, wrong-length, too large and non-numeric gains raise InvalidGain with a clear message."""
    with pytest.raises(InvalidGain, match=match):
        _make(PDG, gains={"kp": value})
    law = _make(PDG)
    with pytest.raises(ValueError, match=match):  # InvalidGain is a ValueError too
        law.set_gains({"kp": value})
    assert law.gains["kp"].tolist() == [1.5e4] * 3  # a refused change leaves the gains alone


def test_unknown_gain_names_the_valid_ones():
    """An unknown gain name lists the controller's gains."""
    with pytest.raises(InvalidGain, match=r"PD\+G has no gain 'ki' \(valid: kd, kp\)"):
        _make(PDG, gains={"ki": 1.0})


def test_non_negative_gain_accepts_zero_but_not_below():
    """K_i (stability does not need it) accepts 0 and refuses −1 with its bound '>= 0'."""
    _make(PID, gains={"ki": 0.0})
    with pytest.raises(InvalidGain, match=r"'ki' \[N/\(m\*s\)\] = -1 at joint 1 must be >= 0"):
        _make(PID, gains={"ki": -1.0})


def test_every_declared_default_is_valid_and_gains_are_read_only():
    """Every built-in default passes its own validation and handed-out gains cannot be written."""
    for cls in BUILTIN_CONTROLLERS:
        law = _make(cls)
        for spec in cls.gain_specs:
            np.testing.assert_array_equal(law.gains[spec.name], spec.validate(spec.default))
            with pytest.raises(ValueError):
                law.gains[spec.name][0] = 1.0


def test_gainspec_with_default_out_of_bounds_is_refused():
    """A controller author's GainSpec whose default breaks its bounds fails at declaration."""
    with pytest.raises(InvalidGain, match="'k' \\[N\\] = 5 at joint 1 must be >= 10"):
        GainSpec("k", "N", 5.0, lower=10.0)


# -- output limit and saturation -------------------------------------------------------------
def test_output_is_limited_to_the_drive_range_and_saturation_reported():
    """A huge demand is clipped to the drive's force range; its volts and mask match forces_to_volts."""
    law = _make(PDG)
    far = JointState(S0 + np.array([0.5, -0.5, 0.0]), np.zeros(3))
    out = law.step(0.0, DT, far, JointReference.hold(S0))
    lo, hi = force_limit(PARAMS.drive)
    assert isinstance(out, LawOutput)
    np.testing.assert_allclose(out.forces[:2], [lo, hi])
    assert out.saturated.tolist() == [True, True, False]
    volts, sat = forces_to_volts(PARAMS.drive, out.demanded)
    np.testing.assert_allclose(forces_to_volts(PARAMS.drive, out.forces)[0], volts)
    assert sat.tolist() == out.saturated.tolist()
    assert law.saturation.tolist() == [-1.0, 1.0, 0.0]


def test_integral_term_is_clamped_to_its_limit():
    """The PID integral term never exceeds i_limit in magnitude."""
    law = _make(PID, gains={"ki": 1e6, "i_limit": 50.0})
    state = JointState(S0 + 0.001, np.zeros(3))
    for k in range(2000):
        law.update(k * DT, DT, state, JointReference.hold(S0))
    np.testing.assert_allclose(np.abs(law.integrator.value), 50.0)


class _PIDWithoutConditionalIntegration(PID):
    def compute(self, t, dt, state, reference):
        saved, self.saturated_last = self.saturated_last, None  # integrate regardless of saturation
        try:
            return super().compute(t, dt, state, reference)
        finally:
            self.saturated_last = saved


def _saturating_step(cls):
    weak = PARAMS.replace(drive={"amplifier_peak_current": 0.3, "amplifier_continuous_current": 0.3})  # ±100 N
    law = cls(None, weak, {"ki": 4e5, "i_limit": 1e5})
    goal = S0 + np.array([0.05, 0.05, 0.05])
    _, s, _, f, _ = simulate(law, lambda t: JointReference.hold(goal), s0=S0, duration=3.0)
    return (s - goal)[:, 0].max(), np.abs(f).max(), (s - goal)[-1]


def test_conditional_integration_limits_overshoot_when_the_output_saturates():
    """Anti-windup: a saturating 5 cm PID step overshoots < 1/3 as much as without conditional integration."""
    over_aw, fmax, final = _saturating_step(PID)
    over_wind, *_ = _saturating_step(_PIDWithoutConditionalIntegration)
    assert fmax <= 100.0 + 1e-9
    assert over_wind > 0.01
    assert over_aw < over_wind / 3.0
    assert np.abs(final).max() < 1e-4


# -- bumpless gain changes --------------------------------------------------------------------
def _gain_change_steps(cls, factor, ramp):
    law = _make(cls)
    new = {s.name: law.gains[s.name] * factor for s in cls.gain_specs if s.name not in ("ki", "i_limit")}
    twin = _make(cls)  # same law without the change: isolates the change from the law's own motion
    out = []
    for k in range(400):
        if k == 100:
            law.set_gains(new, ramp=ramp)
        out.append(law.update(k * DT, DT, STATE, REF) - twin.update(k * DT, DT, STATE, REF))
    return np.array(out)


@pytest.mark.parametrize("cls", BUILTIN_CONTROLLERS, ids=lambda c: c.name)
def test_live_gain_change_is_ramped_without_a_jump(cls):
    """Raising every gain 1.5x over 0.1 s moves the output by at most 3·|ΔF|·dt/T per period.

    ΔF is the total change the new gains make; ramp = 0 makes the full jump at once (the
    bound is then broken, which shows the check can fail). 3x covers products of two ramped
    gains (K_d·Λ).
    """
    diff = _gain_change_steps(cls, 1.5, 0.1)
    total = np.abs(diff[-1]).max()
    assert total > 1e-3
    assert np.abs(np.diff(diff, axis=0)).max() <= 3.0 * total * DT / 0.1 + 1e-9
    sudden = _gain_change_steps(cls, 1.5, 0.0)
    assert np.abs(np.diff(sudden, axis=0)).max() > 0.9 * total


@pytest.mark.parametrize("cls", [PID, InverseDynamicsIntegral], ids=lambda c: c.name)
def test_changing_ki_keeps_the_integral_term_continuous(cls):
    """A 10x K_i change at once only steepens the integral's slope: the next output step is 10x
    one integration step, not a jump of 9x the accumulated term."""
    law = _make(cls)
    state, ref = JointState(S0 + 0.001, np.zeros(3)), JointReference.hold(S0)
    for k in range(300):
        law.update(k * DT, DT, state, ref)
    f1 = law.update(0.300, DT, state, ref)
    f2 = law.update(0.301, DT, state, ref)
    step = np.abs(f2 - f1).max()
    term = law.integrator.value.copy()
    law.set_gains({"ki": law.gains["ki"] * 10.0}, ramp=0.0)
    f3 = law.update(0.302, DT, state, ref)
    assert np.abs(term).min() > 100.0 * np.abs(law.k["ki"] / 10.0 * 0.001 * DT).max()  # the term is large
    assert np.abs(f3 - f2).max() <= 10.0 * step * (1 + 1e-9) + 1e-12


# -- bumpless switching -----------------------------------------------------------------------
@pytest.mark.parametrize("new_cls", BUILTIN_CONTROLLERS, ids=lambda c: c.name)
def test_switch_is_bumpless(new_cls):
    """After handover the new law's first output equals the old law's last one (same state),
    within one integration step, and then moves by at most |δ|·dt/transfer_time per period more
    than the law itself would."""
    old = _make(PDG)
    last = old.update(0.0, DT, STATE, REF)
    new = _make(new_cls)
    residual = new.handover(last, STATE, REF)
    first = new.update(DT, DT, STATE, REF)
    ki_step = np.abs(new.k["ki"] * (STATE.position - REF.position) * DT).max() if "ki" in new.k else 0.0
    scale = 1.0 if new_cls is not InverseDynamicsIntegral else np.abs(FakeModel().M).sum(axis=1).max()
    assert np.abs(first - last).max() <= scale * ki_step + 1e-9
    fresh = _make(new_cls)
    fresh.update(DT, DT, STATE, REF)
    steps = []
    for k in range(2, 400):
        steps.append(new.update(k * DT, DT, STATE, REF) - fresh.update(k * DT, DT, STATE, REF))
    steps = np.array(steps)
    bound = np.abs(residual).max() * DT / new.transfer_time + scale * ki_step + 1e-9
    assert np.abs(np.diff(steps, axis=0)).max() <= bound
    if "ki" in new.k:  # the mismatch went into the integrator and stays there
        assert not residual.any()
    else:  # the mismatch faded out over transfer_time
        assert np.abs(steps[-1]).max() <= 1e-9


def test_switch_into_pid_puts_the_gravity_load_into_the_integrator():
    """Switching PD+G → PID while holding a set point keeps the platform there (no sag)."""
    goal = S0 + 0.005
    ref = lambda t: JointReference.hold(goal)  # noqa: E731
    pid = _make(PID, gains={"ki": 0.0})  # no integral action: only the handover can hold the load

    def switch(k, t, law, state, reference):
        if k == 1500:
            pid.handover(law.last_output.forces, state, reference)
            return pid
        return None

    _, s, _, f, _ = simulate(_make(PDG), ref, s0=S0, duration=2.5, on_tick=switch)
    assert np.abs(s[1400:] - goal).max() < 1e-6
    assert np.abs(np.diff(f[1450:1550], axis=0)).max() < 1e-3


def test_closed_loop_switch_during_tracking_has_no_force_spike():
    """Switching PD+G → Paden–Panja mid-trajectory: the force step at the switch is no larger
    than the largest per-period step the loop makes anyway."""
    from tests.unit.test_passivity import _sine

    paden = _make(PadenPanja)

    def switch(k, t, law, state, reference):
        if k == 1000:
            paden.handover(law.last_output.forces, state, reference)
            return paden
        return None

    _, _, _, f, _ = simulate(_make(PDG), _sine, s0=S0, duration=1.5, on_tick=switch)
    steps = np.abs(np.diff(f, axis=0)).max(axis=1)
    assert steps[999] <= steps[900:999].max() * 1.5


def test_reset_clears_integrator_and_switch_offset():
    """reset() zeroes the integral term and any pending handover offset."""
    law = _make(PID)
    law.handover(np.array([100.0, -50.0, 20.0]), STATE, REF)
    law.update(0.0, DT, STATE, REF)
    law.reset()
    assert not law.integrator.value.any() and law.last_output is None
    np.testing.assert_allclose(law.update(0.0, 0.0, STATE, REF),
                               -law.k["kp"] * (STATE.position - REF.position) - law.k["kd"] * STATE.velocity)


def test_friction_compensation_modes_add_the_model_friction():
    """'measured' adds friction(q̇), 'reference' adds friction(q̇_d), 'none' adds nothing."""
    model = FakeModel()
    base = PDG(model, PARAMS).update(0.0, DT, STATE, REF)
    meas = PDG(model, PARAMS, friction_compensation="measured").update(0.0, DT, STATE, REF)
    refd = PDG(model, PARAMS, friction_compensation="reference").update(0.0, DT, STATE, REF)
    np.testing.assert_allclose(meas - base, model.friction(STATE.velocity))
    np.testing.assert_allclose(refd - base, model.friction(REF.velocity))
    with pytest.raises(ControllerError, match="friction_compensation must be one of none, measured, reference"):
        PDG(model, PARAMS, friction_compensation="always")


def test_update_does_not_keep_references_to_its_inputs():
    """The returned forces are read-only and later input changes do not alter them."""
    q = STATE.position.copy()
    law = _make(PDG)
    out = law.update(0.0, DT, JointState(q, STATE.velocity), REF)
    kept = out.copy()
    q += 1.0
    np.testing.assert_array_equal(out, kept)
    with pytest.raises(ValueError):
        out[0] = 0.0


def test_random_states_give_finite_outputs_within_the_limit():
    """For random states and references every law returns finite forces inside the drive range."""
    lo, hi = force_limit(PARAMS.drive)
    laws = [_make(c) for c in BUILTIN_CONTROLLERS]
    for _ in range(50):
        st = JointState(S0 + RNG.uniform(-0.05, 0.05, 3), RNG.uniform(-0.3, 0.3, 3))
        rf = JointReference(S0 + RNG.uniform(-0.05, 0.05, 3), RNG.uniform(-0.3, 0.3, 3), RNG.uniform(-3, 3, 3))
        for law in laws:
            f = law.update(0.0, DT, st, rf)
            assert np.all(np.isfinite(f)) and np.all((f >= lo) & (f <= hi))
