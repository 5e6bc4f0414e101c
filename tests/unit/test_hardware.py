"""The hardware interface: lifecycle, per-cycle status, command path, [hardware] parameters."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

from server.errors import ConfigError, HardwareError
from server.io import Lifecycle, Status
from server.model.params import Hardware, default_robot_path, load_params, params_from_dict
from tests.hardware_fakes import SliderRig


@pytest.fixture()
def params():
    return load_params()


@pytest.fixture()
def rig(params):
    return SliderRig(params)


def test_lifecycle_happy_path_sequences_outputs_safely(rig):
    """configure → activate → deactivate → cleanup; 0 V always precedes enabling the amplifiers."""
    assert rig.state is Lifecycle.UNCONFIGURED
    rig.configure()
    assert rig.state is Lifecycle.INACTIVE and rig.enables == [False] and rig.writes == [(0.0, 0.0, 0.0)]
    rig.activate()
    assert rig.state is Lifecycle.ACTIVE and rig.amplifiers_enabled
    assert rig.writes[-1] == (0.0, 0.0, 0.0) and rig.enables[-1] is True
    rig.deactivate()
    assert rig.state is Lifecycle.INACTIVE and not rig.amplifiers_enabled and rig.writes[-1] == (0.0, 0.0, 0.0)
    rig.cleanup()
    assert rig.state is Lifecycle.UNCONFIGURED and not rig.opened


@pytest.mark.parametrize(("start", "call"), [
    ("unconfigured", "activate"), ("unconfigured", "deactivate"), ("unconfigured", "cleanup"),
    ("inactive", "configure"), ("inactive", "deactivate"), ("active", "configure"),
    ("active", "activate"), ("active", "cleanup"),
])
def test_refused_transitions_name_the_needed_state(rig, start, call):
    """A transition from the wrong state raises HardwareError naming the state it needs."""
    if start != "unconfigured":
        rig.configure()
    if start == "active":
        rig.activate()
    with pytest.raises(HardwareError, match="needs state"):
        getattr(rig, call)()
    assert rig.state.value == start


def test_configure_failure_is_a_clear_error_and_leaves_unconfigured(rig):
    """A missing device raises HardwareError at configure naming it; the state stays UNCONFIGURED."""
    rig.fail_open = True
    with pytest.raises(HardwareError, match="/dev/rig0"):
        rig.configure()
    assert rig.state is Lifecycle.UNCONFIGURED


def test_read_and_write_never_raise_and_keep_the_error(rig):
    """A card that stops answering gives ERROR with the message kept, not an exception."""
    assert rig.read(0.0, 0.001) is Status.ERROR and "configure first" in rig.last_error
    rig.configure()
    rig.activate()
    assert rig.read(0.0, 0.001) is Status.OK
    rig.fail_read = True
    assert rig.read(0.001, 0.001) is Status.ERROR and "counter card does not answer" in rig.last_error
    rig.fail_write = True
    assert rig.write(0.001, 0.001) is Status.ERROR and "DAC does not answer" in rig.last_error
    assert rig.error_count == 3


def test_handle_error_makes_safe_and_unconfigures(rig):
    """on_error writes 0 V, disables the amplifiers, closes; a failing one finalizes."""
    rig.configure()
    rig.activate()
    rig.set_command([1.0, 1.0, 1.0])
    rig.write(0.0, 0.001)
    assert rig.handle_error() is Lifecycle.UNCONFIGURED
    assert rig.writes[-1] == (0.0, 0.0, 0.0) and rig.enabled is False and not rig.opened
    rig.configure()
    rig.fail_write = True
    assert rig.handle_error() is Lifecycle.FINALIZED
    assert rig.enabled is False and "could not make the hardware safe" in rig.last_error


def test_write_applies_signs_and_clips_to_the_drive_limits(params):
    """Commanded volts are signed by hardware.dac_signs and clipped to the DAC/peak-current range."""
    p = params.replace(hardware={"dac_signs": [1, -1, 1]})
    rig = SliderRig(p)
    rig.configure()
    rig.activate()
    rig.set_command(np.array([2.5, 2.5, 50.0]))
    assert rig.write(0.0, 0.001) is Status.OK
    assert rig.volts == (2.5, -2.5, 10.0)
    np.testing.assert_array_equal(rig.output, [2.5, -2.5, 10.0])


def test_inactive_write_puts_out_zero(rig):
    """Before activate the command never reaches the DAC."""
    rig.configure()
    rig.set_command([3.0, 3.0, 3.0])
    assert rig.write(0.0, 0.001) is Status.OK and rig.volts == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_writes_zero_and_reports(rig, bad):
    """A non-finite command puts 0 V on every channel and returns ERROR naming the slider."""
    rig.configure()
    rig.activate()
    rig.set_command([1.0, bad, 1.0])
    assert rig.write(0.0, 0.001) is Status.ERROR
    assert rig.volts == (0.0, 0.0, 0.0) and "slider 2" in rig.last_error


def test_watchdog_zeroes_output_after_a_long_period(rig):
    """A period longer than hardware.watchdog writes 0 V and returns ERROR naming the watchdog."""
    rig.configure()
    rig.activate()
    rig.set_command([1.0, 1.0, 1.0])
    assert rig.write(0.0, 0.001) is Status.OK and rig.volts == (1.0, 1.0, 1.0)
    assert rig.write(0.2, 0.2) is Status.ERROR
    assert rig.volts == (0.0, 0.0, 0.0) and "hardware.watchdog" in rig.last_error


def test_read_gives_positions_from_counts(rig):
    """Positions follow the true slider motion through counts, wrap-around and homing offset."""
    rig.configure()
    rig.home_to(rig.zero)
    assert rig.homed
    rig.x = [0.15 + 0.001234, 0.16 - 0.0005, 0.14]
    assert rig.read(0.0, 0.001) is Status.OK
    np.testing.assert_allclose(rig.positions, rig.x, atol=0.51e-6)
    assert rig.max_count_step == 1234


def test_deactivate_request_is_reported_by_write(rig):
    """A backend's own stop request comes back as DEACTIVATE."""
    rig.configure()
    rig.activate()
    rig.request_deactivate("amplifier tripped")
    assert rig.write(0.0, 0.001) is Status.DEACTIVATE


