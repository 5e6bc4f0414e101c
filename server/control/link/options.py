"""Settings of a control loop (:class:`LoopOptions`), shared by the loop, its process and front ends."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = ["LoopOptions"]


@dataclass(frozen=True)
class LoopOptions:
    """Settings of a control loop (picklable: the spawned process gets them).

    Attributes:
        name: shared-state name (the command socket follows from it).
        robot_file: robot TOML (None: the default robot).
        model_file: identified model (None: the nominal one).
        controller: law in charge at start (registry name).
        gains: its initial gains.
        controller_files: extra controller files (plug-ins).
        period: control period [s] (None: the robot's control.period).
        heartbeat_timeout: park when the front end is silent this long [s] (inf: never).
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
