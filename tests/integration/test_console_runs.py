"""The console's runs, replay and twin endpoints (server/console/runs_api.py, replay.py, twin_api.py).

The pure parts (the replay clock, the min/max decimation) run without a loop; the API tests
share one console on the virtual robot (not real-time) whose catalog is seeded with
synthetic runs of known figures (tests/_console_runs.py). Run under ``flock /tmp/prs3-rt.lock``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any
from uuid import uuid4

import numpy as np
import pytest
from pydantic import TypeAdapter
from websockets.sync.client import connect

from server.console import ConsoleConfig, ConsoleRuntime, models
from server.console.replay import ReplayClock, ReplayManager
from server.console.runs_api import decimate_minmax
from server.control.safety.supervisor import SafetyState
from tests._console_runs import add_run, synthetic_records
from tests.integration.test_console_api import call, to_ready

SINE = {"kind": "sine", "axis": "heave", "amplitude": 0.004, "frequency_hz": 1.0, "cycles": 1}


# -- without a loop ---------------------------------------------------------------------------------
class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_replay_clock_2s_run_at_2x_ends_after_1s_of_clock() -> None:
    """A 2 s run played at 2× is at 1 s after 0.5 s of clock and ends after exactly 1 s of it."""
    clock = FakeClock()
    c = ReplayClock(2.0, speed=2.0, clock=clock)
    c.play()
    clock.now += 0.5
    t, state, played = c.snapshot()
    assert (t, state, played) == (1.0, "playing", 0.5)
    clock.now += 0.75  # past the end: it stops at the end, the clock time it took is computed
    t, state, played = c.snapshot()
    assert (t, state) == (2.0, "ended") and played == pytest.approx(1.0, abs=1e-12)


def test_replay_clock_pause_seek_speed() -> None:
    """Pause holds the position; seek moves it and restarts played_s; a speed change keeps the position."""
    clock = FakeClock()
    c = ReplayClock(10.0, clock=clock)
    c.play(0.5)
    clock.now += 2.0
    c.pause()
    clock.now += 5.0
    assert c.snapshot() == (1.0, "paused", 2.0)
    c.seek(4.0)
    c.play()
    clock.now += 1.0
    c.set_speed(10.0)
    clock.now += 0.1
    t, state, played = c.snapshot()
    assert t == pytest.approx(4.0 + 0.5 + 1.0) and state == "playing" and played == pytest.approx(1.1)
    c.seek(-3.0)
    assert c.position() == 0.0
    c.seek(99.0)
    assert c.snapshot()[:2] == (10.0, "ended")
    with pytest.raises(ValueError, match=r"speed \[× real time\] must be in \[0.1, 10\]"):
        c.set_speed(20.0)


def test_replay_manager_sample_and_hold_and_frames() -> None:
    """The replay robot shows the sample at or before the clock; frames at most while playing, one on stop."""
    clock = FakeClock()
    m = ReplayManager(clock=clock)
    rec = synthetic_records(1.0)
    m.load("r-1", rec, speed=1.0)
    clock.now += 0.5005
    shown = m.scene_pose()
    assert shown is not None and shown.key == ("r-1", 500)
    assert shown.pose == tuple(rec["pose"][500]) and shown.pose_ref == tuple(rec["pose_ref"][500])
    assert m.stream_frame()["t_s"] == pytest.approx(0.5005)
    m.pause()
    assert m.stream_frame()["state"] == "paused"
    assert m.stream_frame() is None  # unchanged and paused: not again within a second
    m.stop()
    assert m.scene_pose() is None
    assert m.stream_frame()["state"] == "stopped"
    assert m.stream_frame() is None


def test_minmax_decimation_keeps_every_peak() -> None:
    """At most 2000 points, every series' extremes kept, times in order."""
    rng = np.random.default_rng(3)
    n = 20_011
    t = np.arange(n) * 1e-3
    v = rng.standard_normal((n, 3))
    v[12_345, 2] = 40.0
    v[777, 0] = -40.0
    v[100:900, 1] = np.nan
    t_out, out = decimate_minmax(t, {"v": v, "s": v[:, 0]}, 2000)
    assert len(t_out) <= 2000 and np.all(np.diff(t_out) >= 0)
    np.testing.assert_array_equal(np.nanmax(out["v"], axis=0), np.nanmax(v, axis=0))
    np.testing.assert_array_equal(np.nanmin(out["v"], axis=0), np.nanmin(v, axis=0))
    assert np.nanmin(out["s"]) == -40.0
    _, short = decimate_minmax(t[:50], {"v": v[:50]}, 2000)
    np.testing.assert_array_equal(short["v"], v[:50])


