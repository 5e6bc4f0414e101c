"""Controller gains: declared per controller class, validated, ramped when changed live.

A controller class declares its gains as a tuple of :class:`GainSpec` (name, unit, default,
bounds, whether stability needs it strictly positive). Every gain is per joint: a 3-vector,
one value per slider, that may be given as a scalar. :class:`GainSet` holds the values a
controller runs with and moves them linearly to new targets over a ramp time, so that a
gain change while running never makes the output jump (bumpless): during a ramp of length
T_r the output changes by at most |ΔK·x|·dt/T_r per period from the gain change, x being
the signal the gain multiplies.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from server.errors import InvalidGain

__all__ = ["GainCheck", "GainSet", "GainSpec", "as_joint_vector"]

Array = npt.NDArray[np.float64]
GainCheck = Callable[[Mapping[str, Array], Collection[str]], None]
"""A check of a complete gain set (e.g. closed-loop stability, :mod:`server.control.stability`):
called with every gain and the names being changed; raises :class:`InvalidGain` to refuse."""


@dataclass(frozen=True)
class GainSpec:
    """Declaration of one per-joint gain.

    Attributes:
        name: key used in code, TOML, CLI and console (``kp``, ``lambda``...).
        unit: SI unit of each entry, e.g. ``N/m`` (shown with every message).
        default: value used when none is given, a scalar or one value per joint.
        lower, upper: inclusive bounds of every entry.
        positive: stability needs every entry strictly > 0 (the gain matrix is then
            positive definite, as the laws of Tables 2-4 require).
        symbol: the paper's symbol (``K_p``), for display.
        description: one line for the CLI and the console.
    """

    name: str
    unit: str
    default: float | tuple[float, float, float]
    lower: float = 0.0
    upper: float = math.inf
    positive: bool = True
    symbol: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise InvalidGain(f"gain name {self.name!r} must be an identifier")
        if not (self.lower <= self.upper) or math.isnan(self.lower) or math.isnan(self.upper):
            raise InvalidGain(f"gain '{self.name}' [{self.unit}]: bounds [{self.lower:g}, {self.upper:g}] "
                              "must satisfy lower <= upper")
        self.validate(self.default, owner="default of")

    @property
    def bound_text(self) -> str:
        """The admissible range, e.g. ``> 0 and <= 1e+06``."""
        low = f"> {max(self.lower, 0.0):g}" if self.positive and self.lower <= 0.0 else f">= {self.lower:g}"
        return low if math.isinf(self.upper) else f"{low} and <= {self.upper:g}"

    def validate(self, value: Any, *, owner: str = "") -> Array:
        """The gain as a read-only 3-vector, or :class:`InvalidGain` naming gain, unit and bound.

        Args:
            value: a number (same for every joint) or three numbers (one per joint).
            owner: controller name to start the message with.
        """
        where = f"{owner} gain '{self.name}' [{self.unit}]".lstrip()
        if _not_a_number(value):  # float(True) is 1.0 and float("5") is 5.0: neither is a gain
            raise InvalidGain(f"{where} must be a number or 3 numbers (one per joint), not a bool or a string, "
                              f"got {value!r}")
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidGain(f"{where} must be a number or 3 numbers (one per joint), got {value!r}") from None
        if arr.ndim == 0:
            arr = np.full(3, float(arr))
        if arr.shape != (3,):
            raise InvalidGain(f"{where} must be a number or 3 numbers (one per joint), "
                              f"got {arr.size} values: {np.ravel(arr).tolist()}")
        for joint, v in enumerate(arr, start=1):
            if not math.isfinite(v):
                raise InvalidGain(f"{where} must be finite, got {v} at joint {joint}")
            too_low = v < self.lower or (self.positive and v <= 0.0)
            if too_low or v > self.upper:
                why = " (stability needs a positive definite gain)" if self.positive and v <= 0.0 else ""
                raise InvalidGain(f"{where} = {v:g} at joint {joint} must be {self.bound_text}{why}")
        arr.setflags(write=False)
        return arr

    def as_dict(self) -> dict[str, Any]:
        """Plain description for JSON (CLI, console); infinite bounds become ``None``."""
        default = self.default if isinstance(self.default, (int, float)) else list(self.default)
        return {"name": self.name, "unit": self.unit, "default": default, "lower": self.lower,
                "upper": None if math.isinf(self.upper) else self.upper, "positive": self.positive,
                "symbol": self.symbol, "description": self.description}


def _not_a_number(value: Any) -> bool:
    """True for a bool or a string, alone or inside a (nested) list, tuple or array."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype.kind not in "iuf"
    if isinstance(value, (list, tuple)):
        return any(_not_a_number(v) for v in value[:3])  # longer ones are refused for their length
    return False


