"""Tension trajectories with joint_trajectory_controller semantics (no ROS, no link)."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.hardware.tension_trajectory import (
    TrajectoryError,
    resolve_start,
    splice,
)

CURRENT = np.full(9, 4.0)


def test_ramps_from_the_command_in_force_to_the_first_point() -> None:
    # points[0] at 2 s: at 1 s the command is half-way from the current 4 N to 24 N
    sp = splice(np.array([2.0, 3.0]), np.array([[24.0] * 9, [14.0] * 9]), start=100.0,
                now=100.0, current=CURRENT)
    desired, rate = sp.sample(100.0)
    np.testing.assert_allclose(desired, 4.0)
    np.testing.assert_allclose(rate, 10.0)  # N/s, the derivative of the interpolation
    desired, rate = sp.sample(101.0)
    np.testing.assert_allclose(desired, 14.0)
    np.testing.assert_allclose(rate, 10.0)
    desired, rate = sp.sample(102.5)
    np.testing.assert_allclose(desired, 19.0)
    np.testing.assert_allclose(rate, -10.0)


def test_holds_the_last_point_for_ever() -> None:
    sp = splice(np.array([1.0]), np.array([[30.0] * 9]), start=0.0, now=0.0,
                current=CURRENT)
    assert sp.end == 1.0
    for t in (1.0, 5.0, 3600.0):
        desired, rate = sp.sample(t)
        np.testing.assert_allclose(desired, 30.0)
        np.testing.assert_allclose(rate, 0.0)


def test_future_start_holds_the_current_command_until_the_start() -> None:
    sp = splice(np.array([1.0]), np.array([[30.0] * 9]), start=12.0, now=10.0,
                current=CURRENT)
    np.testing.assert_allclose(sp.sample(11.9)[0], 4.0)
    np.testing.assert_allclose(sp.sample(11.9)[1], 0.0)
    np.testing.assert_allclose(sp.sample(12.5)[0], 17.0)
    np.testing.assert_allclose(sp.sample(13.0)[0], 30.0)


def test_first_point_at_time_zero_is_a_step_at_the_start() -> None:
    sp = splice(np.array([0.0, 1.0]), np.array([[10.0] * 9, [20.0] * 9]), start=5.0,
                now=4.0, current=CURRENT)
    np.testing.assert_allclose(sp.sample(4.999)[0], 4.0)
    np.testing.assert_allclose(sp.sample(5.0)[0], 10.0)
    np.testing.assert_allclose(sp.sample(5.5)[0], 15.0)


def test_per_channel_and_no_points_holds() -> None:
    efforts = np.arange(9, dtype=float)[None, :] * 2.0
    sp = splice(np.array([1.0]), efforts, start=0.0, now=0.0, current=np.zeros(9))
    np.testing.assert_allclose(sp.sample(0.5)[0], np.arange(9))
    np.testing.assert_allclose(sp.sample(0.5)[1], 2.0 * np.arange(9))
    hold = splice(np.zeros(0), np.zeros((0, 9)), start=0.0, now=3.0, current=CURRENT)
    np.testing.assert_allclose(hold.sample(1e6)[0], 4.0)


def test_a_new_trajectory_is_spliced_without_a_step() -> None:
    first = splice(np.array([2.0]), np.array([[24.0] * 9]), 0.0, 0.0, CURRENT)
    in_force = first.sample(1.0)[0]  # 14 N half-way
    second = splice(np.array([1.0]), np.array([[2.0] * 9]), 1.0, 1.0, in_force)
    np.testing.assert_allclose(second.sample(1.0)[0], in_force)
    np.testing.assert_allclose(second.sample(1.5)[0], 8.0)


def test_start_resolution() -> None:
    assert resolve_start(None, 50.0, 5.0) == (50.0, "")
    assert resolve_start(53.0, 50.0, 5.0) == (53.0, "")
    # transport latency: silent, and the stamp is kept (the points stay on schedule)
    assert resolve_start(49.99, 50.0, 5.0) == (49.99, "")
    assert resolve_start(49.91, 50.0, 5.0) == (49.91, "")
    start, warning = resolve_start(50.0 - 3600.0, 50.0, 5.0)
    assert start == 50.0 and "3600.0 s in the past: starting now" in warning
    with pytest.raises(TrajectoryError, match=r"3600.0 s ahead .*at most 5 s"):
        resolve_start(50.0 + 3600.0, 50.0, 5.0)


def test_a_start_just_past_keeps_the_points_on_their_schedule() -> None:
    """Delivered 8 ms after its stamp, a trajectory is sampled on the sender's clock, as
    joint_trajectory_controller does: the points are due when they were planned, not
    8 ms later (the demo's tip trailed its plan by that much)."""
    times = np.array([1.0, 2.0, 3.0])
    efforts = np.array([[10.0] * 9, [30.0] * 9, [20.0] * 9])
    on_time = splice(times, efforts, start=100.0, now=100.0, current=CURRENT)
    late = splice(times, efforts, start=100.0, now=100.008, current=on_time.sample(100.008)[0])
    for t in (100.5, 101.0, 101.7, 102.5, 103.0, 104.0):
        np.testing.assert_allclose(late.sample(t)[0], on_time.sample(t)[0], atol=1e-9)
        np.testing.assert_allclose(late.sample(t)[1], on_time.sample(t)[1], atol=1e-6)
    # points already due are skipped: the ramp goes to the first one still ahead
    skipped = splice(times, efforts, start=100.0, now=101.5, current=CURRENT)
    np.testing.assert_allclose(skipped.sample(101.5)[0], 4.0)
    np.testing.assert_allclose(skipped.sample(102.0)[0], 30.0)
    # all due: the last point is commanded from now (the slew limit paces the change)
    done = splice(times, efforts, start=100.0, now=103.05, current=CURRENT)
    np.testing.assert_allclose(done.sample(103.05)[0], 20.0)
    np.testing.assert_allclose(done.sample(200.0)[0], 20.0)
