"""``prs3 script list|preview|run``: the shipped scripts preview inside the limits; runs on the virtual robot."""

from __future__ import annotations

import csv
import json
import math
import textwrap
from pathlib import Path
from typing import Any

import pytest

from server.cli import main
from server.scripts.limits import slider_limits
from server.scripts.script import EXAMPLES_DIR

SHIPPED = sorted(EXAMPLES_DIR.glob("*.toml"))
EXPECTED = {"launch_braking": "driving", "lane_change": "driving", "steady_cornering": "driving",
            "bumpy_road": "driving", "telemetry_replay": "driving", "dorsi_plantarflexion": "ankle",
            "inversion_eversion": "ankle", "circumduction": "ankle", "mixed_plan": "ankle"}

SHORT_DRIVING = textwrap.dedent("""\
    name = "short lane change"
    application = "driving"
    [[segments]]
    type = "synthetic"
    kind = "lane_change"
    duration_s = 6.0
    maneuver_s = 3.0
    seed = 5
    """)
SHORT_ANKLE = textwrap.dedent("""\
    name = "short dorsiflexion"
    application = "ankle"
    [parameters]
    foot = "left"
    speed_dps = 15.0
    [[segments]]
    type = "dorsi_plantar"
    dorsi_deg = 8.0
    plantar_deg = 6.0
    """)


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_list_names_every_shipped_script(capsys: pytest.CaptureFixture[str]) -> None:
    """`prs3 script list --json` gives name, application and path of each shipped script."""
    code, out, _ = _cli(capsys, "script", "list", "--json")
    assert code == 0
    rows = {Path(r["path"]).stem: r for r in json.loads(out)["scripts"]}
    for stem, application in EXPECTED.items():
        assert rows[stem]["application"] == application and rows[stem]["name"] and not rows[stem]["error"]
        assert Path(rows[stem]["path"]).is_file()


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_script_previews_inside_the_limits(capsys: pytest.CaptureFixture[str], robot: Any,
                                                   path: Path) -> None:
    """Every shipped script previews ok: inside the workspace and the slider speed/accel bounds."""
    code, out, err = _cli(capsys, "script", "preview", str(path), "--json")
    data = json.loads(out)
    assert code == 0, err
    assert data["ok"] and data["violations"] == []
    lim = slider_limits(robot)
    assert 0 < data["peak_slider_speed_mps"] <= lim.speed_mps
    assert 0 < data["peak_slider_accel_mps2"] <= lim.accel_mps2
    assert len(data["t_s"]) <= 600 and data["t_s"][-1] == pytest.approx(data["duration_s"])
    home = robot.params.geometry.home_heave
    for key, start in (("heave_m", home), ("roll_deg", 0.0), ("pitch_deg", 0.0)):
        assert data[key][0] == pytest.approx(start, abs=1e-9) and data[key][-1] == pytest.approx(start, abs=1e-9)
    assert data["segments"] and data["segments"][-1]["t1_s"] <= data["duration_s"] + 1e-9


def test_telemetry_csv_in_place_of_a_script(capsys: pytest.CaptureFixture[str]) -> None:
    """A telemetry CSV previews as a driving replay with the default profile."""
    code, out, err = _cli(capsys, "script", "preview", str(EXAMPLES_DIR / "city_drive.csv"), "--json")
    data = json.loads(out)
    assert code == 0, err
    assert data["application"] == "driving" and data["ok"] and data["name"] == "city_drive"


