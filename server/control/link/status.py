"""The loop's account of itself: :class:`LoopStatus` (what a status query answers).

A frozen value with nested values for start-up, memory, numba and timing; it crosses the
command socket as JSON (:meth:`LoopStatus.to_json` / :meth:`LoopStatus.from_json`) and its
JSON schema is exported for the console (:mod:`server.control.link.schema`). Built on the
loop's thread between two periods, so it is plain data with no work in its constructors;
a figure that is not finite (a histogram still empty, memory without /proc) is ``None``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from server.control.safety.supervisor import SafetyState

__all__ = ["LoopStatus", "MemoryUse", "NumbaCounts", "StageTiming", "StartupReport", "TimingReport"]


def _num(value: Any) -> float | None:
    """A finite float, or None (JSON has no NaN)."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class StageTiming:
    """Percentiles of one measured quantity [µs] (None before the first sample)."""

    p50_us: float | None
    p99_us: float | None
    max_us: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"p50_us": self.p50_us, "p99_us": self.p99_us, "max_us": self.max_us}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StageTiming:
        return cls(_num(d.get("p50_us")), _num(d.get("p99_us")), _num(d.get("max_us")))


@dataclass(frozen=True)
class TimingReport:
    """Period jitter and per-stage compute time of the loop so far.

    Attributes:
        cycles: periods run.
        overruns: periods that woke past their deadline by more than the overrun threshold.
        late_over_2ms: periods woken more than 2 ms late.
        jitter: wake-up lateness against the deadline [µs].
        stages: compute time per stage (read, estimate, control, safety, write, publish,
            commands, total) [µs].
    """

    cycles: int
    overruns: int
    late_over_2ms: int
    jitter: StageTiming
    stages: dict[str, StageTiming]

    @classmethod
    def from_summary(cls, summary: Mapping[str, float]) -> TimingReport:
        """From :meth:`~server.control.runtime.timing.TimingStats.summary` (flat ``<stage>_p50_us`` keys)."""
        def stage(prefix: str) -> StageTiming:
            return StageTiming(*(_num(summary.get(f"{prefix}_{k}_us")) for k in ("p50", "p99", "max")))

        names = sorted({k.rsplit("_", 2)[0] for k in summary if k.endswith("_us")} - {"jitter"})
        return cls(int(summary.get("cycles", 0)), int(summary.get("overruns", 0)), int(summary.get("late_over_2ms", 0)),
                   stage("jitter"), {name: stage(name) for name in names})

    def flat(self) -> dict[str, float | None]:
        """The flat form of :meth:`TimingStats.summary` (``jitter_p99_us``, ``read_max_us``, ...)."""
        out: dict[str, float | None] = {"cycles": float(self.cycles), "overruns": float(self.overruns),
                                        "late_over_2ms": float(self.late_over_2ms)}
        for name, st in {"jitter": self.jitter, **self.stages}.items():
            out[f"{name}_p50_us"], out[f"{name}_p99_us"], out[f"{name}_max_us"] = st.p50_us, st.p99_us, st.max_us
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"cycles": self.cycles, "overruns": self.overruns, "late_over_2ms": self.late_over_2ms,
                "jitter": self.jitter.to_dict(), "stages": {k: v.to_dict() for k, v in self.stages.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TimingReport:
        return cls(int(d["cycles"]), int(d["overruns"]), int(d["late_over_2ms"]), StageTiming.from_dict(d["jitter"]),
                   {k: StageTiming.from_dict(v) for k, v in d["stages"].items()})


@dataclass(frozen=True)
class MemoryUse:
    """Resident memory of the loop process [MB]: ``rss`` = ``anon`` + ``file`` + ``shmem``."""

    rss: float | None
    anon: float | None
    file: float | None
    shmem: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"rss": self.rss, "anon": self.anon, "file": self.file, "shmem": self.shmem}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MemoryUse:
        return cls(*(_num(d.get(k)) for k in ("rss", "anon", "file", "shmem")))


@dataclass(frozen=True)
class NumbaCounts:
    """Kernels loaded from numba's disk cache and kernels compiled, in the loop process so far."""

    cache_hits: int
    compiled: int

    def to_dict(self) -> dict[str, Any]:
        return {"cache_hits": self.cache_hits, "compiled": self.compiled}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NumbaCounts:
        return cls(int(d.get("cache_hits", 0)), int(d.get("compiled", 0)))


