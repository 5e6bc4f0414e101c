"""The digital twin in this process: jobs, runs, sweeps (checks, ranking, seeded search) and their storage.

The Dask engine and the comparison with the real loop process are in tests/integration/test_twin.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.trajectories import Sine, plan
from server.errors import ConfigError, InvalidGain, Prs3Error
from server.runs.metrics import error_figures
from server.twin import Mismatch, SweepSpec, TwinJob, run_sweep, run_twin, sweep_jobs
from server.twin.sweep import DEFAULTS_LABEL, objective_value


class SerialEngine:
    """TwinEngine's interface in this process, one job after the other; counts the jobs it ran."""

    workers = 1

    def __init__(self) -> None:
        self.ran: list[str] = []

    def run(self, job: TwinJob):
        self.ran.append(job.label)
        return run_twin(job)

    def map(self, jobs, *, progress=None):
        jobs = list(jobs)
        out = []
        if progress is not None:
            progress(0, len(jobs))
        for k, job in enumerate(jobs, start=1):
            out.append(self.run(job))
            if progress is not None:
                progress(k, len(jobs))
        return out


@pytest.fixture(scope="module")
def sine(robot):
    """A 1 Hz heave sine of 1.5 cycles about home (1.5 s at 1 kHz): PD+G lags it by millimetres."""
    return Sine((robot.params.geometry.home_heave, 0.0, 0.0), "heave", 0.01, 1.0, cycles=1.5, fade=0.3)


@pytest.fixture(scope="module")
def job(robot, sine):
    return TwinJob.from_trajectory(robot, sine, controller="pd-g", label="base", trajectory="heave sine",
                                   trajectory_key="k1")


@pytest.fixture(scope="module")
def result(job):
    return run_twin(job)


def test_job_from_trajectory_is_the_planned_reference(robot, sine, job):
    """from_trajectory plans on the robot's period and starts at rest at the first sample."""
    joint = plan(robot, sine)
    assert len(job) == len(joint) and job.period == robot.params.control.period
    assert np.array_equal(job.position, joint.position) and np.array_equal(job.velocity, joint.velocity)
    assert np.array_equal(job.start, joint.position[0]) and np.array_equal(job.pose_reference, joint.task.pose)
    assert job.duration == pytest.approx(joint.duration)


@pytest.mark.parametrize("change,words", [
    ({"period": 1.0}, "period"), ({"position": np.zeros((5, 2))}, r"position must have shape \(N, 3\)"),
    ({"start": [0.1, math.nan, 0.1]}, "start"), ({"controller": ""}, "controller"),
    ({"gains": {"kp": "high"}}, "gain 'kp'"), ({"gains": {"kp": [1.0, 2.0]}}, "gain 'kp'"),
])
def test_a_bad_job_is_refused_naming_the_field(job, change, words):
    with pytest.raises(ConfigError, match=words):
        job.replace(**change)


@pytest.mark.parametrize("kwargs,words", [
    ({"payload_kg": -1.0}, r"payload_kg = -1.0 \[kg\]"), ({"friction_scale": math.inf}, "friction_scale"),
    ({"seed": -3}, "seed"),
])
def test_a_bad_mismatch_is_refused(kwargs, words):
    with pytest.raises(ConfigError, match=words):
        Mismatch(**kwargs)


def _drive(plant, steps: int = 400) -> np.ndarray:
    """Encoder counts of a plant driven by the same volts: 0.8 V sines on the three drives."""
    for k in range(steps):
        plant.step(0.8 * np.sin(np.array([1.0, 1.3, 1.7]) * k * 0.02), 1e-3)
    return np.array(plant.read_encoders())


def test_the_twin_plant_is_the_loop_process_sim_backend(robot):
    """plant_hardware builds what the loop process builds on its sim backend (its _build with the
    default LoopOptions): driven alike, the two plants count the same encoder edges; a mismatch
    changes that (the comparison can fail)."""
    from server.control.link.options import LoopOptions
    from server.control.runtime.process import _build
    from server.twin.job import plant_hardware

    start = tuple(float(v) for v in robot.home.sliders)
    _, loop_hw, _ = _build(LoopOptions(name="t_twin_plant", sim_start=start))
    assert type(plant_hardware(robot, start)) is type(loop_hw)
    counts = _drive(plant_hardware(robot, start).plant)
    assert np.array_equal(counts, _drive(loop_hw.plant))
    assert not np.array_equal(counts, _drive(plant_hardware(robot, start, Mismatch(friction_scale=2.0)).plant))


