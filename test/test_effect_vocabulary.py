"""One effect vocabulary: the simulator's physics: block and the doctor's effects:
block read the same names and keys with the same meanings, through one parser per
effect; the old physics keys still load, with a deprecation warning."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.augmented import AugmentedModel, parse_effects
from tendon_arm_ros.model.effects import EFFECT_NAMES, TORSION_RATIO, effect, effect_names
from tendon_arm_ros.physics import PhysicsParams, PhysicsParamsError, solve_many
from tendon_arm_ros.physics.params import DEFAULT_TORSION_RATIO, SIMULATED_EFFECTS

BLOCK = {
    "gravity": {"vector": [1.0, 0.0, -9.7], "linear_density": [0.03, 0.02, 0.01]},
    "tip_load": {"force": [0.01, 0.0, -0.02], "moment": [0.0, 0.001, 0.0]},
    "friction": {"coefficient": 0.1},
    "torsion": {"helix_rate": [0.0, 0.5, -0.3]},
    "plane_offset": {"offset": [0.0, 0.1, -0.05]},
    "nonconstant_curvature": {"ei_gradient": [0.0, 0.4, -0.6]},
    "stiffness": {"scale": [1.0, 1.1, 0.9]},
    "load_cell_bias": {"bias": [0.5, 0, 0, 0, -1.0, 0, 0, 0, 0.2]},
    "load_cell_gain": {"gain": [1.0, 1.05, 1, 1, 1, 0.95, 1, 1, 1]},
    "routing_radius": {"scale": [1.0, 1.2, 0.9]},
    "axial_compliance": {"scale": [1.0, 1.5, 0.7]},
    "backlash": {"width": 2.0},
    "rest_curvature": {"curvature": [[0.05, -0.02], [0.0, 0.1], [-0.2, 0.05]]},
    "marker_offset": {"offset": [0.003, -0.002, -0.004]},
    "capture_frame": {"rotation": [0.01, -0.02, 0.03], "translation": [0.001, 0.002, -0.003]},
    "capture_scale": {"error": 0.01, "translation": [0.001, 0.0, -0.002]},
    "tendon_swap": {"pair": ["tendon_1_1", "tendon_3_2"]},
}
# reads the recording's time axis (test_new_effects.py), so not in the block above
TIMED = {"time_offset": {"delay": 0.3}}
# act on a servo's displacement: the tension-driven rod has no servo
SERVO = {"spool_gain", "zero_offset", "servo_play"}


def test_every_effect_has_one_definition_and_the_simulator_has_all_but_coupling():
    assert effect_names()[:len(EFFECT_NAMES)] == EFFECT_NAMES
    assert all(effect(n).name == n for n in EFFECT_NAMES)
    assert set(SIMULATED_EFFECTS) == set(EFFECT_NAMES) - {"coupling"} - SERVO \
        == set(BLOCK) | set(TIMED)
    assert DEFAULT_TORSION_RATIO == TORSION_RATIO == 1.3  # GJ = EI / 1.3 in both


def test_the_same_block_means_the_same_numbers_in_both_evaluators():
    model = parse_effects(BLOCK, 3)
    rod = PhysicsParams.from_dict(BLOCK, n_sections=3)
    np.testing.assert_array_equal(rod.gravity, model.gravity)
    np.testing.assert_array_equal(rod.linear_density, model.linear_density)
    np.testing.assert_array_equal(rod.tip_force, model.tip_force)
    np.testing.assert_array_equal(rod.tip_moment, model.tip_moment)
    assert rod.friction == model.friction and rod.torsion
    np.testing.assert_array_equal(rod.helix_rate, model.helix_rate)
    np.testing.assert_array_equal(rod.plane_offset, model.plane_offset)
    np.testing.assert_array_equal(rod.ei_gradient, model.ei_gradient)
    np.testing.assert_array_equal(rod.stiffness_scale, model.stiffness_scale)
    reported = np.random.default_rng(0).uniform(0.0, 20.0, (4, 9))
    np.testing.assert_array_equal(rod.terms.read(reported), model.read(reported))
    np.testing.assert_array_equal(rod.terms.report(reported), model.report(reported))
    np.testing.assert_allclose(model.read(model.report(reported)), reported, rtol=1e-14)
    np.testing.assert_array_equal(rod.radius_scale, model.radius_scale)
    np.testing.assert_array_equal(rod.axial_scale, model.axial_scale)
    np.testing.assert_array_equal(rod.terms.transmit(reported), model.transmit(reported))
    # the EI taper: multipliers 1 +- g/2 at the section ends, times the stiffness scale
    np.testing.assert_allclose(rod.ei_multipliers(), np.array(
        [[1.0, 1.0], [1.1 * 1.2, 1.1 * 0.8], [0.9 * 0.7, 0.9 * 1.3]]), atol=1e-15)
    assert PhysicsParams.from_dict(rod.to_dict()).to_dict() == rod.to_dict()


@pytest.mark.parametrize("name", ["stiffness", "routing_radius", "plane_offset",
                                  "axial_compliance"])
def test_simulator_and_augmented_model_agree_on_the_same_block(name):
    arm = load_arm().with_variant("consistent")
    t = np.random.default_rng(3).uniform(0.0, 30.0, (4, 9))
    stations = np.array([[1, 1.0], [2, 1.0], [3, 1.0]])
    block = {name: BLOCK[name]}
    rod = np.stack([s.markers(stations) for s in solve_many(
        arm, t, physics=PhysicsParams.from_dict(block))])
    model = AugmentedModel(arm, block).markers(t, stations)
    plain = AugmentedModel(arm, {}).markers(t, stations)
    assert np.max(np.abs(rod - plain)) > 2e-4  # the effect is visible
    np.testing.assert_allclose(rod, model, atol=5e-6)


@pytest.mark.parametrize(("old", "new"), [
    ({"tip_wrench": {"force": [0.0, 0.1, 0.0]}}, {"tip_load": {"force": [0.0, 0.1, 0.0]}}),
    ({"load_cell": {"bias": [0.1] * 9, "gain": [1.1] * 9}},
     {"load_cell_bias": {"bias": [0.1] * 9}, "load_cell_gain": {"gain": [1.1] * 9}}),
    ({"ei_profile": [[1.0, 1.0], [1.2, 0.8], [1.0, 1.0]]},
     {"nonconstant_curvature": {"ei_gradient": [0.0, 0.4, 0.0]}}),
    ({"plane_offset": [0.0, 0.1, 0.0]}, {"plane_offset": {"offset": [0.0, 0.1, 0.0]}}),
    ({"helix_rate": [0.0, 0.3, 0.0], "torsion": {"enabled": True}},
     {"torsion": {"helix_rate": [0.0, 0.3, 0.0]}}),
])
def test_old_physics_keys_load_with_a_deprecation_warning(old, new):
    with pytest.warns(DeprecationWarning, match="is deprecated; write"):
        legacy = PhysicsParams.from_dict(old)
    canonical = PhysicsParams.from_dict(new)
    arm = load_arm().with_variant("consistent")
    t = np.array([[10.0, 0, 0, 0, 5.0, 0, 0, 0, 2.0]])
    a = solve_many(arm, t, physics=legacy)[0].positions
    b = solve_many(arm, t, physics=canonical)[0].positions
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_the_simulator_says_which_effect_it_does_not_have():
    with pytest.raises(PhysicsParamsError, match=r"physics.coupling: the rod has no coupling"):
        PhysicsParams.from_dict({"coupling": {"exponent": 1.0}})
    with pytest.raises(PhysicsParamsError, match=r"physics.stiffness.scale\[1\]: must be > 0"):
        PhysicsParams.from_dict({"stiffness": {"scale": [1.0, -1.0, 1.0]}})
