"""Robot-file loading and validation (server.model.params)."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import pytest

from server.errors import ConfigError
from server.model.params import default_robot_path, load_params, params_from_dict


@pytest.fixture()
def raw() -> dict:
    return tomllib.loads(default_robot_path().read_text())


def test_default_robot_has_design_values():
    """The shipped robot file holds the default robot's values (the paper's drive, chosen geometry), SI units."""
    p = load_params()
    assert p.geometry.base_radius == 0.200 and p.geometry.platform_radius == 0.110
    assert p.geometry.rod_length == 0.300 and p.geometry.stroke == (0.02, 0.36)
    assert p.geometry.home_heave == 0.45
    assert p.inertia.slider_mass == 1.2 and p.inertia.rod_mass == 0.6
    assert p.inertia.rod_com == 0.150 and p.inertia.rod_inertia == 0.0045
    assert p.inertia.platform_mass == 4.0 and p.inertia.platform_com == (0.0, 0.0, 0.015)
    assert p.inertia.platform_inertia == ((0.025, 0, 0), (0, 0.025, 0), (0, 0, 0.045))
    d = p.drive
    assert (d.screw_lead, d.rotor_inertia, d.torque_constant, d.amplifier_gain) == (0.010, 3.0e-5, 0.53, 1.0)
    assert (d.motor_peak_torque, d.continuous_torque) == (11.43, 2.86)
    assert d.max_speed == pytest.approx(2000 * 2 * math.pi / 60)
    assert (d.dac_bits, d.dac_range, d.dac_channels) == (12, (-10.0, 10.0), 4)
    assert (d.encoder_counts_per_rev, d.encoder_counter_bits) == (10000, 32)
    assert (d.viscous_friction, d.coulomb_friction) == (40.0, 15.0)
    assert p.control.period == 0.001 and p.gravity == 9.81
    assert p.workspace.roll_range == pytest.approx((-math.radians(20), math.radians(20)))


def test_drive_derived_quantities():
    """Force per volt is 2π/lead·K_t·K_amp and the reflected inertia J·(2π/lead)²."""
    d = load_params().drive
    assert d.force_per_volt == pytest.approx(2 * math.pi / 0.01 * 0.53 * 1.0)
    assert d.reflected_inertia == pytest.approx(3e-5 * (2 * math.pi / 0.01) ** 2)
    assert d.counts_per_metre == pytest.approx(1e6)


def test_to_dict_round_trips(raw):
    """to_dict() is accepted back by the loader and gives the same parameters."""
    p = load_params()
    assert params_from_dict(p.to_dict()) == p


def test_degree_and_rpm_spellings_convert(raw):
    """<key>_deg and <key>_rpm give the same SI value as the SI key."""
    a = copy.deepcopy(raw)
    a["workspace"].pop("joint_cone_deg")
    a["workspace"]["joint_cone"] = math.radians(35.0)
    a["drive"].pop("max_speed_rpm")
    a["drive"]["max_speed"] = 2000 * 2 * math.pi / 60
    assert params_from_dict(a) == params_from_dict(raw)


def test_both_spellings_refused(raw):
    """Giving the SI key and its _deg twin at once is an error naming both."""
    raw["workspace"]["joint_cone"] = 0.5
    with pytest.raises(ConfigError, match=r"joint_cone.*joint_cone_deg"):
        params_from_dict(raw)


@pytest.mark.parametrize(("section", "key", "value", "pattern"), [
    ("geometry", "rod_length", None, r"missing key 'geometry.rod_length' \[m\]"),
    ("geometry", "rod_length", "long", r"'geometry.rod_length' must be a number \[m\]"),
    ("geometry", "rod_length", float("nan"), r"'geometry.rod_length' must be finite \[m\]"),
    ("geometry", "rod_length", float("inf"), r"must be finite"),
    ("geometry", "rod_length", -0.3, r"'geometry.rod_length' = -0.3 \[m\] must be > 0"),
    ("inertia", "slider_mass", -1.2, r"'inertia.slider_mass' = -1.2 \[kg\] must be > 0"),
    ("inertia", "rod_mass", 0.0, r"'inertia.rod_mass' = 0 \[kg\] must be > 0"),
    ("geometry", "stroke", [0.36, 0.02], r"'geometry.stroke' must be \[low, high\] with low < high \[m\]"),
    ("geometry", "stroke", [0.02], r"list of 2 numbers"),
    ("drive", "dac_bits", 12.5, r"'drive.dac_bits' must be an integer \[bit\]"),
    ("drive", "dac_bits", True, r"'drive.dac_bits' must be an integer"),
    ("drive", "dac_bits", 0, r"'drive.dac_bits' = 0 \[bit\] must be >= 1"),
    ("drive", "dac_range", [0.0, 10.0], r"'drive.dac_range'.*must be bipolar"),
    ("inertia", "platform_inertia", [0.025, -0.025, 0.045], r"'inertia.platform_inertia' must be positive definite"),
    ("inertia", "platform_inertia", [0.01, 0.01, 0.045], r"triangle inequality"),
    ("inertia", "platform_inertia", [[0.02, 0.01, 0], [0, 0.02, 0], [0, 0, 0.03]], r"must be symmetric"),
    ("inertia", "platform_com", [0.0, 0.0], r"'inertia.platform_com' must be a list of 3 numbers"),
    ("workspace", "min_inverse_condition", 1.5, r"must be < 1"),
    ("control", "period", 0.0, r"'control.period' = 0 \[s\] must be > 0"),
    ("geometry", "rod_lenght", 0.3, r"unknown key 'geometry.rod_lenght' \(valid: .*rod_length"),
])
def test_bad_values_are_refused_with_key_unit_and_bound(raw, section, key, value, pattern):
    """Each malformed value gives a ConfigError naming the key, its unit and the bound."""
    if value is None:
        raw[section].pop(key)
    else:
        raw[section][key] = value
    with pytest.raises(ConfigError, match=pattern):
        params_from_dict(raw)


@pytest.mark.parametrize(("section", "key", "value", "pattern"), [
    ("control", "period", 1e-9, r"'control.period' = 1e-09 \[s\] must be >= 0.0001 \(below 0.1 ms every cycle"),
    ("control", "period", 1.0, r"'control.period' = 1 \[s\] must be <= 0.1"),
    ("hardware", "watchdog", 1e9, r"'hardware.watchdog' = 1e\+09 \[s\] must be <= 1"),
    ("hardware", "watchdog", 0.0005, r"'hardware.watchdog' = 0.0005 \[s\] must be > control.period = 0.001 \[s\]"),
    ("inertia", "platform_mass", 1e300,
     r"'inertia.platform_mass' = 1e\+300 \[kg\] must be <= 1000 \(a lab-scale robot\)"),
    ("inertia", "slider_mass", 1e-300, r"'inertia.slider_mass' = 1e-300 \[kg\] must be >= 0.001 \(a lab-scale robot\)"),
    ("inertia", "payload_mass", 1e6, r"'inertia.payload_mass' = 1e\+06 \[kg\] must be <= 1000"),
    ("inertia", "rod_inertia", 1e9, r"'inertia.rod_inertia' = 1e\+09 \[kg\*m\^2\] must be <= 100"),
    ("inertia", "platform_inertia", [1e6, 1e6, 1e6], r"'inertia.platform_inertia' has a principal moment 1e\+06 "
                                                     r"\[kg\*m\^2\], must be <= 100 \(a lab-scale robot\)"),
    ("geometry", "rod_length", 1e9, r"'geometry.rod_length' = 1e\+09 \[m\] must be <= 5 \(a lab-scale robot\)"),
    ("workspace", "roll_range_deg", [-200.0, 200.0],
     r"'workspace.roll_range' = -3.49066 \[rad\] must be >= -1.5708 \(±90°"),
    ("workspace", "pitch_range_deg", [-20.0, 95.0], r"'workspace.pitch_range' = 1.65806 \[rad\] must be <= 1.5708"),
    ("workspace", "roll_range_deg", [5.0, 20.0],
     r"'workspace.roll_range' = \[0.0872665, 0.349066\] \[rad\] must contain the home pose's 0"),
    ("workspace", "heave_range", [0.46, 0.54], r"'workspace.heave_range' = \[0.46, 0.54\] \[m\] must contain the home"),
])
def test_physically_absurd_values_are_refused(raw, section, key, value, pattern):
    """Absurd periods, watchdogs, masses, inertias, lengths and ranges are refused, naming key, unit, bound."""
    raw.setdefault(section, {})
    for alt in (key, key.removesuffix("_deg")):
        raw[section].pop(alt, None)
    raw[section][key] = value
    with pytest.raises(ConfigError, match=pattern):
        params_from_dict(raw)


def test_unassemblable_geometry_is_refused(raw):
    """A rod shorter than the rail-to-joint offset cannot be assembled."""
    raw["geometry"]["rod_length"] = 0.08
    with pytest.raises(ConfigError, match=r"rod_length.*rail-to-joint offset.*0.09"):
        params_from_dict(raw)


def test_missing_section_and_unknown_section(raw):
    """A missing [drive] or an unknown top-level key is named."""
    bad = copy.deepcopy(raw)
    bad.pop("drive")
    with pytest.raises(ConfigError, match=r"missing section \[drive\]"):
        params_from_dict(bad)
    raw["motors"] = {}
    with pytest.raises(ConfigError, match=r"unknown key 'motors'"):
        params_from_dict(raw)


def test_file_errors(tmp_path: Path):
    """A missing file and a file that is not TOML give clear errors; a ConfigError is a ValueError."""
    with pytest.raises(ConfigError, match="not found"):
        load_params(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\nbase_radius = ")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_params(bad)


def test_custom_file_loads(tmp_path: Path):
    """A user's robot file with other dimensions loads and keeps its values."""
    text = default_robot_path().read_text().replace("rod_length = 0.300", "rod_length = 0.320")
    f = tmp_path / "robot.toml"
    f.write_text(text)
    assert load_params(f).geometry.rod_length == 0.320


