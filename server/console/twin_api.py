"""The console's digital-twin endpoints: try a change on the twin, sweep a law's gains.

``POST /api/twin`` (the operator token; not the lease: nothing reaches the robot) plans the
requested trajectory from the robot's present reference (:meth:`LoopService.build_trajectory`,
as ``POST /api/trajectory`` would), starts the twin from the present slider heights with the
running law or a proposed one and its gains, and runs it in a worker of the
:class:`~server.twin.TwinEngine` (Dask processes on the cores the loop does not use; the
engine starts on the first request, which takes a few seconds). ``GET /api/twin/{job}``
reports its state, the predicted figures (tracking error per joint, peak volts, saturation
time, limits it would hit) and, for comparison, the newest real run of the same
``trajectory_key`` from the catalog. Applying the change is the page's next step with the
existing commands (``/api/controller``, ``/api/gains``, ``/api/trajectory``): the twin never
commands the loop.

``POST /api/sweeps`` runs a grid or random search of one law's gains on the twin (its rows
ranked by the objective), ``GET /api/sweeps/{id}`` its progress and, once done, the ranked
rows and the best; the sweep is saved to the catalog.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, Request
from fastapi.exceptions import HTTPException

from server.console import models
from server.console.runs_api import RunsContext
from server.control.registry import available_controllers, normalize_name
from server.errors import ControllerError, InvalidGain, NotReadyError, Prs3Error
from server.model.params import json_safe

__all__ = ["MAX_KEPT", "TwinService", "twin_router"]

log = logging.getLogger("prs3.console")

MAX_KEPT = 20
"""Twin jobs and sweeps kept for GET (the oldest finished ones are forgotten)."""
_POINTS = 600


@dataclass
class _Task:
    """One twin job or sweep and what became of it."""

    id: str
    kind: str                     # "twin" | "sweep"
    controller: str
    gains: dict[str, list[float]]
    trajectory: str
    trajectory_key: str
    state: str = "queued"         # queued, starting, running, done, failed
    error: str = ""
    done: int = 0
    total: int = 0
    created: float = field(default_factory=time.time)
    finished: float | None = None
    result: dict[str, Any] | None = None
    saved: str = ""

    def to_dict(self) -> dict[str, Any]:
        key = "job" if self.kind == "twin" else "sweep"
        return {key: self.id, "state": self.state, "error": self.error, "done": self.done, "total": self.total,
                "controller": self.controller, "gains": self.gains, "trajectory": self.trajectory,
                "trajectory_key": self.trajectory_key, "created_unix": self.created, "finished_unix": self.finished,
                "result": self.result, "saved": self.saved}


class TwinService:
    """The console's twin: one engine (started lazily), the jobs and sweeps it ran.

    Args:
        service: the loop service (robot, period, the present sliders, the running law).
        context: the catalog.
        engine_factory: builds the engine (default: ``server.twin.TwinEngine()``; tests pass their own).
    """

    def __init__(self, service: Any, context: RunsContext, *,
                 engine_factory: Callable[[], Any] | None = None) -> None:
        self.service = service
        self.context = context
        self._factory = engine_factory
        self._engine: Any = None
        self._engine_lock = threading.Lock()
        self._tasks: OrderedDict[str, _Task] = OrderedDict()
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._closed = False

    # -- engine -----------------------------------------------------------------------------------
    def engine(self) -> Any:
        """The twin engine, started on first use (a local Dask cluster; seconds)."""
        with self._engine_lock:
            if self._closed:
                raise NotReadyError("the console is stopping: no twin runs")
            if self._engine is None:
                if self._factory is not None:
                    self._engine = self._factory()
                else:
                    from server.twin import TwinEngine

                    engine = TwinEngine()
                    # every worker loads the robot and its kernels now, so that the first job's
                    # figures (its speed × real time) are those of the twin, not of a worker's start
                    engine.warm(self.service.robot_file)
                    self._engine = engine
            return self._engine

    def close(self) -> None:
        """Stop the engine (its workers); idempotent."""
        with self._engine_lock:
            self._closed = True
            engine, self._engine = self._engine, None
        if engine is not None:
            try:
                engine.close()
            except Exception as exc:  # shutdown goes on
                log.error("closing the twin engine: %s", exc)

    # -- jobs -------------------------------------------------------------------------------------
    def _law(self, name: str | None) -> tuple[str, Any]:
        status = self.service.loop_status()
        if name is None:
            if status is None:
                raise NotReadyError("loop is starting: the law in charge is not known yet")
            name = status.controller
        key = normalize_name(name)
        registry = available_controllers()
        if key not in registry:
            raise ControllerError(f"controller {name!r} is not a known law; available: {', '.join(registry)}")
        return key, registry[key]

    def _gains(self, controller: str, cls: Any, given: dict[str, Any] | None) -> dict[str, list[float]]:
        """Defaults, then the running law's gains (if it is this law), then ``given``: each as 3 values."""
        gains: dict[str, list[float]] = {}
        for law in self.service.catalog():
            if law["name"] == controller:
                for g in law["gains"]:
                    gains[g["name"]] = _three(g["default"])
        status = self.service.loop_status()
        if status is not None and status.controller == controller:
            for name, values in status.gains.items():
                gains[name] = _three(values)
        specs = {s.name: s for s in getattr(cls, "gain_specs", ())}
        for name, value in (given or {}).items():
            if specs and name not in specs:
                raise InvalidGain(f"gains.{name}: {controller} has no gain {name!r}; its gains: {', '.join(specs)}")
            if name in specs:
                specs[name].validate(value, owner=controller)
            gains[name] = _three(value)
        return gains

    def build_job(self, request: Any, controller: str | None, gains: dict[str, Any] | None,
                  mismatch: models.MismatchRequest | None, label: str = "") -> tuple[Any, str, str]:
        """The TwinJob of a request, its trajectory key and its trajectory in words.

        Raises:
            TrajectoryError (422), ControllerError/InvalidGain (422), NotReadyError (503).
        """
        from server.twin import Mismatch, TwinJob

        service = self.service
        sample = service.latest_sample()
        if sample is None:
            raise NotReadyError("loop is starting: no sample yet (the twin starts from the present sliders)")
        name, cls = self._law(controller)
        full = self._gains(name, cls, gains)
        trajectory = service.build_trajectory(request)
        key = models.trajectory_key(request)
        words = models.describe_trajectory(request)
        miss = Mismatch() if mismatch is None else Mismatch(payload_kg=mismatch.payload_kg,
                                                              friction_scale=mismatch.friction_scale,
                                                              seed=mismatch.seed)
        job = TwinJob.from_trajectory(service.robot, trajectory, controller=name, gains=full,
                                      start=np.asarray(sample.sliders, dtype=np.float64), period=service.period,
                                      robot_file=service.robot_file, model_file=service.config.model_file,
                                      trajectory=words, trajectory_key=key, mismatch=miss, label=label)
        return job, key, words

    def _keep(self, task: _Task) -> None:
        with self._lock:
            self._tasks[task.id] = task
            while len(self._tasks) > MAX_KEPT:
                oldest = next((k for k, t in self._tasks.items() if t.state in ("done", "failed")), None)
                if oldest is None:
                    break
                del self._tasks[oldest]

    def get(self, task_id: str, kind: str) -> _Task:
        with self._lock:
            task = self._tasks.get(task_id)
        if task is None or task.kind != kind:
            raise HTTPException(404, f"no {kind} job {task_id!r} (the console keeps the latest {MAX_KEPT})")
        return task

    def active(self) -> int:
        with self._lock:
            return sum(t.state in ("queued", "starting", "running") for t in self._tasks.values())

    def submit_twin(self, body: models.TwinRequest) -> _Task:
        """Start one twin run; returns its task at once."""
        task_id = f"t{next(self._ids)}"
        job, key, words = self.build_job(body.trajectory, body.controller,
                                         None if body.gains is None else dict(body.gains), body.mismatch,
                                         label=task_id)
        task = _Task(task_id, "twin", job.controller, dict(job.gains), words, key, total=1)
        self._keep(task)
        threading.Thread(target=self._run_twin, args=(task, job), name=f"prs3-twin-{task_id}", daemon=True).start()
        return task

    def _run_twin(self, task: _Task, job: Any) -> None:
        try:
            task.state = "starting"
            engine = self.engine()
            task.state = "running"
            result = engine.run(job)
            task.result = json_safe(result.to_dict(points=_POINTS))
            task.done, task.state = 1, "done"
        except Exception as exc:
            log.warning("twin job %s failed: %s", task.id, exc)
            task.error, task.state = f"{type(exc).__name__}: {exc}", "failed"
        finally:
            task.finished = time.time()

    def submit_sweep(self, body: models.SweepRequest) -> _Task:
        """Start a gain sweep; returns its task at once."""
        from server.twin.sweep import SweepSpec

        task_id = f"s{next(self._ids)}"
        if not body.grid and not body.random:
            raise HTTPException(422, "sweep: give grid {gain: [values]} or random {gain: [low, high]}")
        job, key, words = self.build_job(body.trajectory, body.controller,
                                         None if body.gains is None else dict(body.gains), body.mismatch,
                                         label=task_id)
        _, cls = self._law(body.controller)
        specs = {s.name: s for s in getattr(cls, "gain_specs", ())}
        for name, values in itertools.chain((body.grid or {}).items(), (body.random or {}).items()):
            if specs and name not in specs:
                raise InvalidGain(f"sweep gain {name!r}: {job.controller} has no such gain; its gains: "
                                  f"{', '.join(specs)}")
            for v in values:
                if name in specs:
                    specs[name].validate(v, owner=job.controller)
        if body.random:
            for name, (lo, hi) in body.random.items():
                if not 0.0 < lo < hi:
                    raise HTTPException(422, f"random.{name}: need 0 < low < high (log-uniform), got [{lo:g}, {hi:g}]")
        spec = SweepSpec(controller=job.controller, base=job, grid=None if not body.grid else dict(body.grid),
                         random=None if not body.random else {k: (v[0], v[1]) for k, v in body.random.items()},
                         samples=body.samples, seed=body.seed, objective=body.objective)
        task = _Task(task_id, "sweep", job.controller, dict(job.gains), words, key)
        self._keep(task)
        threading.Thread(target=self._run_sweep, args=(task, spec), name=f"prs3-sweep-{task_id}", daemon=True).start()
        return task

    def _run_sweep(self, task: _Task, spec: Any) -> None:
        from server.twin.sweep import run_sweep, sweep_jobs

        def progress(done: int, total: int) -> None:
            task.done, task.total = done, total

        try:
            task.total = len(sweep_jobs(spec))
            task.state = "starting"
            engine = self.engine()
            task.state = "running"
            result = run_sweep(engine, spec, progress=progress)
            task.result = json_safe(result.to_dict())
            task.done = task.total
            try:
                saved = result.save(self.context.catalog())
                task.saved = str(getattr(saved, "id", saved) or "")
            except (Prs3Error, OSError, ImportError, HTTPException) as exc:
                task.error = f"not saved to the catalog: {getattr(exc, 'detail', exc)}"
            task.state = "done"
        except Exception as exc:
            log.warning("sweep %s failed: %s", task.id, exc)
            task.error, task.state = f"{type(exc).__name__}: {exc}", "failed"
        finally:
            task.finished = time.time()

    def last_real_run(self, key: str) -> dict[str, Any] | None:
        """The newest real (``motion``) run of trajectory ``key``, finished ones first (None: none)."""
        if not key:
            return None
        try:
            entries = self.context.catalog().query(trajectory_key=key, kind="motion", limit=20)
        except (Prs3Error, OSError, ImportError, HTTPException) as exc:
            log.warning("catalog query for the twin's comparison: %s", getattr(exc, "detail", exc))
            return None
        if not entries:
            return None
        best = next((e for e in entries if e.outcome == "finished"), entries[0])
        return best.to_dict()


