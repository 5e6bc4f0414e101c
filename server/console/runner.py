"""Running the console: :class:`ConsoleRuntime` (in-process, for tests and benches) and
:func:`run_console` (``prs3 serve``).

Usage in-process (tests, ``prs3 bench console``)::

    from server.console import ConsoleConfig, ConsoleRuntime

    config = ConsoleConfig(port=0, loop_name=f"t_{uuid4().hex[:8]}", realtime=False,
                           token_file=str(tmp_path / "token"), data_dir=str(tmp_path / "runs"))
    with ConsoleRuntime(config, scene=False) as console:   # HTTP answers at once; the loop starts on a thread
        console.wait_ready(120)                             # until GET /api/status says phase "ready"
        console.url          # "http://127.0.0.1:PORT/"  (console.port: the bound port)
        console.token        # the operator token (send "Authorization: Bearer " + console.token)
        console.service.client   # the operator LoopClient (tests may drive it directly)
    # leaving the block: platform parked, 0 V, amplifiers off, recording closed, ports freed

``scene=True`` (the default) also starts the 3D view (:class:`~server.console.scene.RobotScene`,
relayed at ``/viser/``) when its modules import. Start-up order: the HTTP server is up (and
``url`` known) when the constructor returns; ``wait_ready`` raises ``NotReadyError`` if the
loop failed to start (the reason named). Wrap tests that start a console in
``flock /tmp/prs3-rt.lock`` (it starts a control loop).
"""

from __future__ import annotations

import atexit
import errno
import logging
import re
import signal
import socket
import sys
import threading
import time
from types import FrameType
from typing import Any

import uvicorn

from server.console.app import create_app
from server.console.auth import load_token
from server.console.config import ConsoleConfig
from server.console.service import LoopService
from server.errors import ConfigError, NotReadyError, Prs3Error

__all__ = ["ConsoleRuntime", "run_console"]

log = logging.getLogger("prs3.console")
_SERVER_START = 10.0
"""Longest wait for the HTTP server to listen [s]."""


def _make_scene(service: LoopService) -> Any:
    """H2's 3D scene of the service's robot, or None (not importable, or it failed to start)."""
    try:
        from server.console.scene import RobotScene
    except ImportError as exc:
        log.warning("no 3D view: %s", exc)
        return None
    try:
        # light by default; the page asks for the dark theme per client (``?darkMode``) with its own
        scene = RobotScene(service.robot, service.latest_sample, dark=False)
        scene.start()  # viser's own server on the loopback; the relay reads its port per connection
        return scene
    except Exception as exc:  # the console runs without its 3D view rather than not at all
        log.warning("no 3D view: %s", exc)
        return None


_SECRET_LOGGERS = ("uvicorn", "uvicorn.error", "uvicorn.access", "websockets", "websockets.server")
"""Loggers that may see request headers: at DEBUG, uvicorn's WebSocket handshake logs every header
(``< authorization: Bearer ...``) on ``uvicorn.error``."""
_BEARER = re.compile(r"(?i)(bearer\s+)\S+")


class _Redact(logging.Filter):
    """Replaces the operator tokens and any ``Bearer`` credential in a log record with ``<redacted>``."""

    def __init__(self) -> None:
        super().__init__("prs3-console-redact")
        self.secrets: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:  # a malformed record is logging's business, not ours
            return True
        clean = _BEARER.sub(r"\1<redacted>", text)
        for secret in self.secrets:
            clean = clean.replace(secret, "<redacted>")
        if clean != text:
            record.msg, record.args = clean, None
        return True


_REDACT = _Redact()


def _redact_token(token: str) -> None:
    """Keep ``token`` (and any Bearer credential) out of the HTTP server's logs, whatever their level."""
    _REDACT.secrets.add(token)
    for name in _SECRET_LOGGERS:
        logger = logging.getLogger(name)
        if _REDACT not in logger.filters:
            logger.addFilter(_REDACT)


def _bind(host: str, port: int) -> socket.socket:
    """The console's listening socket on ``host:port`` (as uvicorn binds it: SO_REUSEADDR).

    Raises:
        ConfigError: the port is taken or the host is not an address of this machine (both named).
    """
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                             flags=socket.AI_PASSIVE)[0]
    except (OSError, UnicodeError) as exc:
        raise ConfigError(f"--host {host!r} is not a host name or address this machine knows: {exc}") from None
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.set_inheritable(False)  # the loop process must not hold the console's port
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise ConfigError(f"port {port} on {host} is taken (another console or program listens there): "
                              "stop it, or choose another port with --port") from None
        raise ConfigError(f"the console cannot listen on {host}:{port} (--host, --port): "
                          f"{exc.strerror or exc}") from None
    return sock


