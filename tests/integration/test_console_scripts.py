"""The console's motion-script endpoints (server/console/scripts_api.py) on a real console.

One console on the virtual robot (not real-time, recording its motions) for the module, with
the scripts that ship with prs3 (server/scripts/examples) and one user script in its data
directory. Run under ``flock /tmp/prs3-rt.lock``.
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path
from typing import Any
from uuid import uuid4

import pytest

from server.console import ConsoleConfig, ConsoleRuntime
from tests.integration.test_console_api import call, to_ready, wait_state

RUN_SCRIPT = "lane change"
"""The shipped script run to its end (one of the shortest)."""
USER_SCRIPT = """name = "my hold"
application = "ankle"
description = "a user's script in <data dir>/scripts"

[parameters]
foot = "right"

[[segments]]
type = "hold"
hold_s = 0.5
"""


def ending_at_roll(text: str, roll_deg: float) -> str:
    """A script's TOML text with its ``[end]`` table (if any) replaced by an end pose at ``roll_deg``."""
    body = re.sub(r"(?ms)^\[end\]\s*$.*?(?=^\[|\Z)", "", text)
    return body.rstrip() + f"\n\n[end]\nheave_m = 0.45\nroll_deg = {roll_deg}\npitch_deg = 0.0\n"


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A console on the virtual robot recording its motions, ready at the home pose."""
    base = tmp_path_factory.mktemp("console-scripts")
    (base / "data" / "scripts").mkdir(parents=True)
    (base / "data" / "scripts" / "my_hold.toml").write_text(USER_SCRIPT, encoding="utf-8")
    config = ConsoleConfig(port=0, loop_name=f"t_scripts_{uuid4().hex[:6]}", realtime=False,
                           token_file=str(base / "token"), data_dir=str(base / "data"), lease_timeout=30.0,
                           park_timeout=3.0, test_hooks=True)
    runtime = ConsoleRuntime(config, scene=False)
    try:
        runtime.wait_ready(180)
        to_ready(runtime)
        yield runtime
    finally:
        runtime.close()


@pytest.fixture(scope="module")
def listed(console: ConsoleRuntime) -> list[dict[str, Any]]:
    code, body = call(console, "GET", "/api/scripts", token=None)
    assert code == 200, body
    return body["scripts"]


def by_name(listed: list[dict[str, Any]], name: str) -> dict[str, Any]:
    return next(s for s in listed if s["name"] == name)


def progress(console: ConsoleRuntime) -> dict[str, Any]:
    code, body = call(console, "GET", "/api/scripts/progress", token=None)
    assert code == 200, body
    return body


def test_list_has_the_shipped_and_the_users_scripts(console: ConsoleRuntime, listed: list[dict[str, Any]]) -> None:
    """Public; every shipped example (its file in server/scripts/examples) and the data directory's
    script, each with name, application, path and description."""
    from server.scripts.script import EXAMPLES_DIR

    shipped = sorted(EXAMPLES_DIR.glob("*.toml"))
    assert len(shipped) >= 9  # five driving and four ankle examples (issue 12)
    paths = {Path(s["path"]).resolve() for s in listed}
    assert {p.resolve() for p in shipped} <= paths
    mine = by_name(listed, "my hold")
    assert mine["application"] == "ankle" and Path(mine["path"]).name == "my_hold.toml"
    assert mine["description"].startswith("a user's script")
    assert {s["application"] for s in listed} >= {"driving", "ankle"}
    for s in listed:
        assert set(s) >= {"name", "application", "path", "description"} and s["name"]


def test_preview_of_a_listed_script(console: ConsoleRuntime, listed: list[dict[str, Any]]) -> None:
    """Preview by name: the contract's keys, ≤ 600 samples starting at the present reference pose,
    in the workspace and within the limits."""
    code, pv = call(console, "POST", "/api/scripts/preview", {"name": "my hold"}, client="viewer-with-token")
    assert code == 200, pv
    assert set(pv) >= {"ok", "duration_s", "t_s", "heave_m", "roll_deg", "pitch_deg", "violations", "segments",
                       "peak_slider_speed_mps", "peak_slider_accel_mps2", "start_pose"}
    assert pv["ok"] is True and pv["violations"] == []
    assert pv["name"] == "my hold" and pv["application"] == "ankle" and pv["start_from"] == "reference"
    n = len(pv["t_s"])
    assert 2 <= n <= 600 and len(pv["heave_m"]) == len(pv["roll_deg"]) == len(pv["pitch_deg"]) == n
    assert pv["t_s"][0] == 0.0 and pv["t_s"][-1] == pytest.approx(pv["duration_s"])
    start = pv["start_pose"]
    assert pv["heave_m"][0] == pytest.approx(start["heave_m"], abs=1e-9)
    assert pv["roll_deg"][0] == pytest.approx(start["roll_deg"], abs=1e-7)
    sample = console.service.latest_sample()
    assert start["heave_m"] == pytest.approx(sample.pose_ref[0], abs=1e-6)
    labels = [s["label"] for s in pv["segments"]]
    assert labels and all(isinstance(x, str) and x for x in labels)
    spans = [(s["t0_s"], s["t1_s"]) for s in pv["segments"]]
    assert all(a <= b for a, b in spans) and spans[-1][1] <= pv["duration_s"] + 1e-9


def test_preview_and_run_refuse_a_script_beyond_the_workspace(console: ConsoleRuntime,
                                                              listed: list[dict[str, Any]]) -> None:
    """An uploaded script ending at roll 60°: the preview lists the roll violation (time, value
    beyond the bound, unit); the run is 422 before any motion, naming the same time, axis and bound."""
    to_ready(console)
    text = ending_at_roll(USER_SCRIPT, 60.0)
    code, pv = call(console, "POST", "/api/scripts/preview", {"text": text, "filename": "too_far.toml"})
    assert code == 200, pv
    assert pv["ok"] is False
    roll = next(v for v in pv["violations"] if v["axis"] == "roll")
    bound = math.degrees(console.service.robot.params.workspace.roll_range[1])
    assert roll["bound"] == pytest.approx(bound) and roll["value"] > bound and roll["unit"] == "deg"
    assert f"{roll['t_s']:.6g} s" in roll["message"] and "roll" in roll["message"]
    before = console.service.latest_sample().index
    code, body = call(console, "POST", "/api/scripts/run", {"text": text, "filename": "too_far.toml"})
    assert code == 422, body
    detail = body["detail"][0]
    first = min(pv["violations"], key=lambda v: v["t_s"])
    assert detail["violation"]["axis"] == first["axis"] and detail["violation"]["t_s"] == pytest.approx(first["t_s"])
    assert "refused before motion" in detail["msg"] and f"{first['t_s']:.6g} s" in detail["msg"]
    assert console.service.latest_sample().index > before  # the loop runs on ...
    assert call(console, "GET", "/api/status")[1]["loop"]["state"] == "ready"  # ... and nothing moved
    assert progress(console)["script"] != "my hold" or progress(console)["state"] != "running"


def test_bad_script_is_422_naming_line_and_key(console: ConsoleRuntime) -> None:
    """A malformed upload: 422 with the script's line and key; a name nobody lists: 404; two sources: 422."""
    text = USER_SCRIPT.replace("hold_s = 0.5", "hold_s = \"long\"")
    code, body = call(console, "POST", "/api/scripts/preview", {"text": text})
    assert code == 422, body
    d = body["detail"][0]
    assert d["type"] == "script_error" and "hold_s" in d["key"] and d["line"] == 10, d
    assert "line 10" in d["msg"]
    code, body = call(console, "POST", "/api/scripts/preview", {"name": "no such script"})
    assert code == 404 and "my hold" in body["detail"]
    code, body = call(console, "POST", "/api/scripts/preview", {"name": "my hold", "text": USER_SCRIPT})
    assert code == 422 and "exactly one of name, path or text" in body["detail"][0]["msg"]
    code, body = call(console, "POST", "/api/scripts/preview", {"path": "/etc/passwd"})
    assert code == 404 and "not a listed script" in body["detail"]


