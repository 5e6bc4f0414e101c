"""The 3D view through the console's one port: viser's page, the WebSocket relay, no share tunnel."""

from __future__ import annotations

import asyncio
import logging
import re
import socket
import threading
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import msgspec
import pytest
import uvicorn
import viser
import viser._viser
import websockets
import zstandard
from fastapi import FastAPI
from viser import _messages as viser_messages

from server.console.relay import client_message_type, mount_viser
from server.console.scene import RobotScene
from tests._async import run_async
from tests.unit.test_console_scene import ROBOT, Source, make_sample

SUBPROTOCOL = f"viser-v{viser.__version__}"
HARMLESS_URLS = {"http://www.w3.org/2000/svg"}
"""URLs the client page may name without fetching them (an XML namespace)."""


@dataclass
class Console:
    """A console app with only the viser routes, served by uvicorn on a free loopback port."""

    port: int
    scene: RobotScene
    source: Source

    @property
    def relay_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/viser/ws"


@pytest.fixture
def console() -> Iterator[Console]:
    source = Source()
    scene = RobotScene(ROBOT, source, rate=60.0)
    scene.start()
    app = FastAPI()
    mount_viser(app, scene)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.01)
    try:
        yield Console(sock.getsockname()[1], scene, source)
    finally:
        server.should_exit = True
        thread.join(timeout=10.0)
        sock.close()
        scene.stop()


def decode_frame(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one viser server-to-client frame (zstd-compressed msgpack, infra/_infra.py)."""
    size = int.from_bytes(frame[:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


def encode(message: viser_messages.Message) -> bytes:
    """One client-to-viser frame, as viser's client sends it (a msgpack map with a type)."""
    return msgspec.msgpack.encode(message.as_serializable_dict([]))


def camera_message() -> viser_messages.ViewerCameraMessage:
    return viser_messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, -1.0, 1.0), fov=1.0, near=0.01, far=100.0,
        image_height=480, image_width=640, look_at=(0.0, 0.0, 0.2), up_direction=(0.0, 0.0, 1.0))


async def collect(url: str, until: Any, *, limit: float = 20.0) -> list[dict[str, Any]]:
    """Messages received from a viser WebSocket until ``until(messages)`` holds (or ``limit`` s)."""
    seen: list[dict[str, Any]] = []
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:  # type: ignore[list-item]
        async with asyncio.timeout(limit):
            while not until(seen):
                frame = await ws.recv()
                assert isinstance(frame, bytes)
                seen += decode_frame(frame)
    return seen


def names(messages: list[dict[str, Any]], kind: str) -> set[str]:
    return {m.get("name", "") for m in messages if m["type"] == kind}


def test_client_page_is_offline(console: Console) -> None:
    """GET /viser/ serves viser's client page from the wheel, naming no URL it would fetch."""
    with urllib.request.urlopen(f"http://127.0.0.1:{console.port}/viser/?websocket=x", timeout=10) as response:
        assert response.status == 200
        assert response.headers["content-type"].startswith("text/html")
        page = response.read().decode()
    assert "<title>Viser</title>" in page
    assert len(page) > 100_000  # the whole client, not a loader
    # the software-GL settings run first in the head, before viser's own code
    assert page.index('has("noAntialias")') < page.index("<title>Viser</title>")
    urls = set(re.findall(r"https?://[^\s\"'<>)]+", page))
    assert urls <= HARMLESS_URLS, urls - HARMLESS_URLS
    assert not re.search(r"<script[^>]+src=|<link[^>]+stylesheet[^>]+href=[\"']?(https?:)?//", page)


