"""The one rule for the direction friction acts in (model/friction.py)."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.model.friction import PullDirection, pull_direction
from tendon_arm_ros.physics import friction_directions


def test_rise_pulls_in_fall_pays_out_a_pause_keeps_the_direction():
    t = np.array([[5.0], [6.0], [6.0], [5.5], [5.5], [7.0]])
    assert pull_direction(t)[:, 0].tolist() == [1, 1, 1, -1, -1, 1]


def test_a_wobble_inside_the_dead_band_is_no_reversal_but_a_slow_drift_is():
    # measured from the value where the direction was last decided, not the last sample:
    # four steps of 0.02 N down reverse a 0.05 N dead band once they add up to 0.06 N
    t = np.array([[1.0], [1.03], [1.0], [1.04], [1.02], [1.0], [0.98], [0.96], [0.94]])
    assert pull_direction(t, dead_band=0.05)[:, 0].tolist() == [1, 1, 1, 1, 1, 1, 1, 1, -1]
    assert pull_direction(t)[:, 0].tolist() == [1, 1, -1, 1, -1, -1, -1, -1, -1]


def test_streaming_in_pieces_equals_the_whole_history():
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.normal(0.0, 0.05, size=(200, 9)), axis=0) + 10.0
    t[50:60] = t[49]  # a pause
    for dead_band in (0.0, 0.05):
        whole = pull_direction(t, dead_band)
        stream = PullDirection(dead_band)
        pieces = [stream.update(t[0])]  # one sample (9,) keeps its shape
        assert pieces[0].shape == (9,)
        for chunk in np.array_split(t[1:], 17):
            pieces.append(stream.update(chunk))
        np.testing.assert_array_equal(np.vstack([pieces[0], *pieces[1:]]), whole)
        assert set(np.unique(whole)) <= {-1.0, 1.0}


def test_the_simulator_reads_directions_by_the_same_rule():
    rng = np.random.default_rng(8)
    t = np.abs(rng.normal(5.0, 2.0, size=(30, 9)))
    t[10] = t[9]
    np.testing.assert_array_equal(friction_directions(t), pull_direction(t))


def test_a_negative_dead_band_is_refused():
    with pytest.raises(ValueError, match="dead_band"):
        PullDirection(-0.1)
    with pytest.raises(ValueError, match="dead_band"):
        PullDirection(float("nan"))
