"""Motion-script format (server.scripts.script, limits): validation errors, kinds, plug-ins, limits, approach."""

from __future__ import annotations

import importlib.metadata
import math
import textwrap
from typing import Any

import numpy as np
import pytest

from server.control.trajectories import Sine
from server.errors import ScriptError, TrajectoryError
from server.model import load_robot
from server.scripts import script as S
from server.scripts._toml_lines import KeyLines
from server.scripts.limits import check_motion, slider_limits


@pytest.fixture(scope="module")
def robot() -> Any:
    return load_robot(None)


class WaveKind:
    """A plug-in kind for the tests: one roll (or heave) sine per script, about the home pose."""

    name = "wave"

    def validate(self, script: S.MotionScript) -> None:
        for i, seg in enumerate(script.segments, start=1):
            amp = seg.get("amplitude_deg")
            if isinstance(amp, bool) or not isinstance(amp, (int, float)) or not 0 < amp <= 60:
                raise script.error(f"segments[{i}].amplitude_deg", f"amplitude {amp!r} deg must be in (0, 60] deg")

    def build(self, script: S.MotionScript, robot: Any, start_pose: Any, period: float, *,
              context: S.ScriptContext) -> S.BuiltScript:
        seg = script.segments[0]
        home = (robot.params.geometry.home_heave, 0.0, 0.0)
        axis = seg.get("axis", "roll")
        amp = math.radians(seg["amplitude_deg"]) if axis != "heave" else seg["amplitude_deg"] * 1e-3
        wave = Sine(home, axis, amp, seg.get("frequency_hz", 0.5), cycles=1, fade=seg.get("fade_s", 0.5))
        return S.BuiltScript(wave, "a wave", "", [{"label": "wave", "t0_s": 0.0, "t1_s": wave.duration}],
                             {"marker": 1})


class _EntryPoint:
    def __init__(self, name: str, target: Any) -> None:
        self.name, self.value, self._target = name, f"fake_pkg:{name}", target

    def load(self) -> Any:
        if isinstance(self._target, Exception):
            raise self._target
        return self._target


@pytest.fixture()
def plugins(monkeypatch: pytest.MonkeyPatch) -> list[_EntryPoint]:
    """Entry points of prs3.script_kinds seen by importlib.metadata (initially the wave kind)."""
    eps = [_EntryPoint("wave", WaveKind)]
    real = importlib.metadata.entry_points

    def fake(**kwargs: Any) -> Any:
        if kwargs.get("group") == S.ENTRY_POINT_GROUP:
            return list(eps)
        return real(**kwargs)

    monkeypatch.setattr(importlib.metadata, "entry_points", fake)
    return eps


WAVE = textwrap.dedent("""\
    name = "wave test"
    application = "wave"
    description = "a roll wave"

    [parameters]

    [[segments]]
    type = "sine"
    amplitude_deg = 5

    [[segments]]
    type = "sine"
    amplitude_deg = 5
    """)


def test_plugin_kind_registered_through_entry_point(plugins: list[_EntryPoint]) -> None:
    """A kind of the entry-point group is listed beside the built-ins and loads its scripts."""
    kinds = S.script_kinds()
    assert {"driving", "ankle", "wave"} <= set(kinds)
    script = S.load_script("wave.toml", text=WAVE)
    assert (script.name, script.application, len(script.segments)) == ("wave test", "wave", 2)
    assert script.end == {"pose": "neutral"}


def test_broken_plugin_is_named_not_fatal(plugins: list[_EntryPoint]) -> None:
    """A plug-in that fails to import is skipped with a warning naming it; the others still load."""
    plugins.append(_EntryPoint("boat", ImportError("no module named boat_pkg")))
    with pytest.warns(RuntimeWarning, match="boat"):
        kinds = S.script_kinds()
    assert "wave" in kinds and "boat" not in kinds
    with pytest.raises(ScriptError, match=r"boat.*no module named boat_pkg"):
        S.load_script("b.toml", text=WAVE.replace('"wave"', '"boat"', 1))


def test_kind_error_names_line_key_unit_and_bound(plugins: list[_EntryPoint]) -> None:
    """A kind's refusal is located: the line of the key in the second [[segments]] table."""
    text = WAVE.replace("amplitude_deg = 5\n", "amplitude_deg = 75\n").replace("amplitude_deg = 75\n",
                                                                              "amplitude_deg = 5\n", 1)
    with pytest.raises(ScriptError) as info:
        S.load_script("wave.toml", text=text)
    exc = info.value
    expected = text.splitlines().index("amplitude_deg = 75") + 1
    assert (exc.line, exc.key) == (expected, "segments[2].amplitude_deg")
    assert f"line {expected}" in str(exc) and "segments[2].amplitude_deg" in str(exc)
    assert "deg" in str(exc) and "60" in str(exc)


