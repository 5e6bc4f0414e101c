"""The console's REST API and stream against a real loop on the virtual robot (server.console).

One console (one loop, not real-time) for the module. Run under ``flock /tmp/prs3-rt.lock``.
"""

from __future__ import annotations

import html.parser
import itertools
import json
import logging
import math
import re
import time
import urllib.error
import urllib.request
from typing import Any
from uuid import uuid4

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from server.console import ConsoleConfig, ConsoleRuntime

SAMPLE_KEYS = {"type", "index", "t", "published", "pose", "pose_ref", "sliders", "slider_ref", "errors", "velocity",
               "volts", "state", "controller", "flags", "saturated", "late_cycle"}


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    """A console on the virtual robot, ready at the home pose."""
    base = tmp_path_factory.mktemp("console")
    config = ConsoleConfig(port=0, loop_name=f"t_{uuid4().hex[:8]}", realtime=False, token_file=str(base / "token"),
                           data_dir=str(base / "runs"), lease_timeout=30.0, park_timeout=3.0)
    runtime = ConsoleRuntime(config, scene=False)
    try:
        runtime.wait_ready(180)
        to_ready(runtime)
        yield runtime
    finally:
        runtime.close()


def call(console: ConsoleRuntime, method: str, path: str, body: Any = None, *, token: str | None = "",
         client: str = "test", headers: dict[str, str] | None = None) -> tuple[int, Any]:
    """An HTTP request; (status, decoded JSON). ``token=""``: the console's token; None: no token."""
    h = {"Content-Type": "application/json", "X-Prs3-Client": client}
    if token is not None:
        h["Authorization"] = f"Bearer {token or console.token}"
    h.update(headers or {})
    data = None if body is None else body if isinstance(body, bytes) else json.dumps(body).encode()
    request = urllib.request.Request(console.url.rstrip("/") + path, data=data, method=method, headers=h)
    try:
        with urllib.request.urlopen(request, timeout=20) as response:
            text = response.read()
            status = response.status
    except urllib.error.HTTPError as exc:
        text, status = exc.read(), exc.code
    try:
        return status, json.loads(text)
    except ValueError:
        return status, text.decode(errors="replace")


def status(console: ConsoleRuntime) -> dict[str, Any]:
    code, body = call(console, "GET", "/api/status")
    assert code == 200
    return body