# -- one console ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A console on the virtual robot recording its motions; the catalog also holds seeded runs."""
    base = tmp_path_factory.mktemp("console-runs")
    config = ConsoleConfig(port=0, loop_name=f"t_runs_{uuid4().hex[:6]}", realtime=False,
                           token_file=str(base / "token"), data_dir=str(base / "data"), lease_timeout=30.0,
                           park_timeout=3.0)
    runtime = ConsoleRuntime(config, scene=False)
    try:
        runtime.wait_ready(180)
        yield runtime
    finally:
        runtime.close()


def catalog_of(console: ConsoleRuntime) -> Any:
    """The catalog the console records into and reads."""
    return console.service.catalog_db


@pytest.fixture(scope="module")
def seeded(console: ConsoleRuntime) -> dict[str, Any]:
    """Three runs: pd-g tagged 'good', pid with twice the error, pd-g stopped (an hour earlier)."""
    cat = catalog_of(console)
    now = time.time()
    return {"good": add_run(cat, tags=("good", "lab"), started=now - 60),
            "pid": add_run(cat, controller="pid", error=2e-3, started=now - 30, seed=1),
            "stopped": add_run(cat, outcome="stopped", started=now - 3600, seed=2, trajectory="console point")}


def test_list_and_filter(console: ConsoleRuntime, seeded: dict[str, Any]) -> None:
    """The list is newest first; each filter narrows it; a bad outcome is 422 naming the choices."""
    code, body = call(console, "GET", "/api/runs", token=None)
    assert code == 200
    ids = [r["id"] for r in body["runs"] if r["id"] in {e.id for e in seeded.values()}]
    assert ids == [seeded["pid"].id, seeded["good"].id, seeded["stopped"].id]  # newest first
    for query, want in (("controller=pid", {"pid"}), ("tag=good", {"good"}), ("outcome=stopped", {"stopped"}),
                        ("text=console%20point", {"stopped"})):
        code, body = call(console, "GET", f"/api/runs?{query}", token=None)
        assert code == 200, body
        assert {r["id"] for r in body["runs"]} == {seeded[k].id for k in want}, query
    code, body = call(console, "GET", f"/api/runs?since={time.time() - 600}&kind=motion", token=None)
    got = {r["id"] for r in body["runs"]}
    assert {seeded["good"].id, seeded["pid"].id} <= got and seeded["stopped"].id not in got
    code, body = call(console, "GET", "/api/runs?outcome=bogus", token=None)
    assert code == 422 and "finished" in json.dumps(body)


def test_show_run_traces_and_figures(console: ConsoleRuntime, seeded: dict[str, Any]) -> None:
    """One run: the entry, its figures, traces of at most 2000 points that keep the volts spike."""
    entry = seeded["good"]
    code, body = call(console, "GET", f"/api/runs/{entry.id}", token=None)
    assert code == 200
    tr = body["traces"]
    assert tr["samples"] == 2001 and tr["points"] <= 2000 and len(tr["t_s"]) == tr["points"]
    assert tr["t_s"][0] == 0.0 and tr["t_s"][-1] == pytest.approx(2.0)
    assert max(tr["volts"][1]) == 7.5  # the one-sample spike survives the decimation
    assert body["errors"]["rms"] == pytest.approx(list(entry.errors.rms), rel=1e-12)
    assert body["trajectory_start_s"] == pytest.approx(0.2, abs=1e-9)
    # against the samples themselves: the RMS of e = sliders - slider_ref over the running samples
    rec = synthetic_records()
    running = rec["state"] == SafetyState.RUNNING.code
    e = (rec["sliders"] - rec["slider_ref"])[running]
    assert body["errors"]["rms"] == pytest.approx(np.sqrt(np.mean(e ** 2, axis=0)).tolist(), rel=1e-9)
    assert body["errors"]["max_abs"] == pytest.approx(np.max(np.abs(e), axis=0).tolist(), rel=1e-9)
    code, body = call(console, "GET", "/api/runs/r-00000000-000000-none", token=None)
    assert code == 404 and "r-00000000-000000-none" in body["detail"]


