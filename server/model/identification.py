"""Dynamic parameter identification (the identified model the controllers use, paper §2.4, §4).

The procedure, the same on the virtual and on the real robot:

1. An excitation trajectory: a periodic finite Fourier series in task space, optimised for
   the condition number of the stacked base regressor within the workspace and the slider
   speed limit (:mod:`server.model.excitation`).
2. Run it in closed loop through the hardware interface and log what a real setup logs:
   encoder counts and commanded volts (:func:`server.control.runtime.runner.run_closed_loop`).
3. Positions from the counts, forces from the volts through the drive model (DAC codes,
   amplifier clip, 2π/lead·K_t·K_amp); the same zero-phase low-pass on both, ṡ and s̈ by
   central differences; rows with a slider near rest are dropped (Coulomb friction's sign is
   undefined there); decimation.
4. Weighted least squares for the base parameters of eq. 12 with their standard deviations
   (:mod:`server.model.estimation`); an ill-conditioned stack is refused.
5. Validation on a different trajectory: predicted against measured force RMS error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.ndimage import binary_dilation

from server.control.registry import create_controller
from server.control.runtime.runner import RunLog, run_closed_loop
from server.control.trajectories import MultiSine, SineComponent, TaskTrajectory, plan
from server.io.sim import SimHardware
from server.model.drive import quantize_dac, volts_to_forces
from server.model.dynamics import BaseParameters, DynamicModel, base_parameters, regressor_batch, standard_parameters
from server.model.estimation import Estimate, filtered_states, relevant_parameters
from server.model.excitation import FourierExcitation, optimise_excitation
from server.model.model_file import save_model
from server.model.params import RobotParams
from server.model.robot import Robot
from server.model.simulator import VirtualRobot

__all__ = ["IdentificationResult", "ParameterRow", "identify", "measured_rows"]

Array = npt.NDArray[np.float64]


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
    """

    base: BaseParameters
    estimate: Estimate
    rows: tuple[ParameterRow, ...]
    excitation: FourierExcitation
    planned_condition: float
    validation_rms_error: float
    validation_rms_force: float
    settings: dict[str, Any] = field(default_factory=dict)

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


