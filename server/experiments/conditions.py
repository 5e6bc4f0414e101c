"""Conditions of the paper's experiments (§5) on the virtual robot, and their set-up.

What makes the virtual experiments honest, as on the real robot: the control laws use a
model the robot does not obey exactly (identified on the virtual robot by default, or read
from a model file), and the virtual robot has friction with stiction, 12-bit DAC
quantisation, 1 µm encoder quantisation (10 000 counts per 10 mm turn), a little force
noise, and optionally a payload the model does not know. The plant is the robot file's
``[sim]`` or a named preset (:attr:`Conditions.plant`): on the ideal plant (every ``[sim]``
effect off) the historic conditions add stiction and force noise; a plant with effects of its
own (the ``"prototype"``) is simulated as its ``[sim]`` says. :class:`Conditions` states all of
it; :func:`prepare` builds the model and the plant's parameters once for every run of an
experiment, and :meth:`Setup.hardware` a fresh simulated backend per run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from server.errors import ConfigError
from server.experiments import plant as plants
from server.experiments.identification import identify
from server.io.sim import SimHardware
from server.model.dynamics import DynamicModel, standard_parameters
from server.model.identification import IdentificationResult
from server.model.params import PAYLOAD_HEIGHT, PAYLOAD_RADIUS, RobotParams, cylinder_payload
from server.model.robot import Robot

__all__ = ["Conditions", "ModelSource", "Setup", "prepare"]

ModelSource = Literal["identified", "file", "nominal", "perturbed"]
_SOURCES: tuple[str, ...] = ("identified", "file", "nominal", "perturbed")


@dataclass(frozen=True)
class Conditions:
    """How an experiment is run.

    Attributes:
        period: control period T [s] (paper: 0.010; ours: 0.001).
        seed: seeds identification, the plant's encoder offsets and noise.
        model: where the laws' dynamic model comes from: ``"identified"`` (run
            identification on the virtual robot first), ``"file"`` (``model_file``),
            ``"nominal"`` (the robot file's values: the plant's own model, less any
            payload), ``"perturbed"`` (nominal with seeded relative errors of
            ``perturbation`` on every inertial and friction parameter — a harder case than
            identification, and independent of it).
        model_file: identified-model file (``prs3 identify``) when ``model == "file"``.
        payload_mismatch: payload on the platform that the model does not know [kg].
        static_friction_ratio: breakaway force / Coulomb friction of the plant (stiction).
        force_noise: white force noise on each slider, standard deviation [N].
        force_noise_relative: drive-force noise as a fraction of the force (std).
        perturbation: relative parameter error of the ``"perturbed"`` model (std).
        plant: the virtual robot's ``[sim]``: a preset (``"ideal"``, ``"prototype"``,
            :data:`~server.model.params.SIM_PRESETS`) or ``None``, the robot file's own. The
            three conditions above (stiction and force noise) apply only on an ideal plant
            (every effect off); on any other the ``[sim]``'s own values hold.
    """

    period: float = 0.001
    seed: int = 0
    model: ModelSource = "identified"
    model_file: str | None = None
    payload_mismatch: float = 0.0
    static_friction_ratio: float = 1.3
    force_noise: float = 0.5
    force_noise_relative: float = 0.005
    perturbation: float = 0.05
    plant: plants.PlantName | None = None

    def __post_init__(self) -> None:
        if self.plant is not None and self.plant not in plants.PLANTS:
            raise ConfigError(f"plant must be one of {', '.join(plants.PLANTS)} (or None: the robot file's "
                              f"[sim]), got {self.plant!r}")
        if not (math.isfinite(self.period) and 1e-4 <= self.period <= 0.05):  # below 0.1 ms: hours per run
            raise ConfigError(f"period must be in [0.0001, 0.05] [s], got {self.period!r}")
        if self.model not in _SOURCES:
            raise ConfigError(f"model must be one of {', '.join(_SOURCES)}, got {self.model!r}")
        if self.model == "file" and not self.model_file:
            raise ConfigError("model = 'file' needs model_file (an identified-model TOML file)")
        for name, value in (("payload_mismatch [kg]", self.payload_mismatch), ("force_noise [N]", self.force_noise),
                            ("force_noise_relative", self.force_noise_relative),
                            ("perturbation", self.perturbation)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(self.static_friction_ratio) and self.static_friction_ratio >= 1.0):
            raise ConfigError(f"static_friction_ratio must be >= 1 (breakaway >= Coulomb), "
                              f"got {self.static_friction_ratio!r}")


@dataclass(frozen=True)
class Setup:
    """Everything the runs of one experiment share.

    Attributes:
        robot: the robot as the controller knows it (kinematics, workspace, drive).
        plant_params: what the virtual robot simulates (the robot with the plant's ``[sim]``,
            plus any payload).
        model: the dynamic model the laws use.
        conditions: the conditions asked for.
        model_description: where the model came from, in words.
        model_source: the source used (:attr:`Conditions.model`).
    """

    robot: Robot
    plant_params: RobotParams
    model: DynamicModel
    conditions: Conditions
    model_description: str
    model_source: str
    info: dict[str, Any] = field(default_factory=dict)
    identification: IdentificationResult | None = field(default=None, repr=False)
    """The identification result when the model was identified here (else ``None``)."""

    def save_identified_model(self, path: str | Path) -> Path | None:
        """Write the model identified here as a model file (reuse with ``--model``); ``None`` if none."""
        if self.identification is None:
            return None
        return Path(self.identification.save(path, self.robot))

    @property
    def period(self) -> float:
        """Control period [s]."""
        return self.conditions.period

    def hardware(self, start: npt.ArrayLike, *, run: int = 0) -> SimHardware:
        """A fresh simulated backend whose robot powers up at rest at ``start`` [m].

        Args:
            start: slider heights at power-up (the homing pose) [m].
            run: index of the run, mixed into the seed so runs see different noise.
        """
        static, noise, noise_rel = self._noise_and_stiction()
        return SimHardware(self.plant_params, seed=self.conditions.seed * 1000 + run,
                           start=np.asarray(start, dtype=float), friction=True, static_friction=static,
                           quantize_dac=True, force_noise=noise, force_noise_relative=noise_rel)

    def _noise_and_stiction(self) -> tuple[float, float, float]:
        """The plant's breakaway force [N], force noise [N] and relative force noise [1]."""
        c, sim, fc = self.conditions, self.plant_params.sim, self.plant_params.drive.coulomb_friction
        if plants.is_ideal(sim):
            return fc * c.static_friction_ratio, c.force_noise, c.force_noise_relative
        return sim.breakaway_friction or fc, sim.force_noise, sim.force_noise_relative

    def describe(self) -> dict[str, Any]:
        """The conditions as plain values (for the JSON metadata and the Markdown header)."""
        c, d = self.conditions, self.plant_params.drive
        static, noise, noise_rel = self._noise_and_stiction()
        return {
            "period_s": c.period,
            "model": self.model_description,
            "model_source": self.model_source,
            "plant": plants.label(self.plant_params),
            "plant_effects": plants.effects(self.plant_params.sim, c.period),
            "plant_preset": c.plant if c.plant is not None else "the robot file's [sim]",
            "simulator": "virtual robot (server.model.simulator.VirtualRobot, RK4, exact FK) through "
                         "the simulated I/O backend (server.io.sim.SimHardware)",
            "friction": {"viscous_n_s_per_m": d.viscous_friction, "coulomb_n": d.coulomb_friction,
                         "static_n": static, "stick_slip": True},
            "dac": {"bits": d.dac_bits, "range_v": list(d.dac_range),
                    "lsb_v": (d.dac_range[1] - d.dac_range[0]) / (1 << d.dac_bits)},
            "encoder": {"counts_per_rev": d.encoder_counts_per_rev, "resolution_m": 1.0 / d.counts_per_metre,
                        "counter_bits": d.encoder_counter_bits},
            "force_noise": {"std_n": noise, "relative_std": noise_rel},
            "payload_mismatch_kg": c.payload_mismatch,
            "seed": c.seed,
            **self.info,
        }


