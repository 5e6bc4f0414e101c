"""The console's settings are checked on construction (server.console.config)."""

from __future__ import annotations

import math

import pytest

from server.console.config import ConsoleConfig, default_token_file
from server.errors import ConfigError


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("port", 70000, r"port = 70000 must be an integer in \[0, 65535\]"),
    ("stream_rate", math.nan, r"stream_rate = nan \[Hz\] must be a finite number"),
    ("jog_hold", -1.0, r"jog_hold = -1.0 \[s\] must be in \[0.02, 5\]"),
    ("lease_timeout", 0.0, r"lease_timeout = 0.0 \[s\] must be in"),
    ("backend", "ethercat", r"backend = 'ethercat' must be None, 'sim' or 'comedi'"),
    ("loop_name", "bad name!", r"loop_name = 'bad name!' must be 1 to 30 characters"),
    ("realtime", 1, r"realtime = 1 must be True or False"),
    ("allowed_origins", "http://x", r"allowed_origins = 'http://x' must be a sequence"),
])
def test_bad_setting_refused_naming_field_unit_bound(field, value, needle):
    """A bad setting raises ConfigError naming the field, its unit and the bound."""
    with pytest.raises(ConfigError, match=needle):
        ConsoleConfig(**{field: value})


def test_defaults_and_paths(tmp_path, monkeypatch):
    """Defaults bind the loopback; the token lives under $XDG_CONFIG_HOME/prs3/; origins lose a trailing slash."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    c = ConsoleConfig(allowed_origins=("http://a:1/",))
    assert c.host == "127.0.0.1" and c.port == 8000 and c.allowed_origins == ("http://a:1",)
    assert c.token_path == default_token_file() == tmp_path / "prs3" / "token"
    assert ConsoleConfig(data_dir=str(tmp_path)).data_path == tmp_path