def test_run_needs_token_and_lease(console: ConsoleRuntime) -> None:
    """Without the token 401, a wrong one 403, while another client holds the lease 409; preview
    needs the token only."""
    assert call(console, "POST", "/api/scripts/run", {"name": "my hold"}, token=None)[0] == 401
    assert call(console, "POST", "/api/scripts/run", {"name": "my hold"}, token="wrong")[0] == 403
    assert call(console, "POST", "/api/scripts/preview", {"name": "my hold"}, token=None)[0] == 401
    code, body = call(console, "POST", "/api/scripts/run", {"name": "my hold"}, client="someone-else")
    assert code == 409 and body["lease"]["holder"] == "test"
    assert call(console, "POST", "/api/scripts/run", {"name": "my hold", "force_limit_n": -1.0})[0] == 422


def test_run_a_shipped_script_to_its_end(console: ConsoleRuntime, listed: list[dict[str, Any]]) -> None:
    """A shipped script (the lane change, 24 s) runs from the present pose to its end: the progress
    advances through its segments to done (elapsed = duration), and the catalog has the run under
    its name and key."""
    to_ready(console)
    script = by_name(listed, RUN_SCRIPT)
    path = script["path"]
    code, pv = call(console, "POST", "/api/scripts/preview", {"path": path})
    assert code == 200 and pv["ok"], pv
    durations = {path: pv["duration_s"]}
    code, body = call(console, "POST", "/api/scripts/run", {"path": path})
    assert code == 200 and body["accepted"], body
    assert body["script"] == script["name"] and body["duration_s"] == pytest.approx(durations[path], rel=1e-9)
    seen: list[dict[str, Any]] = []
    deadline = time.monotonic() + durations[path] + 60.0
    while True:
        p = progress(console)
        seen.append(p)
        if p["state"] != "running":
            break
        assert time.monotonic() < deadline, p
        time.sleep(0.1)
    assert p["state"] == "done", {k: p[k] for k in ("state", "elapsed_s", "duration_s", "cause", "segment")}
    assert p["script"] == script["name"] and p["elapsed_s"] == pytest.approx(p["duration_s"]) and p["fraction"] == 1.0
    elapsed = [q["elapsed_s"] for q in seen]
    assert elapsed == sorted(elapsed) and len({round(e, 3) for e in elapsed}) >= 3  # it advanced
    labels = {q["segment"] for q in seen}
    assert labels <= {s["label"] for s in body["segments"]} and len(labels) >= 2
    wait_state(console, "ready")
    deadline = time.monotonic() + 30.0
    while True:
        code, runs = call(console, "GET", f"/api/runs?trajectory_key={body['trajectory_key']}", token=None)
        hit = [r for r in runs["runs"] if r["trajectory"].startswith(script["name"]) and r["outcome"] == "finished"]
        if hit:
            break
        assert time.monotonic() < deadline, runs
        time.sleep(0.2)
    assert hit[0]["kind"] == "motion"