def test_toml_syntax_error_names_line() -> None:
    """A TOML syntax error gives the line tomllib reports."""
    text = 'name = "x"\napplication = "ankle"\n\n[[segments]]\ntype = "hold\n'
    with pytest.raises(ScriptError, match="line 5") as info:
        S.load_script("x.toml", text=text)
    assert info.value.line == 5


def test_unknown_application_lists_the_kinds(plugins: list[_EntryPoint]) -> None:
    """An unknown application names the line and lists every kind there is."""
    with pytest.raises(ScriptError) as info:
        S.load_script("w.toml", text=WAVE.replace('"wave"', '"rowing"', 1))
    message = str(info.value)
    assert info.value.line == 2 and info.value.key == "application"
    for kind in ("ankle", "driving", "wave", "'rowing'"):
        assert kind in message


@pytest.mark.parametrize(("snippet", "key", "words"), [
    ('[end]\nheave_m = 7.0\nroll_deg = 0\npitch_deg = 0\n', "end.heave_m", ("7 m", "[0, 5] m")),
    ('[end]\npose = "home"\n', "end.pose", ("'neutral'", "'start'")),
    ('[end]\nheave_m = 0.4\n', "end.roll_deg", ("missing",)),
    ('[end]\nduration_s = 0.1\n', "end.duration_s", ("0.1 s", "[0.5, 60] s")),
    ('[end]\nspeed = 1\n', "end.speed", ("unknown key",)),
])
def test_end_errors_name_key_line_unit_bound(plugins: list[_EntryPoint], snippet: str, key: str,
                                             words: tuple[str, ...]) -> None:
    """[end] is checked key by key, each error at its line (or its table's line when missing)."""
    text = WAVE + "\n" + snippet
    with pytest.raises(ScriptError) as info:
        S.load_script("w.toml", text=text)
    exc = info.value
    lines = text.splitlines()
    leaf = key.split(".")[1]
    expected = next((i + 1 for i, ln in enumerate(lines) if ln.startswith(f"{leaf} =")), lines.index("[end]") + 1)
    assert (exc.key, exc.line) == (key, expected)
    for w in words:
        assert w in str(exc)


@pytest.mark.parametrize(("text", "key", "why"), [
    ('application = "wave"\n[[segments]]\ntype = "sine"\n', "name", "non-empty text"),
    ('name = "a"\napplication = "wave"\n', "segments", "at least one"),
    ('name = "a"\napplication = "wave"\nspeed = 3\n[[segments]]\ntype = "sine"\n', "speed", "unknown key"),
    ('name = "a"\napplication = "wave"\n[[segments]]\namplitude_deg = 3\n', "segments[1].type", "type"),
])
def test_top_level_errors(plugins: list[_EntryPoint], text: str, key: str, why: str) -> None:
    """Top-level keys: name, application, segments with a type; unknown keys refused by name."""
    with pytest.raises(ScriptError, match=why) as info:
        S.load_script("a.toml", text=text)
    assert info.value.key == key


def test_key_lines_follow_tables_arrays_and_strings() -> None:
    """The line locator follows nested tables, arrays of tables, multi-line arrays and strings."""
    text = textwrap.dedent('''\
        name = "a # not a comment"
        notes = """
        [not_a_table]
        x = 1
        """
        [parameters]
        grid = [
          [1, 2],
          [3, 4],
        ]
        [parameters.heave]
        gain = 0.5
        [[segments]]
        type = "a"
        [[segments]]
        type = "b"
        [segments.options]
        depth = 2
        ''')
    lines = KeyLines(text)
    assert lines.line("name") == 1
    assert lines.line("not_a_table") is None and lines.line("x") is None
    assert lines.line("parameters.grid") == 7
    assert lines.line("parameters.heave.gain") == 12
    assert lines.line("segments[1].type") == 14
    assert lines.line("segments[2].type") == 16
    assert lines.line("segments[2].options.depth") == 18
    assert lines.line("segments[2].missing") == 15  # its table's header
    assert lines.line("parameters.heave.other") == 11


def test_slider_limits_from_the_robot_file(robot: Any) -> None:
    """Speed = max_speed·lead/2π; acceleration = the supervisor's braking deceleration."""
    lim = slider_limits(robot)
    d = robot.params.drive
    assert lim.speed_mps == pytest.approx(d.max_speed * d.screw_lead / (2 * math.pi))
    assert lim.accel_mps2 == robot.params.safety.braking_deceleration


