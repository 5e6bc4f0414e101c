"""Gain sweeps on the twin: a grid or a seeded random search over one law's gains, ranked.

:class:`SweepSpec` names the law, a base :class:`~server.twin.job.TwinJob` (the trajectory,
the start, the model, the plant and the gains not swept) and either a grid (every
combination of the listed values) or a random search (``samples`` draws, each gain
log-uniform between its bounds, seeded). :func:`sweep_jobs` checks every candidate against
the law's gain specs (unit and bounds) and its stability bound at the job's period
(:func:`~server.control.registry.create_controller`, the same check the loop makes) before
any job runs: a refused gain is an :class:`~server.errors.InvalidGain` naming the gain, its
unit and the bound. The first job is always the base gains (label ``"defaults"``), so the
result says how much the best candidate gains over them.

:func:`run_sweep` runs the jobs on a :class:`~server.twin.engine.TwinEngine` in parallel and
ranks the rows: runs that hit no limit first, then by the objective, then by the RMS error.
Objectives (:data:`OBJECTIVES`): ``"rms"`` the RMS tracking error over the three joints
√(mean_j RMS_j²) [m], ``"peak_volts"`` max |V| [V], ``"saturation"`` the time any slider
saturated [s]. The best row's run is run again with its samples (the twin is deterministic:
the same figures), so that :meth:`SweepResult.save` can put its run file into the catalog.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from server.errors import ConfigError, InvalidGain
from server.runs.metrics import ErrorFigures
from server.twin.job import TwinJob, TwinResult

__all__ = ["MAX_SWEEP_JOBS", "OBJECTIVES", "Objective", "SweepResult", "SweepRow", "SweepSpec", "check_candidates",
           "run_sweep", "sweep_jobs"]

Objective = Literal["rms", "peak_volts", "saturation"]
OBJECTIVES: dict[str, str] = {
    "rms": "RMS tracking error over the three joints [m]",
    "peak_volts": "peak |V| of the DAC command [V]",
    "saturation": "time any slider's command saturated [s]",
}
"""Objective name -> what it measures (lower is better)."""
OBJECTIVE_UNITS: dict[str, str] = {"rms": "m", "peak_volts": "V", "saturation": "s"}
MAX_SWEEP_JOBS = 10_000
"""Most candidates of one sweep (a grid's product, or ``samples``)."""
DEFAULTS_LABEL = "defaults"


@dataclass(frozen=True, eq=False)
class SweepSpec:
    """What to sweep.

    Attributes:
        controller: registry name of the law (overrides the base job's).
        base: the trajectory, start, model, plant and the gains not swept.
        grid: gain -> values; every combination is a candidate (scalars: the same on every joint).
        random: gain -> (low, high); ``samples`` candidates, each gain log-uniform in [low, high].
        samples: random candidates (random search only).
        seed: seeds the random search.
        objective: what the ranking minimises (:data:`OBJECTIVES`).
    """

    controller: str
    base: TwinJob
    grid: dict[str, list[float]] | None = None
    random: dict[str, tuple[float, float]] | None = None
    samples: int = 0
    seed: int = 0
    objective: Objective = "rms"

    def __post_init__(self) -> None:
        if not isinstance(self.base, TwinJob):
            raise ConfigError(f"sweep base must be a TwinJob, got {type(self.base).__name__}")
        if not (isinstance(self.controller, str) and self.controller):
            raise ConfigError(f"sweep controller must be a controller name, got {self.controller!r}")
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"sweep objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        if (self.grid is None) == (self.random is None) or not (self.grid or self.random):
            raise ConfigError("sweep: give either grid {gain: [values]} or random {gain: (low, high)}, not both")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2 ** 63:
            raise ConfigError(f"sweep seed = {self.seed!r} must be an integer >= 0")
        if self.grid is not None:
            grid: dict[str, list[float]] = {}
            for name, values in self.grid.items():
                vals = [values] if isinstance(values, (int, float)) else list(values)
                if not vals:
                    raise ConfigError(f"sweep grid {name}: give at least one value")
                for v in vals:
                    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                        raise InvalidGain(f"sweep grid {name}: {v!r} is not a number")
                grid[str(name)] = [float(v) for v in vals]
            size = math.prod(len(v) for v in grid.values())
            if size > MAX_SWEEP_JOBS:
                shape = " x ".join(str(len(v)) for v in grid.values())
                raise ConfigError(f"sweep grid has {size} combinations ({shape}), must be <= {MAX_SWEEP_JOBS}")
            object.__setattr__(self, "grid", grid)
        else:
            assert self.random is not None
            bounds: dict[str, tuple[float, float]] = {}
            for name, pair in self.random.items():
                try:
                    lo, hi = (float(v) for v in pair)
                except (TypeError, ValueError):
                    raise InvalidGain(f"sweep random {name}: give (low, high), got {pair!r}") from None
                if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
                    raise InvalidGain(f"sweep random {name} = [{lo:g}, {hi:g}] must satisfy 0 < low < high, "
                                      "both finite (log-uniform)")
                bounds[str(name)] = (lo, hi)
            n = self.samples
            if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_SWEEP_JOBS:
                raise ConfigError(f"sweep samples = {n!r} must be an integer in [1, {MAX_SWEEP_JOBS}]")
            object.__setattr__(self, "random", bounds)

    @property
    def kind(self) -> str:
        """``"grid"`` or ``"random"``."""
        return "grid" if self.grid is not None else "random"

    def candidates(self) -> list[dict[str, float]]:
        """The swept gains of each candidate (seeded: the same spec gives the same list)."""
        if self.grid is not None:
            names = list(self.grid)
            return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*self.grid.values())]
        assert self.random is not None
        rng = np.random.default_rng(self.seed)
        names = sorted(self.random)
        logs = {n: (math.log(self.random[n][0]), math.log(self.random[n][1])) for n in names}
        return [{n: float(math.exp(rng.uniform(*logs[n]))) for n in names} for _ in range(self.samples)]

    def to_dict(self) -> dict[str, Any]:
        return {"controller": self.controller, "kind": self.kind, "grid": self.grid,
                "random": None if self.random is None else {k: list(v) for k, v in self.random.items()},
                "samples": self.samples, "seed": self.seed, "objective": self.objective,
                "objective_text": OBJECTIVES[self.objective], "trajectory": self.base.trajectory,
                "trajectory_key": self.base.trajectory_key, "duration_s": self.base.duration,
                "period_s": self.base.period, "base_gains": self.base.gains,
                "mismatch": self.base.mismatch.to_dict(), "robot_file": self.base.robot_file,
                "model_file": self.base.model_file}


