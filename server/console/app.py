"""The console's web application: :func:`create_app` (REST, ``WS /api/stream``, the page, ``/docs``).

Every command endpoint needs the operator token (``Authorization: Bearer``; 401 without,
403 wrong) and the control lease (409 naming its holder); ``POST /api/estop`` needs neither
and is never refused. Status codes: 422 bad input (``detail``: a list of ``{loc, msg,
type}`` whose ``msg`` names field, unit and bound), 409 the loop refused (``detail``: its
reason) or the lease is held (``detail`` and ``lease``), 503 the loop is not up (``detail``:
what it is doing), 413/411 a body too large or without a length.

Everything is served from this one origin, with no CDN: the page from ``web/``, the API
docs at ``/docs`` from the vendored Swagger UI (``web/vendor/swagger-ui/``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import urlsplit

import numpy as np
from fastapi import Body, Depends, FastAPI, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import HTTPException, RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from server.console import models
from server.console.auth import Lease, OperatorToken, token_matches
from server.console.config import ConsoleConfig
from server.console.live_api import LiveService, live_router
from server.console.patients_api import PatientsService, patients_router
from server.console.replay import FRAME_INTERVAL, ReplayManager
from server.console.runs_api import RunsContext, runs_router
from server.console.scripts_api import ScriptsService, scripts_router
from server.console.service import LoopService
from server.console.stream import StreamHub
from server.console.twin_api import TwinService, twin_router
from server.control.link import commands
from server.errors import LeaseError, NotReadyError, Prs3Error, SharedStateError
from server.model.params import json_safe
from server.model.workspace import REASONS, workspace_map

__all__ = ["WEB_DIR", "create_app"]

log = logging.getLogger("prs3.console")

WEB_DIR = Path(__file__).resolve().parents[2] / "web"
"""The page's files (``web/`` of the repository)."""
_DOCS_STATIC = "/vendor/swagger-ui"
_MAX_ID = 64
_FALLBACK_PAGE = """<!doctype html><meta charset="utf-8"><title>prs3 console</title>
<p>The console page (web/index.html) is not installed. The API is documented at <a href="/docs">/docs</a>;
the live stream is <code>WS /api/stream</code>.</p>"""


@dataclass(frozen=True)
class Caller:
    """Who sent a request: client id (``X-Prs3-Client``), display name (``X-Prs3-Name``), address, token."""

    client: str
    name: str
    address: str
    operator: bool

    def who(self) -> dict[str, str]:
        return {"client": self.client, "name": self.name, "address": self.address}


def _header(request: Request | WebSocket, key: str, default: str) -> str:
    value = request.headers.get(key, "").strip()
    return "".join(ch for ch in value[:_MAX_ID] if ch.isprintable()) or default


def _bearer(request: Request) -> str | None:
    auth = request.headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else None




def _unit(loc: tuple[Any, ...]) -> str:
    for part in reversed(loc):
        if isinstance(part, str) and part in models.FIELD_UNITS:
            return models.FIELD_UNITS[part]
    return ""


def _validation_detail(exc: RequestValidationError) -> list[dict[str, Any]]:
    """Pydantic's errors with each message naming the field, its unit and the bound."""
    out = []
    for err in exc.errors():
        loc = tuple(err.get("loc", ()))
        field = ".".join(str(p) for p in loc if p != "body") or "body"
        unit = _unit(loc)
        out.append({"loc": list(loc), "type": err.get("type", "value_error"),
                    "msg": f"{field}{f' [{unit}]' if unit else ''}: {err.get('msg', '')}"})
    return out


def _unprocessable(message: str) -> JSONResponse:
    return JSONResponse({"detail": [{"loc": ["body"], "msg": message, "type": "value_error"}]}, status_code=422)


class _BodyLimit:
    """ASGI middleware: 413 for a body over ``limit`` bytes, 411 for a chunked one (no length).

    ``POST /api/estop`` is exempt (it reads at most ``limit`` bytes itself): an e-stop is never refused.
    """

    def __init__(self, app: Callable[..., Awaitable[None]], limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] == "http" and scope.get("method") in ("POST", "PUT", "PATCH", "DELETE") \
                and scope.get("path") != "/api/estop":
            headers = dict(scope.get("headers") or ())
            length = headers.get(b"content-length")
            status, text = 0, ""
            if length is None and b"chunked" in headers.get(b"transfer-encoding", b""):
                status, text = 411, "a request body needs a Content-Length"
            elif length is not None:
                try:
                    size = int(length)
                except ValueError:
                    size = -1
                if size < 0 or size > self.limit:
                    status, text = 413, f"request body of {length.decode(errors='replace')} bytes: at most " \
                                        f"{self.limit} bytes"
            if status:
                response = JSONResponse({"detail": text}, status_code=status)
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)