def test_inside_the_limits_passes(robot: Any) -> None:
    """A gentle roll wave about home has no violation."""
    home = (robot.params.geometry.home_heave, 0.0, 0.0)
    assert check_motion(robot, Sine(home, "roll", math.radians(3.0), 0.5, cycles=1, fade=0.5), 0.002) == []


def test_workspace_exit_names_first_time_axis_value_bound(robot: Any) -> None:
    """A roll beyond workspace.roll_range is caught at its first sample, in degrees."""
    ws = robot.params.workspace
    home = (robot.params.geometry.home_heave, 0.0, 0.0)
    amp = ws.roll_range[1] + math.radians(5.0)
    wave = Sine(home, "roll", amp, 0.25, cycles=1, fade=0.0)
    period = 0.001
    (v, *_) = [v for v in check_motion(robot, wave, period) if v.axis == "roll"]
    t = np.arange(0.0, wave.duration, period)
    first = t[np.flatnonzero(wave.evaluate(t).pose[:, 1] > ws.roll_range[1])[0]]
    assert v.t_s == pytest.approx(first)
    assert v.unit == "deg" and v.bound == pytest.approx(math.degrees(ws.roll_range[1]))
    assert v.value > v.bound
    assert f"{v.t_s:.6g} s" in v.message and "roll" in v.message


def test_slider_speed_and_acceleration_violations(robot: Any) -> None:
    """A fast heave sine breaks the slider speed, then a faster one also the acceleration bound."""
    lim = slider_limits(robot)
    home = (robot.params.geometry.home_heave, 0.0, 0.0)
    amp = 0.01
    f_speed = 1.2 * lim.speed_mps / (2 * math.pi * amp)  # peak heave rate 1.2 × the slider speed bound
    found = {v.axis.split(" ", 2)[-1]: v for v in check_motion(robot, Sine(home, "heave", amp, f_speed, cycles=2,
                                                                           fade=0.0), 0.0005)}
    assert "speed" in found and found["speed"].bound == pytest.approx(lim.speed_mps)
    assert found["speed"].value > lim.speed_mps and found["speed"].unit == "m/s"
    f_acc = math.sqrt(1.5 * lim.accel_mps2 / amp) / (2 * math.pi)
    small = Sine(home, "heave", amp * 0.05, f_acc, cycles=2, fade=0.0)  # 1/20 of the acceleration: inside
    assert [v for v in check_motion(robot, small, 0.0005) if v.axis.endswith("acceleration")] == []
    fast = Sine(home, "heave", amp, f_acc, cycles=2, fade=0.0)
    (a,) = [v for v in check_motion(robot, fast, 0.0005) if v.axis.endswith("acceleration")]
    assert a.axis.startswith("slider ") and a.unit == "m/s^2" and a.value > lim.accel_mps2


def test_run_refused_before_motion(plugins: list[_EntryPoint], robot: Any) -> None:
    """A script leaving the workspace previews not ok and its run is refused naming the first violation."""
    from server.scripts.runner import run_script

    big = WAVE.replace("amplitude_deg = 5", "amplitude_deg = 55")
    script = S.load_script("big.toml", text=big)
    shown = S.preview(script, robot)
    assert not shown.ok
    first = shown.violations[0]
    assert first.t_s == min(v.t_s for v in shown.violations)
    assert "roll" in [v.axis for v in shown.violations]
    with pytest.raises(TrajectoryError) as info:
        run_script(script, robot, controller="pd-g")
    assert first.message in str(info.value) and info.value.time == first.t_s


def test_approach_and_end_pose(plugins: list[_EntryPoint], robot: Any) -> None:
    """The run starts at the start pose, moves smoothly to the script, and ends at the [end] pose."""
    start = np.array([robot.params.geometry.home_heave - 0.03, math.radians(2.0), 0.0])
    end = {"heave_m": 0.43, "roll_deg": 0.0, "pitch_deg": -1.5}
    text = WAVE + "\n[end]\n" + "".join(f"{k} = {v}\n" for k, v in end.items())
    built = S.build_script(S.load_script("w.toml", text=text), robot, start_pose=start, period=0.001)
    traj = built.trajectory
    np.testing.assert_allclose(traj.start, start, atol=1e-12)
    np.testing.assert_allclose(traj.end, [0.43, 0.0, math.radians(-1.5)], atol=1e-12)
    labels = [s["label"] for s in built.segments]
    assert labels == ["approach", "wave", "end"]
    for a, b in zip(built.segments, built.segments[1:], strict=False):
        assert a["t1_s"] == pytest.approx(b["t0_s"])
    assert built.segments[-1]["t1_s"] == pytest.approx(traj.duration)
    ends = traj.evaluate([0.0, traj.duration])  # at rest at both ends
    np.testing.assert_allclose(ends.rate, 0.0, atol=1e-12)
    again = S.build_script(S.load_script("w.toml", text=WAVE + '\n[end]\npose = "start"\n'), robot,
                           start_pose=start)
    np.testing.assert_allclose(again.trajectory.end, start, atol=1e-12)
    assert built.extras["marker"] == 1


