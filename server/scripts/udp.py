"""Live vehicle telemetry over UDP on the loopback (a game or a vehicle simulator sends, prs3 cues).

:class:`TelemetryReceiver` binds a UDP socket on 127.0.0.1 (or ::1; nothing else: the
telemetry never comes from the network) and reads datagrams of one sample each, in either form:

- **JSON** (UTF-8): an object with the telemetry CSV's keys (:data:`~server.scripts.telemetry.CSV_HEADER`)::

      {"time_s": 12.34, "accel_x_mps2": -3.2, "accel_y_mps2": 0.4, "accel_z_mps2": 0.05,
       "roll_rate_dps": 1.5, "pitch_rate_dps": -0.7}

  every key present and a finite number; no other key;
- **binary**: exactly 48 bytes, six little-endian IEEE-754 doubles (``struct`` format ``<6d``)
  in the same order and units (time_s, accel x/y/z [m/s²], roll and pitch rate [deg/s]).

Frame and signs as the CSV's (README, Conventions: occupant facing +x, left +y, up +z;
acceleration without gravity). :meth:`TelemetryReceiver.poll` returns the samples waiting
(SI units: rates in rad/s) and never raises: a malformed datagram is counted
(:attr:`~TelemetryReceiver.malformed`) and its reason kept (:attr:`~TelemetryReceiver.last_error`).
:func:`encode_json` and :func:`encode_binary` make the datagrams (for senders and tests).
"""

from __future__ import annotations

import ipaddress
import json
import math
import socket
import struct
from types import TracebackType

from server.errors import ConfigError
from server.scripts.telemetry import CSV_HEADER, TelemetrySample

__all__ = ["BINARY_FORMAT", "MAX_DATAGRAM", "TelemetryReceiver", "decode", "encode_binary", "encode_json"]

BINARY_FORMAT = "<6d"
"""struct format of a binary datagram: time_s, accel_x/y/z_mps2, roll_rate_dps, pitch_rate_dps."""
MAX_DATAGRAM = 2048
"""Longest datagram read [bytes]; a longer one is malformed."""
_BINARY = struct.Struct(BINARY_FORMAT)


def encode_json(sample: TelemetrySample) -> bytes:
    """The JSON datagram of ``sample``."""
    return json.dumps(sample.to_dict()).encode("utf-8")


def encode_binary(sample: TelemetrySample) -> bytes:
    """The 48-byte ``<6d`` datagram of ``sample``."""
    return _BINARY.pack(*sample.to_dict().values())


def _sample(values: list[float]) -> TelemetrySample:
    t, ax, ay, az, roll_dps, pitch_dps = values
    return TelemetrySample.of(t, (ax, ay, az), (math.radians(roll_dps), math.radians(pitch_dps)))


def decode(data: bytes) -> TelemetrySample:
    """The sample of one datagram (JSON or binary, see the module docstring).

    Raises:
        ConfigError: the datagram is neither form, misses or adds a key, or holds a value that
            is not a finite number (the key and the unit named).
    """
    # 48 bytes is always the binary form: a JSON object with the six keys is twice as long, and a
    # binary sample may well start with the byte of "{" (a first-byte test misread 4 % of them)
    if len(data) == _BINARY.size:
        values = list(_BINARY.unpack(data))
        for name, v in zip(CSV_HEADER, values, strict=True):
            if not math.isfinite(v):
                raise ConfigError(f"binary datagram: {name} is {v!r}, not a finite number")
        return _sample(values)
    if len(data) > MAX_DATAGRAM:
        raise ConfigError(f"datagram of {len(data)} bytes is longer than {MAX_DATAGRAM} bytes")
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise ConfigError(f"datagram of {len(data)} bytes is neither JSON nor the 48-byte binary form "
                          f"({BINARY_FORMAT})") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"JSON datagram must be an object with keys {', '.join(CSV_HEADER)}, "
                          f"got {type(obj).__name__}")
    missing = [k for k in CSV_HEADER if k not in obj]
    if missing:
        raise ConfigError(f"JSON datagram misses {', '.join(missing)}")
    extra = sorted(set(obj) - set(CSV_HEADER))
    if extra:
        raise ConfigError(f"JSON datagram has unknown key {extra[0]!r}; the keys are {', '.join(CSV_HEADER)}")
    values = []
    for name in CSV_HEADER:
        v = obj[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            unit = "s" if name == "time_s" else ("deg/s" if name.endswith("_dps") else "m/s²")
            raise ConfigError(f"JSON datagram: {name} must be a finite number [{unit}], got {v!r}")
        values.append(float(v))
    return _sample(values)


class TelemetryReceiver:
    """A non-blocking UDP receiver of telemetry datagrams on the loopback.

    Args:
        port: UDP port (0: any free one, see :attr:`port`).
        host: a loopback address ("127.0.0.1" default, "::1", "localhost").

    Raises:
        ConfigError: ``host`` is not a loopback address, or the port is out of [0, 65535].
        OSError: the port cannot be bound (in use).
    """

    def __init__(self, port: int = 0, host: str = "127.0.0.1") -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(f"telemetry port must be an integer in [0, 65535], got {port!r}")
        address = "127.0.0.1" if host == "localhost" else host
        try:
            loopback = ipaddress.ip_address(address).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise ConfigError(f"telemetry host must be a loopback address (127.0.0.1, ::1, localhost), got {host!r}")
        family = socket.AF_INET6 if ":" in address else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.bind((address, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self.host = address
        self.received = 0
        """Good samples returned by :meth:`poll` so far."""
        self.malformed = 0
        """Datagrams refused so far."""
        self.last_error = ""
        """Why the last refused datagram was refused ("" if none)."""

    @property
    def port(self) -> int:
        """The bound UDP port."""
        return int(self._sock.getsockname()[1])

    def poll(self, max_samples: int = 1000) -> list[TelemetrySample]:
        """The samples waiting (at most ``max_samples``), oldest first; never blocks, never raises."""
        out: list[TelemetrySample] = []
        while len(out) < max_samples:
            try:
                data = self._sock.recv(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # closed, or an ICMP error reported on the socket
                self.last_error = f"socket: {exc}"
                break
            try:
                out.append(decode(data))
            except Exception as exc:  # poll never raises: a bad datagram is counted, whatever broke
                self.malformed += 1
                self.last_error = str(exc) if isinstance(exc, ConfigError) else f"{type(exc).__name__}: {exc}"
        self.received += len(out)
        return out

    def close(self) -> None:
        """Release the port."""
        self._sock.close()

    def __enter__(self) -> TelemetryReceiver:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
