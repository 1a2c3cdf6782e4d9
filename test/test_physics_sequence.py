"""Friction hysteresis along tension sequences, and load-cell effects."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.friction import StickSlipState
from tendon_arm_ros.physics import (
    CollapseError,
    PhysicsParams,
    friction_directions,
    reported_tensions,
    simulate_sequence,
    simulate_sequences,
    solve,
    tendon_wraps,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def arm():
    return load_arm(REPO / "config" / "arm.yaml")


def _cycle(points: int = 7, peak: float = 60.0) -> np.ndarray:
    """Pull tendon_1_1 from 0 to peak and let it back to 0 (others at 2 N)."""
    up = np.linspace(0.0, peak, points)
    levels = np.concatenate([up, up[-2::-1]])
    seq = np.full((levels.size, 9), 2.0)
    seq[:, 0] = levels
    return seq


def _loop_area(seq: np.ndarray, shapes) -> float:
    """Area enclosed by the tip's x displacement against the cycled tension."""
    x = np.array([s.tip_position[0] for s in shapes])
    t = seq[:, 0]
    return float(abs(np.sum((t[1:] - t[:-1]) * (x[1:] + x[:-1]) / 2.0)))


def test_friction_directions_follow_the_commanded_tension():
    seq = np.array([[1.0, 5.0], [2.0, 5.0], [2.0, 4.0], [1.5, 4.0], [1.5, 4.5]])
    seq = np.repeat(seq, [1, 1, 1, 1, 1], axis=0)
    nine = np.zeros((5, 9))
    nine[:, :2] = seq
    d = friction_directions(nine)
    assert d[:, 0].tolist() == [1.0, 1.0, 1.0, -1.0, -1.0]  # held while unchanged
    assert d[:, 1].tolist() == [1.0, 1.0, -1.0, -1.0, 1.0]
    assert np.all(d[:, 2:] == 1.0)


def test_hysteresis_grows_with_mu_and_vanishes_without_friction(arm):
    seq = _cycle()
    areas = {}
    for mu in (0.0, 0.1, 0.3):
        physics = PhysicsParams.from_dict({"friction": {"coefficient": mu}})
        shapes = simulate_sequence(arm, seq, physics=physics)
        assert all(s.converged for s in shapes)
        areas[mu] = _loop_area(seq, shapes)
        if mu == 0.0:
            # same tension, same shape: loading and unloading coincide exactly
            for k in range(1, 7):
                assert np.array_equal(shapes[k].positions, shapes[-1 - k].positions)
        else:
            # pulled in, less tension reaches the section: it bends less than when paid out
            assert shapes[3].tip_position[0] < shapes[-4].tip_position[0]
    assert areas[0.0] <= 1e-15
    assert 0.0 < areas[0.1] < areas[0.3], areas


def test_friction_with_gravity_sequence_is_warm_started(arm):
    physics = PhysicsParams.from_dict({
        "friction": {"coefficient": 0.1},
        "gravity": {"vector": [9.81, 0.0, 0.0], "linear_density": [0.06, 0.04, 0.02]}})
    seq = _cycle(points=4)
    shapes = simulate_sequence(arm, seq, physics=physics)
    assert all(s.converged for s in shapes)
    assert all("warm" in s.message for s in shapes[1:])
    # each shape is the solve of its own sample with its own friction state (the stick
    # state of its tension history, with each tendon's wrap in the shape before)
    stick = StickSlipState(0.1)
    k = 5
    d = [stick.update(seq[j], tendon_wraps(shapes[j - 1] if j else None, arm.n_sections))
         for j in range(k + 1)]
    direct = solve(arm, seq[k], physics=physics, friction_direction=d[k])
    assert np.abs(direct.positions - shapes[k].positions).max() <= 2e-6
    # the capstan loss is visible in the wrap angle
    assert shapes[3].wrap_angle[-1] > 0.0