class ConsoleRuntime:
    """A running console in this process: HTTP server on a thread, loop service, 3D scene.

    Args:
        config: the settings (``port=0``: any free port).
        scene: start the 3D view (:class:`~server.console.scene.RobotScene`) if it imports.

    Raises:
        TokenFileError: the token file is unsafe or cannot be made.
        ConfigError: the HTTP server did not start listening (the port is taken), or a bad robot
            file or backend override.
    """

    def __init__(self, config: ConsoleConfig, *, scene: bool = True) -> None:
        self.config = config
        self.operator_token = load_token(config.token_path)
        self.service = LoopService(config)
        self.scene: Any = None
        self._server: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None
        self._closed = False
        # a script that ends without close() must not leave the loop process running
        atexit.register(self.close)
        try:
            self._serve(scene)
        except BaseException:
            self.close()
            raise

    def _serve(self, scene: bool) -> None:
        listener = _bind(self.config.host, self.config.port)  # before the loop: a taken port starts nothing
        try:
            self._start(listener, scene)
        finally:
            if self._server is None or not self._server.started:  # uvicorn closes it once it serves
                listener.close()

    def _start(self, listener: socket.socket, scene: bool) -> None:
        self.service.start()
        if scene:
            self.scene = _make_scene(self.service)
        app = create_app(self.service, self.operator_token, config=self.config, scene=self.scene)
        server = uvicorn.Server(uvicorn.Config(app, host=self.config.host, port=self.config.port,
                                               log_level="warning", access_log=False, lifespan="on",
                                               ws_max_size=1 << 16))
        _redact_token(self.operator_token.value)  # after uvicorn.Config: it (re)configures its loggers
        self._server = server
        self._thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, name="prs3-console-http",
                                        daemon=True)
        self._thread.start()
        deadline = time.monotonic() + _SERVER_START
        while not server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise ConfigError(f"the console's HTTP server did not start on {self.config.host}:"
                                  f"{self.config.port} within {_SERVER_START:g} s")
            time.sleep(0.01)
        self.port = int(listener.getsockname()[1])

    @property
    def token(self) -> str:
        """The operator token (for tests and benches in this process; never print it)."""
        return self.operator_token.value

    @property
    def url(self) -> str:
        """The console's address, ``http://HOST:PORT/``."""
        host = self.config.host
        return f"http://{f'[{host}]' if ':' in host else host}:{self.port}/"

    def wait_ready(self, timeout: float = 300.0) -> None:
        """Wait until the loop is up.

        Raises:
            NotReadyError: the loop failed to start (why), or it is not up within ``timeout`` [s].
        """
        deadline = time.monotonic() + timeout
        while self.service.phase != "ready":
            if self.service.phase in ("failed", "stopping"):
                raise NotReadyError(f"the console's loop is {self.service.phase}: {self.service.error}")
            if time.monotonic() > deadline:
                raise NotReadyError(f"the console's loop did not get ready within {timeout:g} s")
            time.sleep(0.05)

    def close(self) -> None:
        """Stop: park, 0 V and amplifiers off, recording closed, 3D view and HTTP server stopped. Idempotent."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        self.service.close()  # the HTTP server still answers meanwhile: an e-stop during the park works
        if self.scene is not None:
            try:
                self.scene.stop()
            except Exception as exc:
                log.error("stopping the 3D view: %s", exc)
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def __enter__(self) -> ConsoleRuntime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_console(config: ConsoleConfig) -> int:
    """``prs3 serve``: start, print where the console and the token are, run until Ctrl-C or SIGTERM, stop cleanly.

    Prints exactly two lines on stdout: ``console: http://HOST:PORT/`` and where the operator
    token is (its file, or ``PRS3_TOKEN``; never the token itself). Returns the exit code.
    """
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        if stop.is_set():
            print("prs3 serve: stopping (parking the platform), please wait", file=sys.stderr)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            runtime = ConsoleRuntime(config)
        except Prs3Error as exc:
            print(f"prs3 serve: {exc}", file=sys.stderr)
            return 2
        try:
            print(f"console: {runtime.url}", flush=True)
            print(runtime.operator_token.where, flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            runtime.close()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
