"""The Patients card (web/patients.js) in Chromium: list, a refused range, a saved patient, visits
and the range-of-motion chart fetched with the token.

Run: ``flock /tmp/prs3-rt.lock .venv/bin/pytest tests/browser/test_patients_page.py`` (needs
/usr/bin/chromium). Uses the package console of tests/browser/conftest.py (the virtual robot).
"""

from __future__ import annotations

from typing import Any

from tests.browser.conftest import Console


def test_add_a_patient_refuses_an_unreachable_range_and_shows_its_visits_chart(open_page: Any,
                                                                               console: Console) -> None:
    """The form refuses a dorsiflexion the robot cannot reach (the message names the direction and
    the largest reachable angle) and saves a reachable one; the patient is then listed, and once
    it has visits its chart (a PNG the page fetches with the token) is shown."""
    from server.scripts.patients import PatientStore, TherapyLog

    page = open_page()
    page.wait_for_function("() => window.prs3.patients !== undefined")
    page.locator("#pt-add summary").click()
    page.fill("#pt-id", "browser_p1")
    page.fill("#pt-name", "Browser Patient")
    page.fill("#pt-dorsi_deg", "45")
    page.locator("#pt-save").click()
    page.wait_for_function("() => /largest reachable dorsiflexion/.test(document.getElementById('fb-patients')"
                           ".textContent)", timeout=15_000)
    page.fill("#pt-dorsi_deg", "10")
    page.locator("#pt-save").click()
    page.wait_for_function("() => [...document.querySelectorAll('#pt-select option')].some(o => o.value === "
                           "'browser_p1')", timeout=15_000)
    store = PatientStore(console.runtime.config.data_path)
    assert store.get("browser_p1").rom.dorsi_deg == 10.0
    for k in range(2):  # two visits, as runs would add them
        store.add_visit("browser_p1", TherapyLog("dorsi", 2, {"dorsiflexion": 8.0 + k, "plantarflexion": 9.0},
                                                 12.0, 20.0, f"2026-12-2{k}T10:00:00Z", 2))
    page.locator("#pt-refresh").click()
    page.select_option("#pt-select", "browser_p1")
    page.wait_for_function("() => { const i = document.getElementById('pt-chart');"
                           " return !i.hidden && i.src.startsWith('blob:') && i.naturalWidth > 100; }", timeout=15_000)
    assert "browser_p1" in (page.text_content("#pt-info") or "") or "Browser Patient" in (
        page.text_content("#pt-info") or "")
    assert page.locator("#pt-visits tbody tr").count() == 2
    assert page.errors == []
