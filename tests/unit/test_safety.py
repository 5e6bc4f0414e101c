"""The safety supervisor: transition table, e-stop latch, reset rule, limits in the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.safety.limits import Limits
from server.control.safety.supervisor import OUTPUT_STATES, TRANSITIONS, SafetyState, Supervisor
from server.errors import SafetyError
from server.io import Lifecycle, Status
from server.model.params import load_params
from tests.hardware_fakes import SliderRig

P = load_params()
LIMITS = Limits.from_params(P)
MID = np.array([0.19, 0.19, 0.19])
ZERO = np.zeros(3)
_PATHS = {SafetyState.IDLE: [], SafetyState.HOMING: [SafetyState.HOMING], SafetyState.READY: [SafetyState.READY],
          SafetyState.RUNNING: [SafetyState.READY, SafetyState.RUNNING],
          SafetyState.PARKING: [SafetyState.READY, SafetyState.PARKING]}


def in_state(state: SafetyState, *, homed: bool = True, events=None) -> Supervisor:
    """A supervisor brought to ``state`` through allowed transitions."""
    sup = Supervisor(LIMITS, on_event=events.append if events is not None else None)
    sup.set_homed(homed)
    if state is SafetyState.FAULT:
        sup.fault("test")
    elif state is SafetyState.ESTOP:
        sup.estop("test")
    else:
        for step in _PATHS[state]:
            sup.require(step)
    assert sup.state is state
    return sup


def test_table_covers_every_state():
    """Every state has a row, and every row names only states."""
    assert set(TRANSITIONS) == set(SafetyState)
    assert all(targets <= set(SafetyState) for targets in TRANSITIONS.values())


@pytest.mark.parametrize("source", list(SafetyState), ids=lambda s: s.value)
@pytest.mark.parametrize("target", list(SafetyState), ids=lambda s: s.value)
def test_request_follows_the_table_exhaustively(source, target):
    """request() accepts exactly the table's moves (fault/estop only via fault()/estop(), left only via reset())."""
    sup = in_state(source)
    allowed = (target in TRANSITIONS[source] and target not in (SafetyState.FAULT, SafetyState.ESTOP)
               and not (source in (SafetyState.FAULT, SafetyState.ESTOP) and target is SafetyState.IDLE))
    decision = sup.request(target)
    assert bool(decision) is allowed, decision.reason
    assert sup.state is (target if allowed else source)
    if not allowed:
        assert decision.reason and sup.events[-1].kind == "refused"


@pytest.mark.parametrize(("source", "target"), [(SafetyState.IDLE, SafetyState.READY),
                                                (SafetyState.READY, SafetyState.RUNNING),
                                                (SafetyState.READY, SafetyState.PARKING)])
def test_motion_states_need_homing(source, target):
    """ready, running and parking are refused while the encoders are not homed."""
    sup = in_state(source)
    sup.set_homed(False)
    assert "home first" in sup.request(target).reason
    with pytest.raises(SafetyError, match="needs homed encoders"):
        sup.require(target)
    assert sup.state is source


@pytest.mark.parametrize("source", list(SafetyState), ids=lambda s: s.value)
def test_estop_latches_from_every_state(source):
    """estop() from any state gives estop: 0 V out of gate(), amplifiers off, only reset() leaves it."""
    sup = in_state(source)
    sup.estop("operator", "console button")
    assert sup.state is SafetyState.ESTOP and not sup.amplifiers_enabled and not sup.output_enabled
    np.testing.assert_array_equal(sup.gate(np.array([5.0, -5.0, 1.0])), ZERO)
    for target in SafetyState:
        if target is not SafetyState.ESTOP:
            assert not sup.request(target)
    sup.estop("operator")  # re-latching is allowed and stays latched
    assert sup.state is SafetyState.ESTOP
    assert sup.reset() and sup.state is SafetyState.IDLE


