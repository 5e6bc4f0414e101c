"""Settings of a control loop (:class:`LoopOptions`), shared by the loop, its process and front ends."""

from __future__ import annotations

import inspect
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from server.control.link.shm import NAME_RULE, check_name
from server.errors import ConfigError, SharedStateError
from server.model.params import PERIOD_RANGE, RobotParams

__all__ = ["LoopOptions"]

_CAPACITY = (2, 1 << 22)
"""History records in shared memory: at least 2, at most 4 Mi (about 0.9 GB) [record]."""
_PARK_SPEED = 1.0
"""Largest park speed of any robot, before its drive's own limit is known [m/s]."""
_PARK_ACCEL = 10.0
"""Largest park acceleration [m/s²]."""
_LENGTH_TOLERANCE = 0.05
"""Largest trajectory start and stop tolerance [m]: a larger one hides a wrong homing."""


@dataclass(frozen=True)
class LoopOptions:
    """Settings of a control loop (picklable: the spawned process gets them).

    Every field is checked on construction (a :class:`~server.errors.ConfigError` names the
    field, its unit and the bound); :meth:`check_robot` checks the ones that depend on the
    robot (the loop calls it when it is built).

    Attributes:
        name: shared-state name, 1 to 30 characters from A-Z, a-z, 0-9 and _ (the command
            socket follows from it).
        robot_file: robot TOML (None: the default robot).
        model_file: identified model (None: the nominal one).
        controller: law in charge at start (registry name).
        gains: its initial gains.
        controller_files: extra controller files (plug-ins).
        period: control period [s] in [0.1 ms, 100 ms] (None: the robot's control.period).
        heartbeat_timeout: park when the front end is silent this long [s] (inf: never).
        orphan_timeout: a loop process whose starter has died (a front end killed, a test that
            failed) and that no front end has beaten for this long [s] stops (0 V, amplifiers
            off) once the platform is at rest, instead of running on without anyone (inf:
            never; a restarted front end may attach as operator within this time).
        park_speed, park_accel: slider speed [m/s] and acceleration [m/s²] of the park move.
        park_clearance: park goal above the lower stroke end [m].
        park_then: after the park move, ``"disable"`` (amplifiers off, idle) or ``"hold"`` (ready).
        trajectory_start_tolerance: a trajectory must start this close to the reference [m].
        stop_tolerance: how far past a stroke end a slider resting on its stop may read [m].
        sim_seed, sim_start: virtual robot seed and power-up slider heights [m] (None: parked).
        sim_options: more VirtualRobot options.
        capacity: history records in shared memory.
        realtime: ask for SCHED_FIFO, affinity, mlock, GC off (:func:`configure_realtime`).
        cpu, priority: of the real-time settings.
        replace_stale: take over a shared block left by a crashed loop.
        prime_cache: before building, run the build and warm-up once in a forked child, so
            that numba kernels whose disk cache is stale (a changed source file, a new
            machine) are compiled there and this process only loads them from the cache.
            LLVM keeps the memory of a compilation for good: a loop that compiled its
            kernels itself is several hundred MB larger, for as long as it runs.
        test_hooks: accept :class:`InjectFault` commands (tests of the loop *process*:
            an encoder jump, a card that stops answering). Rejected otherwise; never set it
            on a real robot.
    """

    name: str = "prs3_state"
    robot_file: str | None = None
    model_file: str | None = None
    controller: str = "pd-g"
    gains: dict[str, Any] = field(default_factory=dict)
    controller_files: tuple[str, ...] = ()
    period: float | None = None
    heartbeat_timeout: float = 1.0
    orphan_timeout: float = 10.0
    park_speed: float = 0.01
    park_accel: float = 0.05
    park_clearance: float = 0.002
    park_then: Literal["disable", "hold"] = "disable"
    trajectory_start_tolerance: float = 0.002
    stop_tolerance: float = 2e-4
    sim_seed: int = 0
    sim_start: tuple[float, float, float] | None = None
    sim_options: dict[str, Any] = field(default_factory=dict)
    capacity: int = 1 << 15
    realtime: bool = True
    cpu: int | None = None
    priority: int = 80
    replace_stale: bool = True
    prime_cache: bool = True
    test_hooks: bool = False

    def __post_init__(self) -> None:
        """Validate every field; a ConfigError names the field, its unit and the bound."""
        try:
            check_name(self.name)
        except SharedStateError:
            _fail("name", self.name, "", NAME_RULE)
        for key in ("robot_file", "model_file"):
            value = getattr(self, key)
            if value is not None and not (isinstance(value, (str, os.PathLike)) and str(value)):
                _fail(key, value, "", "None or a non-empty path")
            if value is not None:
                object.__setattr__(self, key, str(value))
        if not (isinstance(self.controller, str) and self.controller):
            _fail("controller", self.controller, "", "a non-empty controller name")
        if not isinstance(self.gains, Mapping) or not all(isinstance(k, str) for k in self.gains):
            _fail("gains", self.gains, "", "a mapping of gain names to values")
        files = self.controller_files
        paths = (str, os.PathLike)
        if isinstance(files, paths) or not all(isinstance(f, paths) and str(f) for f in files):
            _fail("controller_files", files, "", "a sequence of non-empty paths")
        object.__setattr__(self, "controller_files", tuple(str(f) for f in files))
        if self.period is not None:
            _number(self, "period", "s", PERIOD_RANGE[0], PERIOD_RANGE[1])
        _number(self, "heartbeat_timeout", "s", 0.0, math.inf, low_open=True, allow_inf=True)
        _number(self, "orphan_timeout", "s", 0.0, math.inf, low_open=True, allow_inf=True)
        _number(self, "park_speed", "m/s", 0.0, _PARK_SPEED, low_open=True)
        _number(self, "park_accel", "m/s^2", 0.0, _PARK_ACCEL, low_open=True)
        _number(self, "park_clearance", "m", 0.0, _LENGTH_TOLERANCE)
        if self.park_then not in ("disable", "hold"):
            _fail("park_then", self.park_then, "", "'disable' or 'hold'")
        _number(self, "trajectory_start_tolerance", "m", 0.0, _LENGTH_TOLERANCE, low_open=True)
        _number(self, "stop_tolerance", "m", 0.0, _LENGTH_TOLERANCE)
        _integer(self, "sim_seed", 0, 2 ** 32 - 1)
        if self.sim_start is not None:
            start = self.sim_start
            try:
                values = tuple(float(v) for v in start)
            except (TypeError, ValueError):
                values = ()
            if len(values) != 3 or not all(math.isfinite(v) for v in values) or any(isinstance(v, bool) for v in start):
                _fail("sim_start", start, "m", "None or 3 finite slider heights")
            object.__setattr__(self, "sim_start", values)
        _check_sim_options(self.sim_options)
        _integer(self, "capacity", *_CAPACITY)
        for key in ("realtime", "replace_stale", "prime_cache", "test_hooks"):
            if not isinstance(getattr(self, key), bool):
                _fail(key, getattr(self, key), "", "True or False")
        if self.cpu is not None:
            _integer(self, "cpu", 0, (os.cpu_count() or 1) - 1)
        _integer(self, "priority", 1, 99)

    def check_robot(self, params: RobotParams) -> None:
        """Validate the fields that depend on the robot: period, park speed and clearance.

        Raises:
            ConfigError: the period breaks the robot's hardware watchdog, the park speed the
                drive's top slider speed, or the clearance the stroke (field, unit, bound named).
        """
        period = self.period if self.period is not None else params.control.period
        watchdog = params.hardware.watchdog
        if not period < watchdog:
            _fail("period", period, "s", f"< hardware.watchdog = {watchdog:g} s of the robot")
        top = params.drive.max_speed * params.drive.screw_lead / (2.0 * math.pi)
        if self.park_speed > top:
            _fail("park_speed", self.park_speed, "m/s", f"<= {top:g}, the drive's top slider speed "
                  "(drive.max_speed x screw_lead / 2 pi)")
        span = params.geometry.stroke[1] - params.geometry.stroke[0]
        if self.park_clearance >= span:
            _fail("park_clearance", self.park_clearance, "m", f"< the stroke span {span:g} m")


