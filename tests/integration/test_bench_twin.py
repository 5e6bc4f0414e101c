"""``prs3 bench twin``: its printed figures (never timed asserts).

Starts a real-time control loop for a second or two (as ``prs3 bench loop``'s test does): run
under ``flock /tmp/prs3-rt.lock``.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path


def test_bench_twin_cli_prints_every_figure(tmp_path):
    """``prs3 bench twin --rounds 1 --seconds 1 --json`` (a real-time loop for 1 s, idle and beside sweeps)."""
    env = {**os.environ, "PRS3_DATA_DIR": str(tmp_path)}
    prs3 = str(Path(sys.executable).parent / "prs3")
    run = subprocess.run([prs3, "bench", "twin", "--rounds", "1", "--seconds", "1",
                          "--json"], capture_output=True, text=True, timeout=600, env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    r = json.loads(run.stdout)
    assert r["rounds"] == 1 and r["workers"] == len(os.sched_getaffinity(0))
    for key in ("one_speed_median", "all_speed_median", "all_aggregate_speed_median", "sweep_runs_per_min_median",
                "one_wall_p99_s", "all_wall_p99_s"):
        assert r[key] > 0, key
    assert r["twin_runs"] == {"one_speed": 2, "all_speed": 2 * r["workers"]}
    loop_cpu = max(r["loop_cpus"])
    assert loop_cpu not in r["sweep_cpus"] or len(os.sched_getaffinity(0)) == 1
    for turn in ("idle", "sweep"):
        t = r[turn]
        assert t["cycles"] > 500 and t["jitter_p99_us"] >= t["jitter_p50_us"] >= 0
        assert len(t["jitter_p99_us_by_round"]) == 1 and t["late_over_2ms"] >= 0 and t["overruns"] >= 0
    assert r["beside_loop_runs"] > 0 and not r["sweep_errors"]
    text = subprocess.run([sys.executable, "-c", "from server.bench.twin import report; import json, sys; "
                           "print(report(json.load(sys.stdin)))"], input=run.stdout, capture_output=True, text=True)
    assert "twin speed, 1 worker" in text.stdout and "beside sweeps" in text.stdout
    assert math.isfinite(r["sweep_improvement_median"]) and r["sweep_improvement_median"] > 1.0
