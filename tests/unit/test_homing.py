"""Homing of the incremental encoders against a tiny slider rig."""

from __future__ import annotations

import numpy as np
import pytest

from server.io import HardStopHoming, HomingStatus, Status, home_at_known_pose, parked_sliders
from server.model.params import load_params
from tests.hardware_fakes import SliderRig

DT = 0.001


def run(rig: SliderRig, homing: HardStopHoming, seconds: float) -> tuple[HomingStatus, list[float]]:
    """The loop's order each cycle: read, homing step, write, then the rig moves.

    Returns the final status and the speeds [m/s] at which sliders met their lower stop.
    """
    impacts: list[float] = []
    t = 0.0
    status = HomingStatus.RUNNING
    for _ in range(int(seconds / DT)):
        assert rig.read(t, DT) is Status.OK
        status = homing.step(t, DT)
        assert rig.write(t, DT) is Status.OK
        before = list(rig.v)
        rig.advance(DT)
        impacts += [before[i] for i in range(3) if before[i] < 0.0 and rig.v[i] == 0.0 and rig.x[i] == rig.stops[0]]
        t += DT
        if status is not HomingStatus.RUNNING:
            break
    return status, impacts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hard_stop_homing_sets_offsets_to_stroke_low(seed):
    """From unknown heights, homing ends with every slider reading geometry.stroke low at its stop."""
    params = load_params()
    rng = np.random.default_rng(seed)
    zero = tuple(rng.uniform(0.05, 0.3, 3))
    start = tuple(int(v) for v in rng.integers(0, 2**32, 3))
    rig = SliderRig(params, zero=zero, start=start, gravity_force=float(rng.uniform(-40.0, 10.0)))
    rig.configure()
    rig.activate()
    homing = HardStopHoming(rig, params)
    status, impacts = run(rig, homing, 60.0)
    assert status is HomingStatus.DONE and rig.homed
    low = params.geometry.stroke[0]
    np.testing.assert_allclose(rig.positions, [low] * 3, atol=1e-6)
    assert rig.volts == (0.0, 0.0, 0.0)
    assert len(impacts) >= 3 and min(impacts) > -1.5 * params.hardware.homing_speed, "the stops are met slowly"
    rig.x = [low + 0.01, low + 0.02, low + 0.03]
    rig.read(0.0, DT)
    np.testing.assert_allclose(rig.positions, rig.x, atol=1e-6)


def test_homing_force_never_exceeds_the_bound():
    """Every command during homing stays within ±homing_force."""
    params = load_params()
    rig = SliderRig(params, gravity_force=-60.0)
    rig.configure()
    rig.activate()
    run(rig, HardStopHoming(rig, params), 60.0)
    bound = params.hardware.homing_force / params.drive.force_per_volt
    assert max(abs(v) for w in rig.writes for v in w) <= bound + 1e-12


def test_wrong_dac_sign_fails_homing_with_the_reason():
    """A slider running upward while driven down stops homing at 0 V, naming the signs to check."""
    params = load_params().replace(hardware={"dac_signs": [1, -1, 1]})
    rig = SliderRig(params, gravity_force=0.0)
    rig.configure()
    rig.activate()
    homing = HardStopHoming(rig, params)
    status, _ = run(rig, homing, 10.0)
    assert status is HomingStatus.FAILED and "slider 2 moves up" in homing.reason and "dac_signs" in homing.reason
    assert rig.volts == (0.0, 0.0, 0.0) and not rig.homed


def test_homing_times_out_without_a_stop():
    """With no stop within reach, homing fails after hardware.homing_timeout at 0 V."""
    params = load_params().replace(hardware={"homing_timeout": 0.5})
    rig = SliderRig(params, stops=(-100.0, 100.0))
    rig.configure()
    rig.activate()
    homing = HardStopHoming(rig, params)
    status, _ = run(rig, homing, 5.0)
    assert status is HomingStatus.FAILED and "homing_timeout" in homing.reason
    assert homing.elapsed == pytest.approx(0.5, abs=2 * DT) and rig.volts == (0.0, 0.0, 0.0)


def test_abort_zeroes_the_command():
    """abort() leaves 0 V and FAILED with the given reason."""
    params = load_params()
    rig = SliderRig(params)
    rig.configure()
    rig.activate()
    homing = HardStopHoming(rig, params)
    run(rig, homing, 0.05)
    homing.abort("operator")
    assert homing.status is HomingStatus.FAILED and homing.reason == "operator"
    rig.write(0.0, DT)
    assert rig.volts == (0.0, 0.0, 0.0)


def test_known_pose_homing_sets_the_confirmed_heights():
    """The operator-confirmed parked pose (stroke low) becomes the reading at once."""
    params = load_params()
    rig = SliderRig(params)
    rig.configure()
    home_at_known_pose(rig, parked_sliders(params))
    np.testing.assert_allclose(rig.positions, [params.geometry.stroke[0]] * 3)
    with pytest.raises(ValueError, match="three finite slider heights"):
        home_at_known_pose(rig, [0.1, float("nan"), 0.1])