def test_stop_ends_a_running_script(console: ConsoleRuntime) -> None:
    """POST /api/stop during a script: the progress says stopped before its end, the loop holds (ready)."""
    to_ready(console)
    long_hold = USER_SCRIPT.replace("hold_s = 0.5", "hold_s = 20.0")
    code, body = call(console, "POST", "/api/scripts/run", {"text": long_hold, "filename": "long_hold.toml"})
    assert code == 200, body
    deadline = time.monotonic() + 30.0
    while progress(console)["elapsed_s"] < 0.5:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert call(console, "POST", "/api/stop", {})[0] == 200
    deadline = time.monotonic() + 30.0
    while (p := progress(console))["state"] == "running":
        assert time.monotonic() < deadline, p
        time.sleep(0.05)
    assert p["state"] == "stopped" and p["elapsed_s"] < p["duration_s"] - 1.0, p
    assert p["cause"].startswith("ready")
    wait_state(console, "ready")


class _Handle:
    def __init__(self, api: _SceneApi) -> None:
        self.api = api

    def remove(self) -> None:
        self.api.removed += 1


class _SceneApi:
    """Records what a viser scene is asked to draw."""

    def __init__(self) -> None:
        self.added: list[tuple[str, Any, Any, dict[str, Any]]] = []
        self.removed = 0

    def add_line_segments(self, name: str, points: Any, colors: Any, **options: Any) -> _Handle:
        self.added.append((name, points, colors, options))
        return _Handle(self)


