"""Who may command the robot: the operator token and the control lease.

The token is one secret shared by the operators of this console (``secrets.token_urlsafe``,
256 bits), made on the first start and kept in a file of mode 0600; ``PRS3_TOKEN`` in the
environment overrides the file. Requests carry it as ``Authorization: Bearer <token>``
(never in a URL, so no access log holds it) and it is compared in constant time.

The :class:`Lease` makes one operator (one page, one script) the holder of control at a
time: a second one with the token is refused (naming the holder) until the holder releases
it, stays silent for ``timeout`` seconds, or the second one takes it over explicitly.
"""

from __future__ import annotations

import hmac
import os
import secrets
import stat
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from server.errors import LeaseError, TokenFileError

__all__ = ["ENV_TOKEN", "Lease", "LeaseInfo", "OperatorToken", "load_token", "token_matches"]

ENV_TOKEN = "PRS3_TOKEN"
"""Environment variable whose value, when set, is the operator token (the file is not used)."""
_TOKEN_BYTES = 32
_MIN_ENV_LENGTH = 16


@dataclass(frozen=True)
class OperatorToken:
    """The operator token and where it came from (``path`` None: the environment)."""

    value: str
    path: Path | None
    created: bool = False

    def __repr__(self) -> str:  # never print the secret
        return f"OperatorToken(path={self.path!s}, created={self.created})"

    @property
    def where(self) -> str:
        """A line for people saying where the token is (never the token)."""
        if self.path is None:
            return f"operator token: from the environment variable {ENV_TOKEN}"
        return f"operator token: in {self.path} (mode 0600{', created now' if self.created else ''})"


def load_token(path: str | Path, *, environ: Mapping[str, str] | None = None) -> OperatorToken:
    """The operator token: ``$PRS3_TOKEN`` if set, else the file's, made on the first call.

    The file is created with ``O_CREAT | O_EXCL`` and mode 0600 (its directory with 0700),
    so no other user ever sees a partly written or readable token.

    Raises:
        TokenFileError: ``PRS3_TOKEN`` is shorter than 16 characters; the file exists but is
            readable or writable by group or others (its mode named; ``chmod 600`` it), is
            empty, or cannot be read or created.
    """
    env = os.environ if environ is None else environ
    given = env.get(ENV_TOKEN)
    if given is not None:
        given = given.strip()
        if len(given) < _MIN_ENV_LENGTH:
            raise TokenFileError(f"{ENV_TOKEN} must hold at least {_MIN_ENV_LENGTH} characters, "
                                 f"got {len(given)}")
        return OperatorToken(given, None)
    file = Path(path).expanduser()
    created = False
    if not file.exists():
        created = _create(file)
    return OperatorToken(_read(file), file, created)


def _create(file: Path) -> bool:
    """Write a new token into ``file``; False if another process made it first."""
    token = secrets.token_urlsafe(_TOKEN_BYTES)
    try:
        file.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return False
    except OSError as exc:
        raise TokenFileError(f"token file {file} cannot be created: {exc.strerror or exc}") from None
    with os.fdopen(fd, "w", encoding="ascii") as out:
        out.write(token + "\n")
    return True


def _read(file: Path) -> str:
    try:
        info = file.stat()
    except OSError as exc:
        raise TokenFileError(f"token file {file} cannot be read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise TokenFileError(f"token file {file} is not a regular file")
    mode = stat.S_IMODE(info.st_mode)
    if mode & 0o077:
        raise TokenFileError(f"token file {file} has mode {mode:04o}: group or others may read it; the token "
                             f"must be private (mode 0600): run `chmod 600 {file}`, or delete it for a new one")
    try:
        token = file.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise TokenFileError(f"token file {file} cannot be read: {exc}") from None
    if len(token) < _MIN_ENV_LENGTH:
        raise TokenFileError(f"token file {file} holds {len(token)} characters, at least {_MIN_ENV_LENGTH} "
                             "needed: delete it for a new one")
    return token


def token_matches(given: str | None, token: str) -> bool:
    """Whether ``given`` is the token (constant-time comparison; None never matches)."""
    if given is None:
        return False
    return hmac.compare_digest(given.encode("utf-8", "replace"), token.encode("utf-8"))


@dataclass(frozen=True)
class LeaseInfo:
    """Who holds the lease: client id, display name, since [s, Unix time], expires in [s]."""

    holder: str
    name: str
    since: float
    expires_in_s: float

    def to_dict(self) -> dict[str, object]:
        return {"holder": self.holder, "name": self.name, "since": self.since, "expires_in_s": self.expires_in_s}


class Lease:
    """One holder of control at a time, free again after ``timeout`` [s] without a renewal.

    Thread-safe. ``clock`` is monotonic [s] (injectable for tests); ``since`` is reported as
    Unix time.

    Args:
        timeout: a holder silent for this long loses the lease [s].
        clock: monotonic clock [s].
    """

    def __init__(self, timeout: float = 15.0, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout = float(timeout)
        self._clock = clock
        self._lock = threading.Lock()
        self._holder = ""
        self._name = ""
        self._since = 0.0
        self._renewed = -float("inf")

    def _held(self, now: float) -> bool:
        return bool(self._holder) and now - self._renewed <= self.timeout

    def info(self) -> LeaseInfo | None:
        """The current holder, or None when the lease is free (or expired)."""
        with self._lock:
            now = self._clock()
            if not self._held(now):
                return None
            return LeaseInfo(self._holder, self._name, self._since, self.timeout - (now - self._renewed))

    def holds(self, client: str) -> bool:
        """Whether ``client`` holds the lease now."""
        with self._lock:
            return self._held(self._clock()) and self._holder == client

    def acquire(self, client: str, name: str = "", *, take_over: bool = False) -> LeaseInfo:
        """Acquire or renew the lease for ``client`` (display ``name``); ``take_over`` takes it from another.

        Raises:
            LeaseError: another client holds it and ``take_over`` is False (holder, name, since named).
        """
        with self._lock:
            now = self._clock()
            if self._held(now) and self._holder != client and not take_over:
                held_for = now - self._renewed
                who = f"{self._name} ({self._holder})" if self._name else self._holder
                since = time.strftime("%H:%M:%S", time.localtime(self._since))
                raise LeaseError(f"control is held by {who} since {since}"
                                 f" (renewed {held_for:.1f} s ago; free after {self.timeout:g} s of silence); "
                                 "to take over: POST /api/lease {\"take_over\": true}",
                                 holder=self._holder, name=self._name, since=self._since)
            if self._holder != client or not self._held(now):  # a new holding: since now, its own name
                self._since = time.time()
                self._name = name
            elif name:
                self._name = name
            self._holder = client
            self._renewed = now
            return LeaseInfo(self._holder, self._name, self._since, self.timeout)

    def release(self, client: str) -> bool:
        """Release the lease if ``client`` holds it; whether it did."""
        with self._lock:
            if self._holder != client or not self._held(self._clock()):
                return False
            self._holder = self._name = ""
            self._renewed = -float("inf")
            return True