def test_twin_run_figures_are_those_of_its_records(job, result):
    """The result's figures are error_figures of its records; every period is recorded; the
    reference in the records is the job's."""
    assert len(result.records) == len(job) == result.samples
    assert np.array_equal(result.records["slider_ref"], job.position)
    assert np.allclose(result.records["pose_ref"], job.pose_reference)
    again = error_figures(result.records)
    assert again == result.errors and result.peak_volts == again.peak_volts
    e = result.records["sliders"] - result.records["slider_ref"]
    assert result.errors.rms == pytest.approx(tuple(np.sqrt((e ** 2).mean(axis=0))))
    assert result.rms == pytest.approx(math.sqrt(np.mean(np.square(result.errors.rms))))
    assert result.sim_s == pytest.approx(len(job) * job.period) and result.speed > 0
    assert result.gains == {"kp": [1.5e4] * 3, "kd": [1e3] * 3} and not result.violations


def test_twin_runs_are_deterministic(job, result):
    """Two runs of one job give the same samples (what lets a sweep rerun its best for the file)."""
    again = run_twin(job.replace(keep_records=False))
    assert again.errors == result.errors and len(again.records) == 0


def test_a_payload_the_model_does_not_know_makes_the_platform_sag(job, result):
    """5 kg unknown payload: PD+G's gravity term misses its weight, so the sliders sit lower on
    average by about its weight shared by the three sliders over K_p (the rods are near vertical)."""
    heavy = run_twin(job.replace(mismatch=Mismatch(payload_kg=5.0)))
    sag = (np.array(result.errors.sum_error) / result.errors.samples
           - np.array(heavy.errors.sum_error) / heavy.errors.samples)
    expected = 5.0 * 9.81 / 3.0 / 1.5e4  # [m], ~1.1 mm
    assert np.all((0.7 * expected < sag) & (sag < 1.3 * expected))


def test_to_dict_decimates_the_traces(result):
    d = result.to_dict(points=100)
    traces = d["traces"]
    assert len(traces["t_s"]) <= 101 and traces["t_s"][-1] == pytest.approx(result.records["t"][-1])
    assert len(traces["errors"][0]) == 3 and d["errors"]["rms"] == list(result.errors.rms)
    assert d["violations"] == [] and d["trajectory_key"] == "k1"


def test_a_law_past_its_stability_bound_is_refused_by_run_twin(job):
    with pytest.raises(InvalidGain, match=r"kd' \[N\*s/m\].*largest stable value"):
        run_twin(job.replace(gains={"kd": 1e5}))


# -- sweeps -------------------------------------------------------------------------------------------
def test_grid_jobs_are_the_defaults_then_every_combination(job):
    spec = SweepSpec("pd-g", job, grid={"kp": [1e4, 3e4], "kd": [500.0, 1000.0, 1500.0]})
    jobs = sweep_jobs(spec)
    assert [j.label for j in jobs][:2] == [DEFAULTS_LABEL, "c0001"] and len(jobs) == 7
    assert jobs[0].gains == {"kp": [1.5e4] * 3, "kd": [1e3] * 3}
    assert {(j.gains["kp"][0], j.gains["kd"][0]) for j in jobs[1:]} == {
        (kp, kd) for kp in (1e4, 3e4) for kd in (500.0, 1000.0, 1500.0)}
    assert not any(j.keep_records for j in jobs)


def test_random_search_is_seeded_and_log_uniform_in_its_bounds(job):
    spec = SweepSpec("pd-g", job, random={"kp": (1e3, 1e5)}, samples=400, seed=7)
    kp = np.array([j.gains["kp"][0] for j in sweep_jobs(spec)[1:]])
    again = np.array([j.gains["kp"][0] for j in sweep_jobs(SweepSpec("pd-g", job, random={"kp": (1e3, 1e5)},
                                                                       samples=400, seed=7))[1:]])
    other = np.array([j.gains["kp"][0] for j in sweep_jobs(SweepSpec("pd-g", job, random={"kp": (1e3, 1e5)},
                                                                       samples=400, seed=8))[1:]])
    assert np.array_equal(kp, again) and not np.array_equal(kp, other)
    assert kp.min() >= 1e3 and kp.max() <= 1e5
    # log-uniform: each decade holds about half the draws (uniform would put 90 % in the upper one)
    assert 0.4 < np.mean(kp < 1e4) < 0.6


@pytest.mark.parametrize("kwargs,words", [
    ({"grid": {"kp": [2e4, -5.0]}}, r"grid kp = -5 refused: .*gain 'kp' \[N/m\] = -5 at joint 1 must be > 0"),
    ({"grid": {"kd": [1e3, 1e5]}}, r"grid kd = 100000 refused: .*'kd' \[N\*s/m\] = 100000 .* largest stable value"),
    ({"random": {"kp": (1e3, 1e9)}, "samples": 5}, r"random kp high bound 1e\+09 refused: .*'kp' \[N/m\]"),
    ({"grid": {"kq": [1.0]}}, r"has no gain 'kq' \(its gains: kp, kd\)"),
])
def test_bad_gains_are_refused_before_any_job_runs(job, kwargs, words):
    """The check names the gain, its unit and the bound (or the stability bound); no job ran."""
    engine = SerialEngine()
    with pytest.raises(InvalidGain, match=words):
        run_sweep(engine, SweepSpec("pd-g", job, **kwargs))
    assert engine.ran == []