@pytest.mark.parametrize(("section", "key", "value", "pattern"), [
    ("safety", "estop_category", 2,
     r"'safety.estop_category' = 2 \[\] must be <= 1 \(IEC 60204-1 stop category 0 or 1\)"),
    ("safety", "fault_category", True, r"'safety.fault_category' must be an integer"),
    ("safety", "braking_deceleration", 0.0, r"'safety.braking_deceleration' = 0 \[m/s\^2\] must be > 0"),
    ("safety", "max_braking_time", 0.02,
     r"'safety.max_braking_time' = 0.02 \[s\] must be >= 0.0366667 \[s\]: braking from the top slider speed 0.3333"),
    ("safety", "rest_speed", -1.0, r"'safety.rest_speed' = -1 \[m/s\] must be > 0"),
    ("safety", "stop_kind", 0, r"unknown key 'safety.stop_kind'"),
    ("hardware", "holding_brakes", 1, r"'hardware.holding_brakes' must be true or false"),
    ("hardware", "brake_engage_time", 2.0, r"'hardware.brake_engage_time' = 2 \[s\] must be <= 1"),
    ("hardware", "brake_holding_force", 0.0, r"'hardware.brake_holding_force' = 0 \[N\] must be > 0"),
    ("hardware", "watchdog_channel", 0, r"'hardware' digital outputs .* must be different channels"),
    ("hardware", "brake_channel", -1, r"'hardware.brake_channel' = -1 \[\] must be >= 0"),
])
def test_stop_and_brake_settings_are_validated_with_key_unit_and_bound(raw, section, key, value, pattern):
    """[safety] and the brake/watchdog keys of [hardware]: bad values refused naming key, unit and bound."""
    raw.setdefault(section, {})[key] = value
    with pytest.raises(ConfigError, match=pattern):
        params_from_dict(raw)