def test_no_approach_when_already_there(plugins: list[_EntryPoint], robot: Any) -> None:
    """Starting at the script's first pose (neutral) adds no approach and no end move."""
    built = S.build_script(S.load_script("w.toml", text=WAVE), robot)
    assert [s["label"] for s in built.segments] == ["wave"]
    assert isinstance(built.trajectory, Sine)


def test_list_scripts_reads_user_and_extra_dirs(tmp_path: Any) -> None:
    """User scripts in <data dir>/scripts and extra dirs are listed with name, application, path."""
    (tmp_path / "data" / "scripts").mkdir(parents=True)
    (tmp_path / "data" / "scripts" / "mine.toml").write_text(WAVE)
    (tmp_path / "more").mkdir()
    (tmp_path / "more" / "broken.toml").write_text("name = \n")
    found = {i.path.name: i for i in S.list_scripts([tmp_path / "more"], data_dir=tmp_path / "data")}
    assert found["mine.toml"].name == "wave test" and found["mine.toml"].application == "wave"
    assert found["broken.toml"].error
    assert {p.name for p in S.EXAMPLES_DIR.glob('*.toml')} <= set(found)


DRIVE = textwrap.dedent("""\
    name = "drive"
    application = "driving"

    [parameters]
    tilt_rate_limit_dps = 3.0

    [[segments]]
    type = "synthetic"
    kind = "lane_change"
    duration_s = 6.0
    """)


@pytest.mark.parametrize(("old", "new", "key"), [
    ("tilt_rate_limit_dps = 3.0", "tilt_rate_limit_dps = 500.0", "parameters.tilt_rate_limit_dps"),
    ('kind = "lane_change"', 'kind = "drifting"', "segments[1].kind"),
    ('type = "synthetic"', 'type = "video"', "segments[1].type"),
    ("duration_s = 6.0", "duration_s = 0.5", "segments[1].duration_s"),
])
def test_driving_errors_are_located(old: str, new: str, key: str) -> None:
    """The driving kind's refusals (profile, segments) carry the key and its line in the script."""
    text = DRIVE.replace(old, new)
    with pytest.raises(ScriptError) as info:
        S.load_script("drive.toml", text=text)
    exc = info.value
    assert exc.key == key
    assert exc.line == text.splitlines().index(new) + 1
    assert str(exc).count(key) == 1 and f"line {exc.line}" in str(exc)


def test_telemetry_csv_is_a_driving_script(tmp_path: Any) -> None:
    """A telemetry CSV given in place of a script is a driving replay of it with the default profile."""
    from server.scripts.telemetry import synthetic_drive, write_telemetry_csv

    path = write_telemetry_csv(tmp_path / "log.csv", synthetic_drive("cornering", 4.0, seed=3))
    script = S.load_script(path)
    assert (script.application, script.parameters) == ("driving", {})
    assert script.segments == [{"type": "telemetry", "file": "log.csv"}]
    bad = tmp_path / "bad.csv"
    bad.write_text(S.TELEMETRY_HEADER + "\n0,0,0,0,0,0\n0.01,0,zero,0,0,0\n")
    with pytest.raises(ScriptError, match="line 3"):
        S.load_script(bad)


def test_unknown_patient_is_located(tmp_path: Any, robot: Any) -> None:
    """An ankle script naming a patient the data directory does not have fails at parameters.patient."""
    text = textwrap.dedent("""\
        name = "p"
        application = "ankle"
        [parameters]
        patient = "nobody"
        [[segments]]
        type = "dorsi_plantar"
        dorsi_deg = 5.0
        """)
    script = S.load_script("p.toml", text=text)
    with pytest.raises(ScriptError) as info:
        S.build_script(script, robot, context=S.ScriptContext(tmp_path))
    assert (info.value.key, info.value.line) == ("parameters.patient", 4)
    assert "nobody" in str(info.value)