def as_joint_vector(value: npt.ArrayLike, name: str, unit: str) -> Array:
    """A finite 3-vector from a scalar or 3 values, else :class:`InvalidGain` naming it."""
    return GainSpec(name, unit, 0.0, lower=-math.inf, positive=False).validate(value)


class GainSet:
    """The gains one controller runs with, and their bumpless ramp to new targets.

    ``current[name]`` are the arrays the control law reads (updated in place, so a law may
    keep a reference); ``target`` are the last values asked for.

    Args:
        specs: the controller's declared gains.
        values: gains to start with (missing ones take their default).
        owner: controller name used in error messages.
        ramp_time: default duration of the linear ramp to new values [s].
        check: refuses gain sets beyond the declared bounds (the starting gains and every
            :meth:`set`), e.g. unstable ones; ``None``: the declared bounds only.
    """

    def __init__(self, specs: Iterable[GainSpec], values: Mapping[str, Any] | None = None, *,
                 owner: str = "", ramp_time: float = 0.1, check: GainCheck | None = None) -> None:
        self.specs: dict[str, GainSpec] = {s.name: s for s in specs}
        self.owner = owner
        self.ramp_time = self._check_ramp(ramp_time)
        self.check = check
        start = {n: s.validate(s.default, owner=owner) for n, s in self.specs.items()}
        given = self._validated(values or {})
        start.update(given)
        if check is not None:
            check(start, tuple(given) or tuple(start))
        self.current: dict[str, Array] = {n: np.array(v) for n, v in start.items()}
        self._start = {n: np.array(v) for n, v in start.items()}
        self._target = dict(start)
        self._remaining = 0.0
        self._duration = 0.0

    @property
    def target(self) -> Mapping[str, Array]:
        """The values the gains are at or ramping to (read-only arrays)."""
        return MappingProxyType(self._target)

    @property
    def ramping(self) -> bool:
        return self._remaining > 0.0

    def _check_ramp(self, ramp: float) -> float:
        if not (math.isfinite(ramp) and ramp >= 0.0):
            raise InvalidGain(f"{self.owner} gain ramp time [s] must be finite and >= 0, got {ramp!r}")
        return float(ramp)

    def _validated(self, values: Mapping[str, Any]) -> dict[str, Array]:
        out = {}
        for name, value in values.items():
            spec = self.specs.get(name)
            if spec is None:
                valid = ", ".join(sorted(self.specs)) or "none"
                raise InvalidGain(f"{self.owner} has no gain '{name}' (valid: {valid})".lstrip())
            out[name] = spec.validate(value, owner=self.owner)
        return out

    def check_values(self, values: Mapping[str, Any]) -> None:
        """Raise :class:`InvalidGain` if :meth:`set` would refuse ``values``; change nothing.

        For a command path that judges a gain change before the loop's thread applies it (the
        stability bound's refusal searches for the largest safe value: about a millisecond).
        """
        new = self._validated(values)
        if self.check is not None and new:
            self.check({**self._target, **new}, tuple(new))

    def set(self, values: Mapping[str, Any], *, ramp: float | None = None, explain: bool = True) -> None:
        """Move to new values over ``ramp`` seconds (default: ``ramp_time``; 0: at once).

        Every value is validated first, then the whole set by ``check``; on an error nothing
        changes. ``explain=False`` (the loop's thread, after :meth:`check_values` judged the
        change elsewhere) uses the check's ``quick`` form where it has one: a refusal then names
        the failed criterion but not the largest safe value, whose search takes milliseconds.
        """
        new = self._validated(values)
        duration = self.ramp_time if ramp is None else self._check_ramp(ramp)
        if self.check is not None and new:
            quick = getattr(self.check, "quick", None)
            if not explain and quick is not None:
                quick({**self._target, **new})  # bounded time: no search for the largest safe value
            else:
                self.check({**self._target, **new}, tuple(new))
        for name, arr in self.current.items():
            self._start[name][:] = arr
        self._target.update(new)
        if duration == 0.0:
            self._apply(0.0)
            self._remaining = 0.0
        else:
            self._remaining = self._duration = duration

    def advance(self, dt: float) -> None:
        """Step the ramp by the measured period ``dt`` [s] (called once per control period)."""
        if self._remaining > 0.0:
            self._remaining = max(0.0, self._remaining - dt)
            self._apply(self._remaining / self._duration)

    def _apply(self, frac: float) -> None:
        for name, cur in self.current.items():
            target = self._target[name]
            if frac == 0.0:
                cur[:] = target
            else:
                np.add(target, (self._start[name] - target) * frac, out=cur)
