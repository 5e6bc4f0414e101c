"""The open architecture: external controllers from a file path or an entry point."""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from server.control import (
    ENTRY_POINT_GROUP,
    Controller,
    JointReference,
    available_controllers,
    check_controller_class,
    create_controller,
    load_controller_file,
)
from server.errors import ControllerError, InvalidGain
from server.model import load_params
from tests._plant import S0, FakeModel, simulate

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "my_controller.py"
PARAMS = load_params()


def _sine(t):
    w, d = 2 * np.pi, np.array([1.0, -1.0, 0.5])
    return JointReference(S0 + 0.01 * np.sin(w * t) * d, 0.01 * w * np.cos(w * t) * d,
                          -0.01 * w * w * np.sin(w * t) * d)


def test_example_file_loads_and_tracks_on_the_plant():
    """examples/my_controller.py loads by path and, with the plant's weight fed forward, tracks a sine."""
    classes = load_controller_file(EXAMPLE)
    assert list(classes) == ["pd-ff"]
    law = create_controller("pd-ff", None, PARAMS, {"weight": [35.0, 38.0, 33.0]}, files=[EXAMPLE])
    _, s, _, f, q = simulate(law, _sine, s0=S0, duration=2.0)
    e = s - q
    assert np.sqrt((e[1000:] ** 2).mean(axis=0)).max() < 1e-3 and np.abs(f).max() < 500


def test_external_gains_are_validated_like_built_in_ones():
    """A bad gain of the external law raises InvalidGain naming its gain, unit and bound."""
    cls = load_controller_file(EXAMPLE)["pd-ff"]
    with pytest.raises(InvalidGain, match=r"PD \+ feed-forward gain 'mass' \[kg\] = -1 at joint 1 must be >= 0"):
        cls(None, PARAMS, {"mass": -1.0})


def test_external_law_gets_bumpless_switching_from_the_base_class():
    """Handing over from PD+G to the external law reproduces PD+G's last output at the same state."""
    from server.control import PDG, JointState

    state = JointState(S0 + 0.002, np.array([0.01, 0.0, -0.01]))
    ref = JointReference.hold(S0)
    last = PDG(FakeModel(), PARAMS).update(0.0, 1e-3, state, ref)
    law = create_controller("pd-ff", None, PARAMS, files=[EXAMPLE])
    law.handover(last, state, ref)
    np.testing.assert_allclose(law.update(1e-3, 1e-3, state, ref), last, atol=1e-9)


def _write_package(root: Path, body: str, entry: str) -> None:
    pkg = root / "prs3_test_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent(body))
    dist = root / "prs3_test_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: prs3-test-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{entry}\n")


_PLUGIN = """
    import numpy as np
    from server.control import Controller, GainSpec

    class Spring(Controller):
        '''A plain spring-damper with a constant feed-forward.'''
        name = "spring"
        title = "Spring"
        needs_model = False
        gain_specs = (GainSpec("kp", "N/m", 2.0e4), GainSpec("kd", "N*s/m", 1.2e3),
                      GainSpec("bias", "N", 35.0, lower=-1e3, upper=1e3, positive=False))

        def compute(self, t, dt, state, reference):
            k = self.k
            return k["bias"] - k["kp"] * (state.position - reference.position) - k["kd"] * state.velocity
"""


@pytest.fixture
def plugin_path(tmp_path, monkeypatch):
    def install(body=_PLUGIN, entry="spring = prs3_test_plugin:Spring"):
        _write_package(tmp_path, body, entry)
        monkeypatch.syspath_prepend(str(tmp_path))
        return tmp_path
    yield install
    sys.modules.pop("prs3_test_plugin", None)


def test_entry_point_controller_is_found_and_runs(plugin_path):
    """A class declared in the prs3.controllers entry-point group is listed and drives the plant to its goal."""
    plugin_path()
    registry = available_controllers(strict=True)
    assert "spring" in registry and len(registry) == 10
    law = create_controller("spring", None, PARAMS, {"bias": [35.0, 38.0, 33.0]})
    goal = S0 + 0.005
    _, s, *_ = simulate(law, lambda t: JointReference.hold(goal), s0=S0, duration=1.5, plant=FakeModel())
    assert np.abs(s[-1] - goal).max() < 2e-4  # offset from the affine gravity the bias ignores


def test_broken_entry_point_warns_and_keeps_the_built_in_laws(plugin_path):
    """An entry point that fails to import is skipped with a warning (strict mode raises)."""
    plugin_path(entry="broken = prs3_test_plugin:DoesNotExist")
    with pytest.warns(RuntimeWarning, match="skipping controller entry point broken"):
        registry = available_controllers()
    assert "broken" not in registry and "pid" in registry
    with pytest.raises(ControllerError, match="broken"):
        available_controllers(strict=True)


def test_file_without_a_controller_is_refused(tmp_path):
    """A file defining no Controller subclass (only importing one) raises ControllerError."""
    f = tmp_path / "empty.py"
    f.write_text("from server.control import PID\n")
    with pytest.raises(ControllerError, match="defines no controller class"):
        load_controller_file(f)
    with pytest.raises(ControllerError, match="not found"):
        load_controller_file(tmp_path / "missing.py")


def test_file_that_fails_to_import_names_the_error(tmp_path):
    """An exception while importing the file is reported with the file and the error."""
    f = tmp_path / "bad.py"
    f.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(ControllerError, match=r"bad.py failed: RuntimeError: boom"):
        load_controller_file(f)


def test_name_clash_with_a_built_in_is_refused(tmp_path):
    """An external class reusing a built-in name ('pid') is refused, naming both classes."""
    f = tmp_path / "clash.py"
    f.write_text(textwrap.dedent("""
        from server.control import PID
        class MyPID(PID):
            name = "pid"
    """))
    with pytest.raises(ControllerError, match=r"controller name 'pid' .* is already taken by "
                       r"server\.control\.passivity\.PID"):
        available_controllers([f])


@pytest.mark.parametrize("body, match", [
    ("class X(Controller):\n    name = 'Bad Name'\n    def compute(self, t, dt, s, r): return 0\n", "lower case words"),
    ("class X(Controller):\n    name = 'x'\n    gain_specs = [1]\n    def compute(self, t, dt, s, r): return 0\n",
     "gain_specs must be a tuple of GainSpec"),
    ("class X(Controller):\n    name = 'x'\n", "does not implement compute"),
])
def test_malformed_controller_class_is_refused(body, match):
    """check_controller_class names what is wrong: bad name, bad gain declaration, missing compute."""
    ns: dict = {"Controller": Controller}
    exec(body, ns)
    with pytest.raises(ControllerError, match=match):
        check_controller_class(ns["X"])


def test_cli_lists_an_external_controller_with_its_gains(capsys):
    """`prs3 controllers --controller-file` lists the example with name, unit, default and bounds."""
    from server.cli import main

    assert main(["controllers", "--json", "--controller-file", str(EXAMPLE)]) == 0
    rows = json.loads(capsys.readouterr().out)["controllers"]
    row = next(r for r in rows if r["name"] == "pd-ff")
    mass = next(g for g in row["gains"] if g["name"] == "mass")
    assert mass == {"name": "mass", "unit": "kg", "default": 15.0, "lower": 0.0, "upper": 1000.0,
                    "positive": False, "symbol": "", "description": "effective mass per slider",
                    "stable_upper": None}  # a plug-in's closed loop is not modelled: no stability bound
    assert row["stability"] is None
    assert [r["name"] for r in rows][:9][-1] == "inverse-dynamics-integral"
    assert main(["controllers"]) == 0
    assert "kp        [N/m]" in capsys.readouterr().out
