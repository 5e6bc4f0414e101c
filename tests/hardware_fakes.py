"""Test doubles for the I/O layer: a tiny slider rig and a fake of the comedilib calls."""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field

from server.errors import HardwareError
from server.io import _libcomedi as libcomedi
from server.io.encoders import counts_from_positions
from server.io.hardware import HardwareInterface
from server.model.params import RobotParams


class SliderRig(HardwareInterface):
    """Three independent sliders, m·v̇ = F + F_g − b·v, between hard stops, read by counters.

    ``x`` are the true heights [m]; the counters read ``start`` at the power-up heights
    ``zero``, so the interface knows positions only up to its homing offsets.
    """

    def __init__(self, params: RobotParams, *, zero=(0.15, 0.16, 0.14), start=(2**32 - 400, 5, 77_000),
                 mass: float = 15.0, damping: float = 40.0, gravity_force: float = -20.0,
                 stops: tuple[float, float] | None = None) -> None:
        super().__init__(params)
        self.zero = tuple(zero)
        self.start = tuple(start)
        self.x = list(zero)
        self.v = [0.0, 0.0, 0.0]
        self.mass, self.damping, self.gravity_force = mass, damping, gravity_force
        self.stops = stops or params.geometry.stroke
        self.volts = (0.0, 0.0, 0.0)
        self.enabled = False
        self.writes: list[tuple[float, float, float]] = []
        self.enables: list[bool] = []
        self.fail_open = False
        self.fail_read = False
        self.fail_write = False
        self.glitch = 0  # counts added to slider 1's raw reading
        self.opened = False

    def _open(self) -> None:
        if self.fail_open:
            raise HardwareError("rig: no such device /dev/rig0")
        self.opened = True

    def _close(self) -> None:
        self.opened = False

    def _read_counts(self, raw: list[int]) -> None:
        if self.fail_read:
            raise HardwareError("rig: counter card does not answer")
        d = self.params.drive
        counts = counts_from_positions(self.x, self.zero, d.counts_per_metre, self.params.hardware.encoder_signs,
                                       d.encoder_counter_bits, self.start)
        counts[0] = (counts[0] + self.glitch) & ((1 << d.encoder_counter_bits) - 1)
        raw[:] = counts

    def _write_volts(self, volts) -> None:
        if self.fail_write:
            raise HardwareError("rig: DAC does not answer")
        self.volts = (float(volts[0]), float(volts[1]), float(volts[2]))
        self.writes.append(self.volts)

    def _set_amplifiers(self, enabled: bool) -> None:
        self.enabled = enabled
        self.enables.append(enabled)

    def advance(self, dt: float) -> None:
        """Move the sliders for ``dt`` [s] under the written volts (semi-implicit Euler)."""
        fpv = self.params.drive.force_per_volt
        lo, hi = self.stops
        for i in range(3):
            f = (self.volts[i] * fpv if self.enabled else 0.0) + self.gravity_force
            self.v[i] += dt * (f - self.damping * self.v[i]) / self.mass
            self.x[i] += dt * self.v[i]
            if (self.x[i] <= lo and self.v[i] < 0.0) or (self.x[i] >= hi and self.v[i] > 0.0):
                self.x[i] = min(max(self.x[i], lo), hi)
                self.v[i] = 0.0


@dataclass
class FakeSubdevice:
    kind: int
    n_channels: int
    maxdata: int
    ranges: list[tuple[float, float, int]] = field(default_factory=list)


@dataclass
class FakeDevice:
    driver: str
    subdevices: list[FakeSubdevice]


def pci1720() -> FakeDevice:
    """The PCI-1720 as adv_pci1720 presents it: AO (4 ch, 12 bit, 4 ranges) and a board-ID DI."""
    ranges = [(0.0, 5.0, 0), (0.0, 10.0, 0), (-5.0, 5.0, 0), (-10.0, 10.0, 0)]
    return FakeDevice("adv_pci1720", [FakeSubdevice(libcomedi.SUBD_AO, 4, 0xFFF, ranges),
                                      FakeSubdevice(libcomedi.SUBD_DI, 4, 1)])


def counter_card() -> FakeDevice:
    return FakeDevice("pcl833", [FakeSubdevice(libcomedi.SUBD_COUNTER, 4, 0xFFFFFFFF)])


def dio_card(kind: int = libcomedi.SUBD_DIO) -> FakeDevice:
    return FakeDevice("pcl730", [FakeSubdevice(kind, 16, 1)])