def test_a_combination_past_stability_is_refused_naming_the_candidate(job):
    """Each value alone is stable, together they are not: the candidate is named."""
    from server.control import PDG, stability
    from server.model import load_robot

    params = load_robot().params
    plant = stability.joint_plant(params)
    kp_max = stability.largest_safe(PDG, "kp", None, params.control.period, plant)
    kd_max = stability.largest_safe(PDG, "kd", None, params.control.period, plant)
    kp, kd = 0.95 * kp_max, 0.95 * kd_max
    assert not stability.stable(PDG, {"kp": kp, "kd": kd}, params.control.period, plant).stable
    engine = SerialEngine()
    with pytest.raises(InvalidGain, match=r"candidate 4 of 4 \(kp=.*, kd=.*\) refused"):
        run_sweep(engine, SweepSpec("pd-g", job, grid={"kp": [1.5e4, kp], "kd": [1e3, kd]}))
    assert engine.ran == []


@pytest.mark.parametrize("kwargs,words", [
    ({}, "either grid"), ({"grid": {"kp": [1.0]}, "random": {"kp": (1.0, 2.0)}}, "either grid"),
    ({"random": {"kp": (2.0, 1.0)}, "samples": 3}, "0 < low < high"),
    ({"random": {"kp": (1.0, 2.0)}, "samples": 0}, "samples"),
    ({"grid": {"kp": [1.0]}, "objective": "speed"}, "objective"),
    ({"grid": {"kp": list(np.linspace(1, 2, 101)), "kd": list(np.linspace(1, 2, 100))}}, "10100 combinations"),
])
def test_a_bad_sweep_spec_is_refused(job, kwargs, words):
    with pytest.raises(Prs3Error, match=words):
        SweepSpec("pd-g", job, **kwargs)


@pytest.fixture(scope="module")
def swept(job):
    spec = SweepSpec("pd-g", job, grid={"kp": [1.5e4, 6e4], "kd": [1e3, 2.5e3]}, objective="rms")
    seen: list[tuple[int, int]] = []
    result = run_sweep(SerialEngine(), spec, progress=lambda d, t: seen.append((d, t)))
    return result, seen


def test_sweep_best_beats_the_defaults_on_its_objective(swept):
    """PD+G on a 1 Hz sine lags by millimetres at the defaults; a stiffer candidate tracks better."""
    result, _ = swept
    best, defaults = result.best, result.defaults
    assert defaults is not None and best.label != DEFAULTS_LABEL
    assert best.value < 0.5 * defaults.value and result.improvement > 2.0
    assert best.swept == {"kp": 6e4, "kd": 1e3}  # the stiffest, least damped of the grid tracks best here


def test_sweep_rows_are_ranked_and_the_best_rerun_has_its_figures(swept):
    result, seen = swept
    values = [r.value for r in result.rows]
    assert [r.rank for r in result.rows] == list(range(1, 6)) and values == sorted(values)
    assert all(r.clean for r in result.rows)
    assert result.best_result.errors == result.best.errors and len(result.best_result.records) > 0
    assert objective_value(result.best_result, "rms") == result.best.value
    assert seen[0] == (0, 6) and seen[-1] == (6, 6) and [d for d, _ in seen] == sorted(d for d, _ in seen)
    d = result.to_dict()
    assert d["best"]["label"] == result.best.label and len(d["rows"]) == 5 and d["objective_unit"] == "m"


def test_a_saved_sweep_reads_back_with_its_best_run_in_the_catalog(swept, tmp_path):
    from server.runs.catalog import Catalog
    from server.runs.reader import read_run
    from server.twin.store import get_sweep, list_sweeps

    result, _ = swept
    with Catalog(tmp_path) as catalog:
        saved = result.save(catalog)
        entry = catalog.get(saved.best_run_id)
        assert entry.kind == "twin" and saved.id in entry.tags and entry.trajectory_key == "k1"
        assert entry.errors is not None and entry.errors.rms == pytest.approx(result.best.errors.rms)
        run = read_run(entry.path)
        assert np.array_equal(run.records["sliders"], result.best_result.records["sliders"])
        back = get_sweep(catalog, saved.id)
        assert back.best_label == result.best.label and back.best_value == result.best.value
        assert back.defaults_value == result.defaults.value and [r["label"] for r in back.rows] == \
            [r.label for r in result.rows]
        assert [s.id for s in list_sweeps(catalog, controller="pd-g")] == [saved.id]
        assert list_sweeps(catalog, trajectory_key="other") == []
    with Catalog(tmp_path) as catalog, pytest.raises(Prs3Error, match="no sweep 's-nope'"):
        get_sweep(catalog, "s-nope")