def test_export_round_trips(console: ConsoleRuntime, seeded: dict[str, Any], tmp_path: Path) -> None:
    """The CSV and Parquet downloads read back to the run's samples bit for bit."""
    import urllib.request

    from server.runs import read_run
    from server.runs.export import read_csv_run

    entry = seeded["good"]
    original = read_run(entry.path).records
    for fmt, reader in (("csv", read_csv_run), ("parquet", read_run)):
        url = f"{console.url.rstrip('/')}/api/runs/{entry.id}/export?format={fmt}"
        with urllib.request.urlopen(url, timeout=20) as resp:
            assert resp.status == 200
            assert f'filename="{entry.id}.{fmt}"' in resp.headers["content-disposition"]
            path = tmp_path / f"x.{fmt}"
            path.write_bytes(resp.read())
        back = reader(path).records
        assert back.dtype == original.dtype and back.tobytes() == original.tobytes(), fmt
    code, _ = call(console, "GET", f"/api/runs/{entry.id}/export?format=xlsx", token=None)
    assert code == 422


def test_patch_and_delete_need_the_token(console: ConsoleRuntime, seeded: dict[str, Any]) -> None:
    """PATCH and DELETE: 401 without the token, 403 with a wrong one; with it they change the catalog."""
    cat = catalog_of(console)
    victim = add_run(cat, seed=9)
    for method, path, body in (("PATCH", f"/api/runs/{victim.id}", {"note": "x"}),
                               ("DELETE", f"/api/runs/{victim.id}", None)):
        assert call(console, method, path, body, token=None)[0] == 401
        assert call(console, method, path, body, token="wrong")[0] == 403
    code, body = call(console, "PATCH", f"/api/runs/{victim.id}", {"tags": ["a", "b"], "note": "kept", "pinned": True})
    assert code == 200 and body["tags"] == ["a", "b"] and body["note"] == "kept" and body["pinned"] is True
    assert call(console, "PATCH", f"/api/runs/{victim.id}", {"pinned": "yes"})[0] == 422
    code, body = call(console, "DELETE", f"/api/runs/{victim.id}")
    assert code == 200 and body == {"deleted": victim.id}
    assert not Path(victim.path).exists()
    assert call(console, "GET", f"/api/runs/{victim.id}", token=None)[0] == 404


def test_compare_aligns_at_the_trajectory_start(console: ConsoleRuntime, seeded: dict[str, Any]) -> None:
    """Two runs: traces from their trajectory start (the 0.2 s pre-roll negative), their tables side by side."""
    a, b = seeded["good"], seeded["pid"]
    code, body = call(console, "GET", f"/api/runs/compare?ids={a.id},{b.id}", token=None)
    assert code == 200, body
    assert [t["id"] for t in body["traces"]] == [a.id, b.id]
    for tr in body["traces"]:
        assert tr["t_s"][0] == pytest.approx(-0.2, abs=1e-9) and tr["t_s"][-1] == pytest.approx(1.8, abs=1e-9)
    rms = {t["id"]: t["errors"]["rms"][0] for t in body["tables"]}
    assert rms[b.id] == pytest.approx(2 * rms[a.id], rel=1e-9)
    row = next(r for r in body["rows"] if r["figure"] == "rms" and r["joint"] == "s1")
    assert row["values"] == pytest.approx([1e3 * rms[a.id], 1e3 * rms[b.id]])
    assert a.id in body["table_text"] and b.id in body["table_text"]
    assert call(console, "GET", f"/api/runs/compare?ids={a.id}", token=None)[0] == 422
    assert call(console, "GET", f"/api/runs/compare?ids={a.id},r-nope", token=None)[0] == 404


def test_replay_through_the_api_and_the_stream(console: ConsoleRuntime, seeded: dict[str, Any]) -> None:
    """A 2 s run replayed at 2×: the stream's replay frames follow it; it ends after 1 s of the replay clock."""
    entry = seeded["good"]
    assert call(console, "POST", "/api/replay", {"id": entry.id, "speed": 2.0}, token=None)[0] == 401
    assert call(console, "POST", "/api/replay", {"id": entry.id, "speed": 11.0})[0] == 422
    ws_url = "ws" + console.url.rstrip("/")[len("http"):] + "/api/stream"
    with connect(ws_url, open_timeout=10) as ws:
        code, body = call(console, "POST", "/api/replay", {"id": entry.id, "speed": 2.0, "t_s": 0.0})
        assert code == 200 and body["state"] == "playing" and body["duration_s"] == pytest.approx(2.0)
        frames: list[dict[str, Any]] = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            frame = json.loads(ws.recv(timeout=10))
            if frame["type"] == "replay":
                frames.append(frame)
                if frame["state"] == "ended":
                    break
    assert frames and frames[-1]["state"] == "ended", frames[-3:]
    assert frames[-1]["t_s"] == pytest.approx(2.0) and frames[-1]["played_s"] == pytest.approx(1.0, abs=1e-9)
    positions = [f["t_s"] for f in frames]
    assert positions == sorted(positions) and len({round(p, 3) for p in positions}) >= 3
    code, body = call(console, "POST", "/api/replay/seek", {"t_s": 0.5})
    assert code == 200 and body["t_s"] == pytest.approx(0.5) and body["state"] == "paused"
    assert call(console, "POST", "/api/replay/stop", {})[1]["state"] == "stopped"
    assert call(console, "POST", "/api/replay/play", {})[0] == 404


