"""The drive chain at each slider: DAC -> amplifier (torque mode) -> motor -> ball screw.

F_i = 2π/lead · K_t · K_amp · V_i (the README's Conventions, "Dynamics"; the paper found
current -> torque linear), with the command clipped to the DAC range and the current to the
amplifier's peak.

The command path has one conversion: a control law returns slider forces limited to
:func:`force_limit` together with its saturation flags, and
:class:`~server.control.cycle.ControlCycle` turns them into volts with
:func:`forces_to_volts`, once per period. The hardware's own clip to :func:`volt_limits`
(:meth:`server.io.hardware.HardwareInterface.write`) is a last guard, not part of the law.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.model.params import Drive

__all__ = ["DriveScale", "force_limit", "forces_to_volts", "quantize_dac", "volt_limits", "volts_to_forces"]

Array = npt.NDArray[np.float64]

_INSIDE = np.zeros(3, dtype=np.bool_)
_INSIDE.setflags(write=False)


def volt_limits(drive: Drive) -> tuple[float, float]:
    """Usable command range [V]: the DAC range, narrowed to the amplifier's peak current."""
    v_peak = drive.amplifier_peak_current / drive.amplifier_gain
    return max(drive.dac_range[0], -v_peak), min(drive.dac_range[1], v_peak)


def force_limit(drive: Drive) -> tuple[float, float]:
    """Smallest and largest slider force the drive can produce [N]."""
    lo, hi = volt_limits(drive)
    return lo * drive.force_per_volt, hi * drive.force_per_volt


@dataclass(frozen=True, slots=True)
class DriveScale:
    """The force/volt scale and the command range of a drive, derived once (a per-period value).

    Attributes:
        force_per_volt: 2π/lead·K_t·K_amp [N/V].
        volt_range: :func:`volt_limits` [V].
    """

    force_per_volt: float
    volt_range: tuple[float, float]

    @classmethod
    def of(cls, drive: Drive) -> DriveScale:
        """The scale of ``drive``."""
        return cls(drive.force_per_volt, volt_limits(drive))


def forces_to_volts(drive: Drive | DriveScale, forces: npt.ArrayLike) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Commanded volts for the wanted slider forces [N], clipped; also which ones saturated.

    V_i = F_i / (2π/lead · K_t · K_amp), clipped to :func:`volt_limits` [V]. NaN stays NaN
    (the safety layer faults on it). On forces a law already limited to :func:`force_limit`
    the clip changes nothing but rounding; the saturation of such forces is the law's flags,
    not this mask (a force exactly at the limit may round to either side of it).

    Args:
        drive: the drive, or its :class:`DriveScale` (derived once: what a per-period caller
            passes).
        forces: slider forces [N].

    Returns:
        The volts [V] (a new array) and the mask of the entries outside the range (read-only
        when none is).
    """
    scale = drive if isinstance(drive, DriveScale) else DriveScale.of(drive)
    f = forces if isinstance(forces, np.ndarray) else np.asarray(forces, dtype=np.float64)
    volts = f / scale.force_per_volt
    lo, hi = scale.volt_range
    if volts.shape == (3,):  # once a period: plain floats are ~3x cheaper than array masks here
        a, b, c = volts.tolist()
        if lo <= a <= hi and lo <= b <= hi and lo <= c <= hi:
            return volts, _INSIDE
    outside = (volts < lo) | (volts > hi)
    if outside.any():
        np.clip(volts, lo, hi, out=volts)
    return volts, outside


def quantize_dac(drive: Drive, volts: npt.ArrayLike) -> Array:
    """What the DAC puts out for a command [V]: the nearest of its 2^bits codes.

    Code k gives lo + k·(hi − lo)/2^bits, so 0 V is exact on a bipolar range and the top
    code is one LSB below ``hi`` (as on the PCI-1720: 0xFFF = +9.995 V on ±10 V).
    """
    lo, hi = drive.dac_range
    codes = 1 << drive.dac_bits
    lsb = (hi - lo) / codes
    k = np.clip(np.round((np.asarray(volts, dtype=np.float64) - lo) / lsb), 0, codes - 1)
    return lo + k * lsb


def volts_to_forces(drive: Drive, volts: npt.ArrayLike) -> Array:
    """Slider forces [N] from the DAC output [V], with the amplifier's peak-current clip."""
    current = np.clip(np.asarray(volts, dtype=np.float64) * drive.amplifier_gain,
                      -drive.amplifier_peak_current, drive.amplifier_peak_current)
    return current * (2.0 * np.pi / drive.screw_lead) * drive.torque_constant
