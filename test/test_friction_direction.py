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


def test_the_stick_state_holds_through_a_wobble_and_slides_after_the_band():
    from tendon_arm_ros.model.friction import StickSlipState

    mu, wrap, hold = 0.03, 1.0, 100.0
    state = StickSlipState(mu)
    ramp = np.linspace(10.0, hold, 20)
    for t in ramp:  # pulled in: +1 along a rising history, as PullDirection has it
        assert state.update(np.full(9, t), np.full(9, wrap))[0] == 1.0
    rng = np.random.default_rng(3)
    for _ in range(200):  # the tension loop's wobble while holding: a few 0.01 N
        s = state.update(np.full(9, hold) + rng.normal(0.0, 0.03, 9), np.full(9, wrap))
    assert np.all(s > 0.9)  # sticks near +1: never flipped to -1
    # while it sticks, the distal tension T exp(-s mu wrap) holds within the wobble
    distal = hold * np.exp(-s * mu * wrap)
    assert np.all(np.abs(distal - hold * np.exp(-mu * wrap)) < 0.3)
    # paying out: it slides out once the tension has fallen through the band's width,
    # 2 mu wrap T (6 N here), not before
    down = hold - np.array([1.0, 3.0, 5.0, 6.5, 10.0])
    states = [state.update(np.full(9, t), np.full(9, wrap))[0] for t in down]
    assert 1.0 > states[0] > states[1] > states[2] > -1.0
    assert states[-1] == -1.0
    with pytest.raises(ValueError):
        StickSlipState(-0.1)


def test_the_simulated_arm_does_not_jump_when_its_tension_loop_wobbles(tmp_path):
    """The mock's Cosserat arm with friction: a hold with a 0.05 N wobble moves the tip
    about as much as the same wobble moves a frictionless arm (the tendons stick; a +-1
    direction flipped the whole capstan band, millimetres), and a real reversal slides."""
    import yaml

    from tendon_arm_ros import sim
    from tendon_arm_ros.model.arm_file import load_arm

    data = load_arm().to_dict()
    data["physics"] = {"friction": {"coefficient": 0.05}}
    path = tmp_path / "friction_arm.yaml"
    path.write_text(yaml.safe_dump(data))
    provider = sim.shape_provider(load_arm(path), physics=True)
    hold = np.array([80.0, 5.0, 5.0, 5.0, 40.0, 5.0, 30.0, 5.0, 5.0])
    for f in np.linspace(0.2, 1.0, 5):
        loaded = provider.solve(hold * f).tip_position
    frictionless = sim.shape_provider(load_arm(), physics=True)
    still = frictionless.solve(hold).tip_position
    noise = np.random.default_rng(1).normal(0.0, 0.05, (10, 9))
    wobble = np.array([provider.solve(hold + n).tip_position for n in noise]) - loaded
    elastic = np.array([frictionless.solve(hold + n).tip_position for n in noise]) - still
    moved = np.linalg.norm(wobble, axis=1)
    assert np.max(moved) < 1.5 * np.max(np.linalg.norm(elastic, axis=1)) + 2e-5, moved
    for f in np.linspace(1.0, 0.8, 5):
        provider.solve(hold * f)
    for f in np.linspace(0.8, 1.0, 5):
        unloaded = provider.solve(hold * f).tip_position  # back up to the hold from above
    assert np.all(provider.friction_direction[[0, 4, 6]] == 1.0)
    down = [provider.solve(hold * f) for f in np.linspace(1.0, 0.7, 7)]
    assert np.all(provider.friction_direction[[0, 4, 6]] == -1.0)  # slid out
    for f in np.linspace(0.7, 1.0, 7)[1:]:
        back = provider.solve(hold * f).tip_position
    assert np.linalg.norm(back - loaded) < 1e-4  # the loaded branch again
    assert len(down) == 7 and np.linalg.norm(unloaded - loaded) < 1e-4
