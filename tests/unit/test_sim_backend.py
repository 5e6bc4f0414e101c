"""The simulated I/O backend (server.io.sim): same interface, real encoder and DAC chains."""

from __future__ import annotations

import numpy as np
import pytest

from server.io.hardware import Lifecycle, Status
from server.io.sim import SimHardware
from server.model import load_robot

ROBOT = load_robot()


def _hw(**kw) -> SimHardware:
    hw = SimHardware(ROBOT.params, seed=3, **kw)
    hw.configure()
    hw.home_to(ROBOT.home.sliders)
    return hw


def test_encoders_give_the_true_sliders_after_homing():
    """After homing at the true pose the encoder positions track the plant to one count."""
    hw = _hw()
    hw.activate()
    for k in range(200):
        assert hw.read(k * 1e-3, 1e-3) is Status.OK
        hw.set_command([0.3, 0.2, 0.25])
        assert hw.write(k * 1e-3, 1e-3) is Status.OK
    hw.read(0.2, 1e-3)
    true = hw.plant.true_state.sliders
    assert np.abs(hw.positions - true).max() <= 1.0 / ROBOT.params.drive.counts_per_metre
    assert np.abs(true - ROBOT.home.sliders).max() > 1e-4  # it moved


def test_inactive_or_disabled_drives_give_no_force():
    """Configured but inactive, commands are not applied: the platform sinks under gravity only."""
    hw = _hw(friction=False)
    for k in range(100):
        hw.read(k * 1e-3, 1e-3)
        hw.set_command([5.0, 5.0, 5.0])  # would lift it hard if applied
        hw.write(k * 1e-3, 1e-3)
    assert hw.state is Lifecycle.INACTIVE and np.all(hw.output == 0.0)
    assert np.all(hw.plant.true_state.sliders < ROBOT.home.sliders)


def test_a_card_that_stops_answering_is_a_status_not_an_exception():
    """An injected read or write fault returns ERROR with the reason and never raises."""
    hw = _hw()
    hw.activate()
    hw.inject_fault("read")
    assert hw.read(0.0, 1e-3) is Status.ERROR and "does not answer" in hw.last_error
    hw.inject_fault("write")
    assert hw.write(0.0, 1e-3) is Status.ERROR and "does not answer" in hw.last_error
    with pytest.raises(ValueError, match="fault must be"):
        hw.inject_fault("smoke")


def test_raw_counts_are_the_cards_values():
    """raw_counts are the plant's 32-bit counter readings, not positions."""
    hw = _hw()
    hw.read(0.0, 1e-3)
    assert hw.raw_counts == tuple(int(c) for c in hw.plant.read_encoders())
    assert all(0 <= c < 2**32 for c in hw.raw_counts)


def _cycle(hw: SimHardware, n: int, volts=(0.0, 0.0, 0.0)) -> None:
    for _ in range(n):
        hw.read(0.0, 1e-3)
        hw.set_command(volts)
        hw.write(0.0, 1e-3)


def test_simulated_brakes_follow_the_brake_line_after_their_times():
    """Brakes hold at power-up; enabled, they let go after brake_release_time; off, they grip after
    brake_engage_time; the card's registers show enable, brake line, volts and the watchdog."""
    hw = _hw()
    assert hw.plant.brakes_engaged and hw.card.brakes_engaged and hw.brakes_settled
    held = hw.plant.true_state.sliders.copy()
    _cycle(hw, 500)
    np.testing.assert_array_equal(hw.plant.true_state.sliders, held)  # unpowered, no sinking
    hw.activate()
    assert hw.card.enable and not hw.card.brakes_engaged and not hw.brakes_settled
    _cycle(hw, 29, volts=(0.1, 0.1, 0.1))
    assert hw.plant.brakes_engaged and not hw.brakes_settled  # 30 ms release time
    _cycle(hw, 2, volts=(0.1, 0.1, 0.1))
    assert not hw.plant.brakes_engaged and hw.brakes_settled
    assert hw.card.volts.tolist() == pytest.approx([0.1, 0.1, 0.1])
    count = hw.card.watchdog_count
    hw.deactivate()
    assert not hw.card.enable and hw.card.brakes_engaged and hw.card.volts.tolist() == [0.0, 0.0, 0.0]
    _cycle(hw, 21)
    assert hw.plant.brakes_engaged and hw.brakes_settled
    assert hw.card.watchdog_count == count + 21