def test_relay_carries_the_scene(console: Console) -> None:
    """A WebSocket client through /viser/ws receives the robot's meshes, then pose updates."""
    def has_scene(messages: list[dict[str, Any]]) -> bool:
        return {"/platform", "/rod3"} <= names(messages, "FrameMessage") | names(messages, "CylinderMessage")

    scene_messages = run_async(collect(console.relay_url, has_scene))
    assert {"/slider1", "/slider2", "/slider3"} <= names(scene_messages, "BoxMessage")
    assert {"/rod1", "/rod2", "/rod3", "/rail1", "/ghost_rod1"} <= names(scene_messages, "CylinderMessage")

    async def moved() -> list[dict[str, Any]]:
        async def change_soon() -> None:
            await asyncio.sleep(0.5)
            console.source.sample = make_sample((0.47, 0.1, -0.05), index=7)

        task = asyncio.create_task(change_soon())
        out = await collect(console.relay_url,
                            lambda ms: "/platform" in names(ms, "SetOrientationMessage") and task.done())
        await task
        return out

    updates = run_async(moved())
    assert "/rod1" in names(updates, "SetPositionMessage")
    assert console.scene.frames >= 2


def test_relay_drops_share_request(console: Console, monkeypatch: pytest.MonkeyPatch) -> None:
    """A ShareUrlRequest sent through the relay never reaches viser; the next message does."""
    arrived: list[str] = []
    camera = threading.Event()
    connection = console.scene.server._websock_server
    connection.register_handler(viser_messages.ShareUrlRequest, lambda c, m: arrived.append("share"))
    connection.register_handler(viser_messages.ViewerCameraMessage, lambda c, m: camera.set())
    tunnels: list[tuple[Any, ...]] = []
    monkeypatch.setattr(viser._viser, "ViserTunnel", lambda *args: tunnels.append(args))

    async def send() -> None:
        async with websockets.connect(console.relay_url, subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
            await ws.send(encode(viser_messages.ShareUrlRequest()))
            await ws.send(encode(camera_message()))
            await asyncio.to_thread(camera.wait, 20.0)

    run_async(send())
    assert camera.is_set(), "the relay forwarded nothing"
    assert arrived == [] and tunnels == []


def test_viser_refuses_direct_share_request(console: Console, monkeypatch: pytest.MonkeyPatch,
                                             caplog: pytest.LogCaptureFixture) -> None:
    """A ShareUrlRequest sent straight to viser's loopback port is refused: no tunnel is created."""
    created = threading.Event()
    camera = threading.Event()
    monkeypatch.setattr(viser._viser, "ViserTunnel", lambda *args: created.set())
    console.scene.server._websock_server.register_handler(viser_messages.ViewerCameraMessage,
                                                          lambda c, m: camera.set())

    async def send() -> None:
        url = f"ws://127.0.0.1:{console.scene.port}"
        async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
            await ws.send(encode(viser_messages.ShareUrlRequest()))
            await ws.send(encode(camera_message()))
            await asyncio.to_thread(camera.wait, 20.0)

    with caplog.at_level(logging.WARNING, logger="server.console.scene"):
        run_async(send())
        assert camera.is_set()
        # viser's own handler ran the tunnel on a pool thread: give such a thread time to show itself.
        assert not created.wait(1.0)
    assert not console.scene.server.request_share_url()
    assert not created.is_set()
    assert "refused a viser share-tunnel request" in caplog.text


def test_viser_listens_on_loopback_only(console: Console) -> None:
    """viser's port is bound to 127.0.0.1 alone (per the kernel's socket table)."""
    port = f"{console.scene.port:04X}"
    listening = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as rows:
            for row in list(rows)[1:]:
                local, state = row.split()[1], row.split()[3]
                address, local_port = local.split(":")
                if local_port == port and state == "0A":
                    listening.append(address)
    assert listening == ["0100007F"]
    assert console.scene.server.get_host() == "127.0.0.1"


def test_client_message_type_decodes_viser_frames() -> None:
    """The relay reads a client frame's type as viser's Message.deserialize does; junk has none."""
    frame = encode(camera_message())
    assert client_message_type(frame) == "ViewerCameraMessage"
    assert type(viser_messages.Message.deserialize(frame)).__name__ == "ViewerCameraMessage"
    assert client_message_type(encode(viser_messages.ShareUrlRequest())) == "ShareUrlRequest"
    assert client_message_type(b"\xc1junk") is None
    assert client_message_type(msgspec.msgpack.encode([1, 2])) is None