def test_robot_files_without_hardware_section_load_with_defaults():
    """[hardware] is optional: without it the sim backend and Hardware() defaults (no brakes)."""
    raw = tomllib.loads(default_robot_path().read_text())
    del raw["hardware"]
    p = params_from_dict(raw)
    assert p.hardware == Hardware() and p.hardware.backend == "sim" and not p.hardware.holding_brakes
    shipped = load_params().hardware
    assert shipped.backend == "sim" and shipped.holding_brakes and shipped.brake_holding_force == 200.0


def test_commented_hardware_example_in_default_robot_is_valid():
    """The commented lines of default_robot.toml's [hardware] section load when uncommented."""
    text = default_robot_path().read_text()
    block = text[text.index("\n[hardware]\n"):].split("\n# [sim]", 1)[0]  # [sim]'s block has a test of its own
    lines = [ln[2:] if ln.startswith("# ") and " = " in ln else ln for ln in block.splitlines()]
    raw = tomllib.loads(text)
    raw["hardware"] = tomllib.loads("\n".join(lines))["hardware"]
    hw = params_from_dict(raw).hardware
    assert hw.backend == "comedi" and hw.device == "/dev/comedi0" and hw.ao_channels == (0, 1, 2)
    assert hw.holding_brakes and (hw.enable_channel, hw.brake_channel, hw.watchdog_channel) == (0, 1, 2)


@pytest.mark.parametrize(("key", "value", "pattern"), [
    ("backend", "ni", r"'hardware.backend' must be one of 'sim', 'comedi'"),
    ("device", 0, r"'hardware.device' must be a string"),
    ("ao_channels", [0, 1], r"'hardware.ao_channels' must be a list of 3 integers"),
    ("ao_channels", [0, 0, 1], r"3 different channels"),
    ("ao_subdevice", -1, r"'hardware.ao_subdevice' = -1 \[\] must be >= 0"),
    ("encoder_signs", [1, 2, 1], r"'hardware.encoder_signs'.*\+1 or -1"),
    ("enable_active_low", 1, r"must be true or false"),
    ("watchdog", 0.0, r"'hardware.watchdog' = 0 \[s\] must be > 0"),
    ("homing_speed_tolerance", 0.05, r"homing_speed_tolerance.*must be < hardware.homing_speed"),
    ("port", 1, r"unknown key 'hardware.port'"),
])
def test_bad_hardware_values_are_refused(key, value, pattern):
    """Each malformed [hardware] value is a ConfigError naming the key and the bound or options."""
    raw = tomllib.loads(default_robot_path().read_text())
    raw["hardware"] = {key: value}
    with pytest.raises(ConfigError, match=pattern):
        params_from_dict(raw)


def test_hardware_round_trips_through_to_dict(params):
    """A non-default [hardware] survives to_dict() and back."""
    p = params.replace(hardware={"backend": "comedi", "counter_channels": [3, 2, 1], "enable_active_low": True})
    assert params_from_dict(copy.deepcopy(p.to_dict())) == p
    assert p.hardware.counter_channels == (3, 2, 1)