def test_preview_draws_the_joint_paths_in_the_3d_view(console: ConsoleRuntime, listed: list[dict[str, Any]]) -> None:
    """The preview draws the paths of the three spherical joints and of the mast tip (green; red when
    refused): each sample's joints form the platform's equilateral triangle about the previewed
    heave, the tip MAST platform radii along its normal; clearing removes them."""
    import numpy as np

    from server.console.scripts_api import MAST, PATH_NODE, ScriptSource, ScriptsService

    api = _SceneApi()
    scripts = ScriptsService(console.service, scene=type("Scene", (), {"server": type("S", (), {"scene": api})})())
    pv = scripts.preview(ScriptSource(path=by_name(listed, "inversion/eversion")["path"]))
    (name, points, colour, options), = api.added
    n = len(pv["t_s"])
    assert name == PATH_NODE and colour == (120, 220, 160) and options["thickness_units"] == "screen"
    assert points.shape == (4 * (n - 1), 2, 3)
    joints = np.stack([points[k::4, 0] for k in range(3)])   # (leg, sample, xyz)
    tip = points[3::4, 0]
    h = console.service.robot.geometry.platform_radius
    for a, b in ((0, 1), (1, 2), (2, 0)):   # the platform's equilateral triangle
        np.testing.assert_allclose(np.linalg.norm(joints[a] - joints[b], axis=1), h * math.sqrt(3.0), rtol=1e-9)
    centre = joints.mean(axis=0)
    np.testing.assert_allclose(centre[:, 2], pv["heave_m"][:-1], atol=1e-9)   # the origin at the heave
    mast = tip - centre   # MAST platform radii along the normal of the joints' plane
    np.testing.assert_allclose(np.linalg.norm(mast, axis=1), MAST * h, rtol=1e-9)
    for a, b in ((0, 1), (0, 2)):
        np.testing.assert_allclose(np.einsum("ij,ij->i", mast, joints[b] - joints[a]), 0.0, atol=1e-12)
    roll = np.radians(pv["roll_deg"][:-1])
    tilt = np.arccos(np.clip(mast[:, 2] / (MAST * h), -1.0, 1.0))
    assert np.ptp(roll) > math.radians(5.0) and np.max(tilt) > math.radians(5.0)  # the path moves
    scripts.preview(ScriptSource(text=ending_at_roll(USER_SCRIPT, 60.0)))
    assert api.added[-1][2] == (220, 60, 60) and api.removed == 1
    scripts.show_path(None)
    assert api.removed == 2 and len(api.added) == 2


def test_force_limit_goes_to_the_loop(console: ConsoleRuntime) -> None:
    """A script run with force_limit_n: accepted with the limit, reported in the progress; with no
    disturbance on the virtual robot the guard does not trip and the script ends done."""
    to_ready(console)
    code, body = call(console, "POST", "/api/scripts/run", {"name": "my hold", "force_limit_n": 2000.0})
    assert code == 200 and body["force_limit_n"] == 2000.0, body
    deadline = time.monotonic() + 30.0
    while (p := progress(console))["state"] == "running":
        assert time.monotonic() < deadline, p
        time.sleep(0.05)
    assert p["state"] == "done" and p["force_limit_n"] == 2000.0, p
    assert call(console, "POST", "/api/scripts/run", {"name": "my hold", "force_limit_n": 2e4})[0] == 422


