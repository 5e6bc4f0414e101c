"""The stability bound of the gains: computed loop against the virtual robot, enforcement, messages."""

from __future__ import annotations

import re

import numpy as np
import pytest

from server.control import (
    BUILTIN_CONTROLLERS,
    PDG,
    PID,
    JointReference,
    SlotineLi,
    create_controller,
    stability,
)
from server.control.inverse_dynamics import InverseDynamicsIntegral
from server.control.runtime.runner import run_closed_loop
from server.errors import ControllerError, InvalidGain
from server.experiments.tuning import bandwidth, choose_gains
from server.io.sim import SimHardware
from server.model import load_robot

ROBOT = load_robot()
PARAMS = ROBOT.params
MODEL = ROBOT.dynamics
HOME = np.array(ROBOT.home.sliders)
PLANT = stability.joint_plant(PARAMS)
PERIODS = (1e-3, 1e-2)


def _home_plant(viscous: float) -> stability.JointPlant:
    """The masses of M at the home pose only (where the simulations below run)."""
    eig = np.linalg.eigvalsh(MODEL.mass_matrix(HOME))
    return stability.JointPlant((float(eig[0]), float(eig[-1])), viscous, 1)


def _simulate(cls, gains, period: float) -> tuple[float, float, float]:
    """(|e| at the start, largest |e| over the last fifth, saturated fraction there) of a set-point run
    on the frictionless virtual robot (the bound neglects Coulomb friction, which only dissipates)."""
    law = cls(MODEL, PARAMS, gains)  # built directly: no stability check in the way
    hw = SimHardware(PARAMS, seed=3, friction=False)
    offset = np.array([5e-4, -4e-4, 3e-4])
    ref = JointReference.hold(HOME + offset)
    n = 500  # periods: 0.5 s at 1 ms, 5 s at 10 ms
    log = run_closed_loop(ROBOT, hw, law, lambda k, t: ref, n, period=period, start=HOME, on_violation="record")
    tail = slice(n - n // 5, n)
    return float(np.abs(offset).max()), float(np.abs(log.error[tail]).max()), float(log.saturated[tail].mean())


def test_mass_range_covers_the_home_pose_and_is_cached():
    """The workspace mass range brackets M's eigenvalues at home, and is computed once per model."""
    eig = np.linalg.eigvalsh(MODEL.mass_matrix(HOME))
    lo, hi = PLANT.mass_range
    assert lo <= eig[0] and eig[-1] <= hi and PLANT.poses > 50
    assert stability.joint_plant(PARAMS) is PLANT and PLANT.viscous == pytest.approx(PARAMS.drive.viscous_friction)


@pytest.mark.parametrize("period", PERIODS)
def test_defaults_and_tuned_gains_of_every_law_are_stable(period):
    """Every law's defaults and the experiments' tuned gains pass at 1 ms and 10 ms."""
    bw = bandwidth(ROBOT, MODEL, period)
    for cls in BUILTIN_CONTROLLERS:
        assert stability.stable(cls, None, period, PLANT).stable, cls.name
        choice = choose_gains(cls.name, bw)
        assert stability.stable(cls, choice.gains, period, PLANT).stable, cls.name
        create_controller(cls.name, MODEL, PARAMS, choice.gains, period=period,
                          friction_compensation=choice.friction_compensation)


@pytest.mark.parametrize("cls, gain", [(PDG, "kp"), (PDG, "kd"), (InverseDynamicsIntegral, "kd"),
                                       (SlotineLi, "lambda"), (PID, "kp")])
@pytest.mark.parametrize("period", PERIODS)
def test_bound_separates_settling_from_diverging_on_the_virtual_robot(cls, gain, period):
    """Through the real ControlCycle on SimHardware: 0.9x the computed bound (margin 0) settles, 1.2x diverges."""
    bound = stability.largest_safe(cls, gain, None, period, _home_plant(0.0), margin=0.0)
    start, end, saturated = _simulate(cls, {gain: 0.9 * bound}, period)
    assert end < 0.85 * start and saturated == 0.0  # decaying (a large kd leaves one slow, overdamped mode)
    start, end, saturated = _simulate(cls, {gain: 1.2 * bound}, period)
    assert end > 2.0 * start or saturated > 0.1


def test_largest_safe_lies_on_the_boundary():
    """At the returned value the loop is stable with margin; 1 % above it is not."""
    for cls, gain in ((PDG, "kp"), (PDG, "kd"), (PID, "ki"), (SlotineLi, "lambda")):
        bound = stability.largest_safe(cls, gain, None, 1e-3, PLANT)
        assert stability.stable(cls, {gain: bound}, 1e-3, PLANT).stable
        assert not stability.stable(cls, {gain: bound * 1.01}, 1e-3, PLANT).stable


def test_a_gain_that_cannot_destabilise_returns_its_declared_bound():
    """i_limit does not enter the linear loop: its bound is the declared upper bound."""
    assert stability.largest_safe(PID, "i_limit", None, 1e-3, PLANT) == PID.gain_specs[3].upper


def test_margin_and_compute_delay_lower_the_bound():
    """A wider margin or a compute delay gives a smaller largest stable kp."""
    free = stability.largest_safe(PDG, "kp", None, 1e-3, PLANT, margin=0.0)
    assert stability.largest_safe(PDG, "kp", None, 1e-3, PLANT) < free
    assert stability.largest_safe(PDG, "kp", None, 1e-3, PLANT, margin=0.0, delay=1e-4) < free


@pytest.mark.parametrize("gains, name, unit", [({"kp": 1e8}, "kp", r"N/m"), ({"kd": 1e6}, "kd", r"N\*s/m")])
def test_kp_1e8_and_kd_1e6_on_pdg_are_refused_with_the_largest_safe_value(gains, name, unit):
    """The reproduced defect: refused naming gain, unit, joint and the largest stable value at the period."""
    law = create_controller("pd-g", MODEL, PARAMS)
    bound = stability.largest_safe(PDG, name, gains, 1e-3, PLANT)
    match = (rf"PD\+G gain '{name}' \[{unit}\] = .* at joint 1 makes the sampled closed loop unstable .*"
             rf"largest stable value {re.escape(f'{bound:.4g}')} at period 0.001 s")
    with pytest.raises(InvalidGain, match=match):
        law.set_gains(gains)
    assert law.gains[name].tolist() == [PDG.gain_specs[0 if name == "kp" else 1].default] * 3
    law.set_gains({name: bound}, ramp=0.0)  # the value it names is accepted
    with pytest.raises(InvalidGain, match=match):
        create_controller("pd-g", MODEL, PARAMS, gains)


def test_bound_follows_the_period_given_to_create_controller():
    """kp = 2e5 N/m is stable at 1 ms and refused at 10 ms (bound ~8e4)."""
    create_controller("pd-g", MODEL, PARAMS, {"kp": 2e5})
    with pytest.raises(InvalidGain, match=r"largest stable value 8\.\d+e\+04 at period 0.01 s"):
        create_controller("pd-g", MODEL, PARAMS, {"kp": 2e5}, period=0.01)


def test_lowering_kd_names_the_gain_to_lower_instead():
    """kd too low for a high kp: the refusal names kp's largest stable value with the new kd."""
    law = create_controller("pd-g", MODEL, PARAMS, {"kp": 5e5})
    with pytest.raises(InvalidGain, match=r"gain 'kp' \[N/m\] = 500000 at joint 1 with the new kd .*largest stable"):
        law.set_gains({"kd": 50.0})


def test_per_joint_gains_name_the_joint():
    """Only joint 3's kp is too large: the message names joint 3."""
    law = create_controller("pd-g", MODEL, PARAMS)
    with pytest.raises(InvalidGain, match=r"= 1e\+07 at joint 3 makes"):
        law.set_gains({"kp": [1.5e4, 1.5e4, 1e7]})


def test_law_without_a_stability_model_is_not_bounded():
    """A plug-in law is not modelled: supported() is False and stable() says so."""

    class Spring(PDG):
        name = "spring-test"

    assert stability.supported(PDG) and not stability.supported(Spring)
    with pytest.raises(ControllerError, match="no stability model"):
        stability.stable(Spring, None, 1e-3, PLANT)
    assert stability.guard(Spring, PARAMS) is None


def test_cli_lists_the_largest_stable_value_of_every_gain(capsys):
    """`prs3 controllers --json --period 0.01` gives each built-in gain's bound at 10 ms, as largest_safe does."""
    import json

    from server.cli import main

    assert main(["controllers", "--json", "--period", "0.01"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)["controllers"]}
    kp = next(g for g in rows["pd-g"]["gains"] if g["name"] == "kp")
    assert kp["stable_upper"] == pytest.approx(stability.largest_safe(PDG, "kp", None, 0.01, PLANT))
    assert rows["pd-g"]["stability"]["period"] == 0.01 and rows["pd-g"]["stability"]["defaults_stable"]
    assert main(["controllers"]) == 0
    assert "stable <= 8.917e+05" in capsys.readouterr().out  # PD+G's kp at the robot's 1 ms