def test_without_holding_brakes_the_unpowered_platform_falls():
    """holding_brakes = false: nothing holds the platform at 0 V; it ends on its lower stops."""
    params = ROBOT.params.replace(hardware={"holding_brakes": False})
    hw = SimHardware(params, seed=3)
    hw.configure()
    assert not hw.plant.brakes_engaged
    _cycle(hw, 3000)
    assert np.all(hw.plant.true_state.sliders < params.geometry.stroke[0] + 1e-3)


def test_a_named_card_block_exists_from_configure_to_shutdown():
    """SimHardware(card=name): the shared registers appear at configure (not before: a live loop's block
    is never replaced by a loop that then refuses to start) and their name goes at shutdown."""
    import uuid

    from server.errors import HardwareError
    from server.io.sim_card import SimCard

    name = f"t_{uuid.uuid4().hex[:8]}_card"
    hw = SimHardware(ROBOT.params, seed=3, card=name)
    with pytest.raises(HardwareError):
        SimCard.attach(name)
    hw.configure()
    hw.activate()
    hw.set_command([0.5, 0.5, 0.5])
    hw.write(0.0, 1e-3)
    seen = SimCard.attach(name)
    assert seen.enable and seen.volts.tolist() == [0.5, 0.5, 0.5] and seen.watchdog_count == 1
    hw.shutdown()
    assert not seen.enable and seen.brakes_engaged and seen.volts.tolist() == [0.0, 0.0, 0.0]
    seen.close(unlink=False)
    with pytest.raises(HardwareError):
        SimCard.attach(name)


def test_a_stall_longer_than_the_watchdog_runs_unpowered_braked_and_never_raises():
    """A 3 s stall (a VM pause, a stopped loop process) once raised from the plant (its step takes
    at most 1 s) and ended the loop. The card holds the last command for hardware.watchdog [s],
    then the watchdog relay (in series with the amplifier enable and the brake release) drops:
    0 V, and the brakes grip brake_engage_time later. The plant must end where a plant stepped
    every millisecond that way ends, and the read is OK."""
    def started() -> SimHardware:
        hw = _hw()
        hw.activate()
        n = round(ROBOT.params.hardware.brake_release_time / 1e-3) + 20  # the brakes let go
        for k in range(n):
            assert hw.read(k * 1e-3, 1e-3) is Status.OK
            hw.set_command([1.5, 1.0, 0.5] if k == n - 1 else [0.0, 0.0, 0.0])
            assert hw.write(k * 1e-3, 1e-3) is Status.OK
        return hw

    hw_params = ROBOT.params.hardware
    assert hw_params.holding_brakes
    hw, ref = started(), started()
    volts = np.array(ref.card.volts, dtype=np.float64)
    assert np.abs(volts).max() > 0.4 and not ref.plant.brakes_engaged
    n_held = round(hw_params.watchdog / 1e-3)
    # the brakes grip in the period during which brake_engage_time is reached (the backend counts
    # the period it is about to step, as on every other brake change)
    n_grip = n_held + round(hw_params.brake_engage_time / 1e-3) - 1
    for k in range(3000):
        if k == n_grip:
            ref.plant.set_brakes(True, hw_params.brake_holding_force)
        ref.plant.step(volts if k < n_held else np.zeros(3), 1e-3)
    assert hw.read(3.0, 3.0) is Status.OK, hw.last_error
    assert hw.plant.brakes_engaged
    np.testing.assert_allclose(hw.plant.true_state.sliders, ref.plant.true_state.sliders, atol=1e-6)
    np.testing.assert_allclose(hw.plant.true_state.velocity, 0.0, atol=1e-6)


# -- measurement-to-output latency (params.sim.latency) -------------------------------------------
T = ROBOT.params.control.period


def _delayed_run(steps: int, **sim) -> tuple[SimHardware, list[np.ndarray], list[np.ndarray]]:
    """A brake-less backend with ``[sim]`` latency keys, a 1.5/1/0.5 V step written at tick 5:
    the backend, the volts on the card after each write, and the plant's true sliders after each read."""
    params = ROBOT.params.replace(hardware={"holding_brakes": False}, sim=sim)
    hw = SimHardware(params, seed=3)
    hw.configure()
    hw.home_to(ROBOT.home.sliders)
    hw.activate()
    written, sliders = [], []
    for k in range(steps):
        assert hw.read(k * T, T) is Status.OK, hw.last_error
        sliders.append(hw.plant.true_state.sliders)
        hw.set_command([1.5, 1.0, 0.5] if k >= 5 else [0.0, 0.0, 0.0])
        assert hw.write(k * T, T) is Status.OK
        written.append(np.array(hw.card.volts, dtype=np.float64))
    return hw, written, sliders


