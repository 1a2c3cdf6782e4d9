"""The main job's metrics (``apps/metrics.py``) on tracks with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.apps import metrics
from tendon_arm_ros.model import default_arm, forward_kinematics


def test_resample_interpolates_each_axis_and_holds_the_ends():
    t = np.array([0.0, 1.0, 2.0])
    p = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, -1.0], [3.0, 2.0, -1.0]])
    out = metrics.resample(t, p, np.array([-1.0, 0.5, 1.5, 5.0]))
    np.testing.assert_allclose(out, [[0, 0, 0], [0.5, 1.0, -0.5], [2.0, 2.0, -1.0],
                                     [3.0, 2.0, -1.0]])


def test_rms_distance():
    a = np.zeros((2, 3))
    b = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])  # distances 5 and 0
    assert metrics.rms_distance(a, b) == pytest.approx(np.sqrt(12.5))
    assert metrics.rms(np.array([3.0, 4.0])) == pytest.approx(np.sqrt(12.5))


def test_best_lag_finds_a_known_delay_and_removes_it():
    at = np.linspace(0.0, 4.0, 41)                     # waypoint times
    planned = np.stack([np.sin(at), np.cos(at), -1.0 - 0.1 * at], axis=1)
    t = np.linspace(-1.0, 6.0, 3501)                   # the measured track, 2 ms samples
    delay = 0.23
    measured = np.stack([np.sin(t - delay), np.cos(t - delay), -1.0 - 0.1 * (t - delay)],
                        axis=1)
    lag, lagged_rms = metrics.best_lag(t, measured, at, planned)
    assert lag == pytest.approx(delay, abs=1e-9)
    assert lagged_rms < 1e-5
    assert metrics.rms_distance(metrics.resample(t, measured, at), planned) > 0.1


def test_best_lag_of_a_track_on_time_is_zero():
    at = np.linspace(0.0, 1.0, 11)
    planned = np.stack([at, at ** 2, -at], axis=1)
    lag, lagged_rms = metrics.best_lag(at, planned, at, planned)
    assert (lag, lagged_rms) == (0.0, 0.0)


def test_distance_to_polyline_inside_beyond_and_on_the_corner():
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    points = np.array([[0.5, 0.2, 0.0],    # above the first segment: 0.2
                       [-0.3, 0.0, 0.4],   # before the start: |(-0.3, 0, 0.4)| = 0.5
                       [1.2, 0.5, 0.0],    # beside the second segment: 0.2
                       [1.0, 1.0, 0.0],    # on the last vertex
                       [2.0, 2.0, 0.0]])   # beyond the end: |(1, 1, 0)|
    np.testing.assert_allclose(metrics.distance_to_polyline(points, vertices),
                               [0.2, 0.5, 0.2, 0.0, np.sqrt(2.0)], atol=1e-12)
    assert metrics.distance_to_polyline(np.zeros((0, 3)), vertices).shape == (0,)
    np.testing.assert_allclose(metrics.distance_to_polyline(points[:1], vertices[:1]),
                               [np.hypot(0.5, 0.2)])


def test_commanded_path_passes_through_the_waypoint_tips_with_fk_in_between():
    arm = default_arm()
    tensions = np.array([[0, 0, 0, 0, 0, 0, 0, 0, 0],
                         [80, 0, 0, 0, 0, 0, 0, 0, 0],
                         [80, 0, 0, 40, 0, 0, 0, 0, 20]], dtype=float)
    path = metrics.commanded_path(tensions, substeps=4, arm=arm)
    assert path.shape == (2 * 4 + 1, 3)
    tips = forward_kinematics(arm, tensions).position
    np.testing.assert_allclose(path[[0, 4, 8]], tips, atol=1e-12)
    halfway = forward_kinematics(arm, 0.5 * (tensions[0] + tensions[1])).position
    np.testing.assert_allclose(path[2], np.asarray(halfway).reshape(3), atol=1e-12)
    # the straight arm at zero tension, exactly (README, "Conventions")
    np.testing.assert_allclose(path[0], [0.0, 0.0, -1.40], atol=1e-12)


def test_robust_resample_ignores_one_wild_sample_and_follows_a_smooth_track():
    t = np.arange(0.0, 2.0, 0.02)  # 50 Hz motion capture
    track = np.stack([0.15 * t, np.zeros_like(t), -1.0 + 0.0 * t], axis=1)  # 0.15 m/s
    wild = track.copy()
    wild[50] += [0.124, 0.0, 0.0]  # one 124 mm sample
    at = np.array([0.5, 1.0, 1.5])
    plain = metrics.resample(t, wild, at)
    robust = metrics.robust_resample(t, wild, at)
    assert np.linalg.norm(plain[1] - track[50]) > 0.1  # the plain one takes the glitch
    np.testing.assert_allclose(robust, metrics.resample(t, track, at), atol=1e-12)
    # on good data nothing changes
    np.testing.assert_array_equal(metrics.robust_resample(t, track, at),
                                  metrics.resample(t, track, at))
