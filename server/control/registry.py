"""Finding controllers: the built-in nine, entry points, and files (the open architecture).

A researcher adds a control law without touching prs3: a subclass of
:class:`~server.control.controller.Controller` in their own module, declared either

* as an entry point of the group ``prs3.controllers`` in their package's metadata
  (``[project.entry-points."prs3.controllers"] my-pd = "my_pkg.laws:MyPD"``), or
* in a Python file given by path (``--controller-file PATH`` on the CLI,
  :func:`load_controller_file` here).

Either way the class is checked like the built-in ones (name, declared gains, defaults
within bounds), so validation, the CLI and the console treat it the same.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import inspect
import math
import re
import sys
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from server.control.controller import Controller, ModelTerms
from server.control.gains import GainSpec
from server.control.inverse_dynamics import InverseDynamics, InverseDynamicsIntegral, InverseDynamicsTracking
from server.control.passivity import PDG, PDG0, PID, PadenPanja, SadeghHorowitz, SlotineLi
from server.control.stability import guard
from server.errors import ControllerError
from server.model.params import Drive, RobotParams

__all__ = [
    "BUILTIN_CONTROLLERS",
    "ENTRY_POINT_GROUP",
    "available_controllers",
    "check_controller_class",
    "create_controller",
    "describe_controllers",
    "load_controller_file",
    "normalize_name",
]

ENTRY_POINT_GROUP = "prs3.controllers"

BUILTIN_CONTROLLERS: tuple[type[Controller], ...] = (
    PDG, PDG0, PID, PadenPanja, SlotineLi, SadeghHorowitz,
    InverseDynamics, InverseDynamicsTracking, InverseDynamicsIntegral,
)
"""The paper's nine laws (Tables 2-4), in the paper's order."""

_NAME = re.compile(r"^[a-z][a-z0-9]*(-[a-z0-9]+)*$")


def normalize_name(name: str) -> str:
    """Registry key of a controller name: lower case; ``_``, ``+``, dashes and spaces as hyphens."""
    return re.sub(r"[\s_+\u2010-\u2015-]+", "-", name.strip().lower()).strip("-")


def check_controller_class(cls: Any, *, source: str = "") -> type[Controller]:
    """``cls`` if it is a usable controller class, else :class:`ControllerError` saying why.

    Checks: a concrete subclass of :class:`Controller`, a ``name`` that is a registry key
    (lower case, hyphens), gains declared as unique :class:`GainSpec` s.
    """
    where = f" ({source})" if source else ""
    if not (inspect.isclass(cls) and issubclass(cls, Controller)):
        raise ControllerError(f"{cls!r}{where} is not a subclass of server.control.Controller")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise ControllerError(f"controller class {cls.__name__}{where} does not implement {missing}")
    if not isinstance(cls.name, str) or not _NAME.match(cls.name):
        raise ControllerError(f"controller class {cls.__name__}{where} needs a class attribute `name`: "
                              f"lower case words joined by hyphens (e.g. 'my-pd'), got {cls.name!r}")
    specs = cls.gain_specs
    if not isinstance(specs, tuple) or not all(isinstance(s, GainSpec) for s in specs):
        raise ControllerError(f"controller '{cls.name}'{where}: gain_specs must be a tuple of GainSpec")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ControllerError(f"controller '{cls.name}'{where} declares a gain twice: {names}")
    return cls


def _entry_point_controllers(strict: bool) -> dict[str, type[Controller]]:
    found: dict[str, type[Controller]] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            cls = check_controller_class(ep.load(), source=f"entry point {ep.name} = {ep.value}")
        except Exception as exc:  # a broken plug-in must not take the built-in laws down
            message = f"skipping controller entry point {ep.name} = {ep.value}: {exc}"
            if strict:
                raise ControllerError(message) from exc
            warnings.warn(message, RuntimeWarning, stacklevel=3)
            continue
        found[cls.name] = cls
    return found


def load_controller_file(path: str | Path) -> dict[str, type[Controller]]:
    """Import a Python file and return the controller classes it defines, by name.

    The module is imported under a private name derived from the file's path, so two
    files with the same stem do not clash. Classes merely imported into the file (such as
    the built-in laws) are not returned.

    Raises:
        ControllerError: missing file, import error, or no controller class defined there.
    """
    file = Path(path).expanduser().resolve()
    if not file.is_file():
        raise ControllerError(f"controller file not found: {file}")
    digest = hashlib.sha1(str(file).encode()).hexdigest()[:10]
    module_name = f"prs3_user_controllers.{re.sub(r'[^0-9a-zA-Z_]', '_', file.stem)}_{digest}"
    spec = importlib.util.spec_from_file_location(module_name, file)
    if spec is None or spec.loader is None:
        raise ControllerError(f"cannot import controller file {file} (not a Python source file?)")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module  # dataclasses and pickling look classes up here
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[module_name]
        raise ControllerError(f"importing controller file {file} failed: {type(exc).__name__}: {exc}") from exc
    found = {}
    for obj in vars(module).values():
        if (inspect.isclass(obj) and issubclass(obj, Controller) and obj.__module__ == module_name
                and not inspect.isabstract(obj)):
            cls = check_controller_class(obj, source=str(file))
            found[cls.name] = cls
    if not found:
        raise ControllerError(f"controller file {file} defines no controller class "
                              "(a concrete subclass of server.control.Controller)")
    return found


def available_controllers(files: Iterable[str | Path] = (), *, strict: bool = False
                          ) -> dict[str, type[Controller]]:
    """Every controller by name: the built-in nine, then entry points, then ``files``.

    Args:
        files: controller files to load (see :func:`load_controller_file`).
        strict: raise on a broken entry point instead of warning and skipping it.

    Raises:
        ControllerError: a file cannot be loaded, or an external controller reuses the name
            of another one.
    """
    out: dict[str, type[Controller]] = {cls.name: cls for cls in BUILTIN_CONTROLLERS}
    sources = [("entry point", _entry_point_controllers(strict))]
    sources += [(str(f), load_controller_file(f)) for f in files]
    for source, classes in sources:
        for name, cls in classes.items():
            if name in out and out[name] is not cls:
                raise ControllerError(f"controller name '{name}' from {source} ({cls.__module__}."
                                      f"{cls.__qualname__}) is already taken by {out[name].__module__}."
                                      f"{out[name].__qualname__}")
            out[name] = cls
    return out


def create_controller(name: str | type[Controller], model: ModelTerms | None,
                      drive: Drive | RobotParams, gains: Mapping[str, Any] | None = None, *,
                      files: Iterable[str | Path] = (), period: float | None = None,
                      **options: Any) -> Controller:
    """Build a controller by name (or class) with validated gains, bounded by stability.

    With the robot's :class:`RobotParams` as ``drive``, a built-in law's gains are also
    checked against the sampled closed loop's stability at ``period``
    (:mod:`server.control.stability`), now and on every ``set_gains``.

    Args:
        name: registry name (``"paden-panja"``; ``"PD+G"`` and ``"pd_g"`` also work) or a class.
        model: the dynamic model (identified or nominal); may be ``None`` for model-free laws.
        drive: drive parameters (or the robot's :class:`RobotParams`).
        gains: gains by name; missing ones take the class's defaults.
        files: extra controller files to search (``--controller-file``).
        period: the loop's control period [s] for the stability bound; default the robot
            file's ``control.period``.
        **options: keyword options of :class:`Controller` (``friction_compensation``,
            ``gain_ramp``, ``transfer_time``, ``gain_check``).

    Raises:
        ControllerError: unknown name (the message lists the valid ones) or a bad class.
        InvalidGain: a gain is unknown, malformed, out of bounds, or beyond stability (the
            message gives the largest stable value at the period).
    """
    if inspect.isclass(name):
        cls = check_controller_class(name)
    else:
        registry = available_controllers(files)
        key = normalize_name(name)
        if key not in registry:
            raise ControllerError(f"unknown controller {name!r} (valid: {', '.join(registry)})")
        cls = registry[key]
    if isinstance(drive, RobotParams) and "gain_check" not in options:
        options["gain_check"] = guard(cls, drive, model, period,
                                      friction_compensation=options.get("friction_compensation", "none"))
    return cls(model, drive, gains, **options)


def _stability(cls: type[Controller], params: RobotParams, period: float) -> dict[str, Any] | None:
    """The stability bound of each gain of ``cls`` at ``period`` [s] (None: a law not modelled)."""
    from server.control import stability

    if not stability.supported(cls):
        return None
    plant = stability.joint_plant(params)
    verdict = stability.stable(cls, None, period, plant)
    bounds = {}
    for spec in cls.gain_specs:
        bound = stability.largest_safe(cls, spec.name, None, period, plant)
        bounds[spec.name] = None if math.isinf(bound) else bound
    return {"period": period, "margin": verdict.margin, "mass_range": list(plant.mass_range),
            "defaults_stable": verdict.stable, "spectral_radius": verdict.spectral_radius, "bounds": bounds}


def describe_controllers(params: RobotParams, period: float, files: Iterable[str | Path] = ()
                         ) -> list[dict[str, Any]]:
    """Every available law as plain data (what ``prs3 controllers --json`` and the console show).

    Each law's :meth:`Controller.describe` with its ``source`` module and ``stability`` (the
    sampled closed loop's verdict at ``period`` [s]); each gain gets ``stable_upper``, the
    largest stable value with the other gains at their defaults (None: no bound known).
    """
    rows = []
    for cls in available_controllers(files).values():
        d = cls.describe()
        d["source"] = cls.__module__
        info = _stability(cls, params, period)
        d["stability"] = info
        for g in d["gains"]:
            bound = None if info is None else info["bounds"][g["name"]]
            g["stable_upper"] = g["upper"] if info is not None and bound is None else bound
        rows.append(d)
    return rows
