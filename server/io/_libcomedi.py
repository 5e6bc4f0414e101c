"""ctypes bindings of the few comedilib calls the Comedi backend uses (no compiled code).

:func:`load` returns the ``ctypes.CDLL`` of ``libcomedi.so.0`` with each function's C
signature declared (comedilib.h). Tests pass a fake object with the same function names
instead; it receives the same arguments (``bytes`` for strings, a ``ctypes`` pointer for
``lsampl_t *``) and returns what C would (``None`` for NULL).
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, c_char_p, c_double, c_int, c_uint, c_void_p
from typing import Any

from server.errors import HardwareError

__all__: list[str] = []  # implementation module of server.io.comedi

LIBRARY = "libcomedi.so.0"

# comedi.h constants
SUBD_AI, SUBD_AO, SUBD_DI, SUBD_DO, SUBD_DIO, SUBD_COUNTER = 1, 2, 3, 4, 5, 6
SUBDEVICE_TYPES = {0: "unused", 1: "analog input", 2: "analog output", 3: "digital input",
                   4: "digital output", 5: "digital I/O", 6: "counter", 7: "timer", 8: "memory",
                   9: "calibration", 10: "processor", 11: "serial", 12: "pwm"}
AREF_GROUND = 0
UNIT_VOLT = 0
COMEDI_INPUT, COMEDI_OUTPUT = 0, 1

lsampl_t = c_uint


class ComediRange(ctypes.Structure):
    """comedi_range: one input/output range of a channel."""

    _fields_ = [("min", c_double), ("max", c_double), ("unit", c_uint)]


_SIGNATURES: dict[str, tuple[Any, list[Any]]] = {
    "comedi_open": (c_void_p, [c_char_p]),
    "comedi_close": (c_int, [c_void_p]),
    "comedi_errno": (c_int, []),
    "comedi_strerror": (c_char_p, [c_int]),
    "comedi_get_driver_name": (c_char_p, [c_void_p]),
    "comedi_get_board_name": (c_char_p, [c_void_p]),
    "comedi_get_n_subdevices": (c_int, [c_void_p]),
    "comedi_get_subdevice_type": (c_int, [c_void_p, c_uint]),
    "comedi_get_n_channels": (c_int, [c_void_p, c_uint]),
    "comedi_get_maxdata": (lsampl_t, [c_void_p, c_uint, c_uint]),
    "comedi_find_range": (c_int, [c_void_p, c_uint, c_uint, c_uint, c_double, c_double]),
    "comedi_get_range": (POINTER(ComediRange), [c_void_p, c_uint, c_uint, c_uint]),
    "comedi_data_read": (c_int, [c_void_p, c_uint, c_uint, c_uint, c_uint, POINTER(lsampl_t)]),
    "comedi_data_write": (c_int, [c_void_p, c_uint, c_uint, c_uint, c_uint, lsampl_t]),
    "comedi_dio_config": (c_int, [c_void_p, c_uint, c_uint, c_uint]),
    "comedi_dio_write": (c_int, [c_void_p, c_uint, c_uint, c_uint]),
}
FUNCTIONS = tuple(sorted(_SIGNATURES))
"""Every comedilib function the backend calls (what a fake must provide)."""


def load(name: str = LIBRARY) -> Any:
    """Load comedilib and declare the signatures of :data:`FUNCTIONS`.

    Raises:
        HardwareError: the library is missing or lacks one of the functions.
    """
    try:
        lib = ctypes.CDLL(name)
    except OSError as exc:
        raise HardwareError(f"cannot load the Comedi library {name!r} ({exc}); install comedilib "
                            f"(Debian: apt install libcomedi0) or use hardware.backend = \"sim\"") from None
    for fn, (restype, argtypes) in _SIGNATURES.items():
        try:
            f = getattr(lib, fn)
        except AttributeError:
            raise HardwareError(f"the Comedi library {name!r} has no function {fn}") from None
        f.restype, f.argtypes = restype, argtypes
    return lib


def new_sample() -> Any:
    """A ``lsampl_t *`` to pass to comedi_data_read (allocated once, reused every cycle)."""
    return ctypes.pointer(lsampl_t(0))


def text(value: bytes | str | None) -> str:
    """A C string result as ``str`` ("" for NULL)."""
    if value is None:
        return ""
    return value.decode(errors="replace") if isinstance(value, bytes) else str(value)
