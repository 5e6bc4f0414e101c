"""Dynamic parameter identification on the virtual robot: the procedure (paper §2.4, §4).

1. An excitation trajectory: a periodic finite Fourier series in task space, optimised for
   the condition number of the stacked base regressor within the workspace and the slider
   speed limit (:func:`server.model.excitation.optimise_excitation`).
2. Run it in closed loop through the hardware interface and log what a real setup logs:
   encoder counts and commanded volts (:func:`server.control.runtime.runner.run_closed_loop`
   on :class:`~server.io.sim.SimHardware`).
3. Rows and weighted least squares (:func:`server.model.identification.measured_rows`,
   :func:`~server.model.identification.estimate_base_parameters`).
4. Validation on a different trajectory: predicted against measured force RMS error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.registry import create_controller
from server.control.runtime.runner import RunLog, run_closed_loop
from server.control.trajectories import MultiSine, SineComponent, TaskTrajectory, plan
from server.experiments.plant import effects, fold_payload, label
from server.io.sim import SimHardware
from server.model.dynamics import DynamicModel, base_parameters, regressor_batch
from server.model.excitation import FourierExcitation, optimise_excitation
from server.model.identification import (
    IdentificationResult,
    estimate_base_parameters,
    measured_rows,
)
from server.model.params import RobotParams, Sim
from server.model.robot import Robot
from server.model.simulator import VirtualRobot

__all__ = ["identify", "unmodelled_effects"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class _Aligned:
    """A run's samples (:class:`~server.model.identification.Measurements`) with each command
    moved to the period in which it drove the plant."""

    t: Array
    sliders: Array
    volts: Array
    period: float


_UNMODELLED = {
    "stribeck_speed": "Stribeck friction (falls from the breakaway force with speed: eq. 12 has viscous + "
                      "Coulomb only)",
    "friction_ripple": "friction varying along the stroke (no column for a position-periodic friction)",
    "cogging_torque": "cogging (a force periodic in the motor angle, lead/cycles long: no column for it)",
}
"""The ``[sim]`` effects whose forces the regressor of eq. 12 cannot represent; measured alone on the
prototype preset they bias the weakly excited base parameters (a rod's first moment, the
platform's first moments and masses, where the force a column carries is small) far beyond 5 %,
while the others (two-mass screw, backlash, current loop, back-EMF, latency, per-slider
friction, breakaway, payload, noise) leave every parameter carrying > 1 % within 5 %."""


def unmodelled_effects(sim: Sim) -> list[str]:
    """The effects of ``sim`` that are on and that the identified model has no parameter for."""
    return [text for key, text in _UNMODELLED.items() if getattr(sim, key)]


def _aligned(log: RunLog, periods: int) -> RunLog | _Aligned:
    """``log`` with a known output latency of whole ``periods`` undone: the command logged at
    period k drives the plant from period k + ``periods`` (``[sim] delay_periods``, the paper's
    write at the next tick); without it the rows would pair each force with the motion of
    ``periods`` earlier."""
    if periods <= 0:
        return log
    return _Aligned(log.t[periods:], log.sliders[periods:], log.volts[:-periods], log.period)


def _run(robot: Robot, trajectory: TaskTrajectory, *, seed: int, force_noise: float | None,
         control_model: DynamicModel, period: float, plant: RobotParams) -> RunLog:
    """Plan ``trajectory`` and follow it with Paden–Panja on a fresh virtual robot ``plant`` (its
    ``[sim]`` latency included); ``force_noise`` None: the plant's ``[sim]`` noise."""
    jt = plan(robot, trajectory, period=period)
    options: dict[str, Any] = {} if force_noise is None else {"force_noise_relative": force_noise}
    sim = VirtualRobot(plant, seed=seed, **options)
    hw = SimHardware(plant, plant=sim, start=jt.position[0])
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


def _validation_trajectory(robot: Robot, seconds: float) -> MultiSine:
    """A multi-sine unlike the excitation (other frequencies and phases), faded in and out."""
    w = robot.params.workspace
    span = (w.heave_range[1] - w.heave_range[0]) / 2
    home = np.array([robot.geometry.home_heave, 0.0, 0.0])
    return MultiSine(home, [SineComponent("heave", 0.4 * span, 0.35),
                            SineComponent("roll", 0.5 * w.roll_range[1], 0.27, 0.4),
                            SineComponent("pitch", 0.5 * w.pitch_range[1], 0.43, 1.1),
                            SineComponent("heave", 0.1 * span, 1.3)],
                     duration=seconds, fade=1.0)


def identify(robot: Robot, *, seed: int = 0, periods: int = 12, force_noise: float | None = 0.01,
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
        force_noise: relative force noise of the plant's drives (std, e.g. 0.01 = 1%; None:
            the plant's ``[sim]`` values, noise and every other effect).
        base_frequency: ω_f/2π of the excitation [Hz]. harmonics: N of the series.
        period: control period [s] (default: the robot's).
        control_model: model of the tracking controller during the runs (default: nominal).
        max_condition: refuse when the weighted stack's condition number exceeds it.
        tolerance: residual growth allowed when setting a parameter aside (relevant parameters).
        candidates, max_evaluations: effort of the excitation search.
        validation_seconds: length of the validation run [s].
        plant: the virtual robot's own parameters when they differ from the robot file (a
            payload, other masses, a ``[sim]`` section: its effects and latency are simulated);
            the table's true values are then the plant's (a ``[sim]`` payload included).

    Raises:
        IllConditionedError: the data cannot separate the base parameters.
    """
    T = robot.params.control.period if period is None else period
    base = base_parameters(robot.params)

    def kb(s: Array, sd: Array, sdd: Array, pose6: Array) -> Array:
        return base.base_regressor(regressor_batch(robot.params, s, sd, sdd))

    exc, planned = optimise_excitation(robot.params, kb, harmonics=harmonics, base_frequency=base_frequency,
                                       seed=seed, candidates=candidates, max_evaluations=max_evaluations)
    model = control_model or DynamicModel.from_params(robot.params)
    given = plant or robot.params
    plant_params = fold_payload(given)
    log = _run(robot, _PeriodicExcitation(exc, periods), seed=seed, force_noise=force_noise,
               control_model=model, period=T, plant=plant_params)
    shift = round(plant_params.sim.latency(T) / T)  # a fraction of a period is left in the rows
    k, f, joint = measured_rows(robot, base, _aligned(log, shift), decimate=5)
    rows, est = estimate_base_parameters(robot, base, k, f, joint, plant=plant_params, tolerance=tolerance,
                                         max_condition=max_condition)
    values = np.array([r.estimate for r in rows])
    vlog = _run(robot, _validation_trajectory(robot, validation_seconds), seed=seed + 1, force_noise=force_noise,
                control_model=model, period=T, plant=plant_params)
    kv, fv, _ = measured_rows(robot, base, _aligned(vlog, shift), decimate=5)
    err = math.sqrt(float(np.mean((kv @ values - fv) ** 2)))
    noise = given.sim.force_noise_relative if force_noise is None else force_noise
    settings = {"seed": seed, "plant": label(given), "plant_effects": effects(given.sim, T),
                "unmodelled_effects": unmodelled_effects(given.sim),
                "periods": periods, "latency_periods_aligned": shift, "force_noise_relative": noise,
                "base_frequency_hz": base_frequency, "harmonics": harmonics, "period_s": T,
                "rows": est.rows, "condition_number": est.condition, "planned_condition": planned,
                "identified": sum(r.identified for r in rows),
                "encoder_counts_per_metre": robot.params.drive.counts_per_metre,
                "dac_bits": robot.params.drive.dac_bits}
    return IdentificationResult(base, est, rows, exc, planned, err, math.sqrt(float(np.mean(fv ** 2))), settings,
                                runs={"excitation": log, "validation": vlog})