class FakeComedi:
    """The comedilib functions the backend uses, recording every call and its arguments.

    ``counts[(path, subdevice, channel)]`` is what comedi_data_read returns; ``fail`` is a set
    of function names that return the C error value (-1 or NULL) from then on.
    """

    def __init__(self, devices: dict[str, FakeDevice]) -> None:
        self.devices = devices
        self.calls: list[tuple] = []
        self.counts: dict[tuple[str, int, int], int] = {}
        self.fail: set[str] = set()
        self._open: dict[int, str] = {}
        self._next = 100
        self._ranges: list[object] = []  # keep the returned structures alive

    def _log(self, *call) -> None:
        self.calls.append(call)

    def _path(self, handle) -> str:
        return self._open[handle]

    def _sub(self, handle, sub) -> FakeSubdevice:
        return self.devices[self._path(handle)].subdevices[sub]

    def comedi_open(self, path: bytes):
        self._log("comedi_open", path)
        if "comedi_open" in self.fail or path.decode() not in self.devices:
            return None
        self._next += 1
        self._open[self._next] = path.decode()
        return self._next

    def comedi_close(self, handle) -> int:
        self._log("comedi_close", self._path(handle))
        del self._open[handle]
        return 0

    def comedi_errno(self) -> int:
        return 2

    def comedi_strerror(self, errnum: int) -> bytes:
        return b"No such file or directory" if errnum == 2 else b"error"

    def comedi_get_driver_name(self, handle) -> bytes:
        self._log("comedi_get_driver_name", self._path(handle))
        return self.devices[self._path(handle)].driver.encode()

    def comedi_get_board_name(self, handle) -> bytes:
        return self.devices[self._path(handle)].driver.encode()

    def comedi_get_n_subdevices(self, handle) -> int:
        self._log("comedi_get_n_subdevices", self._path(handle))
        return len(self.devices[self._path(handle)].subdevices)

    def comedi_get_subdevice_type(self, handle, sub) -> int:
        self._log("comedi_get_subdevice_type", self._path(handle), sub)
        return self._sub(handle, sub).kind

    def comedi_get_n_channels(self, handle, sub) -> int:
        self._log("comedi_get_n_channels", self._path(handle), sub)
        return self._sub(handle, sub).n_channels

    def comedi_get_maxdata(self, handle, sub, chan) -> int:
        self._log("comedi_get_maxdata", self._path(handle), sub, chan)
        return self._sub(handle, sub).maxdata

    def comedi_find_range(self, handle, sub, chan, unit, lo, hi) -> int:
        self._log("comedi_find_range", self._path(handle), sub, chan, unit, lo, hi)
        best = -1
        ranges = self._sub(handle, sub).ranges
        for i, (rlo, rhi, runit) in enumerate(ranges):
            if runit == unit and rlo <= lo and rhi >= hi:
                if best < 0 or rhi - rlo < ranges[best][1] - ranges[best][0]:
                    best = i
        return best

    def comedi_get_range(self, handle, sub, chan, index):
        self._log("comedi_get_range", self._path(handle), sub, chan, index)
        ranges = self._sub(handle, sub).ranges
        if not 0 <= index < len(ranges):
            return ctypes.POINTER(libcomedi.ComediRange)()
        ptr = ctypes.pointer(libcomedi.ComediRange(*ranges[index]))
        self._ranges.append(ptr)
        return ptr

    def comedi_data_read(self, handle, sub, chan, rng, aref, data) -> int:
        self._log("comedi_data_read", self._path(handle), sub, chan, rng, aref)
        if "comedi_data_read" in self.fail:
            return -1
        data[0] = self.counts.get((self._path(handle), sub, chan), 0)
        return 1

    def comedi_data_write(self, handle, sub, chan, rng, aref, value) -> int:
        self._log("comedi_data_write", self._path(handle), sub, chan, rng, aref, value)
        return -1 if "comedi_data_write" in self.fail else 1

    def comedi_dio_config(self, handle, sub, chan, direction) -> int:
        self._log("comedi_dio_config", self._path(handle), sub, chan, direction)
        return -1 if "comedi_dio_config" in self.fail else 1

    def comedi_dio_write(self, handle, sub, chan, bit) -> int:
        self._log("comedi_dio_write", self._path(handle), sub, chan, bit)
        return -1 if "comedi_dio_write" in self.fail else 1

    def since(self, mark: int) -> list[tuple]:
        """Calls recorded after the first ``mark`` ones."""
        return self.calls[mark:]
