"""The prs3 command line: JSON shapes, exit codes, one-line reasons."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys

import pytest

from server.cli import main
from server.model import load_robot


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_help_lists_the_commands(capsys):
    """prs3 --help lists every sub-command, serve included."""
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for name in ("config", "ik", "fk", "workspace", "bench", "serve"):
        assert name in text


def test_config_json_has_design_keys(capsys):
    """prs3 config --json prints the resolved parameters with the robot file's key names, SI units."""
    code, out, _ = _run(capsys, "config", "--json")
    data = json.loads(out)
    assert code == 0
    assert data["geometry"]["base_radius"] == 0.2 and data["inertia"]["platform_mass"] == 4.0
    assert data["drive"]["screw_lead"] == 0.01
    assert data["drive"]["max_speed"] == pytest.approx(2000 * math.pi / 30)
    assert data["workspace"]["joint_cone"] == pytest.approx(math.radians(35))


def test_ik_json(capsys):
    """prs3 ik --json gives sliders, parasitic motions, rod angles in degrees and reachable."""
    code, out, _ = _run(capsys, "ik", "--heave", "0.45", "--roll", "5", "--pitch", "-3", "--json")
    data = json.loads(out)
    ik = load_robot().inverse_kinematics(0.45, math.radians(5), math.radians(-3))
    assert code == 0 and data["reachable"] is True
    assert data["sliders"] == pytest.approx(ik.sliders.tolist(), abs=1e-15)
    assert data["yaw_deg"] == pytest.approx(math.degrees(ik.yaw))
    assert data["x"] == pytest.approx(ik.x) and data["y"] == pytest.approx(ik.y)
    assert len(data["rod_angles_deg"]) == 3 and -80 < data["rod_angles_deg"][0] < -65


def test_fk_json_round_trips_ik(capsys):
    """prs3 fk --json of prs3 ik's sliders gives back the pose and reports iterations."""
    _, out, _ = _run(capsys, "ik", "--heave", "0.47", "--roll", "-7", "--pitch", "4", "--json")
    s = json.loads(out)["sliders"]
    code, out, _ = _run(capsys, "fk", "--sliders", *map(repr, s), "--json")
    data = json.loads(out)
    assert code == 0
    assert data["heave"] == pytest.approx(0.47, abs=1e-10)
    assert data["roll_deg"] == pytest.approx(-7, abs=1e-8) and data["pitch_deg"] == pytest.approx(4, abs=1e-8)
    assert set(data) >= {"heave", "roll_deg", "pitch_deg", "x", "y", "yaw_deg", "iterations"}
    assert isinstance(data["iterations"], int) and data["iterations"] >= 1


def test_fk_of_the_issue_example(capsys):
    """The README's fk example (0.16, 0.17, 0.15) is reachable."""
    code, out, _ = _run(capsys, "fk", "--sliders", "0.16", "0.17", "0.15", "--json")
    assert code == 0 and 0.44 < json.loads(out)["heave"] < 0.45


def test_unreachable_pose_exits_nonzero_with_reason(capsys):
    """An unreachable pose exits non-zero with a one-line reason and a JSON error object."""
    code, out, err = _run(capsys, "ik", "--heave", "0.45", "--roll", "30", "--json")
    assert code != 0
    data = json.loads(out)
    assert data["reason"] == "roll_range" and "roll 30 deg" in data["error"]
    assert err.count("\n") == 1 and "roll_range" in err
    code, out, err = _run(capsys, "ik", "--heave", "0.45", "--roll", "30")
    assert code != 0 and out == "" and err.startswith("error: ")


def test_unreachable_sliders_exit_nonzero(capsys):
    """Slider sets outside the stroke or not assemblable exit non-zero with a reason."""
    code, out, err = _run(capsys, "fk", "--sliders", "0.40", "0.40", "0.40", "--json")
    assert code != 0 and json.loads(out)["reason"] == "stroke" and "geometry.stroke" in err
    code, out, _ = _run(capsys, "fk", "--sliders", "0.02", "0.36", "0.02", "--json")
    assert code != 0 and json.loads(out)["reason"] in {"ConvergenceError", "SingularityError", "joint_cone",
                                                          "roll_range", "pitch_range", "rod_angle"}


def test_bad_robot_file_is_one_clear_line(capsys, tmp_path):
    """A broken robot file is reported on one line naming the key, exit code 2."""
    f = tmp_path / "r.toml"
    f.write_text("[geometry]\nbase_radius = -1\n")
    code, _, err = _run(capsys, "config", "--robot", str(f))
    assert code == 2 and "geometry" in err and err.count("\n") == 1