def _perturbed(params: RobotParams, relative: float, seed: int) -> DynamicModel:
    """Nominal model with seeded relative errors on every parameter (a crude identified model)."""
    phi = standard_parameters(params)
    rng = np.random.default_rng(10_000 + seed)
    return DynamicModel(params.geometry, phi * (1.0 + relative * rng.standard_normal(phi.shape)),
                        gravity=params.gravity)


def _identified(robot: Robot, seed: int, plant: RobotParams) -> tuple[DynamicModel, dict[str, Any],
                                                                      IdentificationResult]:
    """Identify the model on the virtual robot (:func:`server.experiments.identification.identify`),
    the ``plant`` before any payload the model does not know is put on."""
    bare = plants.without_payload(plant)
    if bare == robot.params:  # the ideal plant: the historic 1 % force noise
        result = identify(robot, seed=seed)
    else:  # the plant's [sim], its noise included
        result = identify(robot, seed=seed, plant=bare, force_noise=None)
    info = {"identification_validation_error_percent": float(result.validation_error_percent),
            "identification_planned_condition": float(result.planned_condition)}
    return result.model(robot), info, result




def _payload(params: RobotParams, mass: float) -> dict[str, Any]:
    """Inertia section with ``mass`` [kg] more payload: a solid cylinder standing on the platform."""
    if params.inertia.payload_mass > 0.0:
        raise ConfigError("payload_mismatch needs a robot file without a payload "
                          f"(inertia.payload_mass = {params.inertia.payload_mass:g} kg)")
    return cylinder_payload(mass)


