"""Real cards through Comedi (Linux): PCI-1720 D/A, a quadrature counter card, an enable line.

Device paths, subdevices, channels, the range and the signs come from the robot file's
``[hardware]`` section (:class:`server.model.params.Hardware`). Configure checks everything
it can before the amplifiers may be enabled: that each device opens, the D/A card runs the
expected driver, each subdevice has the expected type and channels, the D/A range equals
``drive.dac_range`` and its resolution ``drive.dac_bits``, the counters are
``drive.encoder_counter_bits`` wide. Any mismatch is a :class:`HardwareError` naming the
robot-file key, the device and what was found.

D/A codes are computed here, not with ``comedi_from_phys``: code k puts out
lo + k·(hi − lo)/2^bits (the PCI-1720 gives 0x800 = 0 V and 0xFFF = +9.995 V on ±10 V), the
convention :func:`server.model.drive.quantize_dac` models; ``comedi_from_phys`` divides by
maxdata instead and would be off by up to one code from the model.

Digital outputs on ``dio_device``/``dio_subdevice``: the amplifier enable
(``enable_channel``), the brake release (``brake_channel``, high releases; only with
``holding_brakes``) and the watchdog output (``watchdog_channel``), toggled on every write
for a watchdog relay in series with the amplifier enable (README, "Real hardware").
:func:`make_safe` opens the cards afresh and puts out 0 V, enable off and brakes engaged:
the guardian process calls it when the loop process has died.
"""

from __future__ import annotations

from typing import Any

import numpy.typing as npt

from server.errors import HardwareError
from server.io import _libcomedi as libcomedi
from server.io.hardware import HardwareInterface
from server.model.params import RobotParams

__all__ = ["ComediHardware", "make_safe"]