def test_default_robot_stops_in_category_1_with_brakes():
    """The shipped robot: category 1 for e-stops and faults, 20 m/s^2 braking, holding brakes."""
    p = load_params()
    assert (p.safety.estop_category, p.safety.fault_category, p.safety.braking_deceleration) == (1, 1, 20.0)
    assert p.hardware.holding_brakes and p.to_dict()["safety"]["max_braking_time"] == 0.5


# -- [sim]: the virtual robot's imperfections ----------------------------------------------------
def test_sim_section_defaults_to_the_ideal_plant(raw):
    """Without [sim] every effect is off: no lag, rigid screw, no play, no latency, no payload, no noise."""
    from server.model.params import Sim

    sim = params_from_dict(raw).sim
    assert sim == Sim() and sim.preset == "ideal"
    assert sim.friction_scale == (1.0, 1.0, 1.0)
    numeric = [v for k, v in vars(sim).items() if k not in ("preset", "friction_scale", "friction_ripple_wavelength",
                                                            "cogging_cycles")]
    assert numeric and all(v == 0 for v in numeric)
    assert sim.latency(0.01) == 0.0


def test_sim_preset_fills_the_keys_a_file_leaves_out(raw):
    """preset = "prototype" gives SIM_PRESETS' values; a key the file sets wins (also in rpm)."""
    from server.model.params import SIM_PRESETS

    proto = SIM_PRESETS["prototype"]
    p = params_from_dict({**raw, "sim": {"preset": "prototype"}})
    for key, value in proto.items():
        assert getattr(p.sim, key) == (tuple(value) if isinstance(value, list) else value), key
    q = params_from_dict({**raw, "sim": {"preset": "prototype", "delay_periods": 3, "no_load_speed_rpm": 3000.0}})
    assert q.sim.delay_periods == 3 and q.sim.no_load_speed == pytest.approx(3000.0 * math.pi / 30.0)
    assert q.sim.screw_stiffness == proto["screw_stiffness"]
    assert q.sim.latency(0.01) == pytest.approx(0.03)


