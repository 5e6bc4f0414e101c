"""The digital twin against the real loop process, on Dask worker processes, and its commands.

Starts a control loop (not real-time): run under ``flock /tmp/prs3-rt.lock``. ``prs3 bench twin``
is tested in tests/integration/test_bench_twin.py.
"""

from __future__ import annotations

import json
import os
import re
import time
import uuid

import numpy as np
import pytest

from server.cli import main as cli
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import Sine
from server.errors import InvalidGain
from server.runs.metrics import error_figures
from server.twin import Mismatch, SweepSpec, TwinEngine, TwinJob, run_sweep, run_twin


@pytest.fixture(scope="module")
def sine(robot):
    """A 1 Hz heave sine of 3 cycles about home (3 s at 1 kHz): PD+G lags it by ~3 mm RMS."""
    return Sine((robot.params.geometry.home_heave, 0.0, 0.0), "heave", 0.01, 1.0, cycles=3, fade=0.5)


# -- the twin's prediction against the loop process -----------------------------------------------
STALL = 0.005
"""A loop period longer than this [s] (a stall of the not-real-time loop on a loaded machine) spoils
the comparison: the loop runs the trajectory again (up to 4 runs; the least disturbed one is compared)."""
TOLERANCE = 0.03
"""Relative agreement of RMS error, max |e| and peak volts (what the twin leaves out: see the test)."""


def _loop_run(client, sine) -> np.ndarray:
    """The loop's records of one run of ``sine`` (from ready at home, back to ready)."""
    reader = client.reader("latest")
    reply = client.run_trajectory(sine, "twin comparison")
    assert reply.accepted, reply
    client.wait_state("running", 10)
    client.wait_state("ready", 30)
    time.sleep(0.05)
    return reader.drain()


def test_twin_predicts_the_loop_process_run_of_pd_g(robot, sine):
    """PD+G follows the sine in the loop process (sim backend, not real-time) and on the twin from
    the same start: their error figures agree within 3 %.

    The twin builds the loop's sim backend (same plant options and seed, same law, gains and
    period, the same supervisor and control path), so what differs is what it leaves out: the
    wall clock. The loop integrates the plant over each period it measured (jitter, ~0.1 ms at
    p99 here, more when the machine is loaded), plays the reference by elapsed time (a late period
    skips a sample), and starts the trajectory wherever in a period the command arrived; it also
    leaves RUNNING up to a few periods earlier. Measured here: RMS and max |e| within 0.3 % and
    1 %, peak volts within 0.1 %, so 3 % leaves room for a loaded machine while a 5 kg payload the
    model does not know (checked below) moves the prediction far outside it. Σe (a signed sum of
    +/- millimetres) is compared as the mean error against the RMS: within 2 % of it.
    """
    from server.bench.loop import ready_at_home
    from server.control.link.client import LoopClient
    from server.control.link.options import LoopOptions

    client = LoopClient.start(LoopOptions(name=f"t_twin_{uuid.uuid4().hex[:8]}", controller="pd-g", realtime=False),
                              robot=robot)
    runs = []
    try:
        ready_at_home(client, parked=True)
        for _ in range(4):
            records = _loop_run(client, sine)
            runs.append((float(records[records["state"] == SafetyState.RUNNING.code]["period"].max()), records))
            if runs[-1][0] <= STALL:
                break
    finally:
        client.stop()
    longest, records = min(runs, key=lambda r: r[0])  # the run the wall clock disturbed least
    running = records[records["state"] == SafetyState.RUNNING.code]
    loop = error_figures(records)
    start = running["sliders"][0]  # where the platform rested when the trajectory began (PD+G's holding sag)
    job = TwinJob.from_trajectory(robot, sine, controller="pd-g", start=start, label="twin")
    twin = run_twin(job).errors
    why = f"loop {loop}, twin {twin}, longest loop period {longest * 1e3:.2f} ms in {len(runs)} run(s)"
    assert abs(loop.samples - twin.samples) <= 0.05 * twin.samples, why
    for name in ("rms", "max_abs"):
        assert np.allclose(getattr(twin, name), getattr(loop, name), rtol=TOLERANCE, atol=0), f"{name}: {why}"
    assert twin.peak_volts == pytest.approx(loop.peak_volts, rel=TOLERANCE), why
    mean_loop = np.array(loop.sum_error) / loop.samples
    mean_twin = np.array(twin.sum_error) / twin.samples
    assert np.all(np.abs(mean_twin - mean_loop) <= 0.02 * np.array(loop.rms)), why
    # the check can fail: a plant the model does not match is predicted outside the tolerance
    heavy = run_twin(job.replace(mismatch=Mismatch(payload_kg=5.0))).errors
    mean_heavy = np.array(heavy.sum_error) / heavy.samples
    assert np.all(np.abs(mean_heavy - mean_loop) > 0.2 * np.array(loop.rms))


# -- the Dask engine ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def engine():
    with TwinEngine(workers=2, cpus=sorted(os.sched_getaffinity(0))) as e:
        yield e


@pytest.fixture(scope="module")
def jobs(robot):
    short = Sine((robot.params.geometry.home_heave, 0.0, 0.0), "heave", 0.01, 1.0, cycles=1, fade=0.25)
    base = TwinJob.from_trajectory(robot, short, controller="pd-g", label="j0", keep_records=False)
    return [base.replace(gains={"kp": kp}, label=f"j{k}") for k, kp in enumerate((1e4, 2e4, 3e4, 4e4))]