# -- live UDP telemetry (server/console/live_api.py) ---------------------------------------------
def _live(console: ConsoleRuntime) -> dict[str, Any]:
    code, body = call(console, "GET", "/api/live", token=None)
    assert code == 200, body
    return body


def test_live_telemetry_cues_braking_then_fades_and_parks_when_it_stops(console: ConsoleRuntime) -> None:
    """UDP datagrams of a braking car (a_x = −3 m/s², JSON and binary, 100 Hz, 2.5 s) tilt the
    platform front down (pitch > 0, README Conventions); a malformed datagram is counted, not
    played; when the datagrams stop the console stops streaming and the loop's stream goes
    stale, fades to neutral and parks (the stream-stops-then-park path, end to end)."""
    import socket

    from server.scripts.telemetry import TelemetrySample
    from server.scripts.udp import encode_binary, encode_json

    to_ready(console)
    assert call(console, "POST", "/api/live", {"port": 0}, token=None)[0] == 401
    code, body = call(console, "POST", "/api/live", {"port": 0, "silence_s": 0.5, "timeout_s": 0.3, "fade_s": 1.0})
    assert code == 200, body
    port = body["port"]
    assert port > 0 and body["state"] == "streaming"
    assert call(console, "POST", "/api/live", {"port": 0})[0] == 409  # one session at a time
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pitch = []
    try:
        t0 = time.monotonic()
        k = 0
        sock.sendto(b"{not json", ("127.0.0.1", port))
        while time.monotonic() - t0 < 2.5:
            sample = TelemetrySample.of(k * 0.01, (-3.0, 0.0, 0.0))
            sock.sendto(encode_json(sample) if k % 2 else encode_binary(sample), ("127.0.0.1", port))
            k += 1
            pitch.append(console.service.latest_sample().pose_ref[2])
            time.sleep(0.01)
    finally:
        sock.close()
    live = _live(console)
    assert live["datagrams"] >= 100 and live["malformed"] == 1 and "json" in live["last_malformed"].lower()
    assert live["poses_sent"] > 50 and live["stream"]["samples"] > 50
    assert max(pitch) > math.radians(1.0), f"braking must pitch the front down: max pitch {max(pitch):.4g} rad"
    assert min(pitch) > -math.radians(0.2)
    deadline = time.monotonic() + 20.0
    while True:
        live = _live(console)
        if live["stream"]["phase"] in ("parking", "done") and console.service.loop_status().state.value in (
                "parking", "idle"):
            break
        assert time.monotonic() < deadline, live
        time.sleep(0.1)
    assert live["state"] == "silent" and "no telemetry" in live["reason"]
    assert live["stream"]["stale"] is True
    halt = call(console, "POST", "/api/estop", {"reason": "test: the park is a slow move (~30 s), cut short"})
    assert halt[0] == 200, halt
    wait_state(console, "estop")
    to_ready(console)


# -- ankle scripts: therapy visits and the active-assisted session -------------------------------
def _patient(console: ConsoleRuntime, patient_id: str, foot: str, **limits: float) -> Any:
    """A patient stored in the console's data directory (no visits yet)."""
    from server.scripts.ankle import RangeOfMotion
    from server.scripts.patients import PatientProfile, PatientStore

    store = PatientStore(console.service.config.data_path)
    rom = RangeOfMotion(dorsi_deg=10.0, plantar_deg=10.0, inversion_deg=6.0, eversion_deg=6.0)
    store.save(PatientProfile(patient_id, patient_id, foot, rom, **limits),  # type: ignore[arg-type]
               robot=console.service.robot)
    return store