def _fail(key: str, value: Any, unit: str, bound: str) -> None:
    text = repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    raise ConfigError(f"LoopOptions.{key} = {text}{f' [{unit}]' if unit else ''} must be {bound}")


def _number(o: LoopOptions, key: str, unit: str, low: float, high: float, *, low_open: bool = False,
            allow_inf: bool = False) -> None:
    value = getattr(o, key)
    span = f"{'(' if low_open else '['}{low:g}, {high:g}]"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(key, value, unit, f"a number in {span}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        _fail(key, value, unit, f"finite, in {span}")
    if v < low or (low_open and v == low) or v > high:
        _fail(key, value, unit, f"in {span}")
    object.__setattr__(o, key, v)


def _integer(o: LoopOptions, key: str, low: int, high: int) -> None:
    value = getattr(o, key)
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(key, value, "", f"an integer in [{low}, {high}]")
    if not low <= value <= high:
        _fail(key, value, "", f"in [{low}, {high}]")


def _check_sim_options(options: Any) -> None:
    if not isinstance(options, Mapping):
        _fail("sim_options", options, "", "a mapping of VirtualRobot options")
    if not options:
        return
    from server.model.simulator import VirtualRobot  # the plant's options, named where they are defined

    valid = sorted(set(inspect.signature(VirtualRobot).parameters) - {"params", "seed"})
    unknown = sorted(str(k) for k in options if k not in valid)
    if unknown:
        _fail("sim_options", dict(options), "", f"VirtualRobot options only; unknown {unknown} "
              f"(valid: {', '.join(valid)})")
