"""The Runs panel (web/runs.js) in Chromium: list, open, compare, replay (the session console).

Run: ``flock /tmp/prs3-rt.lock .venv/bin/pytest tests/browser/test_console_runs.py`` (needs /usr/bin/chromium).
The console's catalog is seeded with synthetic runs of known figures (tests/_console_runs.py).
"""

from __future__ import annotations

import json
import time
from typing import Any

import pytest

from tests._console_runs import add_run
from tests.browser.conftest import Console


def catalog_of(console: Console) -> Any:
    """The catalog the console records into and reads."""
    return console.runtime.service.catalog_db


@pytest.fixture(scope="module")
def runs(console: Console) -> list[Any]:
    """Two runs in the console's catalog: pd-g (1 mm error) and pid (2 mm)."""
    cat = catalog_of(console)
    now = time.time()
    return [add_run(cat, tags=("baseline",), started=now - 120),
            add_run(cat, controller="pid", error=2e-3, started=now - 60, seed=1)]


def open_runs_page(open_page: Any, runs: list[Any]) -> Any:
    page = open_page()
    page.wait_for_function("() => window.prs3.runs !== undefined")
    page.evaluate("() => window.prs3.runs.load()")
    for entry in runs:
        page.locator(f"#runs-rows tr[data-id='{entry.id}']").wait_for()
    return page


def test_runs_panel_lists_opens_and_compares(open_page: Any, runs: list[Any]) -> None:
    """The list shows the runs; a click opens plots and the error table; ticking two compares them
    (two series on one plot, two tables side by side)."""
    page = open_runs_page(open_page, runs)
    good, pid = runs
    page.locator(f"#runs-rows tr[data-id='{good.id}'] td:nth-child(3)").click()
    page.wait_for_function("id => window.prs3.runs.state.open && window.prs3.runs.state.open.id === id", arg=good.id)
    n = page.evaluate("() => window.prs3.runs.plots().pose.data[0].length")
    assert 100 < n <= 2000
    assert page.evaluate("() => window.prs3.runs.plots().volts.data[2].reduce((a, b) => Math.max(a, b), -1e9)") == 7.5
    rows = page.locator("#rd-errors table tbody tr")
    assert rows.count() >= 4
    rms_cell = rows.nth(2).locator("td").nth(1).inner_text()   # RMS s1 [mm]
    assert float(rms_cell) == pytest.approx(good.errors.rms[0] * 1e3, abs=5e-4)
    for entry in runs:
        page.locator(f"#runs-rows tr[data-id='{entry.id}'] input[type=checkbox]").check()
    page.locator("#runs-compare").click()
    page.wait_for_function("() => window.prs3.runs.state.compare && window.prs3.runs.plots().compare")
    series = page.evaluate("() => window.prs3.runs.plots().compare.series.length")
    assert series == 3  # time + one per run
    tables = page.locator("#rc-tables > div")
    assert tables.count() == 2
    assert {tables.nth(k).get_attribute("data-run") for k in range(2)} == {good.id, pid.id}
    assert page.errors == []


def test_replay_scrubber_moves_and_the_replay_robot_appears(open_page: Any, console: Console,
                                                            runs: list[Any]) -> None:
    """Replay: the scrubber follows the stream's replay frames and the 3D scene shows the second robot."""
    page = open_runs_page(open_page, runs)
    good = runs[0]
    page.evaluate(f"() => window.prs3.runs.open({json.dumps(good.id)})")
    page.wait_for_function("() => window.prs3.runs.state.open")
    page.locator("#rd-replay").click()
    page.locator("#replay-bar").wait_for(state="visible")
    page.select_option("#replay-speed", "0.5")  # 2 s of run: 4 s of replay, time to watch it move
    page.wait_for_function("() => window.prs3.runs.state.replay && window.prs3.runs.state.replay.speed === 0.5")
    page.wait_for_function("() => Number(document.getElementById('replay-scrub').value) > 0.1")
    first = float(page.locator("#replay-scrub").input_value())
    page.wait_for_function(f"() => Number(document.getElementById('replay-scrub').value) > {first} + 0.1")
    scene = console.runtime.scene
    assert scene is not None
    deadline = time.monotonic() + 10
    while not scene.replay_visible:
        assert time.monotonic() < deadline, "the replay robot did not appear in the 3D scene"
        time.sleep(0.1)
    assert scene.replay_frames > 0
    page.locator("#replay-stop").click()
    page.locator("#replay-bar").wait_for(state="hidden")
    deadline = time.monotonic() + 10
    while scene.replay_visible:
        assert time.monotonic() < deadline, "the replay robot stayed after Stop replay"
        time.sleep(0.1)
    assert page.errors == []
