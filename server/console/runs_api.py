"""The console's runs endpoints: the catalog, one run's traces, compare, export, replay.

Mounted by :func:`server.console.app.create_app` (:func:`runs_router`). Reading needs
nothing; changing or deleting a run (``PATCH``/``DELETE /api/runs/{id}``) needs the operator
token (401 without, 403 wrong), not the control lease: a run is not the robot. Replay
commands move only the 3D view's second robot and need the token too.

Traces are decimated on the server to at most :data:`MAX_POINTS` points with a min/max
envelope (:func:`decimate_minmax`): the samples are cut into buckets of equal count and each
series keeps its smallest and largest value of every bucket, in the order they occurred, at
the bucket's first and last sample times. Every peak of every series survives (a plain
stride would drop a one-sample spike); a time may shift by at most one bucket's width.

Times: a run's traces count from its first sample (``t_s``); compared runs are aligned at
their trajectory start (the catalog's ``trajectory_start_t``, else the first sample, as
:func:`server.runs.compare.aligned`), so ``t_s`` is negative over the pre-roll.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import numpy.typing as npt
from fastapi import APIRouter, Body, Depends, Query, Request
from fastapi.exceptions import HTTPException
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from server.console import models
from server.console.replay import ReplayManager
from server.errors import NotFoundError, Prs3Error
from server.model.params import json_safe

__all__ = ["MAX_COMPARE", "MAX_POINTS", "RunsContext", "decimate_minmax", "run_traces", "runs_router",
           "trajectory_start"]

MAX_POINTS = 2000
"""Most points of a trace sent to the page."""
MAX_COMPARE = 4
"""Most runs compared at once."""


class RunsContext:
    """The console's catalog: the service's :attr:`~server.console.service.LoopService.catalog_db`."""

    def __init__(self, service: Any) -> None:
        self.service = service

    def catalog(self) -> Any:
        """The :class:`~server.runs.catalog.Catalog` the console records into (503 if it cannot be opened)."""
        try:
            return self.service.catalog_db
        except Prs3Error as exc:
            raise HTTPException(503, f"the runs catalog cannot be opened: {exc}") from None

    def close(self) -> None:
        """Nothing of its own to close (the service closes the catalog)."""


# -- traces ---------------------------------------------------------------------------------------
def decimate_minmax(t: npt.NDArray[np.float64], series: dict[str, npt.NDArray[np.float64]],
                    points: int = MAX_POINTS) -> tuple[npt.NDArray[np.float64], dict[str, npt.NDArray[np.float64]]]:
    """At most ``points`` samples of ``t`` and of every ``series`` (each (N,) or (N, k)), keeping each
    series' min and max of every bucket in their order of occurrence (NaN only where a bucket is all NaN).

    Returns the times (each bucket's first and last sample time) and the series, (M,) or (M, k).
    """
    n = len(t)
    if n <= points:
        return np.asarray(t, dtype=np.float64), {k: np.asarray(v, dtype=np.float64) for k, v in series.items()}
    buckets = max(1, points // 2)
    width = math.ceil(n / buckets)
    buckets = math.ceil(n / width)
    idx = np.minimum(np.arange(buckets * width).reshape(buckets, width), n - 1)
    # (the last bucket repeats its last sample: that changes no min or max)
    first = np.arange(buckets) * width
    last = np.minimum(first + width - 1, n - 1)
    t_out = np.column_stack([t[first], t[last]]).ravel()
    out: dict[str, npt.NDArray[np.float64]] = {}
    for name, values in series.items():
        v = np.asarray(values, dtype=np.float64)
        flat = v.ndim == 1
        v2 = v[:, None] if flat else v
        cols = []
        for j in range(v2.shape[1]):
            block = v2[idx, j]                           # (buckets, width)
            lo_i = np.argmin(np.where(np.isnan(block), np.inf, block), axis=1)
            hi_i = np.argmax(np.where(np.isnan(block), -np.inf, block), axis=1)
            rows = np.arange(buckets)
            lo, hi = block[rows, lo_i], block[rows, hi_i]
            lo_first = lo_i <= hi_i
            a = np.where(lo_first, lo, hi)
            b = np.where(lo_first, hi, lo)
            cols.append(np.column_stack([a, b]).ravel())
        stacked = np.column_stack(cols)
        out[name] = stacked[:, 0] if flat else stacked
    return t_out, out


def trajectory_start(records: npt.NDArray[Any], entry: Any) -> float:
    """Loop time where the run's trajectory starts [s]: the catalog's ``trajectory_start_t``, else the
    first sample (as :func:`server.runs.compare.aligned` aligns)."""
    start = getattr(entry, "trajectory_start_t", None)
    if start is not None and math.isfinite(start):
        return float(start)
    return float(records["t"][0]) if len(records) else 0.0


def run_traces(records: npt.NDArray[Any], *, t0: float, points: int = MAX_POINTS) -> dict[str, Any]:
    """The page's traces of a run, decimated: ``t_s`` (from ``t0`` [s, loop time]), ``pose`` and
    ``pose_ref`` (heave [m], roll, pitch [rad]), ``errors`` (sliders - slider_ref [m]), ``volts`` [V];
    each vector series as three lists (one per component)."""
    t = np.asarray(records["t"], dtype=np.float64) - t0
    series = {"pose": records["pose"], "pose_ref": records["pose_ref"],
              "errors": records["sliders"] - records["slider_ref"], "volts": records["volts"]}
    t_out, out = decimate_minmax(t, series, points)
    body: dict[str, Any] = {"t_s": t_out.tolist(), "t0": float(t0), "samples": len(t), "points": len(t_out),
                            "decimation": "minmax" if len(t_out) < len(t) else "none"}
    for name, values in out.items():
        body[name] = [values[:, j].tolist() for j in range(values.shape[1])]
    return body


def _error_rows(entry: Any) -> dict[str, Any] | None:
    """The entry's error figures per joint [m] (None if it has none)."""
    e = getattr(entry, "errors", None)
    return None if e is None else e.to_dict()


# -- router -----------------------------------------------------------------------------------------
def runs_router(context: RunsContext, replay: ReplayManager, authorized: Callable[[Request], Any]) -> APIRouter:
    """``/api/runs...`` and ``/api/replay...``.

    Args:
        context: where the catalog is.
        replay: the console's replay (shown by the 3D view, reported in the stream).
        authorized: the app's token check (raises 401/403).
    """
    router = APIRouter(tags=["runs"])
    TOKEN = Depends(authorized)

    def entry_of(run_id: str) -> Any:
        try:
            return context.catalog().get(run_id)
        except NotFoundError as exc:
            raise HTTPException(404, _words(exc)) from None

    def read(entry: Any) -> Any:
        from server.runs.reader import read_run

        try:
            return read_run(entry.path)
        except Prs3Error as exc:
            raise HTTPException(410, f"run {entry.id}: its file cannot be read: {exc}") from None

    @router.get("/api/runs")
    def list_runs(controller: Annotated[str | None, Query(max_length=64, description="law")] = None,
                  outcome: Annotated[str | None, Query(max_length=32, description="finished, stopped, estop, ...")
                                     ] = None,
                  tag: Annotated[str | None, Query(max_length=40)] = None,
                  kind: Annotated[str | None, Query(max_length=32, description="motion, experiment, twin, ...")
                                  ] = None,
                  since: Annotated[float | None, Query(description="started at or after [s, Unix time]")] = None,
                  until: Annotated[float | None, Query(description="started before [s, Unix time]")] = None,
                  text: Annotated[str | None, Query(max_length=200, description="words in trajectory, note, tags")
                                  ] = None,
                  trajectory_key: Annotated[str | None, Query(max_length=4000)] = None,
                  limit: Annotated[int, Query(ge=1, le=1000)] = 200,
                  offset: Annotated[int, Query(ge=0)] = 0) -> Any:
        """Catalogued runs, newest first, filtered."""
        entries = context.catalog().query(controller=controller or None, outcome=outcome or None, tag=tag or None,
                                          kind=kind or None, since=since, until=until, text=text or None,
                                          trajectory_key=trajectory_key or None, limit=limit, offset=offset)
        return json_safe({"runs": [e.to_dict() for e in entries]})

    @router.get("/api/runs/compare")
    def compare(ids: Annotated[str, Query(description="2 to 4 run ids, comma separated", max_length=400)],
                points: Annotated[int, Query(ge=10, le=MAX_POINTS)] = MAX_POINTS) -> Any:
        """Runs overlaid: traces aligned at each one's trajectory start, error tables side by side."""
        wanted = [i.strip() for i in ids.split(",") if i.strip()]
        if not 2 <= len(wanted) <= MAX_COMPARE or len(set(wanted)) != len(wanted):
            raise HTTPException(422, f"ids: give 2 to {MAX_COMPARE} different run ids, got {len(wanted)}")
        from server.runs.compare import compare_rows, compare_table

        entries = [entry_of(i) for i in wanted]
        traces = []
        for entry in entries:
            run = read(entry)
            body = run_traces(run.records, t0=trajectory_start(run.records, entry), points=points)
            body["id"] = entry.id
            traces.append(body)
        return json_safe({"runs": [e.to_dict() for e in entries], "traces": traces,
                          "tables": [{"id": e.id, "errors": _error_rows(e)} for e in entries],
                          "rows": compare_rows(entries), "table_text": compare_table(entries),
                          "aligned": "trajectory start"})

    @router.get("/api/runs/{run_id}")
    def show(run_id: str, points: Annotated[int, Query(ge=10, le=MAX_POINTS)] = MAX_POINTS) -> Any:
        """One run: its catalog entry, its error figures per joint and its traces (≤ 2000 points)."""
        entry = entry_of(run_id)
        run = read(entry)
        t0 = float(run.records["t"][0]) if run.samples else 0.0
        traces = run_traces(run.records, t0=t0, points=points)
        start = trajectory_start(run.records, entry) - t0
        return json_safe({**entry.to_dict(), "error_rows": _error_rows(entry), "traces": traces,
                          "trajectory_start_s": start, "complete": run.complete})

    @router.get("/api/runs/{run_id}/export")
    def export(run_id: str, format: Annotated[Literal["csv", "parquet"], Query(description="file format")] = "csv"
               ) -> FileResponse:
        """The run as a download: CSV (``read_csv_run`` reads it back bit-exactly) or Parquet."""
        from server.runs import export as exporter

        entry = entry_of(run_id)
        run = read(entry)
        folder = Path(tempfile.mkdtemp(prefix="prs3-export-"))
        path = folder / f"{entry.id}.{format}"
        try:
            if format == "csv":
                exporter.export_csv(run, path)
            else:
                exporter.export_parquet(run, path)
        except BaseException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        media = "text/csv" if format == "csv" else "application/vnd.apache.parquet"
        return FileResponse(path, media_type=media, filename=path.name,
                            background=BackgroundTask(shutil.rmtree, folder, ignore_errors=True))

    @router.patch("/api/runs/{run_id}")
    def patch(run_id: str, body: models.RunPatch, who: Any = TOKEN) -> Any:
        """New tags, note or pin (the operator token)."""
        entry_of(run_id)
        entry = context.catalog().update(run_id, tags=body.tags, note=body.note, pinned=body.pinned)
        return json_safe(entry.to_dict())

    @router.delete("/api/runs/{run_id}")
    def delete(run_id: str, who: Any = TOKEN) -> dict[str, Any]:
        """Remove the run from the catalog and delete its file (the operator token)."""
        entry_of(run_id)
        if replay.state()["id"] == run_id:
            replay.stop()
        context.catalog().remove(run_id, delete_file=True)
        return {"deleted": run_id}

    # -- replay --------------------------------------------------------------------------------
    def replay_answer(call: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        try:
            return json_safe(call())
        except NotFoundError as exc:
            raise HTTPException(404, _words(exc)) from None

    @router.get("/api/replay", response_model=models.ReplayFrame, tags=["replay"])
    def replay_state() -> Any:
        """Where the replay is (the stream sends the same as ``replay`` frames)."""
        return json_safe(replay.state())

    @router.post("/api/replay", response_model=models.ReplayFrame, tags=["replay"])
    def replay_load(body: models.ReplayRequest, who: Any = TOKEN) -> Any:
        """Replay a run in the 3D view beside the live robot (the token)."""
        entry = entry_of(body.id)
        run = read(entry)
        start = trajectory_start(run.records, entry)
        return json_safe(replay.load(entry.id, run.records, speed=body.speed, t_s=body.t_s, play=body.play,
                                     trajectory_start_t=start, label=f"replay {entry.id}"))

    @router.post("/api/replay/play", response_model=models.ReplayFrame, tags=["replay"])
    def replay_play(body: Annotated[models.ReplaySpeedRequest | None, Body()] = None, who: Any = TOKEN) -> Any:
        """Play on (optionally at a new speed)."""
        speed = body.speed if body is not None else None
        return replay_answer(lambda: replay.play(speed))

    @router.post("/api/replay/pause", response_model=models.ReplayFrame, tags=["replay"])
    def replay_pause(who: Any = TOKEN) -> Any:
        return replay_answer(replay.pause)

    @router.post("/api/replay/seek", response_model=models.ReplayFrame, tags=["replay"])
    def replay_seek(body: models.ReplaySeekRequest, who: Any = TOKEN) -> Any:
        return replay_answer(lambda: replay.seek(body.t_s))

    @router.post("/api/replay/speed", response_model=models.ReplayFrame, tags=["replay"])
    def replay_speed(body: models.ReplaySpeedRequest, who: Any = TOKEN) -> Any:
        if body.speed is None:
            raise HTTPException(422, "speed [× real time]: required, in [0.1, 10]")
        speed = body.speed
        return replay_answer(lambda: replay.set_speed(speed))

    @router.post("/api/replay/stop", response_model=models.ReplayFrame, tags=["replay"])
    def replay_stop(who: Any = TOKEN) -> Any:
        return json_safe(replay.stop())

    return router


def _words(exc: BaseException) -> str:
    """A KeyError-derived error's message without the quotes KeyError adds."""
    return str(exc.args[0]) if exc.args else str(exc)
