"""Which virtual robot an experiment runs on: the robot file's ``[sim]`` or a named preset.

``"ideal"`` is the robot file's model with every ``[sim]`` effect off; ``"prototype"`` the plant
as imperfect as the paper's prototype (:data:`server.model.params.SIM_PRESETS`). ``None`` keeps
the robot file's own ``[sim]`` section.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from server.errors import ConfigError
from server.model.params import SIM_PRESETS, RobotParams, Sim, cylinder_payload

__all__ = ["PLANTS", "PlantName", "effects", "fold_payload", "is_ideal", "label", "with_plant",
           "without_payload"]

PlantName = Literal["ideal", "prototype"]
PLANTS: tuple[str, ...] = tuple(SIM_PRESETS)
"""The plant presets an experiment can ask for."""

_OFF = Sim()
_COMPANIONS = {"friction_ripple": "friction_ripple_wavelength", "cogging_torque": "cogging_cycles"}
"""An effect's shape parameter, shown with it when the effect is on (even at its default)."""


def is_ideal(sim: Sim) -> bool:
    """Every ``[sim]`` effect at its default (off): the experiments' historic plant."""
    return sim == _OFF


def with_plant(params: RobotParams, plant: str | None) -> RobotParams:
    """``params`` with the ``[sim]`` section of preset ``plant`` (None: unchanged).

    Raises:
        ConfigError: an unknown preset.
    """
    if plant is None:
        return params
    if plant not in SIM_PRESETS:
        raise ConfigError(f"plant must be one of {', '.join(PLANTS)}, got {plant!r}")
    return params.replace(sim={"preset": plant})


def label(params: RobotParams) -> str:
    """The plant in a word or three: ``"ideal"``, ``"prototype"``, or the file's modified preset."""
    sim = params.sim
    if is_ideal(sim):
        return "ideal"
    if sim == params.replace(sim={"preset": sim.preset}).sim:
        return sim.preset
    return f"{sim.preset} as modified by the robot file's [sim]"


def effects(sim: Sim, period: float) -> dict[str, Any]:
    """The ``[sim]`` effects that are on (values off their default, SI as in the robot file, with
    the shape parameters of those effects) and
    the resulting latency ``latency_s`` [s] for the control period [s]; empty: every effect off."""
    names = [f.name for f in dataclasses.fields(sim) if f.name != "preset"]
    on = {n for n in names if getattr(sim, n) != getattr(_OFF, n)}
    on |= {key for effect, key in _COMPANIONS.items() if effect in on}
    out = {n: getattr(sim, n) for n in names if n in on}
    out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in out.items()}
    latency = sim.latency(period)
    if latency > 0.0:
        out["latency_s"] = latency
    return out


def fold_payload(params: RobotParams) -> RobotParams:
    """``params`` with ``sim.payload_mass`` moved into ``[inertia]`` (the same cylinder,
    :func:`cylinder_payload`): the same plant, whose true parameters then include the payload
    (identification's table). Unchanged without a ``[sim]`` payload.

    Raises:
        ConfigError: both the file's ``[inertia]`` and its ``[sim]`` carry a payload.
    """
    mass = params.sim.payload_mass
    if mass <= 0.0:
        return params
    if params.inertia.payload_mass > 0.0:
        raise ConfigError(f"sim.payload_mass = {mass:g} kg on a robot whose inertia.payload_mass = "
                          f"{params.inertia.payload_mass:g} kg: one payload only")
    return params.replace(inertia=cylinder_payload(mass), sim={"payload_mass": 0.0})


def without_payload(params: RobotParams) -> RobotParams:
    """``params`` without the ``[sim]`` payload (the plant before the payload the model does not
    know is put on: what identification in an experiment runs on)."""
    return params if params.sim.payload_mass <= 0.0 else params.replace(sim={"payload_mass": 0.0})
