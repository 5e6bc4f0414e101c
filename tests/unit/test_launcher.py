"""The loop process's start-up report (server.control.link.launcher.StartupProgress)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from server.control.link.launcher import READY_LINE, StartupProgress


@settings(derandomize=True, max_examples=200)
@given(st.text(max_size=80), st.integers(0, 10_000), st.integers(1, 10_000), st.text(max_size=200),
       st.integers(0, 10_000))
def test_progress_line_round_trips(stage: str, done: int, total: int, message: str, compiled: int) -> None:
    """A progress line decodes to what was encoded (tabs and newlines in words become spaces)."""
    stage = stage.replace("\t", " ").replace("\n", " ")
    line = StartupProgress(stage, done, total, message, compiled).encode()
    assert line.endswith(b"\n") and line.count(b"\n") == 1 and len(line) <= 512
    decoded = StartupProgress.decode(line[:-1])
    if len(stage.encode()) + len(message.encode()) < 400:  # not cut at the line's length limit
        assert decoded == StartupProgress(stage, done, total, message.replace("\t", " ").replace("\n", " "), compiled)


def test_other_lines_are_not_progress() -> None:
    """The ready line and garbage decode to None, never to a step."""
    assert StartupProgress.decode(READY_LINE[:-1]) is None
    assert StartupProgress.decode(b"progress\tx\tnot-a-number\t3\t0\tm") is None
    assert StartupProgress.decode(b"\xff\xfe") is None