def measured_rows(robot: Robot, base: BaseParameters, log: RunLog, *, cutoff: float = 50.0,
                  decimate: int = 10, min_speed: float = 0.01, margin: float = 0.05,
                  trim: float = 0.5) -> tuple[Array, Array, npt.NDArray[np.int_]]:
    """Base-regressor rows, forces and joint index from a logged run (step 3 of the procedure).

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
    width = int(round(margin / dt))
    slow = binary_dilation(np.abs(sd) < min_speed, structure=np.ones((2 * width + 1, 1), dtype=bool))
    edge = int(round(trim / dt))
    idx = np.arange(edge, len(log.t) - edge, decimate)
    k = base.base_regressor(regressor_batch(robot.params, s[idx], sd[idx], sdd[idx]))
    keep = ~slow[idx].reshape(-1)
    return k[keep], f[idx].reshape(-1)[keep], np.tile(np.arange(3), idx.size)[keep]


def _run(robot: Robot, trajectory, *, seed: int, force_noise: float, control_model: DynamicModel,
         period: float, plant: RobotParams) -> RunLog:
    jt = plan(robot, trajectory, period=period)
    sim = VirtualRobot(plant, seed=seed, force_noise_relative=force_noise)
    hw = SimHardware(robot.params, plant=sim, start=jt.position[0])
    controller = create_controller("paden-panja", control_model, robot.params,
                                   friction_compensation="reference")
    return run_closed_loop(robot, hw, controller, lambda k, t: jt.at(k), len(jt), period=period,
                           start=jt.position[0])


class _PeriodicExcitation(TaskTrajectory):
    """``periods`` periods of a FourierExcitation as a task trajectory (for planning)."""

    def __init__(self, exc: FourierExcitation, periods: int) -> None:
        self._exc, self._periods = exc, periods

    @property
    def duration(self) -> float:
        return self._periods * self._exc.period

    def _evaluate(self, t: Array) -> tuple[Array, Array, Array]:
        return self._exc.sample(t)


def identify(robot: Robot, *, seed: int = 0, periods: int = 12, force_noise: float = 0.01,
             base_frequency: float = 0.4, harmonics: int = 6, period: float | None = None,
             control_model: DynamicModel | None = None, max_condition: float = 1e4,
             tolerance: float = 0.01, candidates: int = 200, max_evaluations: int = 800,
             validation_seconds: float = 12.0, plant: RobotParams | None = None) -> IdentificationResult:
    """Identify the base parameters on the virtual robot (the whole procedure above).

    Args:
        robot: the robot whose virtual twin is identified (its file gives the true values
            and the nominal values of parameters the data cannot separate).
        seed: seeds the excitation search, the plant and its noise.
        periods: periods of the excitation that are run.
        force_noise: relative force noise of the plant's drives (std, e.g. 0.01 = 1%).
        base_frequency: ω_f/2π of the excitation [Hz]. harmonics: N of the series.
        period: control period [s] (default: the robot's).
        control_model: model of the tracking controller during the runs (default: nominal).
        max_condition: refuse when the weighted stack's condition number exceeds it.
        tolerance: residual growth allowed when setting a parameter aside (relevant parameters).
        candidates, max_evaluations: effort of the excitation search.
        validation_seconds: length of the validation run [s].
        plant: the virtual robot's own parameters when they differ from the robot file (a
            payload, other masses); the table's true values are then the plant's.

    Raises:
        IllConditionedError: the data cannot separate the base parameters.
    """
    T = robot.params.control.period if period is None else period
    base = base_parameters(robot.params)
    nominal_std = standard_parameters(robot.params)

    def kb(s: Array, sd: Array, sdd: Array, pose6: Array) -> Array:
        return base.base_regressor(regressor_batch(robot.params, s, sd, sdd))

    exc, planned = optimise_excitation(robot.params, kb, harmonics=harmonics, base_frequency=base_frequency,
                                       seed=seed, candidates=candidates, max_evaluations=max_evaluations)
    model = control_model or DynamicModel.from_params(robot.params)
    plant_params = plant or robot.params
    log = _run(robot, _PeriodicExcitation(exc, periods), seed=seed, force_noise=force_noise,
               control_model=model, period=T, plant=plant_params)
    k, f, joint = measured_rows(robot, base, log, decimate=5)
    nominal = base.from_standard(nominal_std)
    kept, values, est = relevant_parameters(k, f, joint, prior=nominal, tolerance=tolerance,
                                            max_condition=max_condition)
    std = np.zeros(base.count)
    std[list(kept)] = est.std
    true = base.from_standard(standard_parameters(plant_params))
    rms_f = math.sqrt(float(np.mean(f ** 2)))
    share = np.sqrt(np.mean((k * values) ** 2, axis=0)) / rms_f
    rows = tuple(ParameterRow(n, d, float(tv), float(v), float(sg), float(c), i in kept)
                 for i, (n, d, tv, v, sg, c) in enumerate(zip(base.names, base.descriptions, true, values, std, share)))
    w = robot.params.workspace
    span = (w.heave_range[1] - w.heave_range[0]) / 2
    home = np.array([robot.geometry.home_heave, 0.0, 0.0])
    val = MultiSine(home, [SineComponent("heave", 0.4 * span, 0.35), SineComponent("roll", 0.5 * w.roll_range[1], 0.27, 0.4),
                           SineComponent("pitch", 0.5 * w.pitch_range[1], 0.43, 1.1),
                           SineComponent("heave", 0.1 * span, 1.3)],
                    duration=validation_seconds, fade=1.0)
    vlog = _run(robot, val, seed=seed + 1, force_noise=force_noise, control_model=model, period=T,
                plant=plant_params)
    kv, fv, _ = measured_rows(robot, base, vlog, decimate=5)
    err = math.sqrt(float(np.mean((kv @ values - fv) ** 2)))
    settings = {"seed": seed, "periods": periods, "force_noise_relative": force_noise,
                "base_frequency_hz": base_frequency, "harmonics": harmonics, "period_s": T,
                "rows": est.rows, "condition_number": est.condition, "planned_condition": planned,
                "identified": len(kept), "encoder_counts_per_metre": robot.params.drive.counts_per_metre,
                "dac_bits": robot.params.drive.dac_bits}
    return IdentificationResult(base, est, rows, exc, planned, err, math.sqrt(float(np.mean(fv ** 2))), settings)