@dataclass(frozen=True)
class StartupReport:
    """How the loop process started: numba kernels from the cache / compiled, resident and
    anonymous memory once warm [MB] (the anonymous part is ours: heap, stacks)."""

    numba_cache_hits: int = 0
    numba_compiled: int = 0
    rss_mb_warm: float | None = None
    anon_mb_warm: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"numba_cache_hits": self.numba_cache_hits, "numba_compiled": self.numba_compiled,
                "rss_mb_warm": self.rss_mb_warm, "anon_mb_warm": self.anon_mb_warm}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StartupReport:
        return cls(int(d.get("numba_cache_hits", 0)), int(d.get("numba_compiled", 0)), _num(d.get("rss_mb_warm")),
                   _num(d.get("anon_mb_warm")))


@dataclass(frozen=True)
class LoopStatus:
    """What :meth:`~server.control.runtime.loop.ControlLoop.status` reports.

    Attributes:
        state: the safety state.
        cause: why the supervisor is in its state (the latched cause in fault or estop).
        homed: the encoders are homed.
        controller: registry name of the law in charge.
        gains: its gains, name -> one value per slider (units per the law's gain spec).
        controllers: law names by the id the history records carry (their ``controller``).
        states: safety state names by the ``state`` code of the records.
        robot_file: the robot file the loop runs (None: the default one).
        model_file: the identified model file (None: the nominal dynamics).
        backend: hardware backend (``sim`` or ``comedi``).
        source: the reference source in charge (hold, jog, trajectory, park move).
        hardware: the backend's lifecycle state.
        hardware_error: the backend's last error ("" if none).
        period: control period T [s].
        t: loop time [s].
        startup: how the process started.
        memory: resident memory now [MB].
        numba: numba kernel counts now.
        timing: jitter and per-stage compute time.
    """

    state: SafetyState
    cause: str
    homed: bool
    controller: str
    gains: dict[str, tuple[float, float, float]]
    controllers: tuple[str, ...]
    states: tuple[str, ...]
    robot_file: str | None
    model_file: str | None
    backend: str
    source: str
    hardware: str
    hardware_error: str
    period: float
    t: float
    startup: StartupReport
    memory: MemoryUse
    numba: NumbaCounts
    timing: TimingReport

    @property
    def rss_mb(self) -> float | None:
        """Resident memory of the loop process now [MB]."""
        return self.memory.rss

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (the state by its name; the shape of the exported schema).

        Written out field by field: it runs on the loop's thread, where ``dataclasses.asdict``
        (a deep copy) would cost several times as much.
        """
        return {"state": self.state.value, "cause": self.cause, "homed": self.homed, "controller": self.controller,
                "gains": {k: list(v) for k, v in self.gains.items()}, "controllers": list(self.controllers),
                "states": list(self.states), "robot_file": self.robot_file, "model_file": self.model_file,
                "backend": self.backend, "source": self.source, "hardware": self.hardware,
                "hardware_error": self.hardware_error, "period": self.period, "t": self.t,
                "startup": self.startup.to_dict(), "memory": self.memory.to_dict(), "numba": self.numba.to_dict(),
                "timing": self.timing.to_dict()}

    def to_json(self) -> str:
        """JSON text (what crosses the socket; :meth:`from_json` reads it back)."""
        return json.dumps(self.to_dict(), allow_nan=False, separators=(",", ":"))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LoopStatus:
        """From :meth:`to_dict`'s form."""
        return cls(state=SafetyState(d["state"]), cause=str(d["cause"]), homed=bool(d["homed"]),
                   controller=str(d["controller"]),
                   gains={str(k): tuple(float(x) for x in v) for k, v in d["gains"].items()},  # type: ignore[misc]
                   controllers=tuple(d["controllers"]), states=tuple(d["states"]), robot_file=d["robot_file"],
                   model_file=d["model_file"], backend=str(d["backend"]), source=str(d["source"]),
                   hardware=str(d["hardware"]), hardware_error=str(d["hardware_error"]), period=float(d["period"]),
                   t=float(d["t"]), startup=StartupReport.from_dict(d["startup"]),
                   memory=MemoryUse.from_dict(d["memory"]), numba=NumbaCounts.from_dict(d["numba"]),
                   timing=TimingReport.from_dict(d["timing"]))

    @classmethod
    def from_json(cls, text: str | bytes) -> LoopStatus:
        """Read :meth:`to_json`'s text."""
        return cls.from_dict(json.loads(text))
