"""The Comedi backend against a fake of the comedilib calls (exact call sequence and raw values)."""

from __future__ import annotations

import numpy as np
import pytest

from server.errors import HardwareError
from server.io import ComediHardware, Lifecycle, Status
from server.io import _libcomedi as libcomedi
from server.io.comedi import make_safe
from server.model.params import load_params
from tests.hardware_fakes import FakeComedi, FakeSubdevice, counter_card, dio_card, pci1720

AO, CNT, DIO = "/dev/comedi0", "/dev/comedi1", "/dev/comedi2"


def make(hardware=None, devices=None):
    params = load_params().replace(hardware={"backend": "comedi", **(hardware or {})})
    lib = FakeComedi(devices or {AO: pci1720(), CNT: counter_card(), DIO: dio_card()})
    return ComediHardware(params, lib=lib), lib


def configured(**kw):
    hw, lib = make(**kw)
    hw.configure()
    return hw, lib


def test_configure_call_sequence_is_exact():
    """configure opens, checks driver/subdevices/range/resolution, then disables, brakes, writes 0 V, reads."""
    hw, lib = configured()
    expected = [("comedi_open", AO.encode()), ("comedi_open", CNT.encode()), ("comedi_open", DIO.encode()),
                ("comedi_get_driver_name", AO),
                ("comedi_get_n_subdevices", AO), ("comedi_get_subdevice_type", AO, 0), ("comedi_get_n_channels", AO, 0)]
    for ch in range(3):
        expected += [("comedi_find_range", AO, 0, ch, libcomedi.UNIT_VOLT, -10.0, 10.0),
                     ("comedi_get_range", AO, 0, ch, 3),
                     ("comedi_get_maxdata", AO, 0, ch)]
    expected += [("comedi_get_n_subdevices", CNT), ("comedi_get_subdevice_type", CNT, 0),
                 ("comedi_get_n_channels", CNT, 0)]
    expected += [("comedi_get_maxdata", CNT, 0, ch) for ch in range(3)]
    expected += [("comedi_get_n_subdevices", DIO), ("comedi_get_subdevice_type", DIO, 0),
                 ("comedi_get_n_channels", DIO, 0),
                 ("comedi_dio_config", DIO, 0, 0, libcomedi.COMEDI_OUTPUT),
                 ("comedi_dio_config", DIO, 0, 1, libcomedi.COMEDI_OUTPUT),
                 ("comedi_dio_config", DIO, 0, 2, libcomedi.COMEDI_OUTPUT),
                 ("comedi_dio_write", DIO, 0, 0, 0), ("comedi_dio_write", DIO, 0, 1, 0)]
    expected += [("comedi_data_write", AO, 0, ch, 3, libcomedi.AREF_GROUND, 2048) for ch in range(3)]
    expected += [("comedi_data_read", CNT, 0, ch, 0, libcomedi.AREF_GROUND) for ch in range(3)]
    assert lib.calls == expected
    assert hw.state is Lifecycle.INACTIVE


def test_activate_writes_zero_then_enables_and_deactivate_reverses():
    """activate: 0 V, enable high, brakes released; deactivate: 0 V, enable low, brakes engaged."""
    hw, lib = configured()
    mark = len(lib.calls)
    hw.activate()
    zeros = [("comedi_data_write", AO, 0, ch, 3, 0, 2048) for ch in range(3)]
    assert lib.since(mark) == [*zeros, ("comedi_dio_write", DIO, 0, 0, 1), ("comedi_dio_write", DIO, 0, 1, 1)]
    assert not hw.brakes_engaged
    mark = len(lib.calls)
    hw.deactivate()
    assert lib.since(mark) == [*zeros, ("comedi_dio_write", DIO, 0, 0, 0), ("comedi_dio_write", DIO, 0, 1, 0)]
    assert hw.brakes_engaged