def _origin_ok(origin: str | None, host: str | None, allowed: tuple[str, ...]) -> bool:
    """A WebSocket's Origin is acceptable: absent (not a browser), this console's own, or allowed."""
    if origin is None:
        return True
    origin = origin.rstrip("/")
    if origin in allowed:
        return True
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and bool(host) and parts.netloc == host


def create_app(service: LoopService, token: OperatorToken, *, config: ConsoleConfig | None = None,
               hub: StreamHub | None = None, scene: Any = None, web_dir: Path = WEB_DIR) -> FastAPI:
    """The console's FastAPI application.

    Args:
        service: the loop service (started by the caller).
        token: the operator token.
        config: the console settings (default: the service's).
        hub: the stream hub (default: one made here, started with the app's event loop).
        scene: an H2 :class:`~server.console.scene.RobotScene` to relay at ``/viser/`` (None: no 3D view).
        web_dir: the page's directory.
    """
    cfg = config or service.config
    lease = Lease(cfg.lease_timeout)

    def viewer_status() -> dict[str, Any]:
        return console_status(service, lease, operator=False, holds=False)

    stream = hub or StreamHub(service, viewer_status, rate=cfg.stream_rate)
    service.on_change(stream.poke)
    # runs, replay and twin (server/console/runs_api.py, replay.py, twin_api.py)
    runs = RunsContext(service)
    replay = ReplayManager()
    twin = TwinService(service, runs)
    scripts = ScriptsService(service, scene=scene)  # motion scripts (server/console/scripts_api.py)
    live = LiveService(service)  # live UDP telemetry cueing (server/console/live_api.py)
    patients = PatientsService(service)  # patients, visits, teach mode (server/console/patients_api.py)
    stream.add_frames(replay.stream_frame, FRAME_INTERVAL)
    if scene is not None and hasattr(scene, "set_replay"):
        scene.set_replay(replay.scene_pose)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        stream.start(asyncio.get_running_loop())
        try:
            yield
        finally:
            stream.close()
            if scene is not None and hasattr(scene, "set_replay"):
                scene.set_replay(None)
            await asyncio.to_thread(twin.close)
            scripts.close()
            live.close()
            patients.close()
            runs.close()

    app = FastAPI(title="prs3 operator console", version="1", docs_url=None, redoc_url=None, lifespan=lifespan,
                  description="Control of a 3-PRS parallel robot: status, commands, trajectories, jog, e-stop. "
                              "Commands need `Authorization: Bearer <operator token>` and the control lease; "
                              "`POST /api/estop` needs neither.")
    app.state.lease = lease
    app.state.hub = stream
    app.state.service = service
    app.state.replay = replay
    app.state.twin = twin
    app.add_middleware(_BodyLimit, limit=models.MAX_BODY_BYTES)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _validation_detail(exc)}, status_code=422)

    @app.exception_handler(NotReadyError)
    async def _not_ready(request: Request, exc: NotReadyError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=503)

    @app.exception_handler(SharedStateError)
    async def _dead(request: Request, exc: SharedStateError) -> JSONResponse:
        return JSONResponse({"detail": f"the control loop does not answer: {exc}"}, status_code=503)

    @app.exception_handler(LeaseError)
    async def _held(request: Request, exc: LeaseError) -> JSONResponse:
        info = lease.info()
        return JSONResponse({"detail": str(exc), "lease": info.to_dict() if info else None}, status_code=409)

    @app.exception_handler(Prs3Error)
    async def _refused(request: Request, exc: Prs3Error) -> JSONResponse:
        if isinstance(exc, ValueError):  # CommandError, TrajectoryError, InvalidGain, ControllerError
            return _unprocessable(str(exc))
        return JSONResponse({"detail": str(exc)}, status_code=500)

    def caller(request: Request) -> Caller:
        given = _bearer(request)
        address = request.client.host if request.client else "?"
        return Caller(_header(request, "x-prs3-client", "api"), _header(request, "x-prs3-name", ""), address,
                      given is not None and token_matches(given, token.value))

    def authorized(request: Request) -> Caller:
        """The caller, if it carries the token (401 without, 403 wrong)."""
        given = _bearer(request)
        if given is None:
            raise HTTPException(401, "this needs the operator token: Authorization: Bearer <token>",
                                headers={"WWW-Authenticate": "Bearer"})
        if not token_matches(given, token.value):
            raise HTTPException(403, "the operator token is wrong")
        return caller(request)

    def operator(request: Request) -> Caller:
        """The caller, if it carries the token; it acquires or renews the lease (409 if another holds it)."""
        who = authorized(request)
        had = lease.holds(who.client)
        lease.acquire(who.client, who.name)
        if not had:
            stream.poke()
        return who

    OPERATOR = Depends(operator)  # the one dependency every command endpoint shares

    def result(reply: commands.Reply) -> models.CommandResult:
        if isinstance(reply, commands.Reject):
            raise HTTPException(409, reply.reason)
        return models.CommandResult(accepted=True, kind=reply.kind, message=reply.message)

    # -- state ------------------------------------------------------------------------------------
    @app.get("/api/status", response_model=models.ConsoleStatus, tags=["state"])
    def get_status(request: Request) -> dict[str, Any]:
        """The console's phase and start-up progress, the loop's status, the lease, recent e-stops."""
        who = caller(request)
        return console_status(service, lease, operator=who.operator, holds=who.operator and lease.holds(who.client))

    @app.get("/api/robot", response_model=models.RobotInfo, tags=["state"])
    def get_robot() -> dict[str, Any]:
        """Robot geometry and limits (``params`` as ``prs3 config --json``)."""
        p = service.robot.params
        return json_safe({"params": p.to_dict(), "home": [p.geometry.home_heave, 0.0, 0.0],
                       "home_sliders": np.asarray(service.robot.home.sliders).tolist(),
                       "stroke": list(p.geometry.stroke),
                       "max_slider_speed": p.drive.max_speed * p.drive.screw_lead / (2.0 * math.pi),
                       "dac_range": max(abs(v) for v in p.drive.dac_range),
                       "dac_limits": list(p.drive.dac_range), "period": service.period, "backend": p.hardware.backend})

    @app.get("/api/controllers", tags=["state"])
    def get_controllers() -> dict[str, Any]:
        """Every law with its gains: name, unit, default, bounds, ``stable_upper`` (as ``prs3 controllers --json``)."""
        return json_safe({"period": service.period, "controllers": service.catalog()})

    @app.get("/api/workspace", response_model=models.WorkspaceAnswer, tags=["state"])
    def get_workspace(heave: Annotated[float | None, Query(description="heave [m] (default: home)")] = None,
                      steps: Annotated[int, Query(ge=2, le=161, description="grid points per axis")] = 41,
                      span_deg: Annotated[float | None, Query(gt=0.0, le=90.0,
                                                              description="half width of the grid [deg]")] = None,
                      ) -> Any:
        """The reachable roll–pitch region at one heave, and the limit that stops each pose."""
        p = service.robot.params
        z = p.geometry.home_heave if heave is None else heave
        if not math.isfinite(z):
            return _unprocessable(f"heave [m] must be finite, got {heave}")
        span = None if span_deg is None else (-math.radians(span_deg), math.radians(span_deg))
        m = workspace_map(p, z, roll_range=span, pitch_range=span, steps=steps)
        names = np.array([REASONS[k] for k in sorted(REASONS)], dtype=object)
        return {"heave": z, "roll_deg": np.degrees(m.roll).tolist(), "pitch_deg": np.degrees(m.pitch).tolist(),
                "reachable": m.reachable.tolist(), "limit": names[m.codes.astype(int)].tolist()}

    # -- lease --------------------------------------------------------------------------------------
    @app.post("/api/lease", response_model=models.LeaseState, tags=["lease"])
    def post_lease(request: Request, body: models.LeaseRequest | None = None) -> dict[str, Any]:
        """Acquire, renew or (``take_over``) take the control lease."""
        body = body or models.LeaseRequest(name="", take_over=False)
        who = authorized(request)
        info = lease.acquire(who.client, body.name or who.name, take_over=body.take_over)
        stream.poke()
        return info.to_dict()

    @app.delete("/api/lease", tags=["lease"])
    def delete_lease(request: Request) -> dict[str, bool]:
        """Release the lease (if this client holds it)."""
        who = authorized(request)
        released = lease.release(who.client)
        stream.poke()
        return {"released": released}

    # -- commands ---------------------------------------------------------------------------------
    @app.post("/api/controller", response_model=models.CommandResult, tags=["commands"])
    def post_controller(body: models.ControllerRequest, who: Caller = OPERATOR) -> models.CommandResult:
        """Switch the law (bumplessly)."""
        return result(service.select_controller(body.name))

    @app.post("/api/gains", response_model=models.CommandResult, tags=["commands"])
    def post_gains(body: Annotated[dict[str, Any], Body(
            description="{\"gains\": {name: number or [3 numbers]}}; units and bounds: GET /api/controllers",
            examples=[{"gains": {"kp": 20000.0}}])], who: Caller = OPERATOR) -> Any:
        """New gains of the running law (checked against its bounds here, its stability in the loop)."""
        if set(body) != {"gains"} or not isinstance(body.get("gains"), dict) or not body["gains"]:
            return _unprocessable("body must be {\"gains\": {name: number or [3 numbers]}} with at least one gain")
        if len(body["gains"]) > 16:
            return _unprocessable(f"gains: at most 16 gains, got {len(body['gains'])}")
        return result(service.set_gains(body["gains"]))

    @app.post("/api/trajectory", response_model=models.CommandResult, tags=["commands"])
    def post_trajectory(body: Annotated[models.TrajectoryRequest, Body()], who: Caller = OPERATOR
                        ) -> models.CommandResult:
        """Plan and check a trajectory (workspace, slider speed), then run it."""
        return result(service.run_trajectory(body))

    @app.post("/api/trajectory/preview", response_model=models.TrajectoryPreview, tags=["commands"])
    def post_preview(request: Request, body: Annotated[models.TrajectoryRequest, Body()]) -> dict[str, Any]:
        """Sample and check a trajectory without running it (the token, not the lease: planning a
        long trajectory costs the console seconds, so viewers cannot ask for it)."""
        authorized(request)
        return service.preview(body)

    @app.post("/api/jog", response_model=models.CommandResult, tags=["commands"])
    def post_jog(body: models.JogRequest, who: Caller = OPERATOR) -> models.CommandResult:
        """Jog; moves for ``jog_hold`` seconds unless renewed; all zero stops."""
        rates = (body.heave_mps, math.radians(body.roll_dps), math.radians(body.pitch_dps))
        return result(service.jog(rates))

    @app.post("/api/home", response_model=models.CommandResult, tags=["commands"])
    def post_home(body: models.HomeRequest, who: Caller = OPERATOR) -> models.CommandResult:
        """Home the encoders (known_pose: the platform rests parked, the operator confirms)."""
        return result(service.home(body.method))

    @app.post("/api/move_home", response_model=models.CommandResult, tags=["commands"])
    def post_move_home(body: models.EmptyRequest | None = None, who: Caller = OPERATOR) -> models.CommandResult:
        """Slider move to the home pose (after homing and enabling, out of the parked pose)."""
        return result(service.move_home())

    def simple(kind: Any, summary: str) -> None:
        def endpoint(body: models.EmptyRequest | None = None, who: Caller = OPERATOR) -> models.CommandResult:
            return result(service.simple(kind))

        app.add_api_route(f"/api/{kind}", endpoint, methods=["POST"], response_model=models.CommandResult,
                          summary=summary, tags=["commands"], name=f"post_{kind}")

    simple("enable", "Amplifiers on, hold the pose (idle -> ready)")
    simple("disable", "Amplifiers off (ready -> idle)")
    simple("stop", "End the trajectory or jog, hold (running -> ready)")
    simple("park", "Move to the parked pose, amplifiers off")
    simple("reset", "Clear a fault or a released e-stop (token and lease needed)")

    @app.post("/api/estop", response_model=models.CommandResult, tags=["commands"],
              openapi_extra={"requestBody": {"content": {"application/json": {
                  "schema": models.EStopRequest.model_json_schema()}}}})
    async def post_estop(request: Request) -> models.CommandResult:
        """Emergency stop: no token needed, never refused (any body); recorded with who pressed it."""
        who = caller(request)
        cause = await _estop_cause(request)
        reply = await asyncio.to_thread(service.estop, cause, who.who(), who.operator)
        message = reply.reason if isinstance(reply, commands.Reject) else reply.message
        return models.CommandResult(accepted=True, kind="estop", message=message)

    # -- stream -----------------------------------------------------------------------------------
    @app.websocket("/api/stream")
    async def ws_stream(ws: WebSocket) -> None:
        if not _origin_ok(ws.headers.get("origin"), ws.headers.get("host"), cfg.allowed_origins):
            await ws.close(code=1008, reason="origin not allowed")
            return
        await ws.accept()
        q = stream.subscribe()
        status = service.loop_status()
        hello = {"type": "hello", "stream_rate": stream.rate, "period": status.period if status else None}
        receiver = asyncio.create_task(_drain(ws))
        try:
            await ws.send_text(json.dumps(hello))
            while not receiver.done():
                getter = asyncio.ensure_future(q.get())
                done, _ = await asyncio.wait({getter, receiver}, return_when=asyncio.FIRST_COMPLETED)
                if getter not in done:
                    getter.cancel()
                    break
                await ws.send_text(getter.result())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            stream.unsubscribe(q)
            receiver.cancel()

    # -- runs, replay, twin ---------------------------------------------------------------------------
    app.include_router(runs_router(runs, replay, authorized))
    app.include_router(twin_router(twin, authorized))
    app.include_router(scripts_router(scripts, authorized, operator))
    app.include_router(live_router(live, operator))
    app.include_router(patients_router(patients, authorized, operator))

    # -- the page and the docs ------------------------------------------------------------------------
    _mount_scene(app, scene, cfg.allowed_origins)
    _mount_docs(app, web_dir)
    _mount_web(app, web_dir)
    return app


