"""One sample of the loop's history as a typed value: :class:`Sample`.

The shared memory holds raw :data:`~server.control.link.shm.RECORD_DTYPE` records (the
loop writes one a period; readers copy them in bulk). :class:`Sample` is one of them for a
front end: one field per record field (3-vectors as tuples, units as in
:data:`~server.control.link.shm.FIELD_UNITS`), the state as a
:class:`~server.control.safety.supervisor.SafetyState` and the flags decoded.
:meth:`LoopClient.snapshot` returns one; the hot paths (recorder, bench) keep the raw records.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from server.control.link.shm import RECORD_DTYPE
from server.control.safety.supervisor import SafetyState
from server.errors import SharedStateError

__all__ = ["LATE_FLAG", "SATURATED_FLAGS", "Sample"]

Vector3 = tuple[float, float, float]

SATURATED_FLAGS = (1, 2, 4)
"""Bits of ``flags``: slider 1, 2, 3 saturated (its drive clipped to the amplifier's range)."""
LATE_FLAG = 128
"""Bit of ``flags``: the cycle overran its deadline."""

_STATES = tuple(SafetyState)
_NAMES: tuple[str, ...] = RECORD_DTYPE.names or ()


@dataclass(frozen=True)
class Sample:
    """One control cycle as the loop published it.

    Attributes:
        index: sample number since the loop started.
        t: loop time of the cycle [s].
        period: measured period [s].
        compute: compute time of the cycle [s].
        late: wake-up lateness against the deadline [s].
        slider_ref: slider references [m].
        pose_ref: pose reference (heave [m], roll [rad], pitch [rad]).
        sliders: measured slider heights [m].
        slider_velocity: estimated slider velocities [m/s].
        pose: measured pose by forward kinematics (heave [m], roll [rad], pitch [rad]).
        forces: controller forces [N].
        volts: volts sent to the DAC [V].
        overruns: overruns since the loop started.
        controller: id of the law in charge (:attr:`LoopStatus.controllers` names it).
        state: the safety state.
        flags: the raw flag bits (decoded in ``saturated`` and ``late_cycle``).
        saturated: slider i's drive saturated this cycle.
        late_cycle: the cycle overran its deadline.
    """

    index: int
    t: float
    period: float
    compute: float
    late: float
    slider_ref: Vector3
    pose_ref: Vector3
    sliders: Vector3
    slider_velocity: Vector3
    pose: Vector3
    forces: Vector3
    volts: Vector3
    overruns: int
    controller: int
    state: SafetyState
    flags: int
    saturated: tuple[bool, bool, bool]
    late_cycle: bool

    @classmethod
    def from_record(cls, record: np.void) -> Sample:
        """Decode one :data:`RECORD_DTYPE` record (a snapshot or one row of the history)."""
        values = dict(zip(_NAMES, record.item(), strict=True))
        for name, value in values.items():
            if isinstance(value, np.ndarray):
                values[name] = tuple(value.tolist())
        flags = int(values["flags"])
        values["state"] = _STATES[int(values["state"])]
        return cls(**values, saturated=tuple(bool(flags & b) for b in SATURATED_FLAGS),  # type: ignore[arg-type]
                   late_cycle=bool(flags & LATE_FLAG))


def _check_fields() -> None:
    """Every record field has its Sample field (the record layout is defined in shm.py only)."""
    missing = set(_NAMES) - {f.name for f in fields(Sample)}
    if missing:  # pragma: no cover - a layout change without this module's
        raise SharedStateError(f"Sample lacks the record fields {sorted(missing)}: "
                               "update server/control/link/sample.py")


_check_fields()