class ComediHardware(HardwareInterface):
    """The Comedi backend.

    Args:
        params: the robot (``hardware`` and ``drive`` sections).
        lib: an object with the comedilib functions of ``_libcomedi.FUNCTIONS`` (a fake in
            tests); ``None`` loads ``library`` at configure.
        library: shared library to load when ``lib`` is None.
    """

    def __init__(self, params: RobotParams, *, lib: Any = None, library: str = libcomedi.LIBRARY) -> None:
        super().__init__(params)
        self._given_lib = lib
        self._library = library
        self._lib: Any = None
        self._handles: dict[str, Any] = {}
        hw = params.hardware
        self._paths = {"ao": hw.device, "counter": hw.counter_device or hw.device,
                       "dio": hw.dio_device or hw.device}
        self._ao_ranges = [0, 0, 0]
        self._ao_lo = 0.0
        self._ao_scale = 1.0  # codes per volt
        self._ao_max = 0
        self._samples: list[Any] = []
        self._level_on = 0 if hw.enable_active_low else 1
        self._watchdog_bit = 0

    # -- primitives ----------------------------------------------------------------------------
    def _open(self) -> None:
        self._lib = self._given_lib if self._given_lib is not None else libcomedi.load(self._library)
        for role, path in self._paths.items():
            if path not in self._handles:
                self._handles[path] = self._open_device(path, role)
        self._check_ao()
        self._check_counters()
        self._check_dio()
        self._samples = [libcomedi.new_sample() for _ in range(3)]

    def _close(self) -> None:
        handles, self._handles = self._handles, {}
        for handle in handles.values():
            self._lib.comedi_close(handle)

    def _read_counts(self, raw: list[int]) -> None:
        lib, hw = self._lib, self.params.hardware
        handle, sub = self._handles[self._paths["counter"]], hw.counter_subdevice
        for i, chan in enumerate(hw.counter_channels):
            sample = self._samples[i]
            if lib.comedi_data_read(handle, sub, chan, 0, libcomedi.AREF_GROUND, sample) < 0:
                raise HardwareError(self._call_failed("comedi_data_read", "counter", sub, chan))
            raw[i] = sample[0]

    def _write_volts(self, volts: npt.NDArray[Any]) -> None:
        lib, hw = self._lib, self.params.hardware
        handle, sub = self._handles[self._paths["ao"]], hw.ao_subdevice
        lo, scale, top, ranges = self._ao_lo, self._ao_scale, self._ao_max, self._ao_ranges
        for i, chan in enumerate(hw.ao_channels):
            code = round((float(volts[i]) - lo) * scale)
            code = 0 if code < 0 else top if code > top else code
            if lib.comedi_data_write(handle, sub, chan, ranges[i], libcomedi.AREF_GROUND, code) < 0:
                raise HardwareError(self._call_failed("comedi_data_write", "ao", sub, chan))

    def _set_amplifiers(self, enabled: bool) -> None:
        hw = self.params.hardware
        handle = self._handles.get(self._paths["dio"])
        if handle is None:
            raise HardwareError("amplifier-enable line: device not open")
        level = self._level_on if enabled else 1 - self._level_on
        if self._lib.comedi_dio_write(handle, hw.dio_subdevice, hw.enable_channel, level) < 0:
            raise HardwareError(self._call_failed("comedi_dio_write", "dio", hw.dio_subdevice, hw.enable_channel))

    def _set_brakes(self, engaged: bool) -> None:
        self._dio_write(self.params.hardware.brake_channel, 0 if engaged else 1, "brake line")

    def _toggle_watchdog(self) -> None:
        self._watchdog_bit ^= 1
        self._dio_write(self.params.hardware.watchdog_channel, self._watchdog_bit, "watchdog output")

    def _dio_write(self, chan: int, level: int, what: str) -> None:
        sub = self.params.hardware.dio_subdevice
        handle = self._handles.get(self._paths["dio"])
        if handle is None:
            raise HardwareError(f"{what}: device not open")
        if self._lib.comedi_dio_write(handle, sub, chan, level) < 0:
            raise HardwareError(self._call_failed("comedi_dio_write", "dio", sub, chan))

    # -- configure-time checks -----------------------------------------------------------------
    def _open_device(self, path: str, role: str) -> Any:
        handle = self._lib.comedi_open(path.encode())
        if not handle:
            raise HardwareError(f"cannot open Comedi device {path} (hardware.{_DEVICE_KEY[role]}): "
                                f"{self._strerror()}; is its driver loaded and the device readable by this user?")
        return handle

    def _check_ao(self) -> None:
        hw, drive, lib = self.params.hardware, self.params.drive, self._lib
        path = self._paths["ao"]
        handle = self._handles[path]
        driver = libcomedi.text(lib.comedi_get_driver_name(handle))
        if hw.ao_driver and driver != hw.ao_driver:
            raise HardwareError(f"{path} runs Comedi driver {driver!r}, expected hardware.ao_driver = "
                                f"{hw.ao_driver!r} (set it to \"\" to skip this check)")
        self._check_subdevice("ao", hw.ao_subdevice, (libcomedi.SUBD_AO,), hw.ao_channels, "ao_subdevice",
                              "ao_channels")
        lo, hi = drive.dac_range
        maxdata = 0
        for i, chan in enumerate(hw.ao_channels):
            index = hw.ao_range
            if index < 0:
                index = lib.comedi_find_range(handle, hw.ao_subdevice, chan, libcomedi.UNIT_VOLT, lo, hi)
                if index < 0:
                    raise HardwareError(f"{path} subdevice {hw.ao_subdevice} channel {chan} has no range "
                                        f"covering drive.dac_range [{lo:g}, {hi:g}] V")
            rng = lib.comedi_get_range(handle, hw.ao_subdevice, chan, index)
            if not rng:
                raise HardwareError(f"{path} subdevice {hw.ao_subdevice} channel {chan} has no range "
                                    f"hardware.ao_range = {index}")
            r = rng.contents
            if r.unit != libcomedi.UNIT_VOLT or abs(r.min - lo) > 1e-9 or abs(r.max - hi) > 1e-9:
                raise HardwareError(f"{path} subdevice {hw.ao_subdevice} channel {chan} range {index} is "
                                    f"[{r.min:g}, {r.max:g}] (unit {r.unit}), but drive.dac_range is "
                                    f"[{lo:g}, {hi:g}] V: set hardware.ao_range (-1 finds it)")
            self._ao_ranges[i] = index
            maxdata = lib.comedi_get_maxdata(handle, hw.ao_subdevice, chan)
            if maxdata != (1 << drive.dac_bits) - 1:
                raise HardwareError(f"{path} subdevice {hw.ao_subdevice} channel {chan} has maxdata "
                                    f"{maxdata}, but drive.dac_bits = {drive.dac_bits} needs "
                                    f"{(1 << drive.dac_bits) - 1}")
        self._ao_lo = lo
        self._ao_scale = (maxdata + 1) / (hi - lo)
        self._ao_max = maxdata

    def _check_counters(self) -> None:
        hw, drive = self.params.hardware, self.params.drive
        self._check_subdevice("counter", hw.counter_subdevice, (libcomedi.SUBD_COUNTER,), hw.counter_channels,
                              "counter_subdevice", "counter_channels")
        handle = self._handles[self._paths["counter"]]
        want = (1 << drive.encoder_counter_bits) - 1
        for chan in hw.counter_channels:
            maxdata = self._lib.comedi_get_maxdata(handle, hw.counter_subdevice, chan)
            if maxdata != want:
                raise HardwareError(f"{self._paths['counter']} subdevice {hw.counter_subdevice} channel {chan} "
                                    f"counts to {maxdata}, but drive.encoder_counter_bits = "
                                    f"{drive.encoder_counter_bits} needs {want}")

    def _check_dio(self) -> None:
        hw = self.params.hardware
        channels = _output_lines(hw)
        kind = self._check_subdevice("dio", hw.dio_subdevice, (libcomedi.SUBD_DO, libcomedi.SUBD_DIO),
                                     tuple(channels.values()), "dio_subdevice", "/".join(channels))
        if kind == libcomedi.SUBD_DIO:
            handle = self._handles[self._paths["dio"]]
            for chan in channels.values():
                if self._lib.comedi_dio_config(handle, hw.dio_subdevice, chan, libcomedi.COMEDI_OUTPUT) < 0:
                    raise HardwareError(self._call_failed("comedi_dio_config", "dio", hw.dio_subdevice, chan))

    def _check_subdevice(self, role: str, sub: int, kinds: tuple[int, ...], channels: tuple[int, ...],
                         sub_key: str, chan_key: str) -> int:
        lib, path = self._lib, self._paths[role]
        handle = self._handles[path]
        n_sub = lib.comedi_get_n_subdevices(handle)
        if not 0 <= sub < n_sub:
            raise HardwareError(f"hardware.{sub_key} = {sub}, but {path} has {n_sub} subdevices")
        kind = lib.comedi_get_subdevice_type(handle, sub)
        if kind not in kinds:
            want = " or ".join(libcomedi.SUBDEVICE_TYPES[k] for k in kinds)
            raise HardwareError(f"hardware.{sub_key} = {sub} on {path} is a "
                                f"{libcomedi.SUBDEVICE_TYPES.get(kind, f'type {kind}')} subdevice, expected {want}")
        n_chan = lib.comedi_get_n_channels(handle, sub)
        for chan in channels:
            if not 0 <= chan < n_chan:
                raise HardwareError(f"hardware.{chan_key} names channel {chan}, but {path} subdevice {sub} "
                                    f"has {n_chan} channels")
        return int(kind)

    def _strerror(self) -> str:
        try:
            return libcomedi.text(self._lib.comedi_strerror(self._lib.comedi_errno()))
        except Exception:  # the message is only decoration; never mask the real failure
            return "unknown error"

    def _call_failed(self, fn: str, role: str, sub: int, chan: int) -> str:
        return f"{fn}({self._paths[role]}, subdevice {sub}, channel {chan}) failed: {self._strerror()}"


