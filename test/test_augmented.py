"""AugmentedModel: every effect off is the paper's model; effects against the
independent Cosserat solutions; the effects: block is validated."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tendon_arm_ros.model import kinematics as kin
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.augmented import (
    EFFECT_NAMES,
    AugmentedModel,
    parse_effects,
    play_operator,
)
from tendon_arm_ros.model.constant_curvature import ConstantCurvatureModel
from tendon_arm_ros.model.factory import load_model
from tendon_arm_ros.model.friction import pull_direction
from tendon_arm_ros.model.params import ArmParamsError

STATIONS = np.array([[1, 1.0], [2, 0.5], [2, 1.0], [3, 0.5], [3, 1.0]])

# every effect at its "off" value: the model must not move
IDENTITY = {
    "gravity": {"vector": [0.0, 0.0, -9.81], "linear_density": [0.0, 0.0, 0.0]},
    "tip_load": {"force": [0.0, 0.0, 0.0]},
    "friction": {"coefficient": 0.0},
    "torsion": {"helix_rate": [0.0, 0.0, 0.0]},
    "plane_offset": {"offset": [0.0, 0.0, 0.0]},
    "nonconstant_curvature": {"ei_gradient": [0.0, 0.0, 0.0]},
    "stiffness": {"scale": [1.0, 1.0, 1.0]},
    "load_cell_bias": {"bias": [0.0] * 9},
    "load_cell_gain": {"gain": [1.0] * 9},
    "routing_radius": {"scale": [1.0, 1.0, 1.0]},
    "axial_compliance": {"scale": [1.0, 1.0, 1.0]},
    "backlash": {"width": 0.0},
}


@pytest.fixture(scope="module")
def arm():
    return load_arm()


@pytest.fixture(scope="module")
def tensions():
    return np.random.default_rng(4).uniform(0.0, 40.0, (40, 9))


@pytest.mark.parametrize("variant", ["paper", "consistent"])
def test_no_effects_is_the_constant_curvature_model(arm, tensions, variant):
    a = arm.with_variant(variant)
    aug = AugmentedModel(a, {})
    ref = ConstantCurvatureModel(a)
    np.testing.assert_allclose(aug.markers(tensions, STATIONS), ref.markers(tensions, STATIONS),
                               rtol=0, atol=1e-12)
    bb, bb0 = aug.backbone(tensions), ref.backbone(tensions)
    np.testing.assert_allclose(bb.position, bb0.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(bb.rotation, bb0.rotation, rtol=0, atol=1e-12)
    np.testing.assert_allclose(aug.tip_pose(tensions).position,
                               kin.forward_kinematics(a, tensions).position, atol=1e-12)


@pytest.mark.parametrize("name", sorted(IDENTITY))
def test_each_effect_switched_off_returns_the_baseline(arm, tensions, name):
    a = arm.with_variant("consistent")
    on = AugmentedModel(a, {name: IDENTITY[name]}).markers(tensions, STATIONS)
    np.testing.assert_allclose(on, ConstantCurvatureModel(a).markers(tensions, STATIONS),
                               rtol=0, atol=1e-11)


def test_coupling_exponent_spans_the_two_variants(arm, tensions):
    for exponent, variant in ((0.0, "paper"), (1.0, "consistent")):
        aug = AugmentedModel(arm, {"coupling": {"exponent": exponent}})
        np.testing.assert_allclose(aug.markers(tensions, STATIONS),
                                   ConstantCurvatureModel(arm, variant).markers(tensions, STATIONS),
                                   atol=1e-11)


def test_scalar_effects_are_the_arm_parameters_changed(arm, tensions):
    a = arm.with_variant("consistent")
    scale = np.array([1.1, 0.9, 1.2])
    ref = a.replace(bending_stiffness=a.bending_stiffness * scale,
                    segment_stiffness=tuple(np.array([b]) for b in a.bending_stiffness * scale))
    aug = AugmentedModel(a, {"stiffness": {"scale": scale.tolist()}})
    np.testing.assert_allclose(aug.markers(tensions, STATIONS),
                               ConstantCurvatureModel(ref).markers(tensions, STATIONS), atol=1e-11)
    gain, bias = np.linspace(0.9, 1.1, 9), np.linspace(0.0, 2.0, 9)
    aug = AugmentedModel(a, {"load_cell_gain": {"gain": gain.tolist()},
                             "load_cell_bias": {"bias": bias.tolist()}})
    reported = tensions * gain + bias
    np.testing.assert_allclose(aug.markers(reported, STATIONS),
                               ConstantCurvatureModel(a).markers(tensions, STATIONS), atol=1e-11)


def _golden_effects(e: dict) -> dict:
    eff: dict = {}
    if e.get("gravity"):
        eff["gravity"] = {"vector": e["g"], "linear_density": e["rho_lin"]}
        if "spacer_mass" in e:
            eff["gravity"].update(spacer_mass=e["spacer_mass"], spacers_per_section=e["n_spacers"])
    if e.get("tip_load"):
        eff["tip_load"] = {"force": e["tip_force"]}
    if e.get("plane_offset"):
        eff["plane_offset"] = {"offset": e["plane_offset_rad"]}
    if e.get("ei_taper"):
        p = np.array(e["ei_profile"])
        eff["nonconstant_curvature"] = {"ei_gradient": (p[:, 0] - p[:, 1]).tolist()}
    if e.get("helix"):
        eff["torsion"] = {"helix_rate": e["helix_rate"]}
    return eff


def test_effects_match_the_independent_cosserat_solutions(arm, shared_data):
    """Gravity (hanging, lying, spacers), tip force, plane offsets, EI taper and
    helical routing against cosserat_golden.json, every case; the paper's model
    without the effect misses by millimetres to centimetres."""
    cases = json.loads((shared_data / "cosserat_golden.json").read_text())["cases"]
    a = arm.with_variant("consistent")
    worst: dict[str, tuple[float, float]] = {}
    for c in cases:
        t = np.array(c["tensions"]).reshape(9)
        g = np.array(c["section_end_positions"])
        eff = _golden_effects(c["effects"])
        got = AugmentedModel(a, eff).backbone(t, stations=[1.0]).position[0, 1:]
        plain = kin.section_end_frames(a, t).position[0]
        e, e0 = np.abs(got - g).max(), np.abs(plain - g).max()
        w = worst.get(c["case"], (0.0, np.inf))
        worst[c["case"]] = (max(w[0], e), min(w[1], e0))
    tolerance = {"no_effects": 1e-8, "gravity_minus_z": 1e-5, "gravity_plus_x": 5e-5,
                 "gravity_plus_x_spacers": 1e-4, "tip_force": 5e-5, "plane_offset": 1e-8,
                 "stiffness_taper": 1e-4, "helix_torsion": 5e-5}
    for case, (err, plain_err) in worst.items():
        assert err < tolerance[case], (case, err)
        if case != "no_effects":
            assert plain_err > 20 * err, (case, err, plain_err)


def test_known_gravity_gives_cantilever_sag(arm):
    """A lying straight arm (gravity along +x, zero tension) sags toward +x, and the
    sag scales with the density (small loads: linear)."""
    a = arm.with_variant("consistent")
    t = np.zeros(9)
    sag = []
    for rho in (0.001, 0.002):
        m = AugmentedModel(a, {"gravity": {"vector": [9.81, 0, 0],
                                           "linear_density": [rho] * 3}})
        sag.append(m.tip_pose(t).position[0])
    assert sag[0][0] > 0 and abs(sag[0][1]) < 1e-12
    assert sag[1][0] / sag[0][0] == pytest.approx(2.0, rel=0.02)


def test_history_effects():
    x = np.array([0.0, 5.0, 10.0, 8.0, 6.0, 10.0])[:, None]
    np.testing.assert_allclose(play_operator(x, np.array([4.0]))[:, 0],
                               [0.0, 3.0, 8.0, 8.0, 8.0, 8.0])
    np.testing.assert_array_equal(pull_direction(x)[:, 0], [1, 1, 1, -1, -1, 1])


def test_friction_hysteresis_and_streaming(arm):
    """Loading then unloading the same tension gives two shapes (friction), and
    streaming the sequence one sample at a time (the fk node) gives the batch result."""
    a = arm.with_variant("consistent")
    t = np.zeros((9, 9))
    t[:, 6] = [0, 10, 20, 30, 40, 30, 20, 10, 0]
    m = AugmentedModel(a, {"friction": {"coefficient": 0.2}})
    batch = m.markers(t, STATIONS)
    assert np.linalg.norm(batch[2] - batch[6]) > 3e-4  # 20 N up vs 20 N down: a loop
    none = AugmentedModel(a, {"friction": {"coefficient": 0.0}}).markers(t, STATIONS)
    assert np.linalg.norm(none[2] - none[6]) < 1e-12
    stream = AugmentedModel(a, {"friction": {"coefficient": 0.2}})
    one = np.stack([stream.markers(row, STATIONS)[0] for row in t])
    np.testing.assert_allclose(one, batch, atol=1e-9)


@pytest.mark.parametrize("block, message", [
    ({"gravity": {"vector": [0, 0]}}, "gravity.vector: expected 3 values"),
    ({"wind": {}}, "unknown effect"),
    ({"stiffness": {"scale": [1, -1, 1]}}, r"stiffness.scale\[1\]: must be > 0"),
    ({"friction": {}}, "friction: missing key 'coefficient'"),
    ({"backlash": {"width": "wide"}}, "backlash.width"),
    ({"nonconstant_curvature": {"ei_gradient": [3, 0, 0]}}, "ei_gradient"),
    ({"torsion": {"helix_rate": [0, 0, 0], "pitch": 1}}, "unknown key 'pitch'"),
])
def test_bad_effects_blocks_are_rejected_with_the_key(block, message):
    with pytest.raises(ArmParamsError, match=message):
        parse_effects(block, 3, "arm.yaml")


def test_load_model_returns_the_augmented_model(tmp_path, arm, tensions):
    path = tmp_path / "arm.yaml"
    arm.replace(effects={"stiffness": {"scale": [1.0, 1.2, 1.0]}}).save(path)
    model = load_model(path)
    assert isinstance(model, AugmentedModel)
    assert model.markers(tensions, STATIONS).shape == (40, 5, 3)
    (tmp_path / "bad.yaml").write_text(path.read_text().replace("scale:", "skale:"))
    with pytest.raises(ArmParamsError, match="unknown key 'skale'"):
        load_model(tmp_path / "bad.yaml")


def test_effect_names_are_the_issue_names():
    # the first thirteen in their fixed order (the prover's seeded plan draws in it), the
    # effects of real arms (issue 22) appended after them
    assert EFFECT_NAMES == ("gravity", "tip_load", "friction", "torsion", "plane_offset",
                            "nonconstant_curvature", "stiffness", "load_cell_bias",
                            "load_cell_gain", "routing_radius", "coupling", "axial_compliance",
                            "backlash", "spool_gain", "zero_offset", "servo_play",
                            "time_offset", "tendon_swap", "rest_curvature", "marker_offset",
                            "capture_frame", "capture_scale")


def test_helical_tendons_twist_the_arm_as_the_rod_does(arm):
    """Helically routed tendons pull along their helix: the torque r^2 h t of each one
    twists the sections (the rod's p x t term).  Against the Cosserat simulator the
    augmented model converges with its sub-arcs; without that torque it stalls at
    3.4e-5 m on these poses (0.9 mm at worst on the prover's schedule)."""
    physics = pytest.importorskip("tendon_arm_ros.physics")
    a = arm.with_variant("consistent")
    rng = np.random.default_rng(3)
    t = np.zeros((6, 9))
    for i in range(6):
        t[i, rng.choice(9, 3, replace=False)] = rng.uniform(5.0, 40.0, 3)
    block = {"torsion": {"helix_rate": [-1.3, 0.2, -0.5]}}
    shapes = physics.simulate_sequence(
        a, t, physics=physics.PhysicsParams.from_dict(block, n_sections=3))
    rod = np.stack([s.markers(STATIONS) for s in shapes])
    err = {sub: float(np.abs(AugmentedModel(a, {**block, "numerics": {"sub_arcs": sub}})
                             .markers(t, STATIONS) - rod).max()) for sub in (16, 64)}
    assert err[64] < 5e-6, err  # measured 1.4e-6 m
    assert err[64] < 0.3 * err[16], err  # converging, not stalled at a modelling gap
