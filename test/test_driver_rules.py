"""Every safety rule of the driver's core, one test each, deterministic.

The device and the control loop run in lockstep on a simulated clock (test/lockstep.py:
the mock's simulated device behind a real pty, the real DriverCore on the other end),
so the interleavings that a loaded machine produces only now and then are written down
here: a drop that happens while a callback validates a command is a callback during
which the test steps the device and the loop.  scripts/mutate.py breaks each rule and
names the test here that catches it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from lockstep import PERIOD, Lockstep

from tendon_arm_ros.hardware import driver
from tendon_arm_ros.hardware import protocol as p
from tendon_arm_ros.hardware.driver import JOINT_NAMES, CommandError

PRETENSION = 2.0  # N, tension_min
MOVED = 10.0      # N: a true tension above this after a recovery is motion nobody asked for


@pytest.fixture
def rig(tmp_path):
    r = Lockstep(tmp_path)
    yield r
    r.close()


# ---------------------------------------------------------------------- drops
def _lose_link(rig: Lockstep) -> None:
    rig.mcu.faults.drop_fraction = 1.0
    assert rig.run_until(lambda: rig.core.link_state != "ok", 0.5), rig.why()


def _restore_link(rig: Lockstep) -> None:
    rig.mcu.faults.drop_fraction = 0.0
    assert rig.run_until(lambda: rig.core.link_state == "ok", 1.0), rig.why()


def _unplug(rig: Lockstep) -> None:
    rig.mcu.faults.unplugged = True
    assert rig.run_until(lambda: rig.core.link_state == "disconnected", 0.5), rig.why()


def _replug(rig: Lockstep) -> None:
    rig.mcu.faults.unplugged = False
    assert rig.run_until(lambda: rig.core.link_state == "ok", 3.0), rig.why()


def _over_tension(rig: Lockstep) -> None:
    rig.mcu.faults.stuck_load_cell, rig.mcu.faults.stuck_load_cell_newtons = 5, 400.0
    assert rig.run_until(lambda: bool(rig.core.fault), 0.5), rig.why()


def _clear_over_tension(rig: Lockstep) -> None:
    rig.mcu.faults.stuck_load_cell = 0
    assert rig.run_until(lambda: rig.core.snapshot.tension.max() < 100.0, 1.0), rig.why()
    assert rig.core.reset_fault()[0], rig.why()


def _estop(rig: Lockstep) -> None:
    assert rig.core.estop()[0]


def _reset(rig: Lockstep) -> None:
    assert rig.core.reset_fault()[0]


#: every event that must stop motion, and what a user does to recover from it
DROPS: dict[str, tuple[Callable[[Lockstep], None], Callable[[Lockstep], None]]] = {
    "link loss": (_lose_link, _restore_link),
    "port vanished": (_unplug, _replug),
    "over-tension fault": (_over_tension, _clear_over_tension),
    "e-stop": (_estop, _reset),
    "disable": (lambda r: r.core.set_enabled(False), lambda r: None),
}


def _at(rig: Lockstep, tension: float) -> None:
    """Motors on and the arm held at ``tension`` N on every tendon."""
    rig.enable()
    rig.trajectory([(0.2, tension)])
    assert rig.run_until(lambda: rig.true_tension.min() > tension - 3.0, 2.0), rig.why()


def _nothing_resumed(rig: Lockstep) -> None:
    """After the recovery and a fresh enable: the pretension, never the old command."""
    rig.enable()
    rig.run(0.5)
    assert rig.core.command_state == "none", rig.why()
    np.testing.assert_allclose(rig.core.snapshot.desired, PRETENSION)
    assert rig.true_tension.max() < MOVED, rig.why()


# ---------------------------------------------------------------------- epochs
@pytest.mark.parametrize("drop", DROPS)
def test_a_command_accepted_just_before_a_drop_never_runs(rig, monkeypatch, drop) -> None:
    """The callback reads the epoch, the control thread drops (here: the test runs the
    loop meanwhile), the callback hands the command over: it belongs to the old epoch
    and never runs, not even after the recovery and an enable; the sender is told."""
    go, back = DROPS[drop]
    rig.enable()
    validate = driver.constant_setpoint

    def racing(*args, **kwargs):
        go(rig)
        return validate(*args, **kwargs)
    monkeypatch.setattr(driver, "constant_setpoint", racing)
    with pytest.raises(CommandError, match="dropped"):
        rig.command(40.0)
    monkeypatch.undo()
    back(rig)
    _nothing_resumed(rig)


@pytest.mark.parametrize("drop", DROPS)
def test_a_trajectory_accepted_just_before_a_drop_never_runs(rig, monkeypatch, drop) -> None:
    go, back = DROPS[drop]
    rig.enable()
    check = rig.core.cannot_run

    def racing() -> str:
        why = check()
        go(rig)  # after the checks passed, before the hand-over
        return why
    monkeypatch.setattr(rig.core, "cannot_run", racing)
    with pytest.raises(CommandError, match="dropped"):
        rig.trajectory([(0.2, 40.0)])
    monkeypatch.undo()
    back(rig)
    _nothing_resumed(rig)


@pytest.mark.parametrize("drop", DROPS)
def test_a_hold_requested_just_before_a_drop_never_runs(rig, monkeypatch, drop) -> None:
    """A cancel (the action's hold) racing a drop: the hold is of the old epoch."""
    go, back = DROPS[drop]
    _at(rig, 40.0)
    check = rig.core.cannot_run

    def racing() -> str:
        why = check()
        go(rig)
        return why
    monkeypatch.setattr(rig.core, "cannot_run", racing)
    assert rig.core.hold() is None
    monkeypatch.undo()
    back(rig)
    _nothing_resumed(rig)


@pytest.mark.parametrize("drop", [k for k in DROPS if k != "disable"])
def test_an_enable_granted_just_before_a_drop_does_not_survive_it(rig, monkeypatch, drop) -> None:
    """enable's checks pass, the loop drops, enable records the request: the request is
    of the old epoch, so the recovery (reset_fault, the link back) does not turn the
    motors on; only a new enable does."""
    go, back = DROPS[drop]
    rig.enable()
    rig.core.set_enabled(False)
    check = rig.core.cannot_enable

    def racing() -> str:
        why = check()
        go(rig)
        return why
    monkeypatch.setattr(rig.core, "cannot_enable", racing)
    ok, message = rig.core.set_enabled(True)
    assert not ok and "not enabled" in message, message
    monkeypatch.undo()
    back(rig)
    rig.run(0.3)
    assert not rig.core.snapshot.motors_on and not rig.device_driving, rig.why()
    rig.enable()  # a fresh enable works


def test_a_dropped_trajectory_reports_why(rig) -> None:
    rig.enable()
    command = rig.trajectory([(0.5, 20.0)])
    rig.run(0.1)
    assert rig.core.trajectory_status(command)[0] == "running"
    rig.core.estop()
    assert rig.core.trajectory_status(command) == ("dropped", "emergency stop")


# ---------------------------------------------------------------------- commands
def test_a_stale_streamed_command_holds_the_pretension(tmp_path) -> None:
    rig = Lockstep(tmp_path, command_timeout=0.3)
    try:
        rig.enable()
        rig.command(20.0)
        assert rig.run_until(lambda: rig.true_tension.min() > 17.0, 0.3), rig.why()
        assert rig.run_until(lambda: rig.core.command_state == "stale", 0.3), rig.why()
        rig.step()
        np.testing.assert_allclose(rig.core.snapshot.desired, PRETENSION)
        assert rig.run_until(lambda: rig.true_tension.max() < 3.0, 1.0), rig.why()
        assert rig.core.snapshot.motors_on  # holding, not dropped
        rig.command(12.0)  # a fresh command is obeyed again
        rig.step(2)
        assert rig.core.command_state == "active"
        np.testing.assert_allclose(rig.core.snapshot.desired, 12.0)
    finally:
        rig.close()


def test_a_trajectory_holds_its_last_point_past_the_command_timeout(tmp_path) -> None:
    rig = Lockstep(tmp_path, command_timeout=0.2)
    try:
        rig.enable()
        rig.trajectory([(0.1, 15.0), (0.2, 25.0)])
        rig.run(0.8)  # four command timeouts past the last point
        assert rig.core.command_state == "holding", rig.why()
        np.testing.assert_allclose(rig.core.snapshot.desired, 25.0)
        assert rig.true_tension.min() > 23.0, rig.why()
    finally:
        rig.close()


def test_commands_outside_the_limits_are_refused_and_the_previous_one_holds(rig) -> None:
    rig.enable()
    rig.command(15.0)
    rig.step(2)
    limit = float(rig.config.controller.tension_max[0])
    for bad, why in (([limit + 1.0] * 9, "outside"), ([-1.0] * 9, "outside"),
                     ([float("nan")] * 9, "finite"), ([15.0] * 8, "expected 9|8 efforts")):
        with pytest.raises(CommandError, match=why):
            rig.core.submit_command(JOINT_NAMES if len(bad) == 9 else (), bad)
        with pytest.raises(CommandError, match=why):
            rig.core.submit_trajectory(JOINT_NAMES, [0.5], [bad], None)
    rig.step(2)
    np.testing.assert_allclose(rig.core.snapshot.desired, 15.0)
    rig.command([0.5] * 9)  # below the pretension floor: raised to it
    rig.step(2)
    np.testing.assert_allclose(rig.core.snapshot.desired, PRETENSION)


def test_a_trajectory_is_refused_while_the_driver_cannot_run_it(rig) -> None:
    with pytest.raises(CommandError, match="motors off"):  # never enabled
        rig.trajectory([(0.2, 30.0)])
    rig.enable()
    rig.core.estop()
    with pytest.raises(CommandError, match="emergency stop"):
        rig.trajectory([(0.2, 30.0)])
    assert rig.core.hold() is None
    rig.core.reset_fault()
    with pytest.raises(CommandError, match="call enable"):
        rig.trajectory([(0.2, 30.0)])
    _lose_link(rig)
    rig.core.set_enabled(True)  # accepted while the link is lost, runs when it is back
    with pytest.raises(CommandError, match="link lost"):
        rig.trajectory([(0.2, 30.0)])


# ---------------------------------------------------------------------- faults
def test_an_over_tension_abort_latches_until_reset_and_enable(rig) -> None:
    rig.enable()
    rig.command(10.0)
    rig.run(0.3)
    _over_tension(rig)
    rig.step()
    assert not rig.core.snapshot.motors_on and not rig.device_driving, rig.why()
    assert "abort limit" in rig.core.fault
    ok, why = rig.core.set_enabled(True)
    assert not ok and "reset_fault" in why  # latched
    ok, why = rig.core.reset_fault()
    assert not ok and "still above" in why  # the cause persists
    rig.mcu.faults.stuck_load_cell = 0
    assert rig.run_until(lambda: rig.core.snapshot.tension.max() < 100.0, 1.0)
    rig.run(0.2)
    assert not rig.core.snapshot.motors_on  # still latched: nothing moves by itself
    assert rig.core.reset_fault()[0]
    rig.run(0.2)
    assert not rig.core.snapshot.motors_on  # reset is not enable
    _nothing_resumed(rig)


def test_an_estop_stops_the_device_at_once_and_latches(rig) -> None:
    _at(rig, 20.0)
    assert rig.device_driving
    assert rig.core.estop()[0]
    # the stop frame was written from the call itself: the device reads it on its next
    # period, before the control loop has run again
    rig.device_only()
    assert not rig.mcu.enabled and not np.any(rig.mcu.duty), rig.why()
    ok, why = rig.core.set_enabled(True)
    assert not ok and "emergency stop" in why
    rig.run(0.2)
    assert not rig.core.snapshot.motors_on
    assert rig.core.reset_fault()[0]
    _nothing_resumed(rig)


def test_a_stalled_motor_faults(tmp_path) -> None:
    rig = Lockstep(tmp_path, stall_timeout=0.1)
    try:
        rig.enable()
        rig.command(5.0)
        rig.run(0.3)
        rig.mcu.faults.stall_motor = 2
        rig.command(60.0)  # tendon_1_2 cannot follow: full duty, no encoder motion
        assert rig.run_until(lambda: "stalled" in rig.core.fault, 1.0), rig.why()
        assert rig.core.channel_fault_names == ["tendon_1_2"]
        rig.step()
        assert not rig.core.snapshot.motors_on and not rig.device_driving
        assert not rig.core.set_enabled(True)[0]
    finally:
        rig.close()


def test_a_stuck_load_cell_faults(tmp_path) -> None:
    rig = Lockstep(tmp_path, stuck_load_cell_samples=50)
    try:
        rig.enable()
        rig.command(8.0)
        rig.run(0.2)
        rig.mcu.faults.stuck_load_cell = 7  # tendon_3_1 repeats its last reading
        assert rig.run_until(lambda: "load cell stuck" in rig.core.fault, 0.5), rig.why()
        assert rig.core.channel_fault_names == ["tendon_3_1"]
        rig.step()
        assert not rig.core.snapshot.motors_on and not rig.device_driving
    finally:
        rig.close()


# ---------------------------------------------------------------------- the link
def test_a_silent_link_goes_safe_within_the_link_timeout(rig) -> None:
    _at(rig, 20.0)
    last_state = rig.clock()
    rig.mcu.faults.drop_fraction = 1.0  # "no reply" from the next period on
    assert rig.run_until(lambda: rig.core.link_state == "lost", 0.5), rig.why()
    assert rig.core.safe_since - last_state <= rig.config.link_timeout + 2 * PERIOD
    assert "no reply" in rig.core.link_reason and rig.core.link_losses == 1
    assert not rig.core.snapshot.motors_on and not rig.core.enable_requested
    # the device ignores the host too ("no reply" both ways): its own watchdog stops it
    watchdog = rig.mcu.watchdog_ms * 1e-3
    assert rig.run_until(lambda: not rig.device_driving, watchdog + 2 * PERIOD), rig.why()
    assert rig.mcu.watchdog_tripped


def test_a_corrupt_link_goes_safe(rig) -> None:
    rig.enable()
    rig.mcu.faults.corrupt_fraction = 1.0
    assert rig.run_until(lambda: rig.core.link_state == "lost", 0.5), rig.why()
    assert "corrupt reply" in rig.core.link_reason
    assert not rig.core.snapshot.motors_on


def test_after_a_link_loss_motors_wait_for_a_steady_stream_and_an_enable(rig) -> None:
    _at(rig, 20.0)
    _lose_link(rig)
    ok, why = rig.core.set_enabled(True)  # asked for during the outage
    assert ok and "when the link recovers" in why
    rig.mcu.faults.drop_fraction = 0.0
    # the stream is back, but the link is not trusted until recovery_frames valid frames
    assert rig.run_until(lambda: rig.core.snapshot.sample > 0 and rig.core.link_state == "lost"
                         and rig.core._valid_streak > 0, 0.5), rig.why()
    rig.step(rig.config.recovery_frames // 2)
    assert rig.core.link_state == "lost" and not rig.core.snapshot.motors_on, rig.why()
    assert rig.run_until(lambda: rig.core.link_state == "ok", 0.5)
    rig.step()
    assert rig.core.snapshot.motors_on  # the enable asked for, nothing else
    rig.run(0.3)
    assert rig.core.command_state == "none" and rig.true_tension.max() < MOVED, rig.why()


def test_a_vanished_port_reconnects_and_stays_off_until_enable(rig) -> None:
    _at(rig, 20.0)
    _unplug(rig)
    ok, why = rig.core.set_enabled(True)
    assert not ok and "disconnected" in why
    _replug(rig)
    assert rig.core.reconnects == 1
    rig.run(0.3)
    assert not rig.core.snapshot.motors_on and not rig.device_driving, rig.why()
    _nothing_resumed(rig)


def test_a_trajectory_dropped_by_a_vanished_port_is_not_reported_as_running(rig) -> None:
    """While the port is gone no tick runs: what the driver reports of its command must
    still say the trajectory was dropped (found by the 30-minute soak: /diagnostics said
    'command: trajectory' for 2.6 s of an unplug after a trajectory, motors off)."""
    rig.enable()
    rig.trajectory([(0.3, 20.0), (5.0, 20.0)])
    assert rig.run_until(lambda: rig.core.command_state == "trajectory", 0.5), rig.why()
    _unplug(rig)
    assert rig.core.command_state == "none", rig.why()
    rig.run(0.5)  # still gone
    assert rig.core.command_state == "none" and rig.core.setpoint is None, rig.why()
    _replug(rig)
    _nothing_resumed(rig)


def test_a_reconnect_is_not_a_host_stall(rig) -> None:
    """The time the port was gone is not time the control thread went unscheduled:
    it neither counts as a host stall nor postpones the next link-timeout check."""
    rig.enable()
    _unplug(rig)
    rig.run(0.5)
    _replug(rig)
    assert rig.core.host_stalls == 0, rig.why()
    rig.mcu.faults.drop_fraction = 1.0
    last = rig.clock()
    assert rig.run_until(lambda: rig.core.link_state == "lost"
                         and rig.core.link_losses == 2, 0.5), rig.why()
    assert rig.clock() - last <= rig.config.link_timeout + 2 * PERIOD


def test_after_the_device_watchdog_stopped_the_motors_the_loop_restarts_from_the_arm(
        rig) -> None:
    """A stall of the control thread past the device's watchdog (100 ms) while holding
    the pretension: the device stops the motors and the tendons relax.  When the thread
    runs again the controller restarts from where the arm is, as after an enable: no
    burst of duty from a reference the motors did not follow meanwhile (found by the
    soak in a starved run: 8.7 N on a base tendon held at 2 N, 1 s after an enable)."""
    rig.enable()
    rig.command(2.0)
    rig.run(1.0)
    trips = rig.mcu.watchdog_trips
    for _ in range(340):  # the device runs, the control loop does not
        rig.device_only()
    assert rig.mcu.watchdog_trips == trips + 1 and rig.true_tension.min() < 0.5, rig.why()
    peak = np.zeros(9)
    for _ in range(1000):
        rig.step()
        peak = np.maximum(peak, rig.true_tension)
    assert rig.core.snapshot.motors_on and rig.core.host_stalls == 1, rig.why()
    assert peak.max() < 2.3, f"tensions after the host came back: {np.round(peak, 2)}"
    assert np.all(np.abs(rig.true_tension - 2.0) < 0.3), rig.why()


def test_after_a_stall_fault_the_pretension_is_taken_up_without_chatter(rig) -> None:
    """The soak's stuck motor: a goal of 6 N with 60 N on a blocked motor faults; reset
    and enable, no command: every tendon at the pretension within a second and held
    there.  A slack tendon is taken up at least at its own rate (without that floor its
    take-up was cancelled by its section's coupling: tendon_3_1 stayed slack for seconds
    and the base and middle sections chattered between 0 and 5 N, 8 N in a starved run)."""
    rig.enable()
    rig.command(6.0)
    rig.run(1.0)
    rig.mcu.faults.stall_motor = 7
    tensions = [6.0] * 9
    tensions[6] = 60.0
    rig.core.submit_trajectory(JOINT_NAMES, [0.5, 4.0], [tensions, tensions], None)
    assert rig.run_until(lambda: "stalled" in rig.core.fault, 3.0), rig.why()
    rig.mcu.faults.stall_motor = 0
    rig.run(0.5)
    assert rig.core.reset_fault()[0] and rig.core.set_enabled(True)[0], rig.why()
    rig.run(1.0)
    low, high = np.full(9, np.inf), np.zeros(9)
    for _ in range(1500):
        rig.step()
        low, high = np.minimum(low, rig.true_tension), np.maximum(high, rig.true_tension)
    assert np.all(low > 1.7) and np.all(high < 2.3), (np.round(low, 2), np.round(high, 2))


def test_tare_needs_the_motors_disabled(rig) -> None:
    rig.enable()
    ok, why = rig.core.tare()
    assert not ok and "disabled" in why
    rig.core.set_enabled(False)
    rig.step(2)
    ok, why = rig.blocking(rig.core.tare, loop=True)
    assert ok, why


def test_a_spike_in_a_reading_the_loop_skipped_still_aborts(rig) -> None:
    """After a stall of the control thread the device's frames arrive together and only
    the newest is answered; an over-tension spike in one of the others still latches the
    fault (the soak found a 5-sample spike passing unseen in a starved run)."""
    rig.enable()
    rig.command(10.0)
    rig.run(0.2)
    rig.mcu.faults.load_cell_spike, rig.mcu.faults.load_cell_spike_samples = 4, 2
    rig.device_only()  # the spike: two periods the control loop does not run in
    rig.device_only()
    rig.device_only()  # the reading after it is normal again, and the newest
    # all three in the pass that answers them (under load the pty delivered the spike's
    # frames alone, answered them, and this rule's mutation survived a run)
    rig.wait_for_host_bytes(3 * (p._STATE_WIRE + 1))
    rig.step()
    assert "abort limit" in rig.core.fault and "tendon_2_1" in rig.core.fault, rig.why()
    assert not rig.core.snapshot.motors_on