def test_active_low_enable_line_is_inverted():
    """enable_active_low drives the line low to enable and high to disable."""
    hw, lib = configured(hardware={"enable_active_low": True, "enable_channel": 5})
    assert ("comedi_dio_write", DIO, 0, 5, 1) in lib.calls
    hw.activate()
    assert lib.calls[-2] == ("comedi_dio_write", DIO, 0, 5, 0)


@pytest.mark.parametrize(("volts", "codes"), [
    ((0.0, 0.0, 0.0), (2048, 2048, 2048)),
    ((5.0, -5.0, 2.5), (3072, 1024, 2560)),
    ((10.0, -10.0, 9.995), (4095, 0, 4095)),
    ((0.004, -0.003, 20.0), (2049, 2047, 4095)),
])
def test_write_puts_the_expected_raw_codes(volts, codes):
    """Raw D/A codes are round((V − lo)·2^12/(hi − lo)), clipped to [0, 4095], on the mapped channels,
    then the watchdog output toggles."""
    hw, lib = configured(hardware={"ao_channels": [3, 1, 0]})
    hw.activate()
    hw.set_command(np.array(volts))
    mark = len(lib.calls)
    assert hw.write(0.0, 0.001) is Status.OK
    writes = [("comedi_data_write", AO, 0, ch, 3, 0, code) for ch, code in zip((3, 1, 0), codes, strict=True)]
    assert lib.since(mark) == [*writes, ("comedi_dio_write", DIO, 0, 2, 1)]


def test_dac_signs_flip_the_code_around_zero():
    """A −1 in hardware.dac_signs mirrors that channel's code about 0 V (0x800)."""
    hw, lib = configured(hardware={"dac_signs": [1, -1, 1]})
    hw.activate()
    hw.set_command([1.0, 1.0, 1.0])
    mark = len(lib.calls)
    hw.write(0.0, 0.001)
    assert [c[-1] for c in lib.since(mark) if c[0] == "comedi_data_write"] == [2253, 1843, 2253]


def test_read_converts_raw_counts_with_wrap_and_signs():
    """Counter values through the 32-bit wrap give metres via counts_per_metre and encoder_signs."""
    hw, lib = make(hardware={"encoder_signs": [1, -1, 1], "counter_channels": [2, 0, 1]})
    lib.counts = {(CNT, 0, 2): 2**32 - 5, (CNT, 0, 0): 10, (CNT, 0, 1): 0}
    hw.configure()
    hw.home_to([0.1, 0.1, 0.1])
    lib.counts = {(CNT, 0, 2): 995, (CNT, 0, 0): 2**32 - 1990, (CNT, 0, 1): 2**32 - 1}
    mark = len(lib.calls)
    assert hw.read(0.0, 0.001) is Status.OK
    assert lib.since(mark) == [("comedi_data_read", CNT, 0, ch, 0, 0) for ch in (2, 0, 1)]
    np.testing.assert_allclose(hw.positions, [0.1 + 1000e-6, 0.1 + 2000e-6, 0.1 - 1e-6])
    assert hw.max_count_step == 2000


def test_card_that_stops_answering_gives_error_status_not_exception():
    """A failing comedi_data_read/write returns ERROR; last_error names the call and device."""
    hw, lib = configured()
    hw.activate()
    lib.fail.add("comedi_data_read")
    assert hw.read(0.0, 0.001) is Status.ERROR
    assert "comedi_data_read(/dev/comedi1, subdevice 0, channel 0)" in hw.last_error
    lib.fail.add("comedi_data_write")
    assert hw.write(0.0, 0.001) is Status.ERROR and "comedi_data_write(/dev/comedi0" in hw.last_error


def test_handle_error_writes_zero_disables_and_closes_everything():
    """on_error: 0 V on every channel, amplifiers off, brakes engaged, every device closed."""
    hw, lib = configured()
    hw.activate()
    mark = len(lib.calls)
    assert hw.handle_error() is Lifecycle.UNCONFIGURED
    assert lib.since(mark) == ([("comedi_data_write", AO, 0, ch, 3, 0, 2048) for ch in range(3)]
                               + [("comedi_dio_write", DIO, 0, 0, 0), ("comedi_dio_write", DIO, 0, 1, 0)]
                               + [("comedi_close", p) for p in (AO, CNT, DIO)])


