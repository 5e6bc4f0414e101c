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

__all__ = ["AssistStatus", "LoopStatus", "MemoryUse", "NumbaCounts", "StageTiming", "StartupReport", "StreamStatus",
           "TimingReport"]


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
class StreamStatus:
    """The streamed reference (the last stream since the loop started; StartStream).

    Attributes:
        phase: waiting, tracking, fading, stopping, parking, done, or ended (another source
            replaced the stream: a Stop, a park, a fault) (:data:`server.control.trajectories.stream.PHASES`).
        samples: samples accepted.
        rejected: samples refused (not played).
        stale: the stream went stale (no sample for its timeout) and faded to neutral.
        last_rejection: why the last refused sample was refused ("" if none was).
        age_s: loop time since the last accepted sample (or the start) [s].
        blocked: periods the smoothed reference held at the workspace boundary.
        reason: why the stream ended or is ending ("" while it runs).
    """

    phase: str
    samples: int
    rejected: int
    stale: bool
    last_rejection: str
    age_s: float | None
    blocked: int
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {"phase": self.phase, "samples": self.samples, "rejected": self.rejected, "stale": self.stale,
                "last_rejection": self.last_rejection, "age_s": self.age_s, "blocked": self.blocked,
                "reason": self.reason}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StreamStatus:
        return cls(str(d["phase"]), int(d["samples"]), int(d["rejected"]), bool(d["stale"]),
                   str(d["last_rejection"]), _num(d.get("age_s")), int(d.get("blocked", 0)), str(d.get("reason", "")))


@dataclass(frozen=True)
class AssistStatus:
    """The active-assisted exercise (the last one since the loop started; StartAssist).

    Attributes:
        phase: admitting, returning, stopping, done, or ended (another source replaced it: a
            Stop, a force-guard stop, a park, a fault) (:data:`server.control.trajectories.assist.PHASES`).
        centre: the pose the range is about (heave [m], roll [rad], pitch [rad]).
        offset_rad: the present offset of the pose reference from the centre (roll, pitch) [rad].
        rate_radps: its rate (roll, pitch) [rad/s].
        moment_nm: the estimated moments on the platform (roll, pitch) [N·m], before the deadband.
        heave_force_n: the estimated heave force [N] (not admitted: heave is held).
        deadband_nm: the deadband in use (roll, pitch) [N·m].
        at_bound: the range bounds the offset rests on ("pitch high", ...; "" none).
        blocked: periods the reference held because the next step would have left the workspace.
        elapsed_s: time since the start [s].
        reason: why it ended or is ending ("" while it admits).
    """

    phase: str
    centre: tuple[float, float, float]
    offset_rad: tuple[float, float]
    rate_radps: tuple[float, float]
    moment_nm: tuple[float, float]
    heave_force_n: float
    deadband_nm: tuple[float, float]
    at_bound: str
    blocked: int
    elapsed_s: float
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {"phase": self.phase, "centre": list(self.centre), "offset_rad": list(self.offset_rad),
                "rate_radps": list(self.rate_radps), "moment_nm": list(self.moment_nm),
                "heave_force_n": self.heave_force_n, "deadband_nm": list(self.deadband_nm), "at_bound": self.at_bound,
                "blocked": self.blocked, "elapsed_s": self.elapsed_s, "reason": self.reason}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AssistStatus:
        def pair(key: str) -> tuple[float, float]:
            a, b = d[key]
            return float(a), float(b)

        h, r, p = d["centre"]
        return cls(str(d["phase"]), (float(h), float(r), float(p)), pair("offset_rad"), pair("rate_radps"),
                   pair("moment_nm"), float(d["heave_force_n"]), pair("deadband_nm"), str(d["at_bound"]),
                   int(d["blocked"]), float(d["elapsed_s"]), str(d["reason"]))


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
        stream: the last stream (None: none since the loop started).
        force_limit_n: the force limit of the guarded motion running [N] (None: none runs).
        force_estimate_n: the estimated resistance of the last force-guarded motion, latest
            value [N] (None: no guarded motion yet); see :mod:`server.control.observer`.
        force_latch: "force limit: estimated resistance X N > Y N" while the force guard's stop
            is latched (new motions refused until a Reset), else "".
        assist: the last active-assisted exercise (None: none since the loop started).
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
    stream: StreamStatus | None = None
    force_limit_n: float | None = None
    force_estimate_n: float | None = None
    force_latch: str = ""
    assist: AssistStatus | None = None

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
                "timing": self.timing.to_dict(), "stream": None if self.stream is None else self.stream.to_dict(),
                "force_limit_n": self.force_limit_n, "force_estimate_n": _num(self.force_estimate_n),
                "force_latch": self.force_latch, "assist": None if self.assist is None else self.assist.to_dict()}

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
                   timing=TimingReport.from_dict(d["timing"]),
                   stream=None if d.get("stream") is None else StreamStatus.from_dict(d["stream"]),
                   force_limit_n=_num(d.get("force_limit_n")), force_estimate_n=_num(d.get("force_estimate_n")),
                   force_latch=str(d.get("force_latch", "")),
                   assist=None if d.get("assist") is None else AssistStatus.from_dict(d["assist"]))

    @classmethod
    def from_json(cls, text: str | bytes) -> LoopStatus:
        """Read :meth:`to_json`'s text."""
        return cls.from_dict(json.loads(text))
