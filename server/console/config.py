"""Settings of the operator console (:class:`ConsoleConfig`), checked on construction."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from server.control.link.shm import NAME_RULE, check_name
from server.errors import ConfigError, SharedStateError

__all__ = ["ConsoleConfig", "default_data_dir", "default_token_file"]


def default_token_file() -> Path:
    """Where the operator token lives by default: ``$XDG_CONFIG_HOME/prs3/token`` (``~/.config/prs3/token``)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "prs3" / "token"


def default_data_dir() -> Path:
    """Where the console keeps its runs catalog and run files by default: ``$PRS3_DATA_DIR``, else the
    user's data directory (:func:`server.runs.paths.default_data_dir`, ``~/.local/share/prs3`` on Linux)."""
    from server.runs.paths import default_data_dir as runs_data_dir

    return runs_data_dir()


@dataclass(frozen=True)
class ConsoleConfig:
    """Settings of one console (``prs3 serve``'s options).

    Attributes:
        host: address to bind (the loopback unless told otherwise).
        port: TCP port; 0 = any free port (tests; the bound one is ``ConsoleRuntime.port``).
        robot_file: robot TOML (None: the default robot, the virtual one).
        model_file: identified model (None: the nominal dynamics).
        backend: ``"sim"`` or ``"comedi"``; None = the robot file's ``[hardware] backend``.
        token_file: the operator token's file (None: :func:`default_token_file`).
        data_dir: the runs catalog (``catalog.sqlite``) and run files (``runs/``) (None: :func:`default_data_dir`).
        loop_name: the control loop's shared-state name.
        realtime: run the loop with real-time settings (SCHED_FIFO, mlock, ...).
        stream_rate: WebSocket sample frames per second [Hz], independent of the loop rate.
        lease_timeout: without a renewal from its holder for this long the lease is free [s].
        jog_hold: a jog command moves for this long unless renewed (the dead-man) [s].
        allowed_origins: extra WebSocket origins besides the console's own (``http://host:port``).
        record: record every motion of the loop into its own run in ``data_dir``'s catalog.
        retention_runs: keep at most this many runs (the oldest unpinned removed first at start; None: all).
        retention_bytes: keep at most this many bytes of run files, likewise [bytes] (None: no bound).
        startup_timeout: longest the loop may take to start (kernels compiled the first time) [s].
        park_timeout: at shutdown, longest wait for the platform to park before 0 V [s].
        test_hooks: start the loop with its test hooks (``LoopOptions.test_hooks``: SetDisturbance on
            the sim backend; tests only).
    """

    host: str = "127.0.0.1"
    port: int = 8000
    robot_file: str | None = None
    model_file: str | None = None
    backend: Literal["sim", "comedi"] | None = None
    token_file: str | None = None
    data_dir: str | None = None
    loop_name: str = "prs3_console"
    realtime: bool = True
    stream_rate: float = 60.0
    lease_timeout: float = 15.0
    jog_hold: float = 0.3
    allowed_origins: tuple[str, ...] = ()
    record: bool = True
    startup_timeout: float = 300.0
    park_timeout: float = 30.0
    retention_runs: int | None = None
    retention_bytes: int | None = None
    test_hooks: bool = False

    def __post_init__(self) -> None:
        """Validate every field; a ConfigError names the field, its unit and the bound."""
        if not (isinstance(self.host, str) and self.host):
            _fail("host", self.host, "", "a non-empty host name or address")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            _fail("port", self.port, "", "an integer in [0, 65535]")
        for key in ("robot_file", "model_file", "token_file", "data_dir"):
            value = getattr(self, key)
            if value is not None:
                if not (isinstance(value, (str, os.PathLike)) and str(value)):
                    _fail(key, value, "", "None or a non-empty path")
                object.__setattr__(self, key, str(value))
        if self.backend not in (None, "sim", "comedi"):
            _fail("backend", self.backend, "", "None, 'sim' or 'comedi'")
        try:
            check_name(self.loop_name)
        except SharedStateError:
            _fail("loop_name", self.loop_name, "", NAME_RULE)
        for key in ("realtime", "record", "test_hooks"):
            if not isinstance(getattr(self, key), bool):
                _fail(key, getattr(self, key), "", "True or False")
        _number(self, "stream_rate", "Hz", 1.0, 1000.0)
        _number(self, "lease_timeout", "s", 0.1, 86400.0)
        _number(self, "jog_hold", "s", 0.02, 5.0)
        _number(self, "startup_timeout", "s", 1.0, 3600.0)
        _number(self, "park_timeout", "s", 0.0, 600.0)
        for key, unit, low in (("retention_runs", "", 1), ("retention_bytes", "bytes", 1 << 20)):
            value = getattr(self, key)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < low):
                _fail(key, value, unit, f"None or an integer >= {low}")
        origins = self.allowed_origins
        if isinstance(origins, str) or not all(isinstance(o, str) and o for o in origins):
            _fail("allowed_origins", origins, "", "a sequence of origins like 'http://host:port'")
        object.__setattr__(self, "allowed_origins", tuple(o.rstrip("/") for o in origins))

    @property
    def token_path(self) -> Path:
        """The token file in use."""
        return Path(self.token_file) if self.token_file is not None else default_token_file()

    @property
    def data_path(self) -> Path:
        """The data directory in use (the runs catalog and run files)."""
        return Path(self.data_dir) if self.data_dir is not None else default_data_dir()


def _fail(key: str, value: object, unit: str, bound: str) -> None:
    text = repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    raise ConfigError(f"ConsoleConfig.{key} = {text}{f' [{unit}]' if unit else ''} must be {bound}")


def _number(c: ConsoleConfig, key: str, unit: str, low: float, high: float) -> None:
    value = getattr(c, key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(key, value, unit, f"a finite number in [{low:g}, {high:g}]")
    if not low <= value <= high:
        _fail(key, value, unit, f"in [{low:g}, {high:g}]")
    object.__setattr__(c, key, float(value))