def test_shared_device_is_opened_once_and_do_subdevice_is_not_configured():
    """Roles on one device share one handle; a pure DO subdevice needs no comedi_dio_config."""
    devices = {AO: pci1720(), CNT: counter_card()}
    devices[CNT].subdevices.append(FakeSubdevice(libcomedi.SUBD_DO, 8, 1))
    _, lib = configured(hardware={"dio_device": CNT, "dio_subdevice": 1}, devices=devices)
    opened = [c for c in lib.calls if c[0] == "comedi_open"]
    assert opened == [("comedi_open", AO.encode()), ("comedi_open", CNT.encode())]
    assert not any(c[0] == "comedi_dio_config" for c in lib.calls)
    assert ("comedi_dio_write", CNT, 1, 0, 0) in lib.calls


def counter16():
    card = counter_card()
    card.subdevices[0].maxdata = 0xFFFF
    return card


@pytest.mark.parametrize(("hardware", "devices", "pattern"), [
    ({}, {AO: pci1720(), DIO: dio_card()},
     r"cannot open Comedi device /dev/comedi1 \(hardware.counter_device\): No such file"),
    ({}, {AO: counter_card(), CNT: counter_card(), DIO: dio_card()},
     r"runs Comedi driver 'pcl833', expected hardware.ao_driver = 'adv_pci1720'"),
    ({"ao_subdevice": 1}, None,
     r"hardware.ao_subdevice = 1 on /dev/comedi0 is a digital input subdevice, expected analog output"),
    ({"ao_subdevice": 4}, None, r"hardware.ao_subdevice = 4, but /dev/comedi0 has 2 subdevices"),
    ({"ao_channels": [0, 1, 4]}, None,
     r"hardware.ao_channels names channel 4, but /dev/comedi0 subdevice 0 has 4 channels"),
    ({"ao_range": 2}, None, r"range 2 is \[-5, 5\].*drive.dac_range is \[-10, 10\] V"),
    ({"ao_range": 7}, None, r"has no range hardware.ao_range = 7"),
    ({}, {AO: pci1720(), CNT: counter16(), DIO: dio_card()}, r"counts to 65535, but drive.encoder_counter_bits = 32"),
    ({}, {AO: pci1720(), CNT: counter_card(), DIO: dio_card(libcomedi.SUBD_DI)},
     r"hardware.dio_subdevice = 0 on /dev/comedi2 is a digital input subdevice, "
     r"expected digital output or digital I/O"),
])
def test_configure_mismatches_are_clear_errors(hardware, devices, pattern):
    """Every device/driver/subdevice/channel/range/width mismatch is a HardwareError naming key and finding."""
    hw, lib = make(hardware=hardware, devices=devices)
    with pytest.raises(HardwareError, match=pattern):
        hw.configure()
    assert hw.state is Lifecycle.UNCONFIGURED
    assert not lib._open, "every opened device is closed again after a failed configure"


def test_dac_resolution_mismatch_is_refused():
    """A D/A subdevice whose maxdata disagrees with drive.dac_bits is refused."""
    devices = {AO: pci1720(), CNT: counter_card(), DIO: dio_card()}
    devices[AO].subdevices[0].maxdata = 0xFFFF
    hw, _ = make(devices=devices)
    with pytest.raises(HardwareError, match=r"maxdata 65535, but drive.dac_bits = 12 needs 4095"):
        hw.configure()


def test_missing_library_is_a_clear_error_at_configure():
    """No libcomedi: construction works, configure raises HardwareError naming the library."""
    params = load_params().replace(hardware={"backend": "comedi"})
    hw = ComediHardware(params, library="libcomedi-missing.so.0")
    with pytest.raises(HardwareError, match=r"cannot load the Comedi library 'libcomedi-missing.so.0'.*comedilib"):
        hw.configure()
    assert hw.read(0.0, 0.001) is Status.ERROR


