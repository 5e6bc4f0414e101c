"""``prs3 patient ...`` and the therapy log of ``prs3 script run``: a patient added (a range outside the
workspace refused), an ankle script naming the patient run on the virtual robot adds one visit, charted."""

from __future__ import annotations

import json
import re
import textwrap
from pathlib import Path
from typing import Any

import pytest

from server.cli import main
from server.scripts.ankle import motion_limit_deg

ANKLE = textwrap.dedent("""\
    name = "short dorsiflexion for p1"
    application = "ankle"
    [parameters]
    foot = "left"
    patient = "p1"
    speed_dps = 15.0
    [[segments]]
    type = "dorsi_plantar"
    dorsi_deg = 8.0
    plantar_deg = 6.0
    hold_s = 0.3
    repetitions = 2
    """)
P1 = ["--id", "p1", "--name", "Ann", "--foot", "left", "--dorsi-deg", "12", "--plantar-deg", "10",
      "--inversion-deg", "8", "--eversion-deg", "8", "--max-speed-dps", "20"]


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_add_refuses_a_range_outside_the_workspace(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                   robot: Any) -> None:
    """Too much dorsiflexion is refused naming the flag, the unit and the largest reachable angle (the bound),
    which is then accepted; values outside the flags' bounds are refused naming them; nothing is stored."""
    data = ["--data-dir", str(tmp_path / "data")]
    args = ["patient", "add", "--id", "wide", "--foot", "right", "--plantar-deg", "5", "--inversion-deg", "5",
            "--eversion-deg", "5", *data]
    code, _, err = _cli(capsys, *args, "--dorsi-deg", "45")
    assert code == 2
    m = re.search(r"--dorsi-deg = 45 deg is outside the robot's workspace.* is ([0-9.]+) deg", err)
    assert m is not None, err
    bound = float(m.group(1))
    heave = robot.params.geometry.home_heave
    assert bound == pytest.approx(motion_limit_deg(robot, heave, "dorsiflexion", "right")[0])
    assert 0.0 < bound < 45.0
    code, out, _ = _cli(capsys, "patient", "list", "--json", *data)
    assert code == 0 and json.loads(out)["patients"] == []
    code, _, err = _cli(capsys, *args, "--dorsi-deg", "75", "--max-speed-dps", "500")
    assert code == 2 and "--dorsi-deg = 75 [deg] must be in [0, 60]" in err
    assert "--max-speed-dps = 500 [deg/s] must be in (0, 120]" in err
    code, out, err = _cli(capsys, *args, "--dorsi-deg", f"{bound:g}", "--json")
    assert code == 0, err
    assert json.loads(out)["patient"]["rom"]["dorsi_deg"] == pytest.approx(bound)


def test_ankle_run_adds_a_visit_and_charts_it(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """Add → run a short ankle script naming the patient → one visit with the repetitions and ranges → chart."""
    data = ["--data-dir", str(tmp_path / "data")]
    code, _, err = _cli(capsys, "patient", "add", *P1, *data)
    assert code == 0, err
    code, _, err = _cli(capsys, "patient", "add", *P1, *data)
    assert code == 2 and "--replace" in err
    code, _, err = _cli(capsys, "patient", "chart", "p1", str(tmp_path / "none.png"), *data)
    assert code == 1 and "no visits" in err
    script = tmp_path / "ankle.toml"
    script.write_text(ANKLE)
    code, out, err = _cli(capsys, "script", "run", str(script), *data)
    assert code == 0, err
    assert "therapy log: short dorsiflexion for p1: 2 of 2 repetitions" in out
    assert "added as visit 1 of patient p1" in out
    code, out, err = _cli(capsys, "patient", "visits", "p1", "--json", *data)
    assert code == 0, err
    visits = json.loads(out)["visits"]
    assert len(visits) == 1
    log = visits[0]
    assert log["exercise"] == "short dorsiflexion for p1"
    assert log["repetitions_done"] == log["repetitions_planned"] == 2
    reached = log["range_reached_deg"]
    # the measured pose reaches the planned range within the law's tracking error, and no roll
    assert reached["dorsiflexion"] == pytest.approx(8.0, abs=0.5)
    assert reached["plantarflexion"] == pytest.approx(6.0, abs=0.5)
    assert reached["inversion"] < 0.2 and reached["eversion"] < 0.2
    assert 0.0 < log["peak_force_n"] < 1e3 and log["duration_s"] > 2.0
    # a --no-save run is neither catalogued nor a visit
    code, out, err = _cli(capsys, "script", "run", str(script), "--no-save", *data)
    assert code == 0, err
    assert "not added to patient p1's visits (--no-save)" in out
    code, out, _ = _cli(capsys, "patient", "show", "p1", "--json", *data)
    shown = json.loads(out)
    assert shown["visits"] == 1 and shown["patient"]["rom"]["dorsi_deg"] == 12.0
    png = tmp_path / "rom.png"
    code, _, err = _cli(capsys, "patient", "chart", "p1", str(png), *data)
    assert code == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, _, err = _cli(capsys, "patient", "show", "nobody", *data)
    assert code == 1 and "p1" in err
