"""Identified-model files: the base parameters that ``prs3 identify`` writes and controllers load.

A model file is TOML::

    [model]
    format = "prs3-identified-model"
    version = 1
    robot = "prs3-default"
    geometry = { base_radius = 0.2, platform_radius = 0.11, rod_length = 0.3 }
    gravity = 9.81
    condition_number = ...          # column-scaled, of the weighted identification regressor
    validation_force_rms_percent = ...

    [[parameter]]                   # one per base parameter, in the model's base order
    name = "platform.m"
    combination = "platform.m + 11.1111*rod1.Izz + ..."
    value = ...
    std = ...

Loading checks that the file is for this robot's geometry and that its base combinations are
those of this robot (same names, same combinations), so a model of another robot, or one with a
parameter missing, is refused with a clear error instead of driving the robot with wrong terms.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import tomli_w

from server.errors import ConfigError
from server.model.dynamics import BaseParameters, DynamicModel, base_parameters
from server.model.params import RobotParams

__all__ = ["FORMAT", "IdentifiedModel", "load_model", "save_model"]

FORMAT = "prs3-identified-model"
_VERSION = 1
_GEOMETRY_KEYS = ("base_radius", "platform_radius", "rod_length")


@dataclass(frozen=True)
class IdentifiedModel:
    """Base parameter values with their standard deviations, for one robot."""

    base: BaseParameters
    values: npt.NDArray[np.float64]
    std: npt.NDArray[np.float64]
    info: dict[str, Any]

    def dynamic_model(self, params: RobotParams) -> DynamicModel:
        """The :class:`DynamicModel` of these parameters (regressor route, eqs. 13–18)."""
        return DynamicModel.from_base(params, self.base, self.values)


def save_model(path: str | Path, params: RobotParams, base: BaseParameters, values: npt.ArrayLike,
               std: npt.ArrayLike, *, identified: list[bool] | None = None, **info: Any) -> Path:
    """Write a model file; ``identified`` flags estimated (vs nominal) parameters; ``info``
    adds scalar entries to the [model] table."""
    values, std = np.asarray(values, dtype=float), np.asarray(std, dtype=float)
    if values.shape != (base.count,) or std.shape != (base.count,):
        raise ConfigError(f"values and std must have {base.count} entries, got {values.shape}, {std.shape}")
    g = params.geometry
    doc = {
        "model": {"format": FORMAT, "version": _VERSION, "robot": params.name,
                  "geometry": {k: getattr(g, k) for k in _GEOMETRY_KEYS}, "gravity": params.gravity,
                  **{k: v for k, v in info.items() if v is not None}},
        "parameter": [{"name": n, "combination": d, "value": float(v), "std": float(s),
                       "identified": bool(True if identified is None else identified[i])}
                      for i, (n, d, v, s) in enumerate(zip(base.names, base.descriptions, values, std, strict=True))],
    }
    out = Path(path)
    out.write_text(tomli_w.dumps(doc))
    return out


def load_model(path: str | Path, params: RobotParams, *, base: BaseParameters | None = None) -> IdentifiedModel:
    """Read a model file for ``params``' robot.

    Raises:
        ConfigError: unreadable, not a prs3 model, another robot's geometry, or base
            parameters that are missing, unknown or not finite (the message names them).
    """
    file = Path(path)
    try:
        doc = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"model file not found: {file}") from None
    except (IsADirectoryError, UnicodeDecodeError):
        raise ConfigError(f"model file {file} is not a text (UTF-8 TOML) file") from None
    except OSError as exc:
        raise ConfigError(f"model file {file} cannot be read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"model file {file} is not valid TOML: {exc}") from None
    head = doc.get("model")
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise ConfigError(f"{file}: not a prs3 model file ([model] format = \"{FORMAT}\" missing)")
    if head.get("version") != _VERSION:
        raise ConfigError(f"{file}: model format version {head.get('version')!r}, this prs3 reads {_VERSION}")
    geo = head.get("geometry", {})
    for key in _GEOMETRY_KEYS:
        mine = getattr(params.geometry, key)
        theirs = geo.get(key)
        if not isinstance(theirs, (int, float)) or not math.isclose(theirs, mine, rel_tol=0, abs_tol=1e-9):
            raise ConfigError(f"{file}: model is for another robot: geometry.{key} = {theirs!r} m in the "
                              f"model, {mine:g} m in the robot file ('{params.name}')")
    base = base or base_parameters(params)
    rows = doc.get("parameter")
    if not isinstance(rows, list):
        raise ConfigError(f"{file}: no [[parameter]] entries")
    by_name: dict[str, dict[str, Any]] = {}
    for row in rows:
        if not isinstance(row, dict) or not isinstance(row.get("name"), str):
            raise ConfigError(f"{file}: every [[parameter]] needs a name")
        by_name[row["name"]] = row
    missing = [n for n in base.names if n not in by_name]
    if missing:
        raise ConfigError(f"{file}: base parameter(s) missing: {', '.join(missing)} "
                          f"(this robot has {base.count})")
    unknown = sorted(set(by_name) - set(base.names))
    if unknown:
        raise ConfigError(f"{file}: unknown base parameter(s) {', '.join(unknown)} for this robot")
    values, std = np.empty(base.count), np.empty(base.count)
    for i, (name, desc) in enumerate(zip(base.names, base.descriptions, strict=True)):
        row = by_name[name]
        if row.get("combination", desc) != desc:
            raise ConfigError(f"{file}: parameter {name} is '{row.get('combination')}' in the model but "
                              f"'{desc}' for this robot: the model is for another robot")
        for key, target in (("value", values), ("std", std)):
            v = row.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{file}: parameter {name}: '{key}' must be a finite number, got {v!r}")
            target[i] = v
    info = {k: v for k, v in head.items() if k not in ("format", "version", "geometry")}
    return IdentifiedModel(base, values, std, info)