def _text(gains: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in gains.items())


def check_candidates(spec: SweepSpec) -> tuple[list[dict[str, float]], dict[str, list[float]]]:
    """Every candidate checked against the law's gain specs and stability bound.

    Returns:
        (the candidates' swept gains, the base gains in effect: the base job's over the law's defaults).

    Raises:
        ControllerError: an unknown law.
        InvalidGain: a value out of its gain's bounds or beyond stability, alone or in a
            candidate (gain, unit, bound and the candidate named).
    """
    from server.control.registry import create_controller
    from server.twin.job import _model, _robot

    base = spec.base
    robot = _robot(base.robot_file)
    model = _model(base.model_file, base.robot_file)
    try:
        law = create_controller(spec.controller, model, robot.params, base.gains, period=base.period)
    except InvalidGain as exc:
        raise InvalidGain(f"sweep base gains refused: {exc}") from None
    names = {s.name for s in law.gain_specs}
    swept = list(spec.grid or spec.random or {})
    unknown = [n for n in swept if n not in names]
    if unknown:
        raise InvalidGain(f"sweep: {law.name} has no gain {', '.join(repr(n) for n in unknown)} "
                          f"(its gains: {', '.join(s.name for s in law.gain_specs)})")
    single: list[tuple[str, str, float]] = []
    if spec.grid is not None:
        single = [(f"grid {name} = {v:g}", name, v) for name, values in spec.grid.items() for v in values]
    elif spec.random is not None:
        single = [(f"random {name} {end} bound {v:g}", name, v) for name, (lo, hi) in spec.random.items()
                  for end, v in (("low", lo), ("high", hi))]
    for where, name, value in single:
        try:
            law.check_gains({name: value})
        except InvalidGain as exc:
            raise InvalidGain(f"sweep {where} refused: {exc}") from None
    candidates = spec.candidates()
    for k, cand in enumerate(candidates, start=1):
        try:
            law.check_gains(cand)
        except InvalidGain as exc:
            raise InvalidGain(f"sweep candidate {k} of {len(candidates)} ({_text(cand)}) refused: {exc}") from None
    gains = {k: np.asarray(v, dtype=float).reshape(-1).tolist() for k, v in law.gains.items()}
    return candidates, gains


def sweep_jobs(spec: SweepSpec) -> list[TwinJob]:
    """The sweep's jobs, every candidate checked first (:func:`check_candidates`): the base
    gains (label ``"defaults"``) then one job per candidate (``"c0001"`` ...), without samples."""
    candidates, gains = check_candidates(spec)
    base = spec.base.replace(controller=spec.controller, keep_records=False)
    width = max(4, len(str(len(candidates))))
    jobs = [base.replace(gains=gains, label=DEFAULTS_LABEL)]
    for k, cand in enumerate(candidates, start=1):
        full = {**gains, **{n: [v, v, v] for n, v in cand.items()}}
        jobs.append(base.replace(gains=full, label=f"c{k:0{width}d}"))
    return jobs


def objective_value(result: TwinResult, objective: str) -> float:
    """The objective of one run (lower is better)."""
    if objective == "rms":
        return result.rms
    if objective == "peak_volts":
        return float(result.peak_volts)
    if objective == "saturation":
        return float(result.saturated_s)
    raise ConfigError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")


