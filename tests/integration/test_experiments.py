"""The paper's experiments (§5) on the virtual robot: shortened runs at 10 ms, one full-length check.

The shortened tests use the nominal model with seeded 5 % errors on every parameter
(``model="perturbed"``, a harder case than identification, and independent of it); the
full-length check uses the experiments' default, the model identified on the virtual robot.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from server.cli import main
from server.control import BUILTIN_CONTROLLERS, create_controller
from server.errors import ConfigError
from server.experiments import (
    POINT_TO_POINT_LAWS,
    POINT_TO_POINT_ON_TRACKING,
    SWEEP_LAWS,
    TRACKING_LAWS,
    Conditions,
    bandwidth,
    choose_gains,
    prepare,
    run_point_to_point,
    run_sweep,
    run_tracking,
    write_outputs,
)
from server.experiments.references import sweep_frequencies
from server.runs import COLUMNS, read_run

PAPER_PADEN_RMS = 0.0008  # m, Table 6 (0.80, 0.99, 0.75 mm; the bound: 0.8 mm)


@pytest.fixture(scope="module")
def setup10(robot):
    """Experiments at the paper's 10 ms period on a model with 5 % parameter errors."""
    return prepare(robot, Conditions(period=0.01, model="perturbed", seed=0))


@pytest.fixture(scope="module")
def tracking10(setup10):
    """A shortened tracking experiment (8 s multi-sine), every law."""
    return run_tracking(setup10, duration=8.0)


def test_point_to_point_writes_table5_logs_and_figures(setup10, tmp_path):
    """point-to-point runs PD+G, PID, inverse dynamics; the files hold Table 5 figures that match the logs."""
    result = run_point_to_point(setup10, hold=1.5)
    assert [r.name for r in result.rows] == list(POINT_TO_POINT_LAWS) and result.kind == "table5"
    files = write_outputs(result, tmp_path)
    for name in POINT_TO_POINT_LAWS:
        run = read_run(tmp_path / "logs" / f"{name}.parquet")
        e = run["sliders"] - run["slider_ref"]
        row = result.row(name).errors
        assert np.allclose(np.sqrt((e ** 2).sum(axis=0)), row.rms) and np.allclose(e.sum(axis=0), row.sum_error)
        assert len(e) == round(3.5 / 0.01)  # 0.5 s at home, then two holds of 1.5 s
    assert {p.split("/")[-1] for p in files["figures"]} == {"fig8_joints.png", "fig7_task_space.png", "errors.png"}
    assert all((tmp_path / p.split("/")[-1]).stat().st_size > 10_000 for p in files["figures"])
    text = (tmp_path / "table.md").read_text()
    assert "| PD+G |" in text and "12" in text and "friction" in text and setup10.model_description in text


def test_point_to_point_integral_removes_the_friction_offset(setup10):
    """After the last step back home, PID ends closer to the set point than PD+G (Coulomb deadband)."""
    result = run_point_to_point(setup10, hold=2.0, laws=("pd-g", "pid"))
    final = {name: np.abs(result.logs[name].error[-20:]).mean() for name in ("pd-g", "pid")}
    assert final["pd-g"] > 2e-4 and final["pid"] < 0.5 * final["pd-g"]


def test_tracking_laws_beat_point_to_point_laws_at_10ms(tracking10):
    """On the tracking task every tracking law's RMS error per joint is below every set-point law's."""
    assert [r.name for r in tracking10.rows] == list(TRACKING_LAWS + POINT_TO_POINT_ON_TRACKING)
    worst_tracking = max(max(tracking10.row(n).errors.rms) for n in TRACKING_LAWS)
    best_setpoint = min(min(tracking10.row(n).errors.rms) for n in POINT_TO_POINT_ON_TRACKING)
    assert worst_tracking < best_setpoint
    assert tracking10.summary["tracking_beats_point_to_point"] is True


def test_paden_tracking_error_within_the_papers_at_10ms(tracking10):
    """Paden–Panja's RMS error per joint at 10 ms is at or below the paper's 0.8 mm (Table 6)."""
    rms = tracking10.row("paden-panja").errors.rms
    assert all(0.0 < r <= PAPER_PADEN_RMS for r in rms)


def test_tracking_figures_show_the_papers_pair(tracking10, tmp_path):
    """tracking writes Figs. 7 and 9 and one run file per law with every column of the run schema."""
    files = write_outputs(tracking10, tmp_path)
    assert {p.split("/")[-1] for p in files["figures"]} == {"fig9_joints.png", "fig7_task_space.png", "errors.png"}
    cols = pq.read_schema(tmp_path / "logs" / "paden-panja.parquet").names
    assert cols == [c.name for c in COLUMNS]
    run = read_run(tmp_path / "logs" / "paden-panja.parquet")
    log = tracking10.logs["paden-panja"]
    assert run.metadata.producer == "experiment" and run.metadata.controller == "paden-panja"
    assert run.metadata.period == 0.01 and run.metadata.gains and run.summary.samples == len(log.t)
    assert np.array_equal(run["sliders"], log.sliders)
    assert np.array_equal(run["pose_ref"], tracking10.task_reference["paden-panja"])
    assert len(files["logs"]) == len(tracking10.rows)