def test_local_cluster_is_two_worker_processes_on_the_loopback_without_a_dashboard(engine):
    info = engine.client.scheduler_info()
    assert engine.workers == 2 and engine.local
    assert engine.address.startswith("tcp://127.0.0.1:")
    assert all(addr.startswith("tcp://127.0.0.1:") for addr in info["workers"])
    assert all(w.get("nthreads") == 1 for w in info["workers"].values())
    pids = engine.client.run(os.getpid)
    assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()
    import psutil  # a dependency of distributed

    listening = [c.laddr.ip for pid in [os.getpid(), *pids.values()]
                 for c in psutil.Process(pid).net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
    assert listening and set(listening) == {"127.0.0.1"}  # scheduler, nannies, workers: loopback only


def test_workers_are_pinned_to_the_engine_cpus(robot):
    """A one-CPU engine: its worker process's threads run on that CPU only (plugin and task start)."""
    cpu = min(os.sched_getaffinity(0))
    with TwinEngine(workers=1, cpus=[cpu]) as one:
        affinity = one.client.run(lambda: sorted(os.sched_getaffinity(0)))
        assert list(affinity.values()) == [[cpu]]


def test_engine_map_gives_the_in_process_results_in_order(engine, jobs):
    """Same job, same figures, wherever it runs (the twin is deterministic); progress counts up."""
    seen: list[tuple[int, int]] = []
    remote = engine.map(jobs, progress=lambda d, t: seen.append((d, t)))
    assert [r.job_label for r in remote] == [j.label for j in jobs]
    for job, r in zip(jobs, remote, strict=True):
        assert r.errors == run_twin(job).errors
    assert seen[0] == (0, 4) and seen[-1] == (4, 4) and len(seen) == 5
    one_at_a_time = engine.map(jobs, window=1)  # the next job sent as one finishes
    assert [r.errors for r in one_at_a_time] == [r.errors for r in remote]


def test_a_job_error_comes_back_as_its_prs3_error_with_the_label(engine, jobs):
    with pytest.raises(InvalidGain, match=r"twin job 'bad': .*gain 'kp' \[N/m\] = -1 at joint 1 must be > 0"):
        engine.run(jobs[0].replace(gains={"kp": -1.0}, label="bad"))
    assert engine.run(jobs[0]).errors == run_twin(jobs[0]).errors  # the worker is fine afterwards


def test_a_scheduler_address_runs_the_same_code_path(jobs):
    """A LocalCluster started here and passed by address (as a remote scheduler would be): a sweep
    runs on it and ranks as in this process."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster, \
            TwinEngine(address=cluster.scheduler_address) as remote:
        assert not remote.local and remote.workers == 1
        spec = SweepSpec("pd-g", jobs[0], grid={"kp": [1.5e4, 4e4]})
        result = run_sweep(remote, spec)
    assert result.best.swept == {"kp": 4e4} and {r.label for r in result.rows} == {"defaults", "c0001", "c0002"}
    assert result.best.errors == run_twin(jobs[0].replace(gains={"kp": 4e4})).errors


def test_an_address_that_does_not_answer_is_a_config_error():
    from server.errors import ConfigError

    with pytest.raises(ConfigError, match=r"scheduler 'tcp://127.0.0.1:9' does not answer within 2 s"):
        TwinEngine(address="tcp://127.0.0.1:9", timeout=2.0)


# -- the commands -------------------------------------------------------------------------------------------
def test_twin_run_cli_prints_the_prediction(capsys):
    assert cli(["twin", "run", "--controller", "pd-g", "--sine", "heave", "0.01", "1", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["controller"] == "pd-g" and out["errors"]["samples"] == 1001 and out["violations"] == []
    assert 0.0 < out["rms_m"] < 0.01 and out["speed"] > 0
    assert cli(["twin", "run", "--controller", "pd-g", "--to", "0.46", "2", "-1", "1"]) == 0
    text = capsys.readouterr().out
    assert "RMS sqrt(sum e^2 / n)" in text and "limits hit: none" in text


@pytest.mark.parametrize("argv,words", [
    (["twin", "run", "--controller", "pd-g", "--gain", "kp=-5"], r"gain 'kp' \[N/m\] = -5 at joint 1 must be > 0"),
    (["twin", "run", "--controller", "pd-g", "--sine", "yaw", "1", "1", "1"], "--sine AXIS 'yaw'"),
    (["twin", "run", "--controller", "pd-g", "--sine", "roll", "1", "0", "1"], r"--sine FREQ = 0 \[Hz\]"),
    (["twin", "sweep", "--controller", "pd-g", "--grid", "kd=1e3,1e5", "--no-save"],
     r"grid kd = 100000 refused: .*\[N\*s/m\].*largest stable value"),
    (["twin", "sweep", "--controller", "pd-g", "--random", "kp=5:1", "--no-save"], "0 < low < high"),
])
def test_twin_cli_refuses_bad_arguments_before_any_work(capsys, argv, words):
    assert cli(argv) == 2
    assert re.search(words, capsys.readouterr().err)


def test_twin_sweep_cli_saves_into_the_catalog(tmp_path, capsys):
    from server.runs.catalog import Catalog

    argv = ["twin", "sweep", "--controller", "pd-g", "--grid", "kp=1.5e4,5e4", "--sine", "heave", "0.01", "1", "1",
            "--workers", "1", "--data-dir", str(tmp_path), "--json"]
    assert cli(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["jobs"] == 3 and out["best"]["swept"] == {"kp": 5e4} and out["improvement"] > 1.0
    with Catalog(tmp_path) as catalog:
        entry = catalog.get(out["saved"]["best_run"])
        assert entry.kind == "twin" and out["saved"]["sweep"] in entry.tags