def test_reset_refused_while_cause_held_or_limit_broken():
    """reset() is refused while a held cause is active or the last cycle broke a limit."""
    sup = in_state(SafetyState.RUNNING)
    sup.hold("estop_input", "e-stop button pressed")
    sup.estop("estop_input")
    d = sup.reset()
    assert not d and "e-stop button pressed" in d.reason and sup.state is SafetyState.ESTOP
    sup.release("estop_input")
    sup.update(0.0, 0.001, MID, ZERO, ZERO, count_step=10**6)  # an encoder still glitching
    d = sup.reset()
    assert not d and "encoder_jump" in d.reason
    sup.update(0.001, 0.001, MID, ZERO, ZERO, count_step=0)
    assert sup.reset() and sup.state is SafetyState.IDLE


def test_reset_only_from_latched_states():
    """reset() from a non-latched state is refused with the reason."""
    d = in_state(SafetyState.READY).reset()
    assert not d and "only leaves fault or estop" in d.reason


def test_reset_rule_keeps_or_voids_homing():
    """After a following-error fault homing is kept; after an encoder jump it must be repeated."""
    sup = in_state(SafetyState.RUNNING)
    sup.update(0.0, 0.001, MID, ZERO, ZERO, reference=MID + 0.05)
    assert sup.state is SafetyState.FAULT and sup.cause == "following_error"
    sup.update(0.001, 0.001, MID, ZERO, ZERO)
    assert sup.reset() and sup.homed and sup.request(SafetyState.READY)
    sup = in_state(SafetyState.RUNNING)
    sup.update(0.0, 0.001, MID, ZERO, ZERO, count_step=10**7)
    assert sup.state is SafetyState.FAULT and not sup.homed
    sup.update(0.001, 0.001, MID, ZERO, ZERO)
    assert sup.reset() and sup.state is SafetyState.IDLE and not sup.request(SafetyState.READY)


@pytest.mark.parametrize(("kwargs", "limit", "state"), [
    ({"volts": np.array([math.nan, 0.0, 0.0])}, "non_finite_output", SafetyState.FAULT),
    ({"count_step": 10**6}, "encoder_jump", SafetyState.FAULT),
    ({"sliders": np.array([0.19, 0.37, 0.19])}, "hard_stroke", SafetyState.ESTOP),
    ({"velocity": np.array([0.0, 1.0, 0.0])}, "slider_speed", SafetyState.FAULT),
    ({"reference": MID + 0.02}, "following_error", SafetyState.FAULT),
])
def test_violation_latches_records_and_says_which_limit(kwargs, limit, state):
    """A broken limit moves running to fault/estop and records an event naming the limit, value and bound."""
    events = []
    sup = in_state(SafetyState.RUNNING, events=events)
    args = {"sliders": MID, "velocity": ZERO, "volts": ZERO} | kwargs
    v = sup.update(1.0, 0.001, args.pop("sliders"), args.pop("velocity"), args.pop("volts"), **args)
    assert v.limit == limit and sup.state is state and sup.cause == limit
    assert events[-1].kind == "violation" and events[-1].violation == v and events[-1].t == 1.0
    assert limit in events[-1].message and "bound" in events[-1].message


def test_fault_escalates_to_estop_but_not_back():
    """In fault, an e-stop-severity violation escalates; fault() during estop keeps estop."""
    sup = in_state(SafetyState.FAULT)
    sup.update(0.0, 0.001, MID, ZERO, ZERO)
    assert sup.state is SafetyState.FAULT
    sup.update(0.0, 0.001, np.array([0.5, 0.19, 0.19]), ZERO, ZERO)
    assert sup.state is SafetyState.ESTOP
    sup.fault("hardware")
    assert sup.state is SafetyState.ESTOP


