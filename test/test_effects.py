"""The candidate library as data: names, bounds, blocks the model accepts, and a
known parameter of each cheap effect recovered by the doctor's fit."""

from __future__ import annotations

import numpy as np
import pytest
from test_doctor_data import nominal_arm, recording_with

from tendon_arm_ros.diagnosis.doctor import Doctor
from tendon_arm_ros.diagnosis.effects import EFFECTS, describe_parameters, effect, library
from tendon_arm_ros.model.augmented import EFFECT_NAMES, AugmentedModel, parse_effects


def test_library_lists_every_effect_with_its_signature():
    assert tuple(e.name for e in library()) == EFFECT_NAMES
    arm = nominal_arm()
    for e in library():
        assert e.summary and e.signature and e.assumption and e.headline
        for other, how in e.separates.items():
            assert other in EFFECTS and how
        params = e.parameters(arm)
        names = [p.name for p in params]
        assert len(set(names)) == len(names), e.name
        alternatives = e.alternatives(arm)
        if alternatives is not None:  # discrete: nothing to fit, blocks to choose from
            assert not params and alternatives, e.name
            for entry in alternatives:
                parse_effects({e.name: entry}, arm.n_sections)
                assert e.describe_entry(arm, entry)
            continue
        assert params, e.name
        for p in params:
            assert p.bounds[0] <= p.initial <= p.bounds[1], p
            assert p.bounds[0] <= p.plausible[0] < p.plausible[1] <= p.bounds[1], p
        x = np.array([p.initial for p in params])
        block = {e.name: e.to_block(arm, x)}
        parse_effects(block, arm.n_sections)
        assert describe_parameters(arm, e.name, x)


def test_initial_values_are_the_baseline():
    arm = nominal_arm()
    t = np.random.default_rng(1).uniform(1, 30, (10, 9))
    st = np.array([[1, 1.0], [3, 1.0]])
    base = AugmentedModel(arm, {}).markers(t, st)
    for e in library():
        if e.alternatives(arm) is not None:
            continue
        x = np.array([p.initial for p in e.parameters(arm)])
        got = AugmentedModel(arm, {e.name: e.to_block(arm, x)}).markers(t, st)
        np.testing.assert_allclose(got, base, atol=1e-11, err_msg=e.name)


def test_unknown_effect_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown effect 'wind'"):
        effect("wind")


@pytest.mark.parametrize("name, block, truth", [
    ("routing_radius", {"scale": [1.0, 1.08, 0.95]}, {"scale_2": 1.08, "scale_3": 0.95}),
    ("load_cell_bias", {"bias": [0, 2.0, 0, 0, 0, 0, 1.0, 0, 0]},
     {"bias_1_2": 2.0, "bias_3_1": 1.0}),
    ("backlash", {"width": 4.0}, {"width": 4.0}),
    ("coupling", {"exponent": 1.0}, {"exponent": 1.0}),
])
def test_known_parameter_is_recovered(name, block, truth):
    arm = nominal_arm()
    rec = recording_with({name: block}, seed=8, steps=2, sweep=4, combined=4)
    nominal = arm.with_variant("paper") if name == "coupling" else arm
    doc = Doctor([name]).fit(rec, nominal)
    assert doc.diagnosis_.verdict == name
    f = doc.chosen_
    for k, v in truth.items():
        lo, hi = f.intervals[k]
        assert lo <= v <= hi, (k, v, lo, hi)