def test_sweep_pid_slope_larger_than_paden(setup10, tmp_path):
    """Over heave sines from 1/1.3 to 2 Hz, PID's RMS error grows faster with frequency than Paden's (Fig. 10)."""
    result = run_sweep(setup10, frequencies=sweep_frequencies(4), cycles=3.0)
    slopes = result.summary["slope_m_per_hz"]
    assert set(slopes) == set(SWEEP_LAWS) and slopes["pid"] > slopes["paden-panja"] > 0.0
    rms = result.summary["rms_m"]
    assert all(p > q for p, q in zip(rms["pid"], rms["paden-panja"], strict=True))
    assert len(result.rows) == 8 and {r.frequency for r in result.rows} == set(result.summary["frequencies_hz"])
    files = write_outputs(result, tmp_path)
    assert (tmp_path / "fig10_rms_vs_frequency.png").stat().st_size > 10_000 and len(files["logs"]) == 8


def test_cli_json_rows_and_stated_conditions(tmp_path, capsys):
    """prs3 experiment --json prints rows with controller, per-joint sum_error and rms [m], and the conditions."""
    out = tmp_path / "p2p"
    code = main(["experiment", "point-to-point", "--period", "0.01", "--model-source", "perturbed",
                 "--duration", "0.5", "--payload-mismatch", "1.5", "--json", "--out", str(out)])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["controller"] for r in doc["rows"]] == ["PD+G", "PID", "Inverse dynamics"]
    for r in doc["rows"]:
        assert len(r["sum_error"]) == 3 and len(r["rms"]) == 3
        assert all(isinstance(v, float) and math.isfinite(v) for v in r["sum_error"] + r["rms"])
    c = doc["conditions"]
    assert c["period_s"] == 0.01 and c["dac"]["bits"] == 12 and c["friction"]["coulomb_n"] == 15.0
    assert c["encoder"]["resolution_m"] == 1e-6 and c["payload_mismatch_kg"] == 1.5
    assert "1.5 kg of payload" in c["model"] and c["model_source"] == "perturbed"
    assert {g["controller"] for g in doc["gains"]} == set(POINT_TO_POINT_LAWS)
    assert (out / "table.md").exists() and (out / "result.json").exists()


def test_cli_runs_an_external_controller_file(tmp_path, capsys):
    """--controller-file adds the file's laws to the experiment's (the open architecture)."""
    code = main(["experiment", "tracking", "--period", "0.01", "--model-source", "perturbed", "--duration", "2",
                 "--controllers", "paden-panja", "--controller-file", "examples/my_controller.py", "--json",
                 "--out", str(tmp_path)])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in doc["rows"]] == ["paden-panja", "pd-ff"]


def test_payload_mismatch_is_carried_by_the_plant_only(robot):
    """A payload mismatch goes on the virtual robot, not into the controller's robot or model."""
    setup = prepare(robot, Conditions(period=0.01, model="nominal", payload_mismatch=2.0))
    assert setup.plant_params.inertia.payload_mass == 2.0 and setup.robot.params.inertia.payload_mass == 0.0
    s = np.array(robot.home.sliders)
    assert np.allclose(setup.model.gravity(s), robot.dynamics.gravity(s))
    hw = setup.hardware(s)
    assert hw.plant.parameters[0] > robot.dynamics.parameters[0]  # heavier platform simulated


def test_bad_conditions_are_refused():
    """Out-of-range periods, unknown model sources and a file source without a file raise ConfigError."""
    for kwargs in ({"period": 0.0}, {"period": math.nan}, {"model": "oracle"}, {"model": "file"},
                   {"payload_mismatch": -1.0}, {"static_friction_ratio": 0.5}):
        with pytest.raises(ConfigError):
            Conditions(**kwargs)
    assert Conditions().model == "identified"  # the default is the identified model


def test_experiment_gains_are_valid_and_faster_at_1ms(robot, setup10):
    """The chosen gains of all nine laws pass validation, and the 1 ms bandwidth exceeds the 10 ms one."""
    slow, fast = bandwidth(robot, setup10.model, 0.01), bandwidth(robot, setup10.model, 0.001)
    assert fast.omega > 3 * slow.omega and slow.omega * 0.01 <= 0.3
    for bw in (slow, fast):
        for cls in BUILTIN_CONTROLLERS:
            choice = choose_gains(cls.name, bw)
            law = create_controller(cls.name, setup10.model, robot.params, choice.gains,
                                    friction_compensation=choice.friction_compensation)
            assert set(choice.gains) == {s.name for s in cls.gain_specs}
            assert (choice.friction_compensation == "reference") == cls.tracking and law.name == cls.name


@pytest.mark.slow
def test_full_length_tracking_meets_the_bounds_at_10ms_and_1ms(robot, tmp_path):
    """Full 20 s tracking on the identified model: Paden–Panja ≤ 0.8 mm per joint at 10 ms, ≤ 0.08 mm at 1 ms.

    Identified once (at the robot's own 1 ms, whatever the experiment's period), then read back
    from its model file for the second period."""
    model_file = tmp_path / "identified_model.toml"
    for period, bound in ((0.01, PAPER_PADEN_RMS), (0.001, PAPER_PADEN_RMS / 10)):
        if not model_file.exists():
            setup = prepare(robot, Conditions(period=period, seed=1))
            assert setup.model_source == "identified" and setup.identification is not None
            assert setup.save_identified_model(model_file) == model_file
        else:
            setup = prepare(robot, Conditions(period=period, seed=1, model="file", model_file=str(model_file)))
        result = run_tracking(setup, laws=("paden-panja", "pid"))
        paden, pid = result.row("paden-panja").errors.rms, result.row("pid").errors.rms
        assert all(r <= bound for r in paden), (period, paden)
        assert max(paden) < min(pid)