async def _drain(ws: WebSocket) -> None:
    """Read (and ignore) what the client sends until it disconnects: the stream is read-only."""
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return


async def _estop_cause(request: Request) -> str | None:
    """The cause of an e-stop request, from any body (none, not JSON, huge): never an error."""
    data = b""
    with contextlib.suppress(Exception):
        async for chunk in request.stream():
            data += chunk
            if len(data) > models.MAX_BODY_BYTES:
                break
    try:
        obj = json.loads(data[:models.MAX_BODY_BYTES]) if data.strip() else None
    except (ValueError, RecursionError):
        return None
    cause = obj.get("cause") if isinstance(obj, dict) else None
    return None if cause is None else commands.estop_cause(cause)


def console_status(service: LoopService, lease: Lease, *, operator: bool, holds: bool) -> dict[str, Any]:
    """The :class:`~server.console.models.ConsoleStatus` of the console, as plain data."""
    status = service.loop_status()
    info = lease.info()
    return json_safe({"phase": service.phase, "progress": service.progress(), "error": service.error,
                   "loop": status.to_dict() if status is not None else None,
                   "lease": info.to_dict() if info is not None else None,
                   "you": {"operator": operator, "holds_lease": holds}, "estops": service.estops()[-10:],
                   "recording": service.recording, "stalled": service.stalled})