def test_preview_csv_and_png(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """--csv writes time_s,heave_m,roll_deg,pitch_deg matching the JSON samples; --png a figure."""
    out_csv, out_png = tmp_path / "p.csv", tmp_path / "p.png"
    code, out, _ = _cli(capsys, "script", "preview", str(EXAMPLES_DIR / "inversion_eversion.toml"), "--json",
                        "--csv", str(out_csv), "--png", str(out_png))
    assert code == 0
    data = json.loads(out)
    with out_csv.open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", "heave_m", "roll_deg", "pitch_deg"]
    body = [[float(x) for x in r] for r in rows[1:]]
    assert len(body) == len(data["t_s"])
    k = len(body) // 3
    assert body[k][0] == pytest.approx(data["t_s"][k], abs=1e-6)
    assert body[k][2] == pytest.approx(data["roll_deg"][k], rel=1e-6, abs=1e-9)
    assert max(abs(r[2]) for r in body) == pytest.approx(10.0, abs=0.05)  # inversion_deg of the right foot
    assert max(r[2] for r in body) > 9.9  # right foot: inversion is roll > 0
    assert out_png.stat().st_size > 1000 and out_png.read_bytes()[:4] == b"\x89PNG"


def test_bad_script_names_line_and_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A malformed script is refused with its line and key, exit code 2 (a JSON error object with --json)."""
    bad = tmp_path / "bad.toml"
    bad.write_text(SHORT_ANKLE.replace("dorsi_deg = 8.0", "dorsi_deg = 80.0"))
    code, out, err = _cli(capsys, "script", "preview", str(bad), "--json")
    assert code == 2
    line = SHORT_ANKLE.splitlines().index("dorsi_deg = 8.0") + 1
    assert f"line {line}" in json.loads(out)["error"] and "segments[1].dorsi_deg" in err and "deg" in err


def test_run_refused_before_motion(capsys: pytest.CaptureFixture[str], tmp_path: Path, robot: Any) -> None:
    """A script whose end pose is below the heave range is refused before motion (exit 1), naming the
    first time, the axis, the value and the bound; nothing is catalogued."""
    low = robot.params.workspace.heave_range[0]
    wide = tmp_path / "low.toml"
    wide.write_text(SHORT_ANKLE + f"[end]\nheave_m = {low - 0.05:.3f}\nroll_deg = 0.0\npitch_deg = 0.0\n")
    code, out, _ = _cli(capsys, "script", "preview", str(wide), "--json")
    shown = json.loads(out)
    assert code == 1 and not shown["ok"]
    (first,) = [v for v in shown["violations"] if v["axis"] == "heave"]
    assert first["bound"] == pytest.approx(low) and first["value"] < low and first["unit"] == "m"
    data_dir = tmp_path / "data"
    code, out, err = _cli(capsys, "script", "run", str(wide), "--json", "--data-dir", str(data_dir))
    assert code == 1
    data = json.loads(out.splitlines()[-1])
    assert data["reason"] == "refused" and "refused before motion" in data["error"]
    assert f"t = {first['t_s']:.6g} s" in err and "heave" in err and f"{low:.6g} m" in err
    from server.runs.catalog import Catalog

    with Catalog(data_dir) as catalog:
        assert len(catalog) == 0


def _run(capsys: pytest.CaptureFixture[str], tmp_path: Path, name: str, text: str) -> dict[str, Any]:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    data_dir = tmp_path / "data"
    code, out, err = _cli(capsys, "script", "run", str(path), "--json", "--data-dir", str(data_dir))
    assert code == 0, err
    assert "100.0 %" in err  # the progress bar reached its end
    result = json.loads(out)
    from server.runs.catalog import Catalog

    with Catalog(data_dir) as catalog:
        entry = catalog.get(result["run_id"])
    assert entry.kind == "motion" and entry.trajectory.startswith(result["name"])
    assert entry.errors is not None and entry.errors.rms == pytest.approx(tuple(result["errors"]["rms"]))
    return result


def test_run_short_driving_script(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A short driving script runs on the virtual robot and reports a small tracking error, catalogued."""
    result = _run(capsys, tmp_path, "drive", SHORT_DRIVING)
    rms = result["errors"]["rms"]
    assert all(0.0 < v < 5e-3 for v in rms) and math.isfinite(result["rms_m"])
    assert result["samples"] == pytest.approx(result["duration_s"] / result["period_s"], abs=1)


def test_run_short_ankle_script(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A short ankle script runs, reports its tracking error and its therapy log's ranges."""
    result = _run(capsys, tmp_path, "ankle", SHORT_ANKLE)
    assert all(0.0 < v < 5e-3 for v in result["errors"]["rms"])
    log = result["extras"]["therapy_log"]
    reached = log["range_reached_deg"]
    assert reached["dorsiflexion"] == pytest.approx(8.0, abs=1.5)
    assert reached["plantarflexion"] == pytest.approx(6.0, abs=1.5)


@pytest.mark.slow
@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_script_runs_on_the_virtual_robot(robot: Any, path: Path) -> None:
    """Every shipped script runs closed-loop on the virtual robot, no limit hit, its tracking error reported.

    At a 2 ms period (half the default robot's 1 kHz) to keep the file's runtime down; the
    1 kHz runs are covered by the two short scripts above.
    """
    from server.cli.script import DEFAULT_CONTROLLER
    from server.scripts.runner import run_script
    from server.scripts.script import load_script

    result = run_script(load_script(path), robot, controller=DEFAULT_CONTROLLER, period=0.002)
    print(f"{path.stem}: {result.duration_s:.1f} s, RMS per joint [mm] "
          f"{[round(1e3 * v, 3) for v in result.errors.rms]}, max |e| [mm] "
          f"{[round(1e3 * v, 3) for v in result.errors.max_abs]}")
    assert result.violations == []
    assert all(0.0 < v < 3e-3 for v in result.errors.rms)
    assert result.errors.samples == result.samples
