"""Dynamic parameter identification: the estimation mathematics (paper §2.4, §4).

The procedure, the same on the virtual and on the real robot, runs in
:mod:`server.experiments.identification` (it plans the excitation and drives the robot);
this module holds what turns its logs into a model:

1. the excitation design (:mod:`server.model.excitation`);
2. the rows (:func:`measured_rows`): positions from the counts, forces from the volts
   through the drive model (DAC codes, amplifier clip, 2π/lead·K_t·K_amp); the same
   zero-phase low-pass on both, ṡ and s̈ by central differences; rows with a slider near
   rest are dropped (Coulomb friction's sign is undefined there); decimation;
3. weighted least squares for the base parameters of eq. 12 with their standard deviations
   (:func:`estimate_base_parameters`, :mod:`server.model.estimation`); an ill-conditioned
   stack is refused;
4. the result (:class:`IdentificationResult`): the table, the model, the model file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from scipy.ndimage import binary_dilation

from server.model._dynamics_kernels import DRV0
from server.model.drive import quantize_dac, volts_to_forces
from server.model.dynamics import (
    BaseParameters,
    DynamicModel,
    regressor_batch,
    standard_parameters,
)
from server.model.estimation import Estimate, filtered_states, relevant_parameters
from server.model.excitation import FourierExcitation
from server.model.model_file import save_model
from server.model.params import RobotParams
from server.model.robot import Robot

__all__ = ["IdentificationResult", "Measurements", "ParameterRow", "estimate_base_parameters", "measured_rows",
           "plant_standard_parameters"]

Array = npt.NDArray[np.float64]


class Measurements(Protocol):
    """What identification reads of a logged run (a :class:`~server.control.runtime.runner.RunLog`).

    Attributes:
        t: sample times (N,) [s]. sliders: measured slider heights (N, 3) [m].
        volts: commanded DAC volts (N, 3) [V]. period: control period [s].
    """

    @property
    def t(self) -> Array: ...

    @property
    def sliders(self) -> Array: ...

    @property
    def volts(self) -> Array: ...

    @property
    def period(self) -> float: ...


@dataclass(frozen=True)
class ParameterRow:
    """One line of the identification table (units of the base parameter's head)."""

    name: str
    combination: str
    true: float | None
    estimate: float
    std: float
    contribution: float
    """Share of the RMS force carried by this parameter on the identification data."""
    identified: bool = True
    """False where the data could not separate it: it keeps the nominal value (σ = 0)."""

    @property
    def relative_error(self) -> float | None:
        if self.true is None or self.true == 0.0:
            return None
        return (self.estimate - self.true) / abs(self.true)


@dataclass(frozen=True)
class IdentificationResult:
    """What :func:`identify` found.

    Attributes:
        base: the base parameter set.
        estimate: values, σ, residuals and the condition number of the weighted stack.
        rows: the table, one :class:`ParameterRow` per base parameter.
        excitation: the trajectory used; its optimised (planned) condition number.
        validation_rms_error, validation_rms_force: on the validation run [N].
        settings: the run's conditions.
        runs: the closed-loop runs behind it by name (``"excitation"``, ``"validation"``), as
            :class:`~server.control.runtime.runner.RunLog` (for run files and the runs catalog).
    """

    base: BaseParameters
    estimate: Estimate
    rows: tuple[ParameterRow, ...]
    excitation: FourierExcitation
    planned_condition: float
    validation_rms_error: float
    validation_rms_force: float
    settings: dict[str, Any] = field(default_factory=dict)
    runs: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def validation_error_percent(self) -> float:
        return 100.0 * self.validation_rms_error / self.validation_rms_force

    def save(self, path: str | Path, robot: Robot) -> Path:
        """Write the identified model file that controllers load (``--model``)."""
        return save_model(path, robot.params, self.base, self.values, self.std,
                          identified=[r.identified for r in self.rows],
                          condition_number=self.estimate.condition,
                          validation_force_rms_percent=self.validation_error_percent,
                          seed=self.settings.get("seed"))

    def model(self, robot: Robot) -> DynamicModel:
        """The identified :class:`DynamicModel` (regressor route, eqs. 13–18)."""
        return DynamicModel.from_base(robot.params, self.base, self.values)

    @property
    def values(self) -> Array:
        """Every base parameter: identified values, nominal ones where not separable."""
        return np.array([r.estimate for r in self.rows])

    @property
    def std(self) -> Array:
        """σ of every base parameter (0 where the nominal value was kept)."""
        return np.array([r.std for r in self.rows])

    def table(self) -> str:
        """The table people read: parameter, true value, estimate, σ, relative error, share."""
        head = (f"{'#':>3}  {'parameter':<14} {'true':>12} {'estimate':>12} {'sigma':>10} {'rel.err':>8} "
                f"{'share':>7}  status")
        lines = [head, "-" * len(head)]
        for i, r in enumerate(self.rows):
            true = "" if r.true is None else f"{r.true:12.5g}"
            rel = "" if r.relative_error is None or not r.identified else f"{100 * r.relative_error:7.2f}%"
            status = "identified" if r.identified else "nominal (not separable)"
            lines.append(f"{i + 1:3d}  {r.name:<14} {true:>12} {r.estimate:12.5g} {r.std:10.3g} {rel:>8} "
                         f"{100 * r.contribution:6.2f}%  {status}")
        return "\n".join(lines)


def measured_rows(robot: Robot, base: BaseParameters, log: Measurements, *, cutoff: float = 50.0,
                  decimate: int = 10, min_speed: float = 0.01, margin: float = 0.05,
                  trim: float = 0.5) -> tuple[Array, Array, npt.NDArray[np.int_]]:
    """Base-regressor rows, forces and joint index from a logged run (step 2 above).

    Positions and forces go through the same zero-phase low-pass (no phase between them);
    ṡ, s̈ follow by central differences. A joint's rows are dropped while it moves slower than
    ``min_speed`` and for ``margin`` seconds around such intervals: there the slider may
    stick, static friction takes any value up to its breakaway force, and the filter spreads
    that mismatch to the neighbouring samples.

    Args:
        robot: the robot (drive chain for volts -> forces).
        base: base parameter set.
        log: the run; only encoder positions and commanded volts are used.
        cutoff: low-pass corner [Hz].
        decimate: keep every n-th sample after filtering.
        min_speed: a joint slower than this is near rest [m/s].
        margin: time excluded on each side of a near-rest interval [s].
        trim: seconds dropped at each end (filter edge effects) [s].
    """
    drive = robot.params.drive
    held = volts_to_forces(drive, quantize_dac(drive, log.volts))
    # The DAC holds the command of period k over [t_k, t_k+1], while the states are sampled
    # at t_k: the force at t_k is the mean of the two holds around it (a half-period shift
    # that would otherwise bias the inertial parameters).
    forces = held.copy()
    forces[1:] = 0.5 * (held[1:] + held[:-1])
    s, sd, sdd, f = filtered_states(log.t, log.sliders, forces, cutoff=cutoff)
    dt = log.period
    width = round(margin / dt)
    slow = binary_dilation(np.abs(sd) < min_speed, structure=np.ones((2 * width + 1, 1), dtype=bool))
    edge = round(trim / dt)
    idx = np.arange(edge, len(log.t) - edge, decimate)
    k = base.base_regressor(regressor_batch(robot.params, s[idx], sd[idx], sdd[idx]))
    keep = ~slow[idx].reshape(-1)
    return k[keep], f[idx].reshape(-1)[keep], np.tile(np.arange(3), idx.size)[keep]


def plant_standard_parameters(params: RobotParams) -> Array:
    """The standard parameters Φ the virtual robot of ``params`` really has: the robot file's,
    with each slider's viscous and Coulomb friction scaled by ``[sim] friction_scale`` (the
    identification table's true values; a ``[sim]`` payload is folded in by the caller)."""
    phi = np.array(standard_parameters(params))
    for i, scale in enumerate(params.sim.friction_scale):
        phi[DRV0 + 3 * i + 1] *= scale
        phi[DRV0 + 3 * i + 2] *= scale
    return phi


def estimate_base_parameters(robot: Robot, base: BaseParameters, k: Array, f: Array, joint: npt.NDArray[np.int_],
                             *, plant: RobotParams | None = None, tolerance: float = 0.01,
                             max_condition: float = 1e4) -> tuple[tuple[ParameterRow, ...], Estimate]:
    """Weighted least squares of the base parameters (eq. 12) from stacked rows (step 3 above).

    Parameters the data cannot separate keep their nominal values (from the robot file).

    Args:
        robot: the robot (nominal values).
        base: base parameter set.
        k, f, joint: rows, forces [N] and joint index (:func:`measured_rows`).
        plant: the parameters the data came from, when known (the table's true values;
            default: the robot file's).
        tolerance: residual growth allowed when setting a parameter aside.
        max_condition: refuse when the weighted stack's condition number exceeds it.

    Raises:
        IllConditionedError: the data cannot separate the base parameters.
    """
    nominal = base.from_standard(standard_parameters(robot.params))
    kept, values, est = relevant_parameters(k, f, joint, prior=nominal, tolerance=tolerance,
                                            max_condition=max_condition)
    std = np.zeros(base.count)
    std[list(kept)] = est.std
    true = base.from_standard(plant_standard_parameters(plant or robot.params))
    rms_f = math.sqrt(float(np.mean(f ** 2)))
    share = np.sqrt(np.mean((k * values) ** 2, axis=0)) / rms_f
    columns = zip(base.names, base.descriptions, true, values, std, share, strict=True)
    rows = tuple(ParameterRow(n, d, float(tv), float(v), float(sg), float(c), i in kept)
                 for i, (n, d, tv, v, sg, c) in enumerate(columns))
    return rows, est
