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
    """The shipped robot file holds DESIGN.md's default values, in SI units."""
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
    with pytest.raises(ConfigError, match="joint_cone.*joint_cone_deg"):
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