def test_reported_tensions_bias_and_gain(arm):
    physics = PhysicsParams.from_dict({"load_cell": {"bias": [0.5] + [0.0] * 8,
                                                     "gain": [1.0] * 8 + [1.1]}})
    true = np.arange(18.0).reshape(2, 9)
    reported = reported_tensions(arm, true, physics)
    assert reported.shape == (2, 9)
    assert np.allclose(reported[:, 0], true[:, 0] + 0.5)
    assert np.allclose(reported[:, 8], true[:, 8] * 1.1)
    assert np.array_equal(reported[:, 1:8], true[:, 1:8])
    assert np.array_equal(reported_tensions(arm, true), true)  # no load_cell block: ideal
    with pytest.raises(ValueError, match="9 channels"):
        reported_tensions(arm, np.zeros(8), physics)
    # load cells never change the mechanics
    t = np.full(9, 5.0)
    assert np.array_equal(solve(arm, t, physics=physics).positions, solve(arm, t).positions)


def test_bad_sequences_are_rejected(arm):
    with pytest.raises(ValueError, match="negative"):
        simulate_sequence(arm, -np.ones((2, 9)))
    with pytest.raises(ValueError, match="expected 9"):
        simulate_sequence(arm, np.ones((2, 8)))
    for bad in (np.full(9, 1.5), np.full(9, np.nan)):
        with pytest.raises(ValueError, match=r"in \[-1, 1\]: \+1 pulled in, -1 paid out"):
            solve(arm, np.ones(9), friction_direction=bad)
    crushing = np.zeros(9)
    crushing[6:] = [300.0, 200.0, 150.0]  # 650 N through the tip section, EA = 612 N
    with pytest.raises(CollapseError, match=r"650 N pass through section 3 \(tip\).*"
                                            r"EA = 612 N"):
        solve(arm, crushing)


def test_batched_sequences_match_one_by_one(arm):
    physics = PhysicsParams.from_dict({
        "friction": {"coefficient": 0.2},
        "gravity": {"vector": [0.0, 9.81, 0.0], "linear_density": [0.06, 0.04, 0.02]}})
    a = _cycle(points=3)
    b = a[:, ::-1].copy()  # another tendon cycled, the rest at 2 N
    together = simulate_sequences(arm, np.stack([a, b]), physics=physics)
    assert [len(r) for r in together] == [a.shape[0], b.shape[0]]
    for seq, shapes in zip((a, b), together, strict=True):
        alone = simulate_sequence(arm, seq, physics=physics)
        for s1, s2 in zip(shapes, alone, strict=True):
            assert s1.converged and s2.converged
            assert np.abs(s1.positions - s2.positions).max() <= 2e-6
    with pytest.raises(ValueError, match=r"sequences must be \(R, T, 9\)"):
        simulate_sequences(arm, a)


def test_a_reversal_smaller_than_the_stick_band_leaves_the_tendon_sticking(arm):
    """Up to a hold, then back by 1-2 % (less than 2 mu Theta T): the simulator's tendons stick
    (its state between -1 and +1, the tip between the loading and unloading branches);
    the augmented model, by the same rule, agrees with it along the way."""
    from tendon_arm_ros.model.augmented import AugmentedModel

    mu = 0.2
    hold = np.full(9, 2.0)
    hold[[0, 3, 6]] = [80.0, 50.0, 30.0]  # one bending plane, wraps 0.14-0.35 rad
    seq = np.vstack([hold * f for f in (0.25, 0.5, 0.75, 1.0, 0.99, 0.98, 0.5, 0.25)])
    physics = PhysicsParams.from_dict({"friction": {"coefficient": mu}})
    shapes = simulate_sequence(arm, seq, physics=physics)
    stick = StickSlipState(mu)
    states = np.array([stick.update(seq[j], tendon_wraps(shapes[j - 1] if j else None,
                                                         arm.n_sections))[[0, 3, 6]]
                       for j in range(len(seq))])
    assert np.all(states[:4] == 1.0)
    assert np.all((states[4] < 1.0) & (states[4] > states[5]) & (states[5] > -1.0))
    assert np.all(states[-2:] == -1.0)  # halved: slid out
    model = AugmentedModel(arm.with_variant("consistent"), {"friction": {"coefficient": mu}})
    tips = model.tip_pose(seq).position
    rod = np.array([s.tip_position for s in shapes])
    # 0.2-14 um here (the model's wrap is its constant-curvature shape's, the rod's its
    # own); a +-1 direction would miss the sticking samples by the hysteresis
    assert np.abs(tips - rod).max() < 5e-5, np.abs(tips - rod).max(axis=1)
