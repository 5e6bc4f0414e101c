"""Synthetic catalogued runs for the console's runs tests (API and browser): known figures, no loop."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from server.control.link.shm import RECORD_DTYPE
from server.control.safety.supervisor import SafetyState
from server.runs import RunMetadata, write_run

STATES = tuple(s.value for s in SafetyState)
PERIOD = 0.001


def synthetic_records(duration: float = 2.0, *, error: float = 1e-3, heave: float = 0.45, amplitude: float = 0.01,
                      pre_roll: float = 0.2, t0: float = 50.0, seed: int = 0) -> np.ndarray:
    """Records of a heave sine [m] tracked with a joint error of about ``error`` [m] (RMS ``error``/√2).

    The first ``pre_roll`` seconds are ``ready`` (the trajectory starts after them), the rest ``running``.
    """
    n = round(duration / PERIOD) + 1
    rec = np.zeros(n, dtype=RECORD_DTYPE)
    t = t0 + np.arange(n) * PERIOD
    rng = np.random.default_rng(seed)
    rec["index"] = np.arange(n) + 1000
    rec["t"] = t
    rec["period"] = PERIOD
    running = t - t0 >= pre_roll
    tau = np.maximum(t - t0 - pre_roll, 0.0)  # time from the trajectory start [s]
    z = heave + amplitude * np.sin(2 * np.pi * 0.5 * tau)
    rec["pose_ref"][:, 0] = z
    e = error * np.sin(2 * np.pi * 2.0 * tau)[:, None] * np.array([1.0, 0.8, 0.6])
    rec["pose"][:, 0] = z + e[:, 0]
    base = 0.15
    rec["slider_ref"] = base + (z - heave)[:, None]
    rec["sliders"] = rec["slider_ref"] + e
    rec["volts"] = 2.0 * np.sin(2 * np.pi * 0.5 * tau)[:, None] + 0.01 * rng.standard_normal((n, 3))
    rec["volts"][n // 2, 1] = 7.5  # one spike: the decimated trace must keep it
    rec["state"] = np.where(running, SafetyState.RUNNING.code, SafetyState.READY.code)
    rec["controller"] = 0
    return rec


def add_run(catalog: Any, *, controller: str = "pd-g", duration: float = 2.0, error: float = 1e-3,
            tags: tuple[str, ...] = (), trajectory: str = "console sine", trajectory_key: str = "",
            started: float | None = None, kind: str = "motion", outcome: str = "finished", seed: int = 0) -> Any:
    """Write a synthetic run into ``catalog``'s run directory and catalogue it; returns its RunEntry."""
    started = time.time() if started is None else started
    run_id, path = catalog.new_run_path(started)
    records = synthetic_records(duration, error=error, seed=seed)
    gains = {"kp": [15000.0] * 3, "kd": [1000.0] * 3}
    meta = RunMetadata(producer="recorder", controller=controller, gains=gains, controllers=(controller,),
                       states=STATES, backend="sim", period=PERIOD, trajectory=trajectory, started_unix=started,
                       stopped_unix=started + duration)
    write_run(Path(path), records, meta)
    return catalog.add(path, kind=kind, run_id=run_id, outcome=outcome, trajectory_key=trajectory_key, tags=tags)