_DEVICE_KEY = {"ao": "device", "counter": "counter_device", "dio": "dio_device"}


def _output_lines(hw: Any) -> dict[str, int]:
    """The digital outputs in use, by robot-file key."""
    lines = {"enable_channel": hw.enable_channel}
    if hw.holding_brakes:
        lines["brake_channel"] = hw.brake_channel
    lines["watchdog_channel"] = hw.watchdog_channel
    return lines


def make_safe(params: RobotParams, *, lib: Any = None, library: str = libcomedi.LIBRARY) -> None:
    """Open the cards afresh and leave them safe: 0 V on the D/A channels, amplifier enable
    off, brakes engaged (release line low); for the guardian after the loop process died.

    Every step is tried even if an earlier one failed (a dead D/A card must not keep the
    enable line on); the devices are closed again.

    Raises:
        HardwareError: a step failed (the first failure named; the others were still tried).
    """
    hw, drive = params.hardware, params.drive
    lib = lib if lib is not None else libcomedi.load(library)
    errors: list[str] = []
    handles: dict[str, Any] = {}

    def device(path: str) -> Any:
        if path not in handles:
            handles[path] = lib.comedi_open(path.encode())
            if not handles[path]:
                errors.append(f"cannot open {path}")
        return handles[path]

    ao = device(hw.device)
    if ao:
        lo, hi = drive.dac_range
        for chan in hw.ao_channels:
            index = hw.ao_range if hw.ao_range >= 0 else lib.comedi_find_range(ao, hw.ao_subdevice, chan,
                                                                             libcomedi.UNIT_VOLT, lo, hi)
            maxdata = lib.comedi_get_maxdata(ao, hw.ao_subdevice, chan)
            code = round((0.0 - lo) * (maxdata + 1) / (hi - lo))
            if index < 0 or lib.comedi_data_write(ao, hw.ao_subdevice, chan, index, libcomedi.AREF_GROUND, code) < 0:
                errors.append(f"0 V on {hw.device} subdevice {hw.ao_subdevice} channel {chan}")
    dio = device(hw.dio_device or hw.device)
    if dio:
        off = 1 if hw.enable_active_low else 0
        levels = [(hw.enable_channel, off)] + ([(hw.brake_channel, 0)] if hw.holding_brakes else [])
        for chan, level in levels:
            if lib.comedi_dio_write(dio, hw.dio_subdevice, chan, level) < 0:
                errors.append(f"line {chan} to {level} on {hw.dio_device or hw.device}")
    for handle in handles.values():
        if handle:
            lib.comedi_close(handle)
    if errors:
        raise HardwareError(f"make_safe could not make every output safe: {'; '.join(errors)}")

