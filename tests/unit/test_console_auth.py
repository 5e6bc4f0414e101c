"""The console's operator token file and control lease (server.console.auth)."""

from __future__ import annotations

import os
import stat

import pytest

from server.console.auth import ENV_TOKEN, Lease, load_token, token_matches
from server.errors import LeaseError, TokenFileError


class Clock:
    """A hand-driven monotonic clock [s]."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_token_file_created_with_mode_0600(tmp_path):
    """The first load creates the token file with mode 0600 and a 256-bit URL-safe token."""
    path = tmp_path / "cfg" / "token"
    token = load_token(path, environ={})
    assert token.created and token.path == path
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert len(token.value) >= 43 and path.read_text().strip() == token.value


def test_token_generated_once(tmp_path):
    """A second load reads the same token back and does not create a new one."""
    path = tmp_path / "token"
    first = load_token(path, environ={})
    second = load_token(path, environ={})
    assert second.value == first.value and not second.created


def test_token_never_in_repr_or_where(tmp_path):
    """Neither repr() nor the 'where' line shows the secret."""
    token = load_token(tmp_path / "token", environ={})
    assert token.value not in repr(token) and token.value not in token.where
    assert str(tmp_path / "token") in token.where


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660])
def test_token_file_readable_by_others_refused(tmp_path, mode):
    """An existing token file readable or writable by group/others is refused, naming its mode and the fix."""
    path = tmp_path / "token"
    path.write_text("x" * 43 + "\n")
    os.chmod(path, mode)
    with pytest.raises(TokenFileError, match=f"mode {mode:04o}.*chmod 600"):
        load_token(path, environ={})


def test_env_token_overrides_file(tmp_path):
    """PRS3_TOKEN is the token when set; no file is created."""
    path = tmp_path / "token"
    token = load_token(path, environ={ENV_TOKEN: "s3cret-token-from-env"})
    assert token.value == "s3cret-token-from-env" and token.path is None
    assert not path.exists() and ENV_TOKEN in token.where


def test_short_env_token_refused(tmp_path):
    """A PRS3_TOKEN shorter than 16 characters is refused."""
    with pytest.raises(TokenFileError, match="at least 16"):
        load_token(tmp_path / "token", environ={ENV_TOKEN: "short"})


def test_token_matches():
    """Only the exact token matches; None and near misses do not."""
    assert token_matches("abc" * 10, "abc" * 10)
    assert not token_matches(None, "abc" * 10)
    assert not token_matches("abc" * 10 + "x", "abc" * 10)


def test_lease_acquire_and_renew():
    """A free lease is acquired; its holder renews it; another client is refused, naming the holder."""
    clock = Clock()
    lease = Lease(10.0, clock=clock)
    assert lease.info() is None
    lease.acquire("tab-a", "Ada")
    clock.now += 8.0
    lease.acquire("tab-a")  # renews, keeps the name
    clock.now += 8.0
    info = lease.info()
    assert info is not None and info.holder == "tab-a" and info.name == "Ada"
    with pytest.raises(LeaseError, match=r"Ada \(tab-a\).*take_over") as err:
        lease.acquire("tab-b", "Bob")
    assert err.value.holder == "tab-a"


def test_lease_expires():
    """A holder silent for longer than the timeout loses the lease; another client then acquires it."""
    clock = Clock()
    lease = Lease(10.0, clock=clock)
    lease.acquire("tab-a", "Ada")
    clock.now += 10.5
    assert lease.info() is None and not lease.holds("tab-a")
    info = lease.acquire("tab-b", "Bob")
    assert info.holder == "tab-b" and lease.holds("tab-b")


def test_lease_take_over_and_release():
    """take_over moves the lease to the asking client; only the holder's release frees it."""
    clock = Clock()
    lease = Lease(10.0, clock=clock)
    lease.acquire("tab-a", "Ada")
    lease.acquire("tab-b", "Bob", take_over=True)
    assert lease.holds("tab-b") and not lease.holds("tab-a")
    assert not lease.release("tab-a")
    assert lease.release("tab-b") and lease.info() is None