@dataclass(frozen=True)
class SweepRow:
    """One candidate's outcome.

    Attributes:
        rank: 1 = best. label: the job's (``"defaults"`` for the base gains).
        gains: every gain of the law (3 values each). swept: the swept gains' values.
        value: the objective [its unit]. rms_m: RMS error over the joints [m].
        errors: the run's error figures. violations: limits the run hit (first of each).
        wall_s: the run's wall time [s]. speed: × real time.
    """

    rank: int
    label: str
    gains: dict[str, list[float]]
    swept: dict[str, float]
    value: float
    rms_m: float
    errors: ErrorFigures
    violations: list[dict[str, Any]]
    wall_s: float
    speed: float

    @property
    def clean(self) -> bool:
        """No limit hit."""
        return not self.violations

    def to_dict(self) -> dict[str, Any]:
        return {"rank": self.rank, "label": self.label, "gains": self.gains, "swept": self.swept,
                "value": self.value, "rms_m": self.rms_m, "errors": self.errors.to_dict(),
                "peak_volts": self.errors.peak_volts, "saturated_s": self.errors.saturated_s,
                "violations": self.violations, "wall_s": self.wall_s, "speed": self.speed}


@dataclass(frozen=True, eq=False)
class SweepResult:
    """A finished sweep: rows ranked (clean runs first, then by the objective, then RMS).

    Attributes:
        spec: what was swept. rows: every candidate, best first (the defaults among them).
        best_result: the best row's run again, with every sample (for its run file).
        wall_s: the sweep's wall time [s]. workers: the engine's workers.
        started_unix: when it started [s since the epoch].
    """

    spec: SweepSpec
    rows: list[SweepRow]
    best_result: TwinResult
    wall_s: float
    workers: int
    started_unix: float = field(default_factory=time.time)

    @property
    def best(self) -> SweepRow:
        return self.rows[0]

    @property
    def defaults(self) -> SweepRow | None:
        """The base gains' row."""
        return next((r for r in self.rows if r.label == DEFAULTS_LABEL), None)

    @property
    def runs_per_minute(self) -> float:
        return 60.0 * len(self.rows) / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def improvement(self) -> float | None:
        """defaults' objective / best's (>= 1; None when either is 0 or missing)."""
        d = self.defaults
        if d is None or self.best.value <= 0.0:
            return None
        return d.value / self.best.value

    def to_dict(self, *, rows: int | None = None) -> dict[str, Any]:
        """JSON-able: the spec, the best, the defaults, the ranked rows (the first ``rows``)."""
        d = self.defaults
        return {"spec": self.spec.to_dict(), "objective": self.spec.objective,
                "objective_unit": OBJECTIVE_UNITS[self.spec.objective], "jobs": len(self.rows),
                "best": self.best.to_dict(), "defaults": None if d is None else d.to_dict(),
                "improvement": self.improvement, "wall_s": self.wall_s, "workers": self.workers,
                "runs_per_minute": self.runs_per_minute, "started_unix": self.started_unix,
                "rows": [r.to_dict() for r in (self.rows if rows is None else self.rows[:rows])]}

    def save(self, catalog: Any) -> Any:
        """Into the catalog: the best run's file (kind ``"twin"``) and the sweep's rows
        (:func:`server.twin.store.save_sweep`); returns the :class:`~server.twin.store.SweepEntry`."""
        from server.twin.store import save_sweep

        return save_sweep(catalog, self)


def rank(spec: SweepSpec, jobs: list[TwinJob], results: list[TwinResult]) -> list[SweepRow]:
    """The rows of ``results`` ranked: clean runs first, then the objective, then the RMS error."""
    swept = list(spec.grid or spec.random or {})
    rows = [SweepRow(0, job.label, res.gains, {n: float(res.gains[n][0]) for n in swept},
                     objective_value(res, spec.objective), res.rms, res.errors, res.violations, res.wall_s, res.speed)
            for job, res in zip(jobs, results, strict=True)]
    rows.sort(key=lambda r: (not r.clean, r.value, r.rms_m, r.label))
    return [dataclasses.replace(r, rank=k) for k, r in enumerate(rows, start=1)]


def run_sweep(engine: Any, spec: SweepSpec, progress: Callable[[int, int], None] | None = None) -> SweepResult:
    """Check every candidate, run them all on ``engine``, rank, and run the best again with its samples.

    Args:
        engine: a :class:`~server.twin.engine.TwinEngine` (anything with ``map`` and ``run``).
        progress: (done, total) as jobs finish (the best's rerun is the last one counted).

    Raises:
        InvalidGain: a candidate refused (before any job runs).
        Prs3Error: a job failed on a worker.
    """
    started = time.time()
    t0 = time.perf_counter()
    jobs = sweep_jobs(spec)
    total = len(jobs) + 1

    def step(done: int, _: int) -> None:
        if progress is not None:
            progress(done, total)

    results = engine.map(jobs, progress=step)
    rows = rank(spec, jobs, results)
    best_job = next(j for j in jobs if j.label == rows[0].label)
    best = engine.run(best_job.replace(keep_records=True))
    step(total, total)
    workers = int(getattr(engine, "workers", 0) or 0)
    return SweepResult(spec, rows, best, time.perf_counter() - t0, workers, started)