def test_sim_round_trips_and_replace_with_a_preset_starts_from_it(raw):
    """to_dict() reloads to the same plant; replace(sim={"preset": ...}) takes that preset's values whole."""
    p = params_from_dict(raw).replace(sim={"preset": "prototype", "backlash": 2e-6})
    assert params_from_dict(p.to_dict()).sim == p.sim and p.sim.backlash == 2e-6
    assert p.replace(sim={"delay": 0.002}).sim.screw_stiffness == p.sim.screw_stiffness
    assert p.replace(sim={"preset": "ideal"}).sim.screw_stiffness == 0.0


@pytest.mark.parametrize(("sim", "pattern"), [
    ({"preset": "perfect"}, r"'sim.preset' must be one of 'ideal', 'prototype', got 'perfect'"),
    ({"current_bandwidth": -1.0}, r"'sim.current_bandwidth' = -1 \[Hz\] must be >= 0"),
    ({"backlash": 1e-5}, r"'sim.backlash' = 1e-05 \[m\] needs sim.screw_stiffness > 0"),
    ({"breakaway_friction": 10.0}, r"'sim.breakaway_friction' = 10 \[N\] must be >= drive.coulomb_friction = 15"),
    ({"no_load_speed_rpm": 1500.0}, r"'sim.no_load_speed' = 157.08 \[rad/s\] must be > drive.max_speed"),
    ({"delay": 0.06}, r"latency .* = 0.06 \[s\] must be < hardware.watchdog = 0.05"),
    ({"friction_scale": [1.0, 0.0, 1.0]}, r"'sim.friction_scale' = 0 \[\] must be >= 0.1"),
    ({"cogging_cycles": 0}, r"'sim.cogging_cycles' = 0 \[1/rev\] must be >= 1"),
    ({"stiffness": 1e6}, r"unknown key 'sim.stiffness'"),
])
def test_sim_values_are_refused_with_key_unit_and_bound(raw, sim, pattern):
    with pytest.raises(ConfigError, match=pattern):
        params_from_dict({**raw, "sim": sim})


def test_the_robot_files_commented_sim_block_names_every_key_and_loads(raw):
    """The shipped file documents [sim] as a commented block: uncommented, it loads, with every Sim key once."""
    import dataclasses

    from server.model.params import Sim

    block = default_robot_path().read_text().split("# [sim]\n", 1)[1]
    table = tomllib.loads("\n".join(line[2:] for line in block.splitlines()))
    names = {k.removesuffix("_rpm") for k in table}
    assert names == {f.name for f in dataclasses.fields(Sim)}
    assert params_from_dict({**raw, "sim": table}).sim == Sim()
