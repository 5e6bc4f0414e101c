"""Dynamic parameter identification on the virtual robot.

server.experiments.identification (the procedure) and server.model.identification (the estimate).
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import tomli_w

from server.errors import ConfigError
from server.experiments.identification import identify
from server.model import Robot, load_robot
from server.model.estimation import IllConditionedError
from server.model.identification import measured_rows
from server.model.model_file import load_model

ROBOT = load_robot()
FAST = dict(candidates=40, max_evaluations=250, periods=6, validation_seconds=6.0)
"""A quick excitation search: enough to see a payload, not to separate every base parameter."""
FULL_SEARCH = dict(periods=6, validation_seconds=6.0)
"""The default excitation search (seed 0): a quick one left slider 2's mass and rod 2's first
moment near-collinear with numpy 2.4 / scipy 1.17 (condition 452 instead of 336)."""


@pytest.fixture(scope="module")
def result():
    return identify(ROBOT, seed=0, **FULL_SEARCH)


def test_parameters_carrying_force_are_recovered_within_5_percent(result):
    """With encoder quantisation and 1% force noise every base parameter carrying > 1% of the force is within 5%."""
    carrying = [r for r in result.rows if r.contribution > 0.01]
    assert len(carrying) >= 12  # masses, first moments, inertias, drives and friction
    for r in carrying:
        assert r.identified, f"{r.name} carries {100 * r.contribution:.1f}% but was not identified"
        assert abs(r.relative_error) < 0.05, f"{r.name}: {r.estimate:g} vs {r.true:g}"


def test_validation_force_error_is_small(result):
    """On a different trajectory the predicted force RMS error is under 3% of the RMS force."""
    assert result.validation_error_percent < 3.0
    assert result.estimate.condition < 1e3 and result.planned_condition > 1.0


def test_set_aside_parameters_carry_almost_no_force(result):
    """Parameters kept at their nominal values are those that carry < 1% of the force."""
    for r in result.rows:
        if not r.identified:
            assert r.contribution < 0.01 and r.std == 0.0


def test_payload_on_the_plant_is_identified():
    """A 2 kg payload the robot file does not know shows up in the identified platform mass."""
    plant = ROBOT.params.replace(inertia={"payload_mass": 2.0, "payload_com": [0.0, 0.0, 0.04],
                                          "payload_inertia": [0.004, 0.004, 0.006]})
    res = identify(ROBOT, seed=1, plant=plant, **FAST)
    m = next(r for r in res.rows if r.name == "platform.m")
    assert m.true == pytest.approx(6.6, abs=0.01) and abs(m.relative_error) < 0.05
    model = res.model(ROBOT)
    nominal = ROBOT.params
    g_id = model.gravity(ROBOT.home.sliders)
    g_plant = Robot(plant).dynamics.gravity(ROBOT.home.sliders)
    assert np.allclose(g_id, g_plant, rtol=0.02)
    assert not np.allclose(g_id, Robot(nominal).dynamics.gravity(ROBOT.home.sliders), rtol=0.05)


def test_model_file_round_trip_and_refusals(result, tmp_path):
    """The written model loads back to the same terms; another robot's or a damaged file is refused."""
    path = result.save(tmp_path / "model.toml", ROBOT)
    loaded = load_model(path, ROBOT.params)
    assert np.allclose(loaded.values, result.values) and loaded.info["condition_number"] > 0
    m1 = loaded.dynamic_model(ROBOT.params)
    s, sd = ROBOT.home.sliders, np.array([0.05, -0.02, 0.03])
    assert np.allclose(m1.terms(s, sd).M, result.model(ROBOT).terms(s, sd).M)
    other = ROBOT.params.replace(geometry={"rod_length": 0.31}, inertia={"rod_com": 0.155})
    with pytest.raises(ConfigError, match=r"another robot: geometry.rod_length = 0.3 m in the model, 0.31 m"):
        load_model(path, other)
    text = path.read_text()
    cut = text.replace('name = "drive3.fc"', 'name = "drive9.fc"')
    (tmp_path / "bad.toml").write_text(cut)
    with pytest.raises(ConfigError, match=r"missing: drive3.fc"):
        load_model(tmp_path / "bad.toml", ROBOT.params)
    doc = tomllib.loads(text)
    doc["parameter"][3]["value"] = float("nan")
    (tmp_path / "nan.toml").write_text(tomli_w.dumps(doc))
    with pytest.raises(ConfigError, match=r"platform.mz: 'value' must be a finite number"):
        load_model(tmp_path / "nan.toml", ROBOT.params)
    (tmp_path / "x.toml").write_text("[model]\nformat = 'other'\n")
    with pytest.raises(ConfigError, match="not a prs3 model file"):
        load_model(tmp_path / "x.toml", ROBOT.params)


def test_data_without_motion_are_refused():
    """A run that never moves cannot identify anything: a clear IllConditionedError, not numbers."""
    from server.control import JointReference, create_controller
    from server.control.runtime.runner import run_closed_loop
    from server.io.sim import SimHardware
    from server.model.dynamics import base_parameters

    hw = SimHardware(ROBOT.params, seed=5, start=ROBOT.home.sliders)
    pid = create_controller("pid", ROBOT.dynamics, ROBOT.params)
    log = run_closed_loop(ROBOT, hw, pid, lambda k, t: JointReference.hold(ROBOT.home.sliders), 2000)
    base = base_parameters(ROBOT.params)
    k, f, j = measured_rows(ROBOT, base, log)
    from server.model.estimation import relevant_parameters

    with pytest.raises(IllConditionedError, match=r"too few|ill-conditioned"):
        relevant_parameters(k, f, j)


def test_on_the_prototype_plant_every_carrying_parameter_is_recovered_but_what_eq_12_cannot_hold():
    """The prototype preset with its Stribeck curve, friction ripple and cogging off (two-mass screw with
    backlash, current loop, back-EMF, one period of latency, per-slider friction, breakaway, payload and
    noise on): every parameter carrying > 1 % of the force within 5 % of the plant's truth (friction
    scaled per slider, payload included). With them on, identification says they are not in the model."""
    from server.experiments.identification import unmodelled_effects
    from server.experiments.plant import fold_payload

    prototype = ROBOT.params.replace(sim={"preset": "prototype"})
    assert len(unmodelled_effects(prototype.sim)) == 3
    plant = fold_payload(ROBOT.params.replace(sim={"preset": "prototype", "stribeck_speed": 0.0,
                                                   "friction_ripple": 0.0, "cogging_torque": 0.0}))
    assert plant.sim.screw_stiffness > 0 and plant.sim.delay_periods == 1 and plant.sim.friction_scale != (1, 1, 1)
    res = identify(ROBOT, seed=0, plant=plant, force_noise=None, **FULL_SEARCH)
    assert res.settings["unmodelled_effects"] == [] and res.settings["latency_periods_aligned"] == 1
    carrying = [r for r in res.rows if r.contribution > 0.01]
    assert len(carrying) >= 12
    for r in carrying:
        assert r.identified and abs(r.relative_error) < 0.05, (r.name, r.true, r.estimate)
    fc = {r.name: r.true for r in res.rows}
    assert fc["drive2.fc"] == pytest.approx(15.0 * 1.15) and fc["drive3.fc"] == pytest.approx(15.0 * 0.9)
