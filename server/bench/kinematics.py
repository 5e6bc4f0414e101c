"""``prs3 bench kinematics``: warm FK, single IK, batched IK throughput, FK iterations."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from server.bench._stats import time_calls
from server.model import Robot

__all__ = ["run", "sine_trajectory"]


def sine_trajectory(robot: Robot, seconds: float = 10.0, rate: float = 1000.0) -> np.ndarray:
    """(N, 3) heave/roll/pitch samples of a multi-axis sine about home [m, rad]."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    z0 = robot.geometry.home_heave
    return np.column_stack([z0 + 0.04 * np.sin(2 * math.pi * 0.5 * t),
                            math.radians(12) * np.sin(2 * math.pi * 0.3 * t),
                            math.radians(10) * np.sin(2 * math.pi * 0.7 * t + 0.5)])


def run(robot: Robot, *, n: int = 20000, batch: int = 1_000_000) -> dict[str, Any]:
    poses = sine_trajectory(robot)
    sliders = robot.inverse_kinematics_batch(poses).sliders
    # FK iteration counts when each sample is warm-started from the previous solution.
    iters = np.empty(len(sliders), dtype=np.int64)
    prev = robot.forward_kinematics(sliders[0])
    for k, s in enumerate(sliders):
        prev = robot.forward_kinematics(s, prev)
        iters[k] = prev.iterations
    state = {"prev": robot.forward_kinematics(sliders[0])}
    m = len(sliders)

    def fk(k: int) -> None:
        state["prev"] = robot.forward_kinematics(sliders[k % m], state["prev"])

    fk_stats = time_calls(fk, n)
    cold = time_calls(lambda k: robot.forward_kinematics(sliders[k % m]), n // 4)
    ik_stats = time_calls(lambda k: robot.inverse_kinematics(*poses[k % m]), n)
    rng = np.random.default_rng(0)
    big = np.column_stack([rng.uniform(0.40, 0.50, batch), rng.uniform(-0.3, 0.3, batch),
                           rng.uniform(-0.3, 0.3, batch)])
    robot.inverse_kinematics_batch(big[:1000])
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        robot.inverse_kinematics_batch(big)
        runs.append(time.perf_counter() - t0)
    return {
        "fk_warm": fk_stats.as_dict(), "fk_cold": cold.as_dict(), "ik_single": ik_stats.as_dict(),
        "ik_batch_poses_per_s": batch / float(np.median(runs)), "ik_batch_size": batch,
        "fk_iterations_sine_1khz": {"median": float(np.median(iters)), "max": int(iters.max()),
                                    "mean": float(iters.mean()), "samples": int(iters.size)},
    }


def report(r: dict[str, Any]) -> str:
    from server.bench._stats import Stats

    it = r["fk_iterations_sine_1khz"]
    return "\n".join([
        Stats(**r["fk_warm"]).line("FK, warm-started (per call)"),
        Stats(**r["fk_cold"]).line("FK, cold start -2pi/5 (per call)"),
        Stats(**r["ik_single"]).line("IK, single pose (per call)"),
        f"{'IK, batched':<34} {r['ik_batch_poses_per_s'] / 1e6:8.2f} M poses/s (batch {r['ik_batch_size']})",
        f"FK iterations over a 10 s sine at 1 kHz, warm: median {it['median']:g}, max {it['max']}, "
        f"mean {it['mean']:.2f} ({it['samples']} samples)",
    ])