def prepare(robot: Robot, conditions: Conditions) -> Setup:
    """Build the model and the plant's parameters for an experiment.

    Raises:
        ConfigError: a model file that cannot be read or is for another robot.
    """
    c = conditions
    params = robot.params
    sim_plant = plants.with_plant(params, c.plant)
    plant = sim_plant
    if c.payload_mismatch > 0.0:
        plant = sim_plant.replace(inertia=_payload(params, c.payload_mismatch))
    if plant.control.period != c.period:  # [sim] delay_periods count the experiment's periods
        plant = plant.replace(control={"period": c.period})
    info: dict[str, Any] = {}
    identification = None
    source: str = c.model
    if c.model == "file":
        from server.model.model_file import load_model

        path = Path(str(c.model_file))
        model = load_model(path, params).dynamic_model(params)
        text = f"identified, read from {path}"
    elif c.model == "nominal":
        model = DynamicModel.from_params(params)
        text = "nominal (the robot file's parameters: exact for the plant unless a payload is added)"
        if not plants.is_ideal(sim_plant.sim):
            text = "nominal (the robot file's parameters; the plant's [sim] effects are not in it)"
    else:
        if c.model == "identified":
            model, info, identification = _identified(robot, c.seed, sim_plant)
            text = (f"identified on the virtual robot, {plants.label(sim_plant)} plant "
                    f"(server.experiments.identification, seed {c.seed})")
        else:
            model = _perturbed(params, c.perturbation, c.seed)
            text = (f"nominal with seeded {c.perturbation:.0%} relative errors on every inertial and "
                    f"friction parameter")
    if c.payload_mismatch > 0.0:
        text += (f"; the plant carries {c.payload_mismatch:g} kg of payload the model does not know "
                 f"(a cylinder r = {PAYLOAD_RADIUS:g} m, h = {PAYLOAD_HEIGHT:g} m on the platform)")
    if sim_plant.sim.payload_mass > 0.0:
        text += (f"; the plant's [sim] carries {sim_plant.sim.payload_mass:g} kg of payload the model does not know"
                 + (" (identification ran without it)" if c.model == "identified" else ""))
    return Setup(robot, plant, model, c, text, source, info, identification)
