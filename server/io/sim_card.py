"""The simulated card's output registers: volts, amplifier enable, brake line, watchdog output.

On the real robot these live on the cards and outlive the loop process; the simulated ones
live in a small shared-memory block ``"<name>_card"`` so that they outlive it too: the
:class:`~server.io.sim.SimHardware` of the loop writes them every period, the guardian
(:mod:`server.control.runtime.guardian`) zeroes them when the loop process dies, and a test
can read them after a ``kill -9``. Without a name the registers are private memory.

Layout (little-endian, 64 bytes)::

    magic u4 "PRSC" | version u4 | pid i8 (writer) | volts f8[3] [V]
    enable u1 | brakes_engaged u1 | watchdog bit u1 | pad | watchdog count u8 | pad
"""

from __future__ import annotations

import _posixshmem  # type: ignore[import-not-found]  # what SharedMemory itself uses (POSIX)
import os
from multiprocessing import resource_tracker, shared_memory

import numpy as np
import numpy.typing as npt

from server.errors import HardwareError

__all__ = ["CARD_DTYPE", "SimCard", "card_name"]

CARD_DTYPE = np.dtype([("magic", "<u4"), ("version", "<u4"), ("pid", "<i8"), ("volts", "<f8", (3,)),
                       ("enable", "u1"), ("brakes", "u1"), ("watchdog", "u1"), ("_pad", "u1", (5,)),
                       ("count", "<u8"), ("_pad2", "u1", (8,))])
_MAGIC = int.from_bytes(b"PRSC", "little")
_VERSION = 1


def card_name(state_name: str) -> str:
    """Name of the card block of the loop whose shared state is ``state_name``."""
    return f"{state_name}_card"


class SimCard:
    """The registers; use :meth:`private`, :meth:`create` (the loop) or :meth:`attach`.

    Attributes:
        volts: the D/A outputs [V] (a view: writes go to the registers).
    """

    def __init__(self, buffer: memoryview | bytearray, shm: shared_memory.SharedMemory | None = None,
                 *, owner: bool = False) -> None:
        self._shm, self.owner = shm, owner
        self.name = shm.name if shm is not None else ""
        self._regs = np.ndarray((), CARD_DTYPE, buffer)
        self.volts: npt.NDArray[np.float64] = self._regs["volts"]

    @classmethod
    def private(cls) -> SimCard:
        """Registers in this process's memory only (no guardian can reach them)."""
        card = cls(bytearray(CARD_DTYPE.itemsize))
        card._init()
        return card

    @classmethod
    def create(cls, name: str) -> SimCard:
        """Create the block ``name`` (a stale one of a dead loop is replaced), registers safe.

        The block is not left to Python's resource tracker, which would unlink it when this
        process dies: the registers must outlive a killed loop, like a card's.
        """
        try:
            stale = shared_memory.SharedMemory(name)
        except FileNotFoundError:
            pass
        else:
            _untrack(stale)
            stale.close()
            _unlink(name)
        try:
            shm = shared_memory.SharedMemory(name, create=True, size=CARD_DTYPE.itemsize)
        except OSError as exc:
            raise HardwareError(f"simulated card block {name!r} cannot be created: {exc}") from exc
        _untrack(shm)
        card = cls(_buffer(shm), shm, owner=True)
        card._init()
        return card

    @classmethod
    def attach(cls, name: str) -> SimCard:
        """Attach to the block of a loop (guardian, tests).

        Raises:
            HardwareError: no such block, or not a card block.
        """
        try:
            shm = shared_memory.SharedMemory(name)
        except FileNotFoundError:
            raise HardwareError(f"no simulated card block {name!r}: is the loop running?") from None
        _untrack(shm)
        regs = np.ndarray((), CARD_DTYPE, _buffer(shm)) if shm.size >= CARD_DTYPE.itemsize else None
        if regs is None or int(regs["magic"]) != _MAGIC or int(regs["version"]) != _VERSION:
            del regs
            shm.close()
            raise HardwareError(f"shared block {name!r} is not a version-{_VERSION} simulated card block")
        del regs
        return cls(_buffer(shm), shm)

    def _init(self) -> None:
        r = self._regs
        r["magic"], r["version"], r["pid"] = _MAGIC, _VERSION, os.getpid()
        self.make_safe()

    # -- registers -------------------------------------------------------------------------
    @property
    def enable(self) -> bool:
        """Amplifier-enable output."""
        return bool(self._regs["enable"])

    @enable.setter
    def enable(self, on: bool) -> None:
        self._regs["enable"] = 1 if on else 0

    @property
    def brakes_engaged(self) -> bool:
        """Brake line: True when the release signal is off (spring-applied brakes hold)."""
        return bool(self._regs["brakes"])

    @brakes_engaged.setter
    def brakes_engaged(self, engaged: bool) -> None:
        self._regs["brakes"] = 1 if engaged else 0

    @property
    def watchdog(self) -> int:
        """The watchdog output bit (0 or 1)."""
        return int(self._regs["watchdog"])

    @property
    def watchdog_count(self) -> int:
        """How many times the watchdog output was toggled."""
        return int(self._regs["count"])

    def toggle_watchdog(self) -> None:
        """Flip the watchdog bit (the relay's retrigger) and count it."""
        r = self._regs
        r["watchdog"] ^= 1
        r["count"] += 1

    def make_safe(self) -> None:
        """0 V on every output, amplifiers disabled, brakes engaged (the watchdog stops by itself)."""
        r = self._regs
        r["enable"] = 0
        self.volts[:] = 0.0
        r["brakes"] = 1

    def close(self, *, unlink: bool | None = None) -> None:
        """Detach; ``unlink`` (default: if this process created it) removes the name too."""
        shm, self._shm = self._shm, None
        if shm is None:
            return
        self.volts = np.zeros(3)
        self._regs = np.zeros((), CARD_DTYPE)  # drop the views of the buffer before closing it
        shm.close()
        if self.owner if unlink is None else unlink:
            _unlink(self.name)


def _buffer(shm: shared_memory.SharedMemory) -> memoryview:
    buf = shm.buf
    if buf is None:  # pragma: no cover - only after close()
        raise HardwareError(f"simulated card block {shm.name!r} is closed")
    return buf


def _untrack(shm: shared_memory.SharedMemory) -> None:
    """Take the block off the resource tracker's list (it registers "/" + name on POSIX)."""
    resource_tracker.unregister("/" + shm.name.lstrip("/"), "shared_memory")


def _unlink(name: str) -> None:
    """Remove the block's name without telling the resource tracker (it was never told of it:
    ``SharedMemory.unlink`` would unregister it a second time)."""
    try:
        _posixshmem.shm_unlink("/" + name.lstrip("/"))
    except FileNotFoundError:
        pass
