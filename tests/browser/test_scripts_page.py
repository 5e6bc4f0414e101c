"""Motion scripts on the console page (web/scripts.js) in Chromium: picker, preview, run, stop.

Run: ``flock /tmp/prs3-rt.lock .venv/bin/pytest tests/browser/test_scripts_page.py`` (needs
/usr/bin/chromium). Uses the session console of tests/browser/conftest.py (the virtual robot)
and the scripts that ship with prs3 (server/scripts/examples).
"""

from __future__ import annotations

import re
from typing import Any

import pytest

from tests.browser.conftest import Console


@pytest.fixture(scope="module")
def listed(console: Console) -> list[dict[str, Any]]:
    """The scripts the console lists (GET /api/scripts)."""
    status, body = console.call("GET", "/api/scripts", token=False)
    assert status == 200, body
    assert body["scripts"], "no scripts listed: server/scripts/examples is empty"
    return body["scripts"]


def ankle_script(listed: list[dict[str, Any]]) -> dict[str, Any]:
    """A shipped ankle exercise (a few seconds or more of motion, within the default robot's limits)."""
    ankle = sorted((s for s in listed if s["application"] == "ankle" and not s.get("error")), key=lambda s: s["name"])
    assert ankle, [s["name"] for s in listed]
    return ankle[0]


def ending_at_roll(text: str, roll_deg: float) -> str:
    """A script's TOML text with its ``[end]`` table (if any) replaced by an end pose at ``roll_deg``."""
    body = re.sub(r"(?ms)^\[end\]\s*$.*?(?=^\[|\Z)", "", text)
    return body.rstrip() + f"\n\n[end]\nheave_m = 0.45\nroll_deg = {roll_deg}\npitch_deg = 0.0\n"


def open_scripts(open_page: Any) -> Any:
    page = open_page()
    page.wait_for_function("() => window.prs3.scripts && window.prs3.scripts.state.list.length > 0")
    return page


def test_picker_lists_the_scripts_grouped_by_application(open_page: Any, listed: list[dict[str, Any]]) -> None:
    """Every listed script is an option, under an optgroup named by its application."""
    page = open_scripts(open_page)
    groups = page.evaluate("""() => [...document.querySelectorAll('#script-select optgroup')].map(g =>
        [g.label, [...g.querySelectorAll('option')].map(o => o.value)])""")
    by_app = {label: set(values) for label, values in groups}
    assert {"ankle", "driving"} <= set(by_app)
    for s in listed:
        assert s["path"] in by_app[s["application"]], s["name"]
    assert page.errors == []


def test_preview_plots_the_script_and_draws_its_path(open_page: Any, listed: list[dict[str, Any]]) -> None:
    """Preview: the plot holds the preview's samples (heave in mm, roll and pitch in deg), the info
    line says it is within limits and the workspace view draws its roll–pitch path."""
    script = ankle_script(listed)
    page = open_scripts(open_page)
    page.select_option("#script-select", script["path"])
    page.locator("#script-preview").click()
    page.wait_for_function("() => window.prs3.scripts.plot() !== null")
    pv = page.evaluate("() => window.prs3.scripts.state.preview")
    data = page.evaluate("() => window.prs3.scripts.plot().data")
    assert pv["name"] == script["name"] and pv["ok"] is True, pv["violations"]
    assert len(data) == 4 and len(data[0]) == len(pv["t_s"]) > 10
    assert data[1] == pytest.approx([h * 1e3 for h in pv["heave_m"]])
    assert data[2] == pytest.approx(pv["roll_deg"]) and data[3] == pytest.approx(pv["pitch_deg"])
    assert "Within limits" in page.locator("#script-info").inner_text()
    assert page.evaluate("() => window.prs3.state.preview.roll_deg.length") == len(pv["t_s"])
    assert page.locator("#script-violations li").count() == 0
    assert page.errors == []


