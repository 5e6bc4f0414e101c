"""The drive chain at each slider: DAC -> amplifier (torque mode) -> motor -> ball screw.

F_i = 2π/lead · K_t · K_amp · V_i (DESIGN.md "Dynamics"; the paper found current -> torque
linear), with the command clipped to the DAC range and the current to the amplifier's peak.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from server.model.params import Drive

__all__ = ["force_limit", "forces_to_volts", "quantize_dac", "volt_limits", "volts_to_forces"]

Array = npt.NDArray[np.float64]


def volt_limits(drive: Drive) -> tuple[float, float]:
    """Usable command range [V]: the DAC range, narrowed to the amplifier's peak current."""
    v_peak = drive.amplifier_peak_current / drive.amplifier_gain
    return max(drive.dac_range[0], -v_peak), min(drive.dac_range[1], v_peak)


def force_limit(drive: Drive) -> tuple[float, float]:
    """Smallest and largest slider force the drive can produce [N]."""
    lo, hi = volt_limits(drive)
    return lo * drive.force_per_volt, hi * drive.force_per_volt


def forces_to_volts(drive: Drive, forces: npt.ArrayLike) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Commanded volts for the wanted slider forces [N], clipped; also which ones saturated."""
    volts = np.asarray(forces, dtype=np.float64) / drive.force_per_volt
    lo, hi = volt_limits(drive)
    clipped = np.clip(volts, lo, hi)
    return clipped, (volts < lo) | (volts > hi)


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
