"""``prs3 script profiles list|show|save|export`` and ``prs3 script compare``: driving profiles saved,
exported and compared on one telemetry log by the vestibular model."""

from __future__ import annotations

import json
import math
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from server.cli import main
from server.scripts.driving_profile import PROFILE_KEYS
from server.scripts.telemetry import synthetic_drive, write_telemetry_csv

SOFT = "roll_gain = 0.3\npitch_gain = 0.6\ntilt_rate_limit_dps = 2.5\n"
# a profile that cues nothing: every channel's gain 0 (the platform stays at neutral)
STILL = "heave_gain = 0.0\nroll_gain = 0.0\npitch_gain = 0.0\nonset_gain = 0.0\n"


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    code, out, err = _cli(capsys, *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def test_save_list_show_export_round_trip(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A profile saved from a table is listed, shown with its keys, exported with every key and read back equal."""
    data = ["--data-dir", str(tmp_path / "data")]
    src = tmp_path / "soft.toml"
    src.write_text(SOFT)
    saved = _json(capsys, "script", "profiles", "save", "soft", "--from", str(src), *data)
    assert sorted(saved["changed"]) == ["pitch_gain", "roll_gain", "tilt_rate_limit_dps"]
    names = [r["name"] for r in _json(capsys, "script", "profiles", "list", *data)["profiles"]]
    assert names == ["default", "soft"]
    shown = _json(capsys, "script", "profiles", "show", "soft", *data)
    assert shown["profile"]["roll_gain"] == 0.3 and shown["profile"]["tilt_rate_limit_dps"] == 2.5
    assert {r["key"]: r["unit"] for r in shown["keys"]}["tilt_rate_limit_dps"] == "deg/s"
    out = tmp_path / "exported.toml"
    _json(capsys, "script", "profiles", "export", "soft", str(out), *data)
    table = tomllib.loads(out.read_text())
    assert set(table) == set(PROFILE_KEYS) and table["pitch_gain"] == 0.6
    _json(capsys, "script", "profiles", "save", "soft2", "--from", str(out), *data)
    again = _json(capsys, "script", "profiles", "show", "soft2", *data)
    assert again["profile"] == shown["profile"]
    # a second save under the same name needs --replace; default cannot be saved over
    code, _, err = _cli(capsys, "script", "profiles", "save", "soft", "--from", str(src), *data)
    assert code == 2 and "--replace" in err
    code, _, err = _cli(capsys, "script", "profiles", "save", "default", "--from", str(src), *data)
    assert code == 2 and "built-in" in err
    code, _, err = _cli(capsys, "script", "profiles", "show", "nothing", *data)
    assert code == 1 and "soft" in err


def test_save_from_a_script_and_refuse_a_bad_key(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A driving script's [parameters] is a profile; a value out of bounds names the file, line, key and bound."""
    data = ["--data-dir", str(tmp_path / "data")]
    script = tmp_path / "drive.toml"
    script.write_text(textwrap.dedent("""\
        name = "tuned"
        application = "driving"
        [parameters]
        heave_gain = 0.8
        [[segments]]
        type = "synthetic"
        kind = "lane_change"
        """))
    saved = _json(capsys, "script", "profiles", "save", "tuned", "--from", str(script), *data)
    assert saved["profile"]["heave_gain"] == 0.8 and saved["changed"] == ["heave_gain"]
    bad = tmp_path / "bad.toml"
    bad.write_text("roll_gain = 0.5\ntilt_rate_limit_dps = 90.0\n")
    code, _, err = _cli(capsys, "script", "profiles", "save", "bad", "--from", str(bad), *data)
    assert code == 2
    assert "line 2" in err and "tilt_rate_limit_dps" in err and "deg/s" in err and "30" in err


def _otolith_rms(t: np.ndarray, f: np.ndarray) -> float:
    """rms of the perceived specific force, from the published otolith model (Telban & Cardullo 2005,
    K (10 s + 1) / ((5 s + 1)(0.016 s + 1)), K = 0.4), simulated here with scipy's lsim."""
    k, ta, tl, ts = 0.4, 10.0, 5.0, 0.016
    system = signal.lti([k * ta, k], np.polymul([tl, 1.0], [ts, 1.0]))
    _, y, _ = signal.lsim(system, f, t)
    return float(np.sqrt(np.mean(y ** 2)))


def test_compare_ranks_a_profile_that_cues_nothing_below_the_default(capsys: pytest.CaptureFixture[str],
                                                                     tmp_path: Path) -> None:
    """On a cornering log the default profile scores better than one that cues nothing; the still profile's
    lateral error is the vehicle's perceived lateral force (an independent otolith simulation); PNG written."""
    data = ["--data-dir", str(tmp_path / "data")]
    log = synthetic_drive("cornering", 15.0, seed=4)
    csv = write_telemetry_csv(tmp_path / "corner.csv", log)
    still = tmp_path / "still.toml"
    still.write_text(STILL)
    _json(capsys, "script", "profiles", "save", "still", "--from", str(still), *data)
    png = tmp_path / "compare.png"
    result = _json(capsys, "script", "compare", str(csv), "--profile", "still", "--profile", "default",
                   "--png", str(png), *data)
    scores = {s["name"]: s for s in result["scores"]}
    assert [s["rank"] for s in result["scores"]] == [1, 2] and set(scores) == {"default", "still"}
    assert scores["default"]["rank"] < scores["still"]["rank"]
    assert scores["default"]["total"] < scores["still"]["total"]
    assert scores["still"]["motion_space_used"] == 0.0 and 0.0 < scores["default"]["motion_space_used"] <= 1.0
    # the platform at rest feels (0, 0, g): its lateral error is all of the vehicle's perceived lateral force
    grid = np.arange(math.floor(log.duration / 0.01) + 1) * 0.01
    a_y = np.interp(grid, log.t - log.t[0], log.accel[:, 1])
    expected = _otolith_rms(grid, a_y)
    assert scores["still"]["rms_error"]["specific_force_y_mps2"] == pytest.approx(expected, rel=0.005)
    assert scores["still"]["rms_error"]["roll_rate_dps"] > 0.0
    # the tilt coordination reproduces much of the sustained lateral force
    assert scores["default"]["rms_error"]["specific_force_y_mps2"] < 0.75 * expected
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_compare_refuses_an_ankle_script_and_a_missing_profile(capsys: pytest.CaptureFixture[str],
                                                               tmp_path: Path) -> None:
    """compare needs telemetry; an unknown profile name is reported with the saved ones."""
    data = ["--data-dir", str(tmp_path / "data")]
    code, _, err = _cli(capsys, "script", "compare", "dorsi_plantarflexion", *data)
    assert code == 2 and "ankle" in err
    code, _, err = _cli(capsys, "script", "compare", "lane_change", "--profile", "nope", *data)
    assert code == 1 and "nope" in err