def test_uploaded_script_beyond_the_workspace_lists_its_violation(open_page: Any, listed: list[dict[str, Any]],
                                                                 tmp_path: Any) -> None:
    """An uploaded TOML that ends at 60° of roll (beyond the range): the preview says it would be
    refused and lists the violation, its message naming the axis, value and bound."""
    script = ankle_script(listed)
    upload = tmp_path / "too_far.toml"
    with open(script["path"], encoding="utf-8") as f:
        upload.write_text(ending_at_roll(f.read(), 60.0), encoding="utf-8")
    page = open_scripts(open_page)
    page.set_input_files("#script-file", str(upload))
    page.wait_for_function("() => document.getElementById('script-select').value === 'upload:too_far.toml'")
    page.locator("#script-preview").click()
    page.locator("#script-violations li").first.wait_for()
    items = page.locator("#script-violations li").all_inner_texts()
    assert any("roll" in item and "bound" in item and "deg" in item for item in items), items
    assert "Would be refused" in page.locator("#script-info").inner_text()
    assert page.errors == []


def test_run_shows_progress_and_stop_stops(open_page: Any, console: Console, listed: list[dict[str, Any]]) -> None:
    """Run: the progress bar fills with the segment label while it runs; Stop ends it before its
    end (the loop holds, ready) and the page says stopped."""
    script = ankle_script(listed)
    console.ready_at_home()
    page = open_scripts(open_page)
    page.select_option("#script-select", script["path"])
    page.locator("#script-run").click()
    page.wait_for_function("""() => { const p = window.prs3.scripts.state.progress;
        return p && p.state === 'running' && p.elapsed_s > 0.5; }""", timeout=30_000)
    assert page.locator("#script-progress").is_visible()
    width = page.evaluate("() => parseFloat(document.getElementById('script-bar').style.width)")
    assert width > 0
    progress = page.evaluate("() => window.prs3.scripts.state.progress")
    assert progress["script"] == script["name"] and progress["segment"]
    assert progress["segment"] in page.locator("#script-status").inner_text()
    page.locator("#script-stop").click()
    page.wait_for_function("() => window.prs3.scripts.state.progress.state === 'stopped'", timeout=30_000)
    stopped = page.evaluate("() => window.prs3.scripts.state.progress")
    assert stopped["elapsed_s"] < stopped["duration_s"]
    text = page.evaluate("() => document.getElementById('script-status').textContent")
    assert "stopped" in page.locator("#script-status").inner_text(), (text, stopped, page.errors)
    console.wait(lambda s: s["state"] == "ready", "the loop holds after the stop")
    assert page.errors == []
    # amplifiers off (idle, still homed: the next ready_at_home enables and moves home), so that a run
    # of this file alone does not spend the session's teardown parking the platform (up to 30 s)
    assert console.call("POST", "/api/disable", {})[0] == 200


def test_live_telemetry_panel_starts_shows_datagrams_and_stops(open_page: Any, console: Console) -> None:
    """Live telemetry: Start opens a UDP port (shown), datagrams sent to it are counted on the
    page with the loop's stream phase, Stop glides to neutral and the panel says stopped."""
    import socket
    import threading
    import time

    from server.scripts.telemetry import TelemetrySample
    from server.scripts.udp import encode_json

    console.ready_at_home()
    page = open_scripts(open_page)
    page.locator("#live summary").click()
    page.locator("#live-start").click()
    page.wait_for_function("() => /streaming · UDP 127\\.0\\.0\\.1:\\d+/.test(document.getElementById('live-status')"
                           ".textContent)", timeout=15_000)
    status, live = console.call("GET", "/api/live", token=False)
    assert status == 200 and live["state"] == "streaming" and live["port"] > 0, live
    sending = threading.Event()
    sending.set()

    def send() -> None:  # a game at 50 Hz until the test says stop (silence would end the session)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            k = 0
            while sending.is_set():
                sock.sendto(encode_json(TelemetrySample.of(k * 0.02, (0.0, 1.0, 0.0))), ("127.0.0.1", live["port"]))
                k += 1
                time.sleep(0.02)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    try:
        page.wait_for_function("() => /[1-9]\\d* datagrams/.test(document.getElementById('live-status').textContent)"
                               " && /loop stream tracking/.test(document.getElementById('live-status').textContent)",
                               timeout=15_000)
        page.locator("#live-stop").click()
        page.wait_for_function("() => /^stopped/.test(document.getElementById('live-status').textContent)",
                               timeout=15_000)
    finally:
        sending.clear()
        sender.join(5.0)
    console.wait(lambda s: s["state"] == "ready", "the loop holds at neutral after the stop")
    assert page.errors == []
    assert console.call("POST", "/api/disable", {})[0] == 200