def wait_run(console: ConsoleRuntime, key: str, timeout: float = 30.0) -> dict[str, Any]:
    """The recorded run of trajectory ``key`` once it is closed."""
    deadline = time.monotonic() + timeout
    while True:
        code, body = call(console, "GET", f"/api/runs?trajectory_key={key}", token=None)
        assert code == 200
        done = [r for r in body["runs"] if r["outcome"] != "recording"]
        if done:
            return done[0]
        assert time.monotonic() < deadline, f"no closed run of trajectory {key} within {timeout:g} s"
        time.sleep(0.2)


def test_twin_predicts_figures_beside_the_last_real_run(console: ConsoleRuntime) -> None:
    """The sine runs for real (recorded); POST /api/twin runs it on the twin; GET gives the twin's figures
    beside that real run (found by the trajectory key)."""
    to_ready(console)
    request = TypeAdapter(models.TrajectoryRequest).validate_python(SINE)
    key = models.trajectory_key(request)
    code, body = call(console, "POST", "/api/trajectory", SINE)
    assert code == 200, body
    real = wait_run(console, key)
    assert real["outcome"] == "finished" and real["kind"] == "motion" and real["errors"] is not None
    assert call(console, "POST", "/api/twin", {"trajectory": SINE}, token=None)[0] == 401
    code, body = call(console, "POST", "/api/twin", {"trajectory": SINE, "controller": "no-such-law"})
    assert code == 422 and "no-such-law" in json.dumps(body)
    code, body = call(console, "POST", "/api/twin", {"trajectory": SINE, "controller": "pd-g",
                                                     "gains": {"kp": 20000.0}})
    assert code == 200, body
    assert body["trajectory_key"] == key
    job = body["job"]
    deadline = time.monotonic() + 240
    while True:
        code, state = call(console, "GET", f"/api/twin/{job}", token=None)
        assert code == 200
        if state["state"] in ("done", "failed"):
            break
        assert time.monotonic() < deadline, state
        time.sleep(0.5)
    assert state["state"] == "done", state["error"]
    result = state["result"]
    assert result["controller"] == "pd-g" and result["gains"]["kp"] == [20000.0] * 3
    rms = result["errors"]["rms"]
    assert len(rms) == 3 and all(0.0 < v < 5e-3 for v in rms), rms
    assert result["peak_volts"] > 0.0 and result["saturated_s"] >= 0.0 and isinstance(result["violations"], list)
    assert result["sim_s"] == pytest.approx(1.0, abs=0.05)
    assert state["last_real"]["id"] == real["id"]
    # the twin and the real (virtual) robot ran the same trajectory with pd-g: same order of error
    real_rms = max(real["errors"]["rms"])
    assert max(rms) < 10 * real_rms + 1e-4 and real_rms < 10 * max(rms) + 1e-4, (rms, real["errors"]["rms"])


def test_sweep_ranks_its_rows(console: ConsoleRuntime) -> None:
    """POST /api/sweeps: a 2-value grid of kp on the twin; progress to done, rows ranked by the objective."""
    body = {"controller": "pd-g", "trajectory": SINE, "grid": {"kp": [8000.0, 30000.0]}, "objective": "rms"}
    assert call(console, "POST", "/api/sweeps", body, token=None)[0] == 401
    code, bad = call(console, "POST", "/api/sweeps", {**body, "grid": {"kp": [-1.0]}})
    assert code == 422 and "kp" in json.dumps(bad)
    code, answer = call(console, "POST", "/api/sweeps", body)
    assert code == 200, answer
    sweep = answer["sweep"]
    deadline = time.monotonic() + 240
    while True:
        code, state = call(console, "GET", f"/api/sweeps/{sweep}", token=None)
        assert code == 200
        if state["state"] in ("done", "failed"):
            break
        assert time.monotonic() < deadline, state
        time.sleep(0.5)
    assert state["state"] == "done", state["error"]
    assert state["done"] == state["total"] > 0
    rows = state["result"]["rows"]
    assert {r["label"] for r in rows} >= {"defaults"} and len(rows) == 3
    values = [r["value"] for r in rows if not r["violations"]]
    assert values == sorted(values)
    assert state["result"]["best"]["rank"] == 1
    assert call(console, "GET", "/api/sweeps/s-nope", token=None)[0] == 404