def _until_visit(console: ConsoleRuntime, timeout: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while (p := progress(console))["state"] == "running" or p["visit_state"] == "pending":
        assert time.monotonic() < deadline, p
        time.sleep(0.1)
    return p


def test_an_ankle_script_naming_a_patient_adds_one_visit(console: ConsoleRuntime) -> None:
    """A passive dorsi/plantarflexion script (±5°, held 0.3 s at each end, two repetitions) run to done from
    the console: the progress shows its therapy log and visit 1, and the patient has exactly that one
    visit, with both repetitions and the range reached from the measured pose (5° each way, within the
    tracking error)."""
    patient = f"pv{uuid4().hex[:6]}"
    store = _patient(console, patient, "right", max_speed_dps=30.0, force_threshold_n=120.0)
    text = f"""name = "console visit"
application = "ankle"

[parameters]
foot = "right"
patient = "{patient}"

[[segments]]
type = "dorsi_plantar"
dorsi_deg = 5.0
plantar_deg = 5.0
speed_dps = 20.0
hold_s = 0.3
repetitions = 2
"""
    to_ready(console)
    code, body = call(console, "POST", "/api/scripts/run", {"text": text, "filename": "visit.toml"})
    assert code == 200 and body["mode"] == "passive" and body["force_limit_n"] == 120.0, body
    p = _until_visit(console)
    assert p["state"] == "done" and p["visit_state"] == "recorded", p
    assert p["visit"] == 1 and p["visit_error"] == ""
    visits = store.visits(patient)
    assert len(visits) == 1
    log = visits[0]
    assert log.exercise == "console visit" and log.repetitions_done == log.repetitions_planned == 2
    for direction in ("dorsiflexion", "plantarflexion"):  # the measured pose: ~0.7 deg short of the reference
        assert 4.0 < log.range_reached_deg[direction] < 5.3, log  # (the default law against static friction)
    assert log.range_reached_deg["inversion"] < 0.5 and log.stopped == ""
    assert p["therapy"]["repetitions_done"] == 2 and p["therapy"]["range_reached_deg"] == pytest.approx(
        log.range_reached_deg)
    assert 4.5 < log.duration_s < 5.5  # two repetitions: 2 x ((5 + 10 + 5) deg x 15/8 / 20 deg/s + 2 x 0.3 s) = 4.95 s


def test_an_active_assisted_script_runs_one_assist_session(console: ConsoleRuntime) -> None:
    """mode = "active_assisted" (dorsi 6°, plantar 8°): the console runs the approach, then the loop's assist
    session about the neutral pose with the range converted by the signs (pitch −6°..+8°, roll locked) and
    the patient's rate and threshold; a pitch push (a plantarflexion moment, the SetDisturbance hook) moves
    it to the plantar bound; the session ends after the block's planned time, glides back, and the visit's
    range reached is the plantar bound. Offline, the script is refused."""
    import numpy as np

    from server.errors import ScriptError
    from server.scripts import load_script, run_script

    patient = f"pa{uuid4().hex[:6]}"
    store = _patient(console, patient, "right", max_speed_dps=30.0, force_threshold_n=150.0)
    text = f"""name = "console assisted"
application = "ankle"

[parameters]
foot = "right"
patient = "{patient}"
mode = "active_assisted"

[[segments]]
type = "dorsi_plantar"
dorsi_deg = 6.0
plantar_deg = 8.0
speed_dps = 20.0
repetitions = 2
"""
    with pytest.raises(ScriptError, match="active-assisted exercises run on the loop: use the console"):
        run_script(load_script("assisted.toml", text=text), console.service.robot)
    to_ready(console)
    code, body = call(console, "POST", "/api/scripts/run", {"text": text, "filename": "assisted.toml"})
    assert code == 200 and body["mode"] == "active_assisted", body
    a = body["assist"]
    assert a["pitch_range_deg"] == pytest.approx([-6.0, 8.0]) and a["roll_range_deg"] == pytest.approx([0.0, 0.0])
    assert a["max_rate_radps"] == pytest.approx(math.radians(20.0)) and a["force_limit_n"] == 150.0
    session = 2 * (6.0 + 14.0 + 8.0) * 15.0 / 8.0 / 20.0   # the block's planned time [s]: 5.25
    assert a["duration_s"] == pytest.approx(session)
    client = console.service.client
    deadline = time.monotonic() + 30.0
    while not ((p := progress(console))["phase"] == "assist" and (p["assist"] or {}).get("phase") == "admitting"):
        assert p["state"] == "running" and time.monotonic() < deadline, p
        time.sleep(0.05)
    assert p["segment"].endswith("active-assisted")
    try:
        assert client.set_disturbance((-60.0, 30.0, 30.0)).accepted   # front down: a plantarflexion moment
        deadline = time.monotonic() + 10.0
        while (p := progress(console))["assist"]["at_bound"] != "pitch high":
            assert p["state"] == "running" and time.monotonic() < deadline, p
            time.sleep(0.05)
        assert p["assist"]["offset_deg"][1] == pytest.approx(8.0, abs=1e-6) and p["assist"]["offset_deg"][0] == 0.0
    finally:
        client.set_disturbance((0.0, 0.0, 0.0))
    p = _until_visit(console)
    assert p["state"] == "done" and p["assist"]["phase"] == "done" and "duration_s" in p["assist"]["reason"], p
    assert p["assist"]["elapsed_s"] >= session and p["visit_state"] == "recorded" and p["visit"] == 1, p
    np.testing.assert_allclose(console.service.latest_sample().pose_ref[1:], 0.0, atol=1e-9)   # back at the centre
    (log,) = store.visits(patient)
    assert log.range_reached_deg["plantarflexion"] == pytest.approx(8.0, abs=1.5), log
    assert log.range_reached_deg["dorsiflexion"] < 1.0 and log.segments[0]["type"] == "active_assisted"
    assert log.peak_force_n > 30.0   # the push, estimated


def test_a_force_guard_stop_is_a_visit_with_its_cause(console: ConsoleRuntime) -> None:
    """A push above the patient's threshold during an ankle script: the loop's guard stops and latches, the
    progress says stopped with the latch message, and the visit is still added, its log ``stopped`` naming
    the force limit (the repetition it did not finish not counted)."""
    from tests.integration.test_console_api import reset

    patient = f"pf{uuid4().hex[:6]}"
    store = _patient(console, patient, "right", max_speed_dps=30.0, force_threshold_n=60.0)
    text = f"""name = "console latch"
application = "ankle"

[parameters]
foot = "right"
patient = "{patient}"

[[segments]]
type = "hold"
position = "plantarflexion"
angle_deg = 4.0
hold_s = 4.0
"""
    to_ready(console)
    client = console.service.client
    code, body = call(console, "POST", "/api/scripts/run", {"text": text, "filename": "latch.toml"})
    assert code == 200 and body["force_limit_n"] == 60.0, body
    try:
        deadline = time.monotonic() + 20.0
        while progress(console)["elapsed_s"] < 1.0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert client.set_disturbance((-120.0, 60.0, 60.0)).accepted
        p = _until_visit(console)
    finally:
        client.set_disturbance((0.0, 0.0, 0.0))
    assert p["state"] == "stopped" and p["force_latch"].startswith("force limit"), p
    assert "> 60 N" in p["force_latch"] and p["force_latch"] in p["cause"]
    assert p["visit_state"] == "recorded" and p["visit"] == 1, p
    (log,) = store.visits(patient)
    assert log.stopped == p["force_latch"] and log.repetitions_done == 0 and log.repetitions_planned == 1
    assert log.peak_force_n > 60.0
    reset(console)
    to_ready(console)