def _three(value: Any) -> list[float]:
    """A gain as its three per-slider values."""
    if isinstance(value, (list, tuple, np.ndarray)):
        values = [float(v) for v in value]
        return values if len(values) == 3 else [values[0]] * 3
    return [float(value)] * 3


def twin_router(twin: TwinService, authorized: Callable[[Request], Any]) -> APIRouter:
    """``/api/twin...`` and ``/api/sweeps...``."""
    router = APIRouter(tags=["twin"])
    TOKEN = Depends(authorized)

    def answer(task: _Task) -> Any:
        """The task's state and result, beside the last real run of its trajectory."""
        return json_safe({**task.to_dict(), "last_real": twin.last_real_run(task.trajectory_key)})

    @router.post("/api/twin")
    def post_twin(body: models.TwinRequest, who: Any = TOKEN) -> dict[str, Any]:
        """Run the trajectory on the twin from the present sliders (running or proposed law and gains)."""
        task = twin.submit_twin(body)
        return {"job": task.id, "state": task.state, "trajectory_key": task.trajectory_key}

    @router.get("/api/twin/{job}")
    def get_twin(job: str) -> Any:
        """The twin job's state; once done its figures, beside the last real run of the same trajectory."""
        return answer(twin.get(job, "twin"))

    @router.post("/api/sweeps")
    def post_sweep(body: models.SweepRequest, who: Any = TOKEN) -> dict[str, Any]:
        """A grid or random search of a law's gains on the twin (the rows ranked by the objective)."""
        task = twin.submit_sweep(body)
        return {"sweep": task.id, "state": task.state, "total": task.total}

    @router.get("/api/sweeps/{sweep}")
    def get_sweep(sweep: str) -> Any:
        """The sweep's progress (done of total); once done its ranked rows and best gains."""
        return answer(twin.get(sweep, "sweep"))

    return router