def test_fake_provides_every_bound_function():
    """The fake offers every comedilib function the backend binds (the test covers the real API)."""
    assert all(callable(getattr(FakeComedi({}), fn, None)) for fn in libcomedi.FUNCTIONS)


def test_watchdog_output_toggles_on_every_write_in_any_state():
    """Each write flips the watchdog line (1, 0, 1, ...) after the D/A writes, enabled or not."""
    hw, lib = configured(hardware={"watchdog_channel": 7})
    bits = []
    for k in range(4):
        if k == 2:
            hw.activate()
        mark = len(lib.calls)
        assert hw.write(0.0, 0.001) is Status.OK
        calls = lib.since(mark)
        assert calls[-1][:4] == ("comedi_dio_write", DIO, 0, 7) and len(calls) == 4
        bits.append(calls[-1][4])
    assert bits == [1, 0, 1, 0]


def test_engage_brakes_drops_the_release_line_with_the_amplifiers_still_on():
    """engage_brakes: only the brake line goes low; settled after brake_engage_time of writes."""
    hw, lib = configured(hardware={"brake_engage_time": 0.0025})
    hw.activate()
    mark = len(lib.calls)
    hw.engage_brakes()
    assert lib.since(mark) == [("comedi_dio_write", DIO, 0, 1, 0)]
    assert hw.amplifiers_enabled and hw.brakes_engaged and not hw.brakes_settled
    hw.write(0.0, 0.001)
    hw.write(0.001, 0.001)
    assert not hw.brakes_settled
    hw.write(0.002, 0.001)
    assert hw.brakes_settled


def test_robot_without_brakes_never_drives_a_brake_line():
    """holding_brakes = false: no brake channel configured or written, brakes count as settled."""
    hw, lib = configured(hardware={"holding_brakes": False})
    hw.activate()
    hw.deactivate()
    assert not any(c[0].startswith("comedi_dio") and c[3] == 1 for c in lib.calls)
    assert hw.brakes_settled


def test_make_safe_opens_the_cards_and_writes_zero_volts_enable_off_brakes_on():
    """make_safe (the guardian's call): exact sequence, 0 V codes, enable and brake lines low, closed."""
    params = load_params().replace(hardware={"backend": "comedi", "ao_channels": [3, 1, 0]})
    lib = FakeComedi({AO: pci1720(), CNT: counter_card(), DIO: dio_card()})
    make_safe(params, lib=lib)
    expected = [("comedi_open", AO.encode())]
    for ch in (3, 1, 0):
        expected += [("comedi_find_range", AO, 0, ch, libcomedi.UNIT_VOLT, -10.0, 10.0),
                     ("comedi_get_maxdata", AO, 0, ch),
                     ("comedi_data_write", AO, 0, ch, 3, libcomedi.AREF_GROUND, 2048)]
    expected += [("comedi_open", DIO.encode()), ("comedi_dio_write", DIO, 0, 0, 0), ("comedi_dio_write", DIO, 0, 1, 0),
                 ("comedi_close", AO), ("comedi_close", DIO)]
    assert lib.calls == expected


def test_make_safe_tries_every_line_even_if_the_dac_fails():
    """A D/A card that fails still gets the enable line dropped; the error names what failed."""
    params = load_params().replace(hardware={"backend": "comedi", "enable_active_low": True})
    lib = FakeComedi({AO: pci1720(), CNT: counter_card(), DIO: dio_card()})
    lib.fail.add("comedi_data_write")
    with pytest.raises(HardwareError, match=r"0 V on /dev/comedi0 subdevice 0 channel 0"):
        make_safe(params, lib=lib)
    assert ("comedi_dio_write", DIO, 0, 0, 1) in lib.calls  # active low: high is off