def _reference(hw: SimHardware, pieces) -> list[np.ndarray]:
    """A bare plant like the backend's, stepped by ``pieces(k)`` = [(volts, dt), ...] in period k."""
    from server.model.simulator import VirtualRobot

    plant = VirtualRobot(hw.plant.params, seed=3)
    out = []
    for k in range(_STEPS):
        for volts, dt in pieces(k):
            plant.step(volts, dt)
        out.append(plant.true_state.sliders)
    return out


_STEPS = 40


def _shifted(written: list[np.ndarray], shift: float):
    """The command in effect ``shift`` periods after each write, as the pieces of each period k
    (the read of period k runs the plant from tick k-1 to tick k)."""
    zero = np.zeros(3)
    n = int(np.floor(shift + 1e-9))
    frac = shift - n

    def volts(j: int) -> np.ndarray:
        return written[j] if j >= 0 else zero

    def pieces(k: int):
        if frac < 1e-12:
            return [(volts(k - 1 - n), T)]
        return [(volts(k - 2 - n), frac * T), (volts(k - 1 - n), (1.0 - frac) * T)]
    return pieces


def test_without_latency_the_plant_gets_each_command_for_the_next_period_bit_for_bit():
    """Latency 0 (the ideal [sim]): the backend's plant is a bare plant stepped once per period
    with the volts of the previous write, to the last bit."""
    hw, written, sliders = _delayed_run(_STEPS)
    assert hw.params.sim.latency(T) == 0.0
    ref = _reference(hw, _shifted(written, 0.0))
    np.testing.assert_array_equal(np.array(sliders), np.array(ref))
    assert np.abs(sliders[-1] - sliders[5]).max() > 1e-6  # the step moved it


@pytest.mark.parametrize("periods", [1, 3])
def test_a_step_reaches_the_plant_delay_periods_later(periods):
    """sim.delay_periods = n: the command written at tick k drives the plant from tick k + n on
    (bit for bit a bare plant fed the commands n periods late), and not n - 1 or n + 1."""
    hw, written, sliders = _delayed_run(_STEPS, delay_periods=periods)
    assert hw.params.sim.latency(T) == periods * T
    got = np.array(sliders)
    np.testing.assert_array_equal(got, np.array(_reference(hw, _shifted(written, periods))))
    for wrong in (periods - 1, periods + 1):
        assert np.abs(got - np.array(_reference(hw, _shifted(written, wrong)))).max() > 1e-7


def test_a_fractional_delay_splits_the_period_at_the_switch():
    """sim.delay = 0.4 T plus one period: in each period the plant runs 0.4 T on the command of
    two ticks back and 0.6 T on the previous tick's."""
    hw, written, sliders = _delayed_run(_STEPS, delay=0.4 * T, delay_periods=1)
    assert hw.params.sim.latency(T) == pytest.approx(1.4 * T)
    got = np.array(sliders)
    np.testing.assert_allclose(got, np.array(_reference(hw, _shifted(written, 1.4))), rtol=0, atol=1e-12)
    for wrong in (1.0, 2.0, 1.7):
        assert np.abs(got - np.array(_reference(hw, _shifted(written, wrong)))).max() > 1e-9


def test_with_latency_a_stall_still_ends_unpowered_and_braked():
    """With a latency of two periods, a 3 s stall runs its first hardware.watchdog [s] on the
    delayed commands, then 0 V with the brakes gripping; the read is OK and nothing stays in flight
    beyond the stall."""
    params = ROBOT.params.replace(sim={"delay_periods": 2})
    hw = SimHardware(params, seed=3)
    hw.configure()
    hw.home_to(ROBOT.home.sliders)
    hw.activate()
    n = round(params.hardware.brake_release_time / T) + 20
    for k in range(n):
        assert hw.read(k * T, T) is Status.OK
        hw.set_command([1.5, 1.0, 0.5])
        assert hw.write(k * T, T) is Status.OK
    assert not hw.plant.brakes_engaged
    assert hw.read(3.0, 3.0) is Status.OK, hw.last_error
    assert hw.plant.brakes_engaged and not hw._in_flight
    np.testing.assert_allclose(hw.plant.true_state.velocity, 0.0, atol=1e-6)