def test_gate_passes_volts_only_in_output_states():
    """gate() hands the controller's volts through exactly in homing, ready, running, parking."""
    volts = np.array([1.0, 2.0, 3.0])
    for state in SafetyState:
        out = in_state(state).gate(volts)
        assert (out is volts) is (state in OUTPUT_STATES)
        if state not in OUTPUT_STATES:
            np.testing.assert_array_equal(out, ZERO)


def _loop_cycle(rig: SliderRig, sup: Supervisor, t: float, volts: np.ndarray) -> None:
    """One cycle as the loop does it: read, (control), supervise, gate, write, amplifiers follow."""
    assert rig.read(t, 0.001) is Status.OK
    sup.update(t, 0.001, rig.positions, ZERO, volts, count_step=rig.max_count_step, reference=rig.positions)
    rig.set_command(sup.gate(volts))
    rig.write(t, 0.001)
    if rig.state is Lifecycle.ACTIVE and not sup.amplifiers_enabled:
        rig.deactivate()


def _running_rig() -> tuple[SliderRig, Supervisor]:
    rig = SliderRig(P, zero=(0.19, 0.19, 0.19))
    rig.configure()
    rig.home_to(rig.zero)
    rig.activate()
    sup = in_state(SafetyState.RUNNING)
    return rig, sup


def test_encoder_glitch_gives_fault_and_zero_volts_within_one_period():
    """A counter glitch in cycle k: fault in cycle k, 0 V written in cycle k, amplifiers off."""
    rig, sup = _running_rig()
    volts = np.array([1.5, 1.5, 1.5])
    for k in range(5):
        _loop_cycle(rig, sup, k * 0.001, volts)
    assert rig.writes[-1] == (1.5, 1.5, 1.5) and sup.state is SafetyState.RUNNING
    rig.glitch = 2**20
    _loop_cycle(rig, sup, 0.005, volts)
    assert sup.state is SafetyState.FAULT and sup.cause == "encoder_jump"
    assert rig.writes[-1] == (0.0, 0.0, 0.0) and rig.enabled is False


def test_nan_output_faults_without_crashing():
    """A NaN controller output faults the supervisor; the card sees 0 V, not NaN, and the loop goes on."""
    rig, sup = _running_rig()
    _loop_cycle(rig, sup, 0.0, np.array([0.5, math.nan, 0.5]))
    assert sup.state is SafetyState.FAULT and sup.cause == "non_finite_output"
    assert rig.writes[-1] == (0.0, 0.0, 0.0) and all(math.isfinite(v) for w in rig.writes for v in w)
    _loop_cycle(rig, sup, 0.001, np.array([math.nan] * 3))
    assert sup.state is SafetyState.FAULT


def test_hardware_error_faults_and_holds_until_reconfigured():
    """A hardware ERROR: fault with the backend's message, reset refused while held."""
    rig, sup = _running_rig()
    rig.fail_read = True
    assert rig.read(0.0, 0.001) is Status.ERROR
    sup.fault("hardware", rig.last_error)
    sup.hold("hardware", rig.last_error)
    assert sup.state is SafetyState.FAULT and "counter card does not answer" in sup.events[-1].message
    assert not sup.homed and not sup.reset()
    sup.release("hardware")
    assert sup.reset()


def braking_in(state: SafetyState, **kw) -> Supervisor:
    """A category-1 supervisor brought to ``state``."""
    sup = Supervisor(LIMITS, estop_category=1, fault_category=1, **kw)
    sup.set_homed(True)
    for step in _PATHS[state]:
        sup.require(step)
    return sup


@pytest.mark.parametrize("state", list(SafetyState))
def test_category_1_brakes_only_from_ready_running_parking(state):
    """An e-stop latches at once from every state; the output stays on (braking) only from the
    states that hold the robot under control with homed encoders."""
    sup = braking_in(state) if state in _PATHS else in_state(state)
    sup.estop("operator")
    assert sup.state is SafetyState.ESTOP
    braking = state in (SafetyState.READY, SafetyState.RUNNING, SafetyState.PARKING)
    assert sup.braking is braking and sup.amplifiers_enabled is braking
    assert bool((sup.gate(np.ones(3)) == 1.0).all()) is braking
    assert not sup.request(SafetyState.READY)