def wait_state(console: ConsoleRuntime, *states: str, timeout: float = 30.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        s = status(console)
        if s["loop"] and s["loop"]["state"] in states:
            return s
        assert time.monotonic() < deadline, f"state {s['loop'] and s['loop']['state']} never became {states}"
        time.sleep(0.1)


def reset(console: ConsoleRuntime, timeout: float = 20.0) -> None:
    """Reset, retried while the loop refuses it (409: a category-1 stop still braking)."""
    deadline = time.monotonic() + timeout
    while True:
        code, body = call(console, "POST", "/api/reset", {})
        if code == 200:
            return
        assert code == 409 and time.monotonic() < deadline, body
        time.sleep(0.1)


def to_ready(console: ConsoleRuntime) -> None:
    """Through the API: reset if needed, home at the parked pose, enable, move to home, ready."""
    s = status(console)["loop"]
    if s["state"] in ("estop", "fault"):
        reset(console)
        s = wait_state(console, "idle")["loop"]
    if s["state"] == "idle":
        if not s["homed"]:
            assert call(console, "POST", "/api/home", {"method": "known_pose"})[0] == 200
        assert call(console, "POST", "/api/enable", {})[0] == 200
    code, body = call(console, "POST", "/api/move_home", {})
    assert code == 200, body
    wait_state(console, "ready")


def messages(body: Any) -> str:
    return " | ".join(d["msg"] for d in body["detail"])


# -- auth -----------------------------------------------------------------------------------------
def test_command_without_token_is_401(console):
    """A command without the token is refused with 401 and never reaches the loop."""
    code, body = call(console, "POST", "/api/enable", {}, token=None)
    assert code == 401 and "token" in body["detail"]


def test_command_with_wrong_token_is_403(console):
    """A wrong token is refused with 403."""
    code, body = call(console, "POST", "/api/stop", {}, token="not-the-token-at-all")
    assert code == 403 and "wrong" in body["detail"]


def test_status_is_public_and_says_who_you_are(console):
    """GET /api/status needs no token and reports whether the caller is the operator."""
    code, body = call(console, "GET", "/api/status", token=None)
    assert code == 200 and body["phase"] == "ready" and body["you"] == {"operator": False, "holds_lease": False}
    assert status(console)["you"]["operator"] is True


# -- bad input --------------------------------------------------------------------------------------
def test_nan_gain_is_422_naming_gain_unit_and_bound(console):
    """A NaN gain is refused with 422 naming the gain, its unit and 'finite'."""
    code, body = call(console, "POST", "/api/gains", b'{"gains": {"kp": NaN}}')
    assert code == 422
    text = messages(body)
    assert "'kp'" in text and "[N/m]" in text and "finite" in text


def test_gain_beyond_bound_is_422(console):
    """A negative kp is refused with 422 naming the bound."""
    code, body = call(console, "POST", "/api/gains", {"gains": {"kp": -5.0}})
    assert code == 422 and "'kp'" in messages(body) and "> 0" in messages(body)


def test_unknown_gain_is_422_listing_gains(console):
    """An unknown gain name is refused, listing the law's gains."""
    code, body = call(console, "POST", "/api/gains", {"gains": {"zeta": 1.0}})
    assert code == 422 and "zeta" in messages(body) and "kp" in messages(body)


def test_unknown_controller_is_422_listing_laws(console):
    """An unknown controller is refused with 422 listing the available laws."""
    code, body = call(console, "POST", "/api/controller", {"name": "warp-drive"})
    assert code == 422 and "warp-drive" in messages(body) and "pd-g" in messages(body)


def test_pose_outside_workspace_is_422(console):
    """A point-to-point goal beyond the workspace's roll range is refused, naming the range in degrees."""
    code, body = call(console, "POST", "/api/trajectory", {"kind": "point_to_point", "heave_m": 0.45,
                                                           "roll_deg": 80.0, "pitch_deg": 0.0, "duration_s": 2.0})
    assert code == 422 and "roll_range" in messages(body) and "deg" in messages(body)


def test_negative_duration_is_422_naming_unit_and_bound(console):
    """A negative duration is refused with 422 naming the field, [s] and the bound."""
    code, body = call(console, "POST", "/api/trajectory", {"kind": "point_to_point", "heave_m": 0.45,
                                                           "roll_deg": 0.0, "pitch_deg": 0.0, "duration_s": -1.0})
    assert code == 422
    text = messages(body)
    assert "duration_s [s]" in text and "greater than 0" in text


def test_malformed_json_is_422(console):
    """A body that is not JSON is refused with 422."""
    code, body = call(console, "POST", "/api/jog", b'{"heave_mps": 0.01,')
    assert code == 422 and body["detail"][0]["type"] == "json_invalid"


def test_wrong_kind_is_422(console):
    """An unknown trajectory kind is refused with 422 naming the valid kinds."""
    code, body = call(console, "POST", "/api/trajectory", {"kind": "spiral", "duration_s": 1.0})
    assert code == 422 and "point_to_point" in messages(body)


def test_bool_for_number_is_422(console):
    """A bool where a number belongs is refused (strict types), naming the unit."""
    code, body = call(console, "POST", "/api/jog", {"heave_mps": True})
    assert code == 422 and "heave_mps [m/s]" in messages(body)


def test_jog_rate_beyond_bound_is_422(console):
    """A jog rate beyond the edge bound is refused, naming field, unit and bound."""
    code, body = call(console, "POST", "/api/jog", {"roll_dps": 1000.0})
    assert code == 422 and "roll_dps [deg/s]" in messages(body) and "90" in messages(body)


def test_oversize_body_is_413(console):
    """A body over 64 KiB is refused with 413 before it is parsed."""
    code, body = call(console, "POST", "/api/gains", b'{"gains": {"kp": ' + b" " * 70000 + b'1}}')
    assert code == 413 and "bytes" in body["detail"]


def test_extra_field_is_422(console):
    """An unknown field in a command body is refused."""
    code, body = call(console, "POST", "/api/enable", {"force": True})
    assert code == 422 and "force" in messages(body)


# -- the lease ----------------------------------------------------------------------------------------
def test_second_client_gets_409_naming_holder_and_takes_over(console):
    """A second operator is refused with 409 naming the holder; take_over moves the lease to it."""
    assert call(console, "POST", "/api/lease", {"name": "Ada"}, client="test")[0] == 200
    code, body = call(console, "POST", "/api/stop", {}, client="other", headers={"X-Prs3-Name": "Bob"})
    assert code == 409 and "Ada (test)" in body["detail"] and "take_over" in body["detail"]
    assert body["lease"]["holder"] == "test"
    code, body = call(console, "POST", "/api/lease", {"name": "Bob", "take_over": True}, client="other")
    assert code == 200 and body["holder"] == "other"
    assert call(console, "POST", "/api/stop", {}, client="test")[0] == 409
    assert call(console, "DELETE", "/api/lease", client="other")[1] == {"released": True}
    assert status(console)["you"]["holds_lease"] is False


# -- commands ------------------------------------------------------------------------------------------
def test_controller_and_gains_show_in_status(console):
    """Choosing a controller and changing a gain changes what GET /api/status reports."""
    code, body = call(console, "POST", "/api/controller", {"name": "pid"})
    assert code == 200 and body["accepted"]
    code, body = call(console, "POST", "/api/gains", {"gains": {"kp": 12345.0}})
    assert code == 200, body
    loop = status(console)["loop"]
    assert loop["controller"] == "pid" and loop["gains"]["kp"] == [12345.0] * 3
    assert call(console, "POST", "/api/controller", {"name": "pd-g"})[0] == 200


def test_loop_reject_is_409_with_reason(console):
    """A command the loop refuses in its state comes back as 409 with the loop's reason."""
    code, body = call(console, "POST", "/api/home", {"method": "known_pose"})  # homing while ready
    assert code == 409 and body["detail"]


def test_jog_moves_and_stops_after_hold(console):
    """One jog request moves the platform up, and it stops by itself after jog_hold (dead-man)."""
    to_ready(console)
    client = console.service.client
    assert client is not None
    before = client.snapshot().pose[0]
    code, body = call(console, "POST", "/api/jog", {"heave_mps": 0.01})
    assert code == 200, body

    def still(a, b):
        return abs(a.pose_ref[0] - b.pose_ref[0]) < 1e-9

    last = client.snapshot()
    deadline = time.monotonic() + 10.0
    while True:  # the reference stops moving once the dead-man lapses
        time.sleep(0.2)
        now = client.snapshot()
        if still(last, now):
            break
        assert time.monotonic() < deadline, "the jog did not stop by itself"
        last = now
    assert now.pose_ref[0] - before > 5e-4
    time.sleep(0.5)
    assert still(now, client.snapshot())


def test_preview_reports_workspace_violation(console):
    """A sine that leaves the workspace previews as not ok, with the limit and time of the first bad sample."""
    sine = {"kind": "sine", "axis": "roll", "amplitude": 60.0, "frequency_hz": 0.5, "cycles": 1}
    code, body = call(console, "POST", "/api/trajectory/preview", sine, client="previewer")
    assert code == 200 and not body["ok"] and body["violations"][0]["axis"]
    assert len(body["t_s"]) <= 600 and len(body["t_s"]) == len(body["roll_deg"])


def test_preview_needs_the_token_not_the_lease(console):
    """A viewer cannot make the console plan (401); an operator without the lease can preview."""
    sine = {"kind": "sine", "axis": "heave", "amplitude": 0.001, "frequency_hz": 0.5, "cycles": 1}
    code, body = call(console, "POST", "/api/trajectory/preview", sine, token=None)
    assert code == 401 and "token" in body["detail"]
    code, body = call(console, "POST", "/api/trajectory/preview", sine, client="not-the-holder")
    assert code == 200 and body["ok"], body


def test_trajectory_runs(console):
    """A small reachable point-to-point move is accepted and run."""
    to_ready(console)
    code, body = call(console, "POST", "/api/trajectory", {"kind": "point_to_point", "heave_m": 0.455,
                                                           "roll_deg": 1.0, "pitch_deg": 0.0, "duration_s": 0.5})
    assert code == 200 and body["accepted"], body
    wait_state(console, "ready")


def test_robot_controllers_and_workspace(console):
    """GET /api/robot, /api/controllers and /api/workspace answer with their documented keys."""
    code, robot = call(console, "GET", "/api/robot", token=None)
    assert code == 200 and {"params", "home", "stroke", "max_slider_speed", "dac_range", "period"} <= set(robot)
    assert robot["dac_range"] == max(abs(v) for v in robot["dac_limits"]) > 0
    code, laws = call(console, "GET", "/api/controllers", token=None)
    assert code == 200 and len(laws["controllers"]) >= 9
    assert all({"unit", "lower", "stable_upper"} <= set(g) for c in laws["controllers"] for g in c["gains"])
    code, ws = call(console, "GET", "/api/workspace?steps=5&span_deg=20", token=None)
    assert code == 200 and len(ws["reachable"]) == 5 and len(ws["limit"][0]) == 5
    assert call(console, "GET", "/api/workspace?steps=1", token=None)[0] == 422


# -- the e-stop ----------------------------------------------------------------------------------------
def test_estop_without_token_is_accepted_and_recorded(console):
    """An e-stop with no token (and any body) is accepted, latches estop and is recorded with who pressed it."""
    code, body = call(console, "POST", "/api/estop", b"not json at all", token=None, client="viewer-tab",
                      headers={"X-Prs3-Name": "Visitor"})
    assert code == 200 and body["accepted"]
    s = wait_state(console, "estop")
    last = s["estops"][-1]
    assert last["who"]["client"] == "viewer-tab" and last["who"]["name"] == "Visitor" and last["token"] is False
    assert last["who"]["address"] == "127.0.0.1"


def test_reset_without_token_refused(console):
    """Reset needs the token: without it 401, and the e-stop stays latched."""
    call(console, "POST", "/api/estop", {"cause": "test"}, token=None)
    code, _ = call(console, "POST", "/api/reset", {}, token=None)
    assert code == 401
    assert wait_state(console, "estop")["loop"]["state"] == "estop"
    reset(console)
    to_ready(console)


# -- stream, page, docs --------------------------------------------------------------------------------
def test_stream_delivers_50_samples_per_second_with_contract_keys(console):
    """The stream sends hello, then sample frames (>= 50/s, the contract's keys) and status frames."""
    ws_url = console.url.replace("http://", "ws://") + "api/stream"
    with connect(ws_url, open_timeout=10) as ws:
        hello = json.loads(ws.recv(timeout=10))
        assert hello["type"] == "hello" and hello["stream_rate"] == 60.0
        samples, statuses = [], 0
        start = time.monotonic()
        while time.monotonic() - start < 3.0:
            frame = json.loads(ws.recv(timeout=5))
            if frame["type"] == "sample":
                samples.append(frame)
            elif frame["type"] == "status":
                statuses += 1
        elapsed = time.monotonic() - start
    assert len(samples) / elapsed >= 50.0
    assert set(samples[-1]) == SAMPLE_KEYS and statuses >= 2
    assert all(len(samples[-1][k]) == 3 for k in ("pose", "errors", "volts", "saturated"))
    assert all(a["index"] < b["index"] for a, b in itertools.pairwise(samples))
    assert abs(samples[-1]["published"] - time.time()) < 60.0 and math.isfinite(samples[-1]["t"])


def test_stream_rejects_foreign_origin(console):
    """A WebSocket from another origin is refused (403); the console's own origin is accepted."""
    ws_url = console.url.replace("http://", "ws://") + "api/stream"
    with pytest.raises(InvalidStatus) as err:
        connect(ws_url, origin="http://evil.example", open_timeout=10)
    assert err.value.response.status_code == 403
    with connect(ws_url, origin=console.url.rstrip("/"), open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"


def test_docs_served_offline(console):
    """/docs is Swagger UI from local files (no CDN), and the OpenAPI schema documents units."""
    with urllib.request.urlopen(console.url + "docs", timeout=10) as response:
        html = response.read().decode()
    assert "/vendor/swagger-ui/swagger-ui-bundle.js" in html and "cdn" not in html.lower()
    with urllib.request.urlopen(console.url + "vendor/swagger-ui/swagger-ui-bundle.js", timeout=10) as response:
        assert response.status == 200
    schema = call(console, "GET", "/openapi.json", token=None)[1]
    assert "[m/s]" in json.dumps(schema["components"]["schemas"]["JogRequest"])


CONTRACT_ENDPOINTS = {("get", "/api/status"), ("get", "/api/robot"), ("get", "/api/controllers"),
                      ("get", "/api/workspace"), ("post", "/api/lease"), ("delete", "/api/lease"),
                      ("post", "/api/controller"), ("post", "/api/gains"), ("post", "/api/trajectory"),
                      ("post", "/api/trajectory/preview"), ("post", "/api/jog"), ("post", "/api/home"),
                      ("post", "/api/enable"), ("post", "/api/disable"), ("post", "/api/stop"), ("post", "/api/park"),
                      ("post", "/api/reset"), ("post", "/api/estop")}
"""The REST endpoints of the console contract (/work/notes/CONSOLE.md), (method, path)."""


class _Assets(html.parser.HTMLParser):
    """The ``src`` and ``href`` attributes of an HTML page."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.urls += [v for k, v in attrs if k in ("src", "href") and v]


def test_docs_reference_only_local_assets_and_list_the_contract(console):
    """/docs names no other host, each asset it loads answers 200 from the console, Swagger UI's online
    validator (a request to swagger.io) is off, and /openapi.json lists every endpoint of the contract."""
    with urllib.request.urlopen(console.url + "docs", timeout=10) as response:
        page = response.read().decode()
    assert re.findall(r"(?:https?:)?//[\w.-]+", page) == []
    assets = _Assets()
    assets.feed(page)
    assert len(assets.urls) >= 3, assets.urls  # the stylesheet, the icon, the script
    for url in assets.urls:
        assert url.startswith("/") and not url.startswith("//"), url
        with urllib.request.urlopen(console.url.rstrip("/") + url, timeout=10) as response:
            assert response.status == 200 and response.read(), url
    assert re.search(r'"validatorUrl":\s*null', page), "Swagger UI would load its badge from validator.swagger.io"
    code, schema = call(console, "GET", "/openapi.json", token=None)
    assert code == 200
    listed = {(method, path) for path, item in schema["paths"].items() for method in item}
    assert CONTRACT_ENDPOINTS <= listed, sorted(CONTRACT_ENDPOINTS - listed)


def test_the_token_never_reaches_the_logs(console, caplog):
    """With every logger at DEBUG (uvicorn's and websockets' included), commands, the lease, refused and bad
    requests, a preview, the stream and an e-stop sent with the token (or a wrong one) log neither token."""
    wrong = f"wrong-{uuid4().hex}"
    caplog.set_level(logging.DEBUG)
    loggers = [logging.getLogger(name) for name in list(logging.root.manager.loggerDict)]
    saved = [(logger, logger.level) for logger in loggers]
    isolated = [logger for logger in loggers if not logger.propagate]
    for logger in loggers:
        logger.setLevel(logging.DEBUG)
    for logger in isolated:
        logger.addHandler(caplog.handler)
    try:
        assert call(console, "GET", "/api/status")[0] == 200
        assert call(console, "POST", "/api/lease", {"name": "Ada"})[0] == 200
        assert call(console, "POST", "/api/controller", {"name": "pd-g"})[0] == 200
        assert call(console, "POST", "/api/gains", {"gains": {"kp": float("nan")}})[0] == 422
        assert call(console, "POST", "/api/jog", {"heave_mps": 0.0, "roll_dps": 0.0, "pitch_dps": 0.0})[0] == 200
        assert call(console, "POST", "/api/home", {"method": "known_pose"})[0] == 409  # the loop refuses it
        assert call(console, "POST", "/api/trajectory/preview", {"kind": "point_to_point", "heave_m": 0.45,
                                                                  "roll_deg": 0.0, "pitch_deg": 0.0,
                                                                  "duration_s": 1.0, "max_speed_mps": None})[0] == 200
        assert call(console, "POST", "/api/stop", {}, token=wrong)[0] == 403
        assert call(console, "POST", "/api/stop", {}, client="someone-else")[0] == 409  # the lease is held
        ws_url = console.url.replace("http://", "ws://") + "api/stream"
        with connect(ws_url, open_timeout=10, additional_headers={"Authorization": f"Bearer {console.token}"}) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        assert call(console, "POST", "/api/estop", {"cause": "log test"})[0] == 200
        wait_state(console, "estop")
        reset(console)
        assert call(console, "DELETE", "/api/lease")[0] == 200
    finally:
        for logger in isolated:
            logger.removeHandler(caplog.handler)
        for logger, level in saved:
            logger.setLevel(level)
        to_ready(console)
    # the test's own WebSocket client logs the headers it sends: only the console's side counts
    records = [r for r in caplog.records if not r.name.startswith("websockets.client")]
    assert records, "nothing was logged at all: the capture is not working"
    for record in records:
        text = f"{record.getMessage()} {record.args!r} {record.exc_text or ''}"
        assert console.token not in text and wrong not in text, (record.name, text)


def test_page_served_and_recording(console):
    """The page (or its placeholder note) is served at /, and a motion is recorded as its own catalogued
    run (status "recording" names its file while it moves), described and keyed by its request."""
    with urllib.request.urlopen(console.url, timeout=10) as response:
        assert response.status == 200 and "<" in response.read().decode()
    from server.console.models import PointToPointRequest, trajectory_key

    to_ready(console)
    request = {"kind": "point_to_point", "heave_m": 0.452, "roll_deg": 0.5, "pitch_deg": 0.0, "duration_s": 0.8}
    code, body = call(console, "POST", "/api/trajectory", request)
    assert code == 200 and body["accepted"], body
    deadline = time.monotonic() + 10
    while not status(console)["recording"].endswith(".parquet"):
        assert time.monotonic() < deadline, "no run recorded while the trajectory ran"
        time.sleep(0.02)
    wait_state(console, "ready")
    key = trajectory_key(PointToPointRequest(**request))
    catalog = console.service.catalog_db
    deadline = time.monotonic() + 10
    while not (runs := catalog.query(trajectory_key=key, outcome="finished")):
        assert time.monotonic() < deadline, catalog.query()
        time.sleep(0.05)
    assert runs[0].trajectory.startswith("console point_to_point") and "heave_m=0.452" in runs[0].trajectory
    assert runs[0].errors is not None and runs[0].samples > 800
