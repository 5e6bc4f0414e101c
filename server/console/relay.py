"""viser through the console's one port: :func:`mount_viser`.

viser's server listens on the loopback only (:class:`~server.console.scene.RobotScene`). The
console serves viser's client page from the installed wheel (a single offline file: no CDN)
and relays its WebSocket frames both ways to viser, so that the browser needs the console's
port alone. Routes:

- ``GET /viser/``: viser's client ``index.html``. Without ``?websocket=`` the client connects
  to ``ws(s)://<host>/viser`` (its page URL without the slash), which is relayed too; an
  explicit ``?websocket=ws://<host>:<port>/viser/ws`` must be an absolute URL (the client
  opens it from a blob worker, where a path does not resolve).
- ``WS /viser/ws`` (and ``WS /viser``): the relay. The client's ``viser-v<version>``
  subprotocol is passed on and echoed. Frames from the browser are msgpack maps with a
  ``type`` key (viser's ``Message.deserialize``); a ``ShareUrlRequest`` (and its
  ``ShareUrlDisconnect``) is dropped, as are text frames and frames that do not decode.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from pathlib import Path
from urllib.parse import urlsplit

import msgspec
import viser
import websockets
from fastapi import FastAPI, WebSocket
from fastapi.responses import HTMLResponse
from starlette.websockets import WebSocketDisconnect

from server.console.scene import RobotScene
from server.errors import SceneError

__all__ = ["BLOCKED_MESSAGES", "VISER_CLIENT", "client_message_type", "mount_viser"]

_log = logging.getLogger(__name__)

VISER_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
"""viser's built client page inside the installed wheel."""

BLOCKED_MESSAGES = frozenset({"ShareUrlRequest", "ShareUrlDisconnect"})
"""Client messages the relay never forwards: the share tunnel would publish the console."""

_MAX_FRAME = 50 * 1024 * 1024  # [byte] as viser's own server allows (scene uploads, renders)


def client_message_type(frame: bytes) -> str | None:
    """The ``type`` of one browser-to-viser frame (a msgpack map), or None if it is not one."""
    try:
        mapping = msgspec.msgpack.decode(frame)
    except msgspec.DecodeError:
        return None
    if not isinstance(mapping, dict):
        return None
    kind = mapping.get("type")
    return kind if isinstance(kind, str) else None


def _origin_allowed(websocket: WebSocket, allowed: frozenset[str]) -> bool:
    """Origin absent (not a browser), the console's own host, or listed."""
    origin = websocket.headers.get("origin")
    if origin is None:
        return True
    if origin in allowed:
        return True
    return urlsplit(origin).netloc == websocket.headers.get("host", "")


_SOFTWARE_GL_SCRIPT = b"""<script>
/* prs3: with ?noAntialias (the console page adds it when WebGL is rendered in software, no GPU)
   WebGL contexts are made without multisampling: in software GL (SwiftShader) MSAA costs about a
   third of each frame of the 3D view; viser has no setting for it. */
(() => {
  if (!new URLSearchParams(location.search).has("noAntialias")) return;
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (kind, options) {
    if (kind === "webgl" || kind === "webgl2") options = Object.assign({}, options, { antialias: false });
    return getContext.call(this, kind, options);
  };
})();
</script>"""


def _with_software_gl_settings(page: bytes) -> bytes:
    """viser's client page with :data:`_SOFTWARE_GL_SCRIPT` first in its head (before viser's code runs)."""
    head = page.find(b"<head>")
    if head < 0:
        raise SceneError("viser's client page has no <head>: cannot add the software-GL settings")
    at = head + len(b"<head>")
    return page[:at] + _SOFTWARE_GL_SCRIPT + page[at:]


def mount_viser(app: FastAPI, scene: RobotScene, *, allowed_origins: tuple[str, ...] = ()) -> None:
    """Add ``GET /viser/`` and the ``WS /viser/ws`` relay to viser's loopback port.

    Args:
        app: the console's application.
        scene: the 3D scene; it must be started before the first browser connects
            (``scene.port`` is read per connection, so the routes may be added earlier).
        allowed_origins: extra WebSocket origins besides the console's own host.
    """
    page = _with_software_gl_settings(VISER_CLIENT.read_bytes())
    allowed = frozenset(allowed_origins)

    @app.get("/viser/", include_in_schema=False)
    async def viser_client() -> HTMLResponse:
        return HTMLResponse(page, headers={"Cache-Control": "no-cache"})

    async def relay(websocket: WebSocket) -> None:
        if not _origin_allowed(websocket, allowed):
            await websocket.close(code=1008, reason="origin not allowed")
            return
        try:
            port = scene.port
        except SceneError:
            await websocket.close(code=1013, reason="3D view not started")
            return
        offered = [p for p in websocket.scope.get("subprotocols", []) if p.startswith("viser-v")]
        try:
            upstream = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=offered or None,
                                                max_size=_MAX_FRAME, compression=None, open_timeout=5.0)
        except (OSError, websockets.InvalidHandshake, TimeoutError):
            _log.warning("3D relay: viser on 127.0.0.1:%d did not accept the connection", port)
            await websocket.close(code=1011, reason="3D view unavailable")
            return
        await websocket.accept(subprotocol=upstream.subprotocol)
        tasks = [asyncio.create_task(_browser_to_viser(websocket, upstream)),
                 asyncio.create_task(_viser_to_browser(upstream, websocket))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await upstream.close()
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await websocket.close()

    app.add_api_websocket_route("/viser/ws", relay)
    app.add_api_websocket_route("/viser", relay)


async def _browser_to_viser(websocket: WebSocket, upstream: websockets.ClientConnection) -> None:
    while True:
        event = await websocket.receive()
        if event["type"] == "websocket.disconnect":
            return
        frame = event.get("bytes")
        if frame is None:  # viser speaks binary msgpack only
            continue
        kind = client_message_type(frame)
        if kind is None or kind in BLOCKED_MESSAGES:
            if kind is not None:
                _log.warning("3D relay: dropped a %s from a browser (share tunnels are disabled)", kind)
            continue
        await upstream.send(frame)


async def _viser_to_browser(upstream: websockets.ClientConnection, websocket: WebSocket) -> None:
    with contextlib.suppress(websockets.ConnectionClosed):
        async for frame in upstream:
            if isinstance(frame, bytes):
                await websocket.send_bytes(frame)
            else:
                await websocket.send_text(frame)