def test_workspace_json(capsys):
    """prs3 workspace --json gives the grid in degrees and a reason per cell."""
    code, out, _ = _run(capsys, "workspace", "--heave", "0.45", "--steps", "11", "--json")
    data = json.loads(out)
    assert code == 0 and len(data["roll_deg"]) == 11 and len(data["reason"]) == 11
    assert data["reason"][5][5] == "ok" and 0 < data["reachable_fraction"] < 1
    assert sum(data["counts"].values()) == 121


def test_serve_refuses_a_bad_port_before_starting(capsys):
    """prs3 serve with a port beyond 65535 fails with exit code 2 naming the bound, before any loop starts."""
    code, _, err = _run(capsys, "serve", "--port", "70000")
    assert code == 2 and "port = 70000 must be an integer in [0, 65535]" in err


@pytest.mark.skipif(shutil.which("prs3") is None
                    and not (sys.prefix and shutil.which("prs3", path=f"{sys.prefix}/bin")),
                    reason="console script not installed")
def test_console_script_runs():
    """The installed prs3 script runs as a process and prints JSON."""
    exe = shutil.which("prs3", path=f"{sys.prefix}/bin") or shutil.which("prs3")
    out = subprocess.run([exe, "ik", "--heave", "0.45", "--json"], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)["reachable"] is True


@pytest.mark.parametrize(("argv", "pattern"), [
    (["bench", "kinematics", "--seconds", "1"],
     r"--seconds applies to the abuse, console, control, loop, sim, twin benchmarks, not 'kinematics'"),
    (["bench", "loop", "--seconds", "0"], r"--seconds = 0 \[s\] must be in \[0.5, 3600\]"),
    (["bench", "sim", "--seconds", "nan"], r"--seconds = nan \[s\] must be finite"),
    (["bench", "loop", "--seconds", "1", "--rounds", "10"], r"--seconds / --rounds = 0.1 \[s\] must be >= 0.5"),
    (["identify", "--out", "{tmp}/missing/model.toml"],
     r"--out .*/missing/model.toml: directory .*/missing does not exist"),
    (["identify", "--out", "/proc/model.toml"], r"--out /proc/model.toml: cannot write into /proc"),
    (["identify", "--out", "{tmp}"], r"--out .* is a directory, not a file"),
    (["identify", "--periods", "0"], r"--periods = 0 must be an integer in \[1, 200\]"),
    (["identify", "--seed", "-1"], r"--seed = -1 must be an integer in \[0, 4294967295\]"),
    (["experiment", "tracking", "--out", "/proc/x"], r"--out /proc/x: cannot create the directory"),
    (["experiment", "tracking", "--controllers", ","], r"--controllers ',' names no controller"),
    (["experiment", "tracking", "--controllers", "pid,nope"], r"--controllers: unknown nope \(valid: pd-g, "),
    (["experiment", "tracking", "--duration", "-1"], r"--duration = -1 \[s\] must be in \(0, 300\]"),
    (["experiment", "tracking", "--period", "1e-6"], r"--period = 1e-06 \[s\] must be in \[0.0001, 0.1\]"),
    (["experiment", "tracking", "--period", "1e-300"], r"--period = 1e-300 \[s\] must be in \[0.0001, 0.1\]"),
    (["experiment", "sweep", "--period", "1e-9"], r"--period = 1e-09 \[s\] must be in \[0.0001, 0.1\]"),
    (["experiment", "sweep", "--points", "0"], r"--points = 0 must be an integer in \[1, 50\]"),
    (["experiment", "point-to-point", "--seed", "-1"], r"--seed = -1 must be an integer"),
    (["workspace", "--steps", "20000"], r"--steps = 20000 must be an integer in \[2, 1001\]"),
    (["workspace", "--span", "nan"], r"--span = nan \[deg\] must be finite, in \(0, 90\]"),
    (["workspace", "--heave", "nan"], r"--heave = nan \[m\] must be finite, in \[0, 10\]"),
    (["config", "--robot", "{tmp}/binary.toml"], r"robot file .*binary.toml is not a text \(UTF-8 TOML\) file"),
    (["config", "--robot", "{tmp}"], r"robot file .* is a directory, not a TOML file"),
    (["workspace", "--robot", "{tmp}"], r"robot file .* is a directory"),
])
def test_bad_argument_is_one_line_and_nonzero_before_any_work(capsys, tmp_path, argv, pattern):
    """Each bad argument or file gives a one-line error naming the flag, unit and bound, exit 2, no traceback."""
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)) * 8)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if argv[0] == "experiment" and "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    code, out, err = _run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert re.search(pattern, err), err
    assert not (tmp_path / "out").exists()


def test_bad_argument_with_json_prints_an_error_object(capsys):
    """With --json a bad argument also prints {"error", "reason": "argument"} on stdout."""
    code, out, _err = _run(capsys, "workspace", "--steps", "20000", "--json")
    assert code == 2 and json.loads(out) == {"error": "--steps = 20000 must be an integer in [2, 1001]",
                                             "reason": "argument"}
