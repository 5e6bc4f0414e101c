"""The experiments' plant choice (Conditions.plant, --plant) and the paper's figures beside ours.

Short runs at the paper's 10 ms on the perturbed model: what is tested is the plumbing (the
plant named everywhere, its preset applied to the plant only, the latency by its count, the
paper's columns), not the prototype's figures, which the plant kernel and the preset's
calibration decide.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from server.cli import main
from server.cli.identify import PLANT_CHOICES
from server.errors import ConfigError
from server.experiments import Conditions, prepare
from server.experiments.paper import FIG10, TABLE5, TABLE6, sweep_beside_paper, table_beside_paper
from server.experiments.plant import effects, fold_payload, is_ideal, label
from server.model import load_robot
from server.model.params import SIM_PRESETS, Sim

ROBOT = load_robot()
T = 0.01


def _prototype():
    return ROBOT.params.replace(sim={"preset": "prototype"})


def test_the_plant_preset_goes_to_the_plant_only():
    """plant = "prototype" gives the plant the preset's [sim] (and its latency to the backend); the
    controllers' robot keeps the file's; "ideal" and None (the shipped file's [sim]) are ideal."""
    assert is_ideal(ROBOT.params.sim)  # the shipped robot file has no [sim] effects
    setup = prepare(ROBOT, Conditions(period=T, model="nominal", plant="prototype"))
    assert setup.plant_params.sim == _prototype().sim and setup.plant_params.sim.preset == "prototype"
    assert setup.robot.params.sim == ROBOT.params.sim
    hw = setup.hardware(ROBOT.home.sliders)
    # delay_periods count the experiment's periods (10 ms), not the robot file's 1 ms
    assert hw.params.control.period == T and ROBOT.params.control.period == 0.001
    assert hw.params.sim.latency(hw.params.control.period) == SIM_PRESETS["prototype"]["delay_periods"] * T
    assert hw.plant.params.sim == setup.plant_params.sim
    for plant in ("ideal", None):
        assert prepare(ROBOT, Conditions(period=T, model="nominal", plant=plant)).plant_params.sim == Sim()
    with pytest.raises(ConfigError, match="plant must be one of"):
        Conditions(plant="perfect")  # type: ignore[arg-type]
    assert PLANT_CHOICES == tuple(SIM_PRESETS)  # the command line offers every preset


def test_describe_names_the_plant_with_its_effects_and_whose_noise_applies():
    """describe(): the plant's name and every effect the preset turns on, with its value; stiction and
    force noise are the historic conditions on the ideal plant and the [sim]'s own on any other."""
    c = Conditions(period=T, model="nominal", static_friction_ratio=1.3, force_noise=0.5, force_noise_relative=0.005)
    fc = ROBOT.params.drive.coulomb_friction
    ideal = prepare(ROBOT, c).describe()
    assert ideal["plant"] == "ideal" and ideal["plant_effects"] == {}
    assert ideal["friction"]["static_n"] == pytest.approx(1.3 * fc)
    assert ideal["force_noise"] == {"std_n": 0.5, "relative_std": 0.005}
    proto = prepare(ROBOT, Conditions(**{**c.__dict__, "plant": "prototype"})).describe()
    preset = SIM_PRESETS["prototype"]
    assert proto["plant"] == "prototype"
    for key, value in preset.items():
        assert proto["plant_effects"][key] == pytest.approx(list(value) if isinstance(value, tuple) else value), key
    assert proto["plant_effects"]["latency_s"] == pytest.approx(preset["delay_periods"] * T)
    assert proto["friction"]["static_n"] == preset["breakaway_friction"]
    assert proto["force_noise"] == {"std_n": preset["force_noise"], "relative_std": preset["force_noise_relative"]}
    # a file's [sim] that sets only a delay is no longer ideal: its own (zero) noise and Coulomb breakaway
    delayed = ROBOT.params.replace(sim={"delay_periods": 2})
    assert label(delayed) == "ideal as modified by the robot file's [sim]"
    assert effects(delayed.sim, T) == {"delay_periods": 2, "latency_s": pytest.approx(2 * T)}


def test_a_sim_payload_is_folded_into_the_true_inertia_for_identification():
    """The prototype's [sim] payload, moved into [inertia], is the same cylinder: the identified
    table's true platform mass includes it."""
    p = _prototype()
    folded = fold_payload(p)
    assert folded.sim.payload_mass == 0.0
    assert folded.inertia.payload_mass == pytest.approx(p.sim.payload_mass)
    assert fold_payload(ROBOT.params) is ROBOT.params


def test_paper_columns_are_the_papers_table_and_their_ratios():
    """table_beside_paper: the paper's Table 6 figures by law, ours, and ours/paper per joint; the
    band flag and the ranking against hand-computed values; Table 5 likewise; the sweep's ratio."""
    assert TABLE6["paden-panja"].root == (0.00080, 0.00099, 0.00075)
    assert TABLE6["inverse-dynamics-tracking"].root == (0.00343, 0.00300, 0.00234)
    assert TABLE5["pid"].root == (0.00856, 0.00949, 0.00965)
    ours = {"paden-panja": ([0.0, 0.0, 0.0], [0.0004, 0.0019, 0.0003]),
            "inverse-dynamics-tracking": ([0.0, 0.0, 0.0], [0.003, 0.003, 0.003]), "pid": ([0.0] * 3, [0.01] * 3)}
    out = table_beside_paper("table6", ours, T)
    assert set(out["laws"]) == {"paden-panja", "inverse-dynamics-tracking"} and out["same_period"]
    pp = out["laws"]["paden-panja"]
    np.testing.assert_allclose(pp["ratio"], [0.5, 1.9191919, 0.4], rtol=1e-6)
    assert pp["within_0.5_to_2x"] is False  # 0.4 on q8
    assert out["laws"]["inverse-dynamics-tracking"]["within_0.5_to_2x"] is True
    assert out["same_ranking"] is True
    assert table_beside_paper("table6", ours, 0.001)["same_period"] is False
    sweep = sweep_beside_paper({"pid": 0.004, "paden-panja": 0.001}, {"pid": [2.0, 3.0], "paden-panja": [1.0, 3.5]}, T)
    assert sweep["slope_ratio_pid_to_paden"] == {"ours": 4.0, "paper": FIG10["slope_ratio_pid_to_paden"]}
    assert sweep["pid_worse_at_every_frequency"] == {"ours": False, "paper": True}
    assert sweep["slope_m_per_hz"]["pid"] == {"ours": 0.004, "paper": None}  # the text gives no slopes


def _experiment(tmp_path, capsys, name: str, plant: str, *extra: str) -> dict:
    out = tmp_path / f"{name}-{plant}"
    code = main(["experiment", name, "--period", str(T), "--model-source", "perturbed", "--plant", plant,
                 "--json", "--out", str(out), "--data-dir", str(tmp_path / "data"), *extra])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0, doc
    doc["table_md"] = (out / "table.md").read_text()
    assert json.loads((out / "result.json").read_text())["plant"] == plant
    return doc


def test_cli_tracking_on_the_prototype_names_it_shows_the_paper_and_differs_from_ideal(tmp_path, capsys):
    """prs3 experiment tracking --plant prototype|ideal (2 s): the JSON, result.json and table.md name
    the plant and its effects, carry the paper's Table 6 beside ours, and the two plants' errors differ."""
    laws = ("--controllers", "paden-panja,inverse-dynamics-tracking", "--duration", "2")
    docs = {p: _experiment(tmp_path, capsys, "tracking", p, *laws) for p in ("ideal", "prototype")}
    proto = docs["prototype"]
    assert proto["plant"] == "prototype" and proto["conditions"]["plant"] == "prototype"
    assert proto["conditions"]["plant_effects"]["delay_periods"] == SIM_PRESETS["prototype"]["delay_periods"]
    assert docs["ideal"]["conditions"]["plant_effects"] == {}
    paper = proto["paper"]["laws"]["paden-panja"]
    assert paper["paper"]["root"] == [0.0008, 0.00099, 0.00075]
    rms = next(r["rms"] for r in proto["rows"] if r["name"] == "paden-panja")
    np.testing.assert_allclose(paper["ours"]["root"], rms)
    np.testing.assert_allclose(paper["ratio"], np.array(rms) / [0.0008, 0.00099, 0.00075])
    md = proto["table_md"]
    assert md.startswith("# Experiment: tracking on the prototype plant")
    assert "Plant: prototype: " in md and "delay_periods 1" in md and "## Beside the paper" in md
    assert "paden-panja (Passivity-based)" in md and "/ 0.99" in md
    assert "every [sim] effect off" in docs["ideal"]["table_md"]
    ideal_rms = next(r["rms"] for r in docs["ideal"]["rows"] if r["name"] == "paden-panja")
    assert not np.allclose(ideal_rms, rms, rtol=1e-3)


def test_cli_sweep_text_shows_the_slopes_beside_the_papers(tmp_path, capsys):
    """prs3 experiment sweep --plant prototype (2 frequencies, 3 cycles): the printed text names the
    plant and puts our slopes and PID/Paden–Panja ratio beside the paper's "twice"."""
    out = tmp_path / "sweep"
    code = main(["experiment", "sweep", "--period", str(T), "--model-source", "perturbed", "--plant", "prototype",
                 "--points", "2", "--cycles", "3", "--out", str(out), "--data-dir", str(tmp_path / "data")])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "plant: prototype (" in text and "latency_s = 0.01" in text
    assert "## Beside the paper" in text and "the paper's 2 (\"twice as big\")" in text
    assert "| pid |" in text and "not stated (a plot)" in text
    doc = json.loads((out / "result.json").read_text())
    ratio = doc["summary"]["slope_ratio_pid_to_paden"]
    assert doc["paper"]["slope_ratio_pid_to_paden"] == {"ours": pytest.approx(ratio), "paper": 2.0}


def test_cli_identify_passes_the_plant(monkeypatch, tmp_path):
    """prs3 identify --plant prototype identifies the prototype plant with its own [sim] noise; without
    --plant, the robot file's (ideal) plant with the historic 1 % noise; a bad name is a usage error."""
    import server.experiments.identification as identification

    seen = []

    class Stop(Exception):
        pass

    def fake(robot, **kw):
        seen.append(kw)
        raise Stop

    monkeypatch.setattr(identification, "identify", fake)
    for argv in (["--plant", "prototype"], []):
        with pytest.raises(Stop):
            main(["identify", "--out", str(tmp_path / "m.toml"), *argv])
    assert seen[0]["plant"].sim == _prototype().sim and seen[0]["force_noise"] is None
    assert seen[1]["plant"] is None and seen[1]["force_noise"] == 0.01
    with pytest.raises(SystemExit) as exit_:
        main(["identify", "--plant", "perfect"])
    assert exit_.value.code == 2


def test_identification_pairs_each_command_with_the_period_it_drove():
    """With a latency of n whole periods the command logged at period k drives the plant from
    k + n: identification's rows pair volts[k - n] with the motion at k (measured: 14 % mass errors
    without this on delay_periods = 1, within 2.2 % with it)."""
    from types import SimpleNamespace

    from server.experiments.identification import _aligned

    n = 5
    log = SimpleNamespace(t=np.arange(n) * T, sliders=np.arange(3 * n, dtype=float).reshape(n, 3),
                          volts=-np.arange(3 * n, dtype=float).reshape(n, 3), period=T)
    assert _aligned(log, 0) is log  # type: ignore[arg-type]
    two = _aligned(log, 2)  # type: ignore[arg-type]
    np.testing.assert_array_equal(two.t, log.t[2:])
    np.testing.assert_array_equal(two.sliders, log.sliders[2:])
    np.testing.assert_array_equal(two.volts, log.volts[:-2])
    assert two.period == T


def test_the_prototype_lands_the_papers_experiments_in_the_papers_range():
    """On the prototype preset at 10 ms with the model identified on it (the experiments' default):
    Paden–Panja's RMS per joint within 0.5–2× of Table 6's (0.80, 0.99, 0.75 mm); the tracking laws beat
    PD+G and PID on the trajectory; on the heave sines PID's error grows faster with frequency than
    Paden–Panja's (Fig. 10's ordering) and is above it at every frequency. The ideal plant misses
    Table 6 by twenty times (the issue this preset answers)."""
    from server.experiments.sweep import run_sweep
    from server.experiments.tracking import run_tracking

    setup = prepare(ROBOT, Conditions(period=T, seed=0, plant="prototype"))
    assert setup.model_source == "identified" and setup.describe()["plant"] == "prototype"
    tracking = run_tracking(setup, laws=("paden-panja", "inverse-dynamics-tracking", "pd-g", "pid"))
    paden = np.array(tracking.row("paden-panja").errors.rms)
    ratio = paden / np.array(TABLE6["paden-panja"].root)
    assert np.all((ratio >= 0.5) & (ratio <= 2.0)), ratio
    assert tracking.summary["tracking_beats_point_to_point"]
    sweep = run_sweep(setup, frequencies=np.linspace(1 / 1.3, 2.0, 4), cycles=4)
    slope = sweep.summary["slope_m_per_hz"]
    assert slope["pid"] > slope["paden-panja"]
    rms = sweep.summary["rms_m"]
    assert all(p > q for p, q in zip(rms["pid"], rms["paden-panja"], strict=True))
    ideal = prepare(ROBOT, Conditions(period=T, seed=0, plant="ideal", model="nominal"))
    ideal_paden = np.array(run_tracking(ideal, laws=("paden-panja",)).row("paden-panja").errors.rms)
    assert np.all(ideal_paden / np.array(TABLE6["paden-panja"].root) < 0.2)