def _mount_scene(app: FastAPI, scene: Any, allowed_origins: tuple[str, ...]) -> None:
    """The 3D view's relay at ``/viser/`` (H2's :func:`~server.console.relay.mount_viser`), if a scene is given."""
    if scene is None:
        return
    try:
        from server.console.relay import mount_viser
    except ImportError as exc:
        log.warning("no 3D view: %s", exc)
        return
    mount_viser(app, scene, allowed_origins=allowed_origins)


def _mount_docs(app: FastAPI, web_dir: Path) -> None:
    """``/docs``: Swagger UI 5 from ``web/vendor/swagger-ui/`` (vendored: no CDN; the PyPI
    package swagger-ui-bundle carries Swagger UI 4, which cannot read OpenAPI 3.1)."""
    if not (web_dir / "vendor" / "swagger-ui" / "swagger-ui-bundle.js").is_file():
        log.warning("no /docs: %s has no vendor/swagger-ui/", web_dir)
        return

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json", title="prs3 console API",
                                   swagger_js_url=f"{_DOCS_STATIC}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{_DOCS_STATIC}/swagger-ui.css",
                                   swagger_favicon_url=f"{_DOCS_STATIC}/favicon-32x32.png",
                                   # Swagger UI's default shows a badge loaded from validator.swagger.io
                                   # (with this console's address) whenever the page is not on localhost
                                   swagger_ui_parameters={"validatorUrl": None})


def _mount_web(app: FastAPI, web_dir: Path) -> None:
    """The page: ``index.html`` at ``/``, the other files under ``/`` (a short note if it is not built yet)."""
    index = web_dir / "index.html"

    @app.get("/", include_in_schema=False)
    def page() -> Any:
        if index.is_file():
            return FileResponse(index, headers={"Cache-Control": "no-cache"})
        return HTMLResponse(_FALLBACK_PAGE)

    if web_dir.is_dir():
        app.mount("/", StaticFiles(directory=str(web_dir), check_dir=False), name="web")
