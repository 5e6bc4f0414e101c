"""The console's patients panel (server/console/patients_api.py): profiles, ROM chart, teach mode.

One console on the virtual robot (not real-time) for the module; the patients router is mounted
on a small FastAPI app of its own (the console's app registers it in app.py), served by uvicorn
on a free port, with the token and lease checks of the console's shape. Teach mode is driven
by the console's own jog (``LoopService.jog``). The workspace refusal of a taught range is
checked on :class:`PatientsService` over a stand-in service (no loop). Run under
``flock /tmp/prs3-rt.lock``.
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time
import types
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any
from uuid import uuid4

import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI, Request
from fastapi.exceptions import HTTPException
from fastapi.responses import JSONResponse

from server.console import ConsoleConfig, ConsoleRuntime, Lease
from server.console.patients_api import PatientsService, patients_router
from server.errors import LeaseError, NotReadyError
from server.model import load_robot
from server.model.workspace import check_pose
from server.scripts.patients import PatientStore, TherapyLog
from tests.integration.test_console_api import to_ready

RIGHT = {"id": "p01", "name": "Patient One", "foot": "right", "dorsi_deg": 10.0, "plantar_deg": 15.0,
         "inversion_deg": 8.0, "eversion_deg": 6.0, "max_speed_dps": 8.0, "force_threshold_n": 45.0}


class Api:
    """The patients router on its own app and HTTP server; ``call`` returns (status, JSON or bytes, type)."""

    def __init__(self, runtime: ConsoleRuntime) -> None:
        token, lease = runtime.token, Lease(30.0)

        def authorized(request: Request) -> str:
            scheme, _, given = request.headers.get("authorization", "").partition(" ")
            if scheme.lower() != "bearer" or not given:
                raise HTTPException(401, "this needs the operator token")
            if given != token:
                raise HTTPException(403, "the operator token is wrong")
            return request.headers.get("x-prs3-client", "api")

        def operator(request: Request) -> str:
            who = authorized(request)
            lease.acquire(who)
            return who

        app = FastAPI()

        @app.exception_handler(NotReadyError)
        async def _not_ready(request: Request, exc: NotReadyError) -> JSONResponse:
            return JSONResponse({"detail": str(exc)}, status_code=503)

        @app.exception_handler(LeaseError)
        async def _held(request: Request, exc: LeaseError) -> JSONResponse:
            return JSONResponse({"detail": str(exc)}, status_code=409)

        self.patients = PatientsService(runtime.service)
        app.include_router(patients_router(self.patients, authorized, operator))
        self.token = token
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning",
                                                    access_log=False, lifespan="off"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 10.0
        while not self.server.started:
            assert time.monotonic() < deadline and self.thread.is_alive(), "the test's HTTP server did not start"
            time.sleep(0.01)
        self.port = self.server.servers[0].sockets[0].getsockname()[1]

    def call(self, method: str, path: str, body: Any = None, *, token: str | None = "",
             client: str = "test") -> tuple[int, Any, str]:
        headers = {"Content-Type": "application/json", "X-Prs3-Client": client}
        if token is not None:
            headers["Authorization"] = f"Bearer {token or self.token}"
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", data=data, method=method,
                                         headers=headers)
        try:
            with urllib.request.urlopen(request, timeout=20) as response:
                raw, status, kind = response.read(), response.status, response.headers.get("content-type", "")
        except urllib.error.HTTPError as exc:
            raw, status, kind = exc.read(), exc.code, exc.headers.get("content-type", "")
        return status, (json.loads(raw) if "json" in kind else raw), kind

    def close(self) -> None:
        self.patients.close()
        self.server.should_exit = True
        self.thread.join(timeout=10.0)


def ready(console: ConsoleRuntime) -> None:
    """At the home pose, ready; once more if a load hiccup on this shared machine faulted the first
    try (the loop's watchdog, not real-time here)."""
    try:
        to_ready(console)
    except AssertionError:
        to_ready(console)


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A console on the virtual robot, ready at the home pose."""
    base = tmp_path_factory.mktemp("console-patients")
    config = ConsoleConfig(port=0, loop_name=f"t_patients_{uuid4().hex[:6]}", realtime=False,
                           token_file=str(base / "token"), data_dir=str(base / "data"), lease_timeout=30.0,
                           park_timeout=3.0)
    runtime = ConsoleRuntime(config, scene=False)
    try:
        runtime.wait_ready(180)
        ready(runtime)
        yield runtime
    finally:
        runtime.close()


@pytest.fixture(scope="module")
def api(console: ConsoleRuntime) -> Any:
    server = Api(console)
    try:
        yield server
    finally:
        server.close()


def test_create_list_show_replace(api: Api, console: ConsoleRuntime) -> None:
    """Every patient endpoint needs the token (health data); the list carries id, name, foot, range,
    speed, threshold, visits; the profile lands in the console's data directory; a stored id is
    replaced only when asked."""
    assert api.call("POST", "/api/patients", RIGHT, token=None)[0] == 401
    assert api.call("POST", "/api/patients", RIGHT, token="wrong")[0] == 403
    code, body, _ = api.call("POST", "/api/patients", RIGHT)
    assert code == 200, body
    assert Path(body["path"]).parent == Path(console.config.data_path) / "patients"
    assert api.call("GET", "/api/patients", token=None)[0] == 401  # patient data: the token's, not a viewer's
    assert api.call("GET", "/api/patients/p01", token=None)[0] == 401
    assert api.call("GET", "/api/patients/p01/chart.png", token=None)[0] == 401
    code, listing, _ = api.call("GET", "/api/patients")
    assert code == 200, listing
    row = next(p for p in listing["patients"] if p["id"] == "p01")
    assert row == {"id": "p01", "name": "Patient One", "foot": "right", "heave_m": None, "visits": 0,
                   "range": {"dorsi_deg": 10.0, "plantar_deg": 15.0, "inversion_deg": 8.0, "eversion_deg": 6.0},
                   "speed": 8.0, "threshold": 45.0}
    code, shown, _ = api.call("GET", "/api/patients/p01")
    assert code == 200 and shown["visits"] == [] and shown["profile"]["force_threshold_n"] == 45.0
    assert PatientStore(console.config.data_path).get("p01").rom.plantar_deg == 15.0  # the CLI's store
    code, body, _ = api.call("POST", "/api/patients", {**RIGHT, "name": "renamed"})
    assert code == 409 and "replace" in body["detail"]
    code, body, _ = api.call("POST", "/api/patients", {**RIGHT, "name": "renamed", "replace": True})
    assert code == 200 and body["replaced"] is True
    assert api.call("GET", "/api/patients/p01")[1]["profile"]["name"] == "renamed"
    code, body, _ = api.call("GET", "/api/patients/nobody")
    assert code == 404 and "p01" in body["detail"]


def test_bad_fields_are_refused_naming_field_unit_and_bound(api: Api) -> None:
    bad = {**RIGHT, "id": "p_bad", "foot": "middle", "plantar_deg": -2.0, "max_speed_dps": 0.0,
           "force_threshold_n": "strong"}
    del bad["eversion_deg"]
    code, body, _ = api.call("POST", "/api/patients", bad)
    assert code == 422, body
    by_field = {d["field"]: d for d in body["detail"]}
    assert set(by_field) == {"foot", "plantar_deg", "max_speed_dps", "force_threshold_n", "eversion_deg"}
    assert by_field["plantar_deg"]["unit"] == "deg" and by_field["plantar_deg"]["bound"] == "[0, 60]"
    assert "-2" in by_field["plantar_deg"]["msg"] and "deg" in by_field["plantar_deg"]["msg"]
    assert by_field["max_speed_dps"]["unit"] == "deg/s" and by_field["max_speed_dps"]["bound"] == "(0, 120]"
    assert by_field["force_threshold_n"]["unit"] == "N"
    assert by_field["eversion_deg"]["type"] == "missing"
    assert api.call("GET", "/api/patients/p_bad")[0] == 404


def test_range_outside_the_workspace_is_refused_with_the_largest_reachable(api: Api,
                                                                           console: ConsoleRuntime) -> None:
    """Dorsiflexion 45° on this robot: refused naming the direction, the value and the largest reachable
    angle, which is (to the 0.05° grid) where the workspace check of the level-heave pose stops."""
    code, body, _ = api.call("POST", "/api/patients", {**RIGHT, "id": "p_far", "dorsi_deg": 45.0})
    assert code == 422, body
    d = body["detail"][0]
    assert d["field"] == "dorsi_deg" and d["direction"] == "dorsiflexion" and d["unit"] == "deg"
    assert d["value_deg"] == 45.0 and "45" in d["msg"] and "largest reachable dorsiflexion" in d["msg"]
    params = console.service.robot.params
    heave, limit = params.geometry.home_heave, d["limit_deg"]
    assert 0.0 < limit < 45.0
    assert check_pose(params, heave, 0.0, -math.radians(limit - 0.05)).reachable  # dorsiflexion: pitch < 0
    assert not check_pose(params, heave, 0.0, -math.radians(limit + 0.1)).reachable
    assert api.call("GET", "/api/patients/p_far")[0] == 404


def test_chart_png_across_visits(api: Api, console: ConsoleRuntime) -> None:
    """404 without visits; with two visits a PNG (image/png, 700 × 400 px)."""
    code, body, _ = api.call("POST", "/api/patients", {**RIGHT, "id": "p_chart"})
    assert code == 200, body
    code, body, _ = api.call("GET", "/api/patients/p_chart/chart.png")
    assert code == 404 and "no visits" in body["detail"]
    store = PatientStore(console.config.data_path)
    for k, when in enumerate(("2026-12-01T10:00:00+00:00", "2026-12-08T10:00:00+00:00")):
        reached = {"dorsiflexion": 6.0 + k, "plantarflexion": 9.0 + k, "inversion": 4.0, "eversion": 3.0 + k}
        store.add_visit("p_chart", TherapyLog("dorsi plantar", 5, reached, 12.0, 60.0, when, 5))
    code, shown, _ = api.call("GET", "/api/patients/p_chart")
    assert len(shown["visits"]) == 2 and shown["visits"][1]["range_reached_deg"]["dorsiflexion"] == 7.0
    assert next(p for p in api.call("GET", "/api/patients")[1]["patients"] if p["id"] == "p_chart")["visits"] == 2
    code, png, kind = api.call("GET", "/api/patients/p_chart/chart.png")
    assert code == 200 and kind == "image/png"
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR"
    assert struct.unpack(">II", png[16:24]) == (700, 400)
    assert api.call("GET", "/api/patients/nobody/chart.png")[0] == 404


def _jog(service: Any, rates: tuple[float, float, float], duration: float, seen: list[np.ndarray]) -> None:
    """Hold the console's jog at ``rates`` (heave [m/s], roll, pitch [rad/s]) for ``duration`` [s], noting
    the measured poses, then let go and wait until the platform is still."""
    end = time.monotonic() + duration
    while time.monotonic() < end:
        assert service.jog(rates).accepted
        for _ in range(5):
            seen.append(np.asarray(service.latest_sample().pose))
            time.sleep(0.02)
    service.jog((0.0, 0.0, 0.0))
    last = service.latest_sample()
    while True:
        time.sleep(0.1)
        now = service.latest_sample()
        seen.append(np.asarray(now.pose))
        if max(abs(a - b) for a, b in zip(now.pose, last.pose, strict=True)) < 1e-5:
            return
        last = now


def test_teach_by_jogging_then_save(api: Api, console: ConsoleRuntime) -> None:
    """Teach on a right foot: jog pitch down and up (dorsi-, plantarflexion), roll up and down (inversion,
    eversion) at 3°/s; the ranges reached follow the measured pose (the signs of the README's ankle
    conventions), nothing counts as too fast, and Stop and save puts them into the profile."""
    ready(console)
    service = console.service
    assert api.call("POST", "/api/patients", {**RIGHT, "id": "p_teach"})[0] == 200
    assert api.call("GET", "/api/patients/p_teach/teach")[1]["state"] == "idle"
    assert api.call("POST", "/api/patients/p_teach/teach/start", {}, token=None)[0] == 401
    code, body, _ = api.call("POST", "/api/patients/p_teach/teach/start", {"slow_dps": 5.0})
    assert code == 200 and body["state"] == "recording", body
    assert api.call("POST", "/api/patients/p_chart/teach/start", {})[0] == 409  # one recording at a time
    rate = math.radians(3.0)
    seen: list[np.ndarray] = []
    for rates, duration in (((0.0, 0.0, -rate), 1.2), ((0.0, 0.0, rate), 2.0), ((0.0, 0.0, -rate), 0.8),
                            ((0.0, rate, 0.0), 0.8), ((0.0, -rate, 0.0), 1.4), ((0.0, rate, 0.0), 0.6)):
        _jog(service, rates, duration, seen)
    code, live, _ = api.call("GET", "/api/patients/p_teach/teach")
    assert code == 200 and live["state"] == "recording" and live["foot"] == "right"
    assert live["samples"] > 100 and live["fast_samples"] == 0 and live["peak_speed_dps"] < 5.0
    poses = np.array(seen)
    expect = {"dorsiflexion": -poses[:, 2].min(), "plantarflexion": poses[:, 2].max(), "inversion": poses[:, 1].max(),
              "eversion": -poses[:, 1].min()}
    for direction, value in expect.items():
        reached = live["reached_deg"][direction]
        # each direction was reached (how far a wall-clock jog gets varies on a busy machine: CI saw
        # 0.5° of the 1.8° planned); what the teach thread recorded must match the measured poses
        assert 0.1 < reached < 6.0, (direction, reached)
        # the teach thread reads more samples than this test: it sees at least as far, and little beyond
        assert math.degrees(value) - 1e-6 <= reached <= math.degrees(value) + 0.3, (direction, reached)
    assert live["heave_m"] == pytest.approx(service.robot.params.geometry.home_heave, abs=1e-3)
    code, done, _ = api.call("POST", "/api/patients/p_teach/teach/stop", {"save": True})
    assert code == 200 and done["saved"] is True and done["state"] == "saved", done
    assert done["directions"] == ["dorsiflexion", "plantarflexion", "inversion", "eversion"]
    rom = api.call("GET", "/api/patients/p_teach")[1]["profile"]["rom"]
    for direction, key in (("dorsiflexion", "dorsi_deg"), ("plantarflexion", "plantar_deg"),
                           ("inversion", "inversion_deg"), ("eversion", "eversion_deg")):
        assert rom[key] == pytest.approx(done["reached_deg"][direction])
    assert api.call("GET", "/api/patients/p_teach/teach")[1]["state"] == "saved"
    code, again, _ = api.call("POST", "/api/patients/p_teach/teach/stop", {"save": False})
    assert code == 200 and again["saved"] is False


class _Standin:
    """A loop service stand-in: data directory, robot, and a sample whose pose the test sets."""

    def __init__(self, data: Path) -> None:
        self.config = types.SimpleNamespace(data_path=data)
        self.robot = load_robot(None)
        self.phase, self.error = "ready", ""
        self.pose = (self.robot.params.geometry.home_heave, 0.0, 0.0)
        self.index = 0

    def _ready(self) -> None:
        return None

    def latest_sample(self) -> Any:
        self.index += 1
        return types.SimpleNamespace(index=self.index, t=self.index * 0.01, pose=self.pose)


def test_taught_range_outside_the_workspace_is_not_saved(tmp_path: Path) -> None:
    """A taught plantarflexion beyond what the robot reaches: saving is refused naming the direction,
    the value and the largest reachable; the profile is unchanged; saving only the other directions works."""
    standin = _Standin(tmp_path)
    patients = PatientsService(standin)
    patients.save({**RIGHT, "id": "p_ws"})
    patients.teach_start("p_ws", {"slow_dps": 120.0})
    standin.pose = (standin.pose[0], math.radians(-2.0), math.radians(40.0))  # plantarflexion 40°, eversion 2°
    deadline = time.monotonic() + 10.0
    while patients.teach_status("p_ws")["reached_deg"]["plantarflexion"] < 39.9:
        assert time.monotonic() < deadline, "the teach thread took no sample"
        time.sleep(0.02)
    with pytest.raises(HTTPException) as refused:
        patients.teach_stop("p_ws", {"save": True})
    assert refused.value.status_code == 422
    detail: Any = refused.value.detail
    d = detail[0]
    assert d["field"] == "plantar_deg" and d["direction"] == "plantarflexion" and d["value_deg"] == pytest.approx(40.0)
    assert 0.0 < d["limit_deg"] < 40.0 and "largest reachable plantarflexion" in d["msg"]
    assert patients.store.get("p_ws").rom.plantar_deg == 15.0
    saved = patients.teach_stop("p_ws", {"save": True, "directions": ["eversion"]})
    assert saved["saved"] is True
    rom = patients.store.get("p_ws").rom
    assert rom.eversion_deg == pytest.approx(2.0) and rom.plantar_deg == 15.0 and rom.dorsi_deg == 10.0
    patients.close()