def test_braking_ignores_soft_limits_but_a_category_0_limit_cuts_at_once():
    """While braking a following error is ignored; a hard-stroke reading ends braking (estop, unhomed)."""
    sup = braking_in(SafetyState.RUNNING)
    sup.update(0.0, 0.001, MID, ZERO, ZERO, reference=MID + 0.05)
    assert sup.state is SafetyState.FAULT and sup.braking and sup.cause == "following_error"
    assert sup.update(0.001, 0.001, MID, ZERO, ZERO, reference=MID + 0.05) is None and sup.braking
    assert not sup.reset() and "still braking" in sup.events[-1].message
    v = sup.update(0.002, 0.001, np.array([0.19, 0.5, 0.19]), ZERO, ZERO)
    assert v.limit == "hard_stroke" and sup.state is SafetyState.ESTOP and not sup.braking and not sup.homed
    assert np.all(sup.gate(np.ones(3)) == 0.0)


@pytest.mark.parametrize(("cause", "call"), [("encoder_jump", "update"), ("non_finite_output", "update"),
                                             ("hardware", "fault"), ("estop_input", "estop"), ("operator", "cat0")])
def test_category_0_causes_end_a_braking(cause, call):
    """An encoder jump, a NaN output, a dead card, the e-stop input or an explicit category 0 stop the braking."""
    sup = braking_in(SafetyState.READY)
    sup.estop("operator")
    assert sup.braking
    if call == "update":
        kw = {"count_step": 10**7} if cause == "encoder_jump" else {}
        volts = np.array([math.nan, 0.0, 0.0]) if cause == "non_finite_output" else ZERO
        assert sup.update(0.0, 0.001, MID, ZERO, volts, **kw).limit == cause
    elif call == "fault":
        sup.fault(cause, "card gone")
    else:
        sup.estop(cause, category=0 if call == "cat0" else None)
    assert not sup.braking and sup.state is SafetyState.ESTOP


def test_end_braking_powers_off_and_reset_then_works():
    """end_braking records why, cuts the output; the reset after it leads to idle with the homing kept."""
    events = []
    sup = braking_in(SafetyState.RUNNING, on_event=events.append)
    sup.estop("operator")
    sup.end_braking("at rest", t=2.0)
    assert not sup.braking and not sup.amplifiers_enabled and "at rest" in events[-1].message
    assert sup.reset() and sup.state is SafetyState.IDLE and sup.homed


def test_unpowered_platform_landing_on_its_lower_stops_latches_nothing():
    """Output off, a slider read below the lower hard stroke (landing on the stop) latches nothing and
    keeps the homing; reset waits until it reads within; above the upper stroke still e-stops."""
    sup = in_state(SafetyState.ESTOP)
    low = np.array([0.019, 0.19, 0.19])
    assert sup.update(0.0, 0.001, low, ZERO, ZERO).limit == "hard_stroke"
    assert sup.cause == "test" and sup.homed and not sup.reset()
    sup.update(0.001, 0.001, MID, ZERO, ZERO)
    assert sup.reset() and sup.state is SafetyState.IDLE
    sup.update(0.002, 0.001, low, ZERO, ZERO)
    assert sup.state is SafetyState.IDLE and sup.homed
    sup.update(0.003, 0.001, np.array([0.19, 0.37, 0.19]), ZERO, ZERO)
    assert sup.state is SafetyState.ESTOP and not sup.homed


def test_stop_categories_must_be_0_or_1():
    """A stop category other than 0 or 1 is refused naming the setting."""
    with pytest.raises(SafetyError, match="estop_category must be the stop category 0 or 1"):
        Supervisor(LIMITS, estop_category=2)
