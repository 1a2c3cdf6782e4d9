"""Validation of the Cosserat-rod simulator (tendon_arm_ros.physics) against the
independent golden solutions, the constant-curvature model, beam theory and
equilibrium."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import simpson

from tendon_arm_ros.model import kinematics as kin
from tendon_arm_ros.model.arm_file import load_arm, params_from_dict
from tendon_arm_ros.physics import PhysicsParams, solve, solve_many
from tendon_arm_ros.physics import solver as solver_module

REPO = Path(__file__).resolve().parents[1]
GOLDEN_TOLERANCE_M = 5e-8  # measured worst case 1.0e-8 m over the 32 golden cases


@pytest.fixture(scope="module")
def arm():
    return load_arm(REPO / "config" / "arm.yaml")


def golden_physics(effects: dict) -> PhysicsParams:
    """Translate a golden case's ``effects`` into a physics block (docs/physics.md)."""
    block: dict = {}
    if effects.get("gravity"):
        block["gravity"] = {"vector": effects["g"], "linear_density": effects["rho_lin"]}
        if "spacer_mass" in effects:
            block["gravity"].update(spacer_mass=effects["spacer_mass"],
                                    spacers_per_section=effects["n_spacers"])
    if effects.get("tip_load"):
        block["tip_wrench"] = {"force": effects["tip_force"]}
    if effects.get("plane_offset"):
        block["plane_offset"] = effects["plane_offset_rad"]
    if effects.get("ei_taper"):
        block["ei_profile"] = effects["ei_profile"]
    if effects.get("helix"):
        block["helix_rate"] = effects["helix_rate"]
    if effects.get("torsion"):
        block["torsion"] = {"enabled": True}
    return PhysicsParams.from_dict(block, source="golden")


def test_golden_cases_all_types(arm, shared_data):
    cases = json.loads((shared_data / "cosserat_golden.json").read_text())["cases"]
    kinds = {c["case"] for c in cases}
    assert kinds == {"no_effects", "gravity_minus_z", "gravity_plus_x", "gravity_plus_x_spacers",
                     "tip_force", "plane_offset", "stiffness_taper", "helix_torsion"}
    worst: dict[str, float] = {}
    for case in cases:
        shape = solve(arm, np.ravel(case["tensions"]), physics=golden_physics(case["effects"]))
        assert shape.converged, shape.message
        err = float(np.abs(shape.section_end_positions
                           - np.array(case["section_end_positions"])).max())
        worst[case["case"]] = max(worst.get(case["case"], 0.0), err)
    assert max(worst.values()) <= GOLDEN_TOLERANCE_M, worst


@settings(max_examples=8, deadline=None)
@given(st.lists(st.floats(0.0, 60.0), min_size=9, max_size=9))
def test_no_effects_is_the_consistent_model(tensions):
    arm = load_arm(REPO / "config" / "arm.yaml")
    t = np.array(tensions)
    shape = solve(arm, t)
    cc = kin.section_end_frames(arm, t, variant="consistent")
    assert np.abs(shape.section_end_positions - cc.position[0]).max() <= 1e-9
    assert np.abs(shape.section_end_rotations - cc.rotation[0]).max() <= 1e-9
    lengths = kin.tendon_lengths(arm, t, variant="consistent")[0]
    assert np.abs(shape.tendon_lengths - lengths).max() <= 1e-9
    bb = kin.backbone(arm, t, variant="consistent", stations_per_section=20)
    assert np.abs(shape.positions - bb.position[0]).max() <= 1e-9


def test_paper_variant_differs_where_arc_lengths_differ(arm):
    """``paper`` adds the distal B*phi unscaled (eq. (12)): the distal moment times the
    *distal* arc length s_{i+1}; the rod needs it times the section's own s_i (what
    ``consistent`` does).  They agree when no distal tendon is pulled and differ by
    millimetres otherwise."""
    rng = np.random.default_rng(3)
    t = rng.uniform(0.0, 60.0, size=(6, 9))
    shapes = solve_many(arm, t)
    rod_ends = np.stack([s.section_end_positions for s in shapes])
    paper = kin.section_end_frames(arm, t, variant="paper").position
    consistent = kin.section_end_frames(arm, t, variant="consistent").position
    assert np.abs(rod_ends - consistent).max() <= 1e-9
    assert np.abs(rod_ends - paper).max() >= 1e-3
    # with only the base section's tendons pulled there is no distal term: paper == rod
    t_tip = np.zeros(9)
    t_tip[:3] = [5.0, 1.0, 0.0]
    tip_only = solve(arm, t_tip)
    paper_tip = kin.section_end_frames(arm, t_tip, variant="paper").position[0]
    assert np.abs(tip_only.section_end_positions - paper_tip).max() <= 1e-9


def _one_section_arm(length=0.6, ei=2.2, k=1e6):
    return params_from_dict({"arm": {"sections": [
        {"length": length, "tendon_radius": 0.005, "axial_stiffness": k,
         "bending_stiffness": ei}]}}, source="cantilever")


def test_horizontal_cantilever_matches_beam_theory():
    arm = _one_section_arm()
    rho, g = 0.01, 9.81
    physics = PhysicsParams.from_dict({"gravity": {"vector": [g, 0.0, 0.0],
                                                   "linear_density": [rho]}}, n_sections=1)
    shape = solve(arm, np.zeros(3), physics=physics)
    w = rho * g
    expected = w * 0.6 ** 4 / (8.0 * 2.2)
    deflection = shape.tip_position[0]
    assert shape.converged
    assert abs(deflection - expected) / expected <= 1e-3  # the issue asks for 1 %


def test_discretisation_is_fourth_order(arm):
    t = np.array([30.0, 0.0, 10.0, 0.0, 12.0, 3.0, 4.0, 0.0, 2.0])

    def tip(steps):
        physics = PhysicsParams.from_dict({
            "gravity": {"vector": [9.81, 0.0, 0.0], "linear_density": [0.6, 0.4, 0.2]},
            "solver": {"steps_per_section": steps, "tolerance": 1e-11}})
        return solve(arm, t, physics=physics).tip_position

    ref = tip(80)
    e20, e40 = (np.abs(tip(n) - ref).max() for n in (20, 40))
    assert e20 <= 1e-7  # measured 2.4e-8 m at ten times the golden cases' density
    assert np.log2(e20 / e40) > 3.7  # RKMK4: measured 4.01


def _external_base_moment(physics: PhysicsParams, arm, shape) -> np.ndarray:
    """Moment of the applied loads about the base, by quadrature over the shape."""
    g = physics.gravity
    total = physics.tip_moment + np.cross(shape.tip_position, physics.tip_force)
    for i in range(arm.n_sections):
        idx = np.flatnonzero(shape.section == i)
        idx = np.concatenate([[idx[0] - 1], idx])
        h = arm.lengths[i] / (idx.size - 1)
        f = physics.linear_density[i] * g
        total = total + simpson(np.cross(shape.positions[idx], f), dx=h, axis=0)
        n = physics.spacers_per_section[i]
        fr = np.arange(1, n + 1) / n
        spacers = shape.markers(np.column_stack([np.full(n, i + 1), fr]))
        total = total + np.cross(spacers, physics.spacer_mass[i] * g).sum(axis=0)
    return total


def test_equilibrium_at_the_base(arm):
    physics = PhysicsParams.from_dict({
        "gravity": {"vector": [3.0, -2.0, -9.0], "linear_density": [0.06, 0.04, 0.02],
                    "spacer_mass": [0.002, 0.0015, 0.001], "spacers_per_section": [10, 8, 6]},
        "tip_wrench": {"force": [0.05, 0.02, -0.1], "moment": [0.01, 0.0, 0.005]}})
    t = np.array([40.0, 5.0, 0.0, 0.0, 10.0, 2.0, 1.0, 3.0, 0.0])
    shape = solve(arm, t, physics=physics)
    assert shape.converged and shape.position_error <= 1e-6
    weight = (physics.linear_density * arm.lengths
              + physics.spacer_mass * physics.spacers_per_section).sum() * physics.gravity
    assert np.allclose(shape.internal_force[0], weight + physics.tip_force, atol=1e-12)
    assert np.allclose(shape.internal_force[-1], physics.tip_force
                       + physics.spacer_mass[-1] * physics.gravity, atol=1e-12)
    # the shooting condition: tip moment carried to the tip
    assert np.abs(shape.internal_moment[-1] - physics.tip_moment).max() <= 1e-8
    # the base moment balances the loads on the solved shape (independent quadrature)
    external = _external_base_moment(physics, arm, shape)
    assert np.abs(shape.internal_moment[0] - external).max() <= 1e-7


def test_torsion_twists_only_out_of_plane(arm):
    planar_arm = arm.replace(joint_offsets=np.zeros(3))
    t = np.array([30.0, 0.0, 0.0, 8.0, 0.0, 0.0, 2.0, 0.0, 0.0])  # all in the xz-plane
    torsion = {"torsion": {"enabled": True}}
    flat = solve(planar_arm, t, physics=PhysicsParams.from_dict(torsion))
    assert np.abs(flat.twist).max() <= 1e-12
    assert np.abs(flat.positions[:, 1]).max() <= 1e-12
    # gravity out of the bending plane twists the distal frames
    sideways = solve(planar_arm, t, physics=PhysicsParams.from_dict({
        **torsion, "gravity": {"vector": [0.0, 9.81, 0.0], "linear_density": [0.06, 0.04, 0.02]}}))
    assert abs(sideways.twist[-1]) >= 1e-4
    rigid = solve(planar_arm, t, physics=PhysicsParams.from_dict({
        "gravity": {"vector": [0.0, 9.81, 0.0], "linear_density": [0.06, 0.04, 0.02]}}))
    assert np.abs(rigid.twist).max() == 0.0
    # helical routing twists the distal frames even without gravity
    helix = solve(planar_arm, t, physics=PhysicsParams.from_dict(
        {**torsion, "helix_rate": [0.0, 1.0, 0.5]}))
    assert abs(helix.twist[-1]) >= 1e-5
    tip_axis_turn = np.arccos(np.clip(
        (np.trace(helix.tip_rotation.T @ flat.tip_rotation) - 1.0) / 2.0, -1.0, 1.0))
    assert tip_axis_turn >= 1e-5


EFFECTS_OFF = [
    {},
    {"gravity": {"vector": [0.0, 0.0, -9.81]}},
    {"gravity": {"vector": [0.0, 0.0, -9.81], "linear_density": [0.0, 0.0, 0.0]}},
    {"gravity": {"vector": [0.0, 0.0, 0.0], "linear_density": [0.1, 0.1, 0.1]}},
    {"tip_wrench": {"force": [0.0, 0.0, 0.0], "moment": [0.0, 0.0, 0.0]}},
    {"plane_offset": [0.0, 0.0, 0.0]},
    {"tendon_radius_error": [[0.0] * 3] * 3},
    {"helix_rate": [0.0, 0.0, 0.0]},
    {"torsion": {"enabled": False}},
    {"ei_profile": [[1.0, 1.0]] * 3},
    {"friction": {"coefficient": 0.0}},
    {"load_cell": {"bias": [0.0] * 9, "gain": [1.0] * 9}},
]

EFFECTS_ON = [
    {"gravity": {"vector": [0.0, 0.0, -9.81], "linear_density": [0.06, 0.04, 0.02]}},
    {"tip_wrench": {"force": [0.0, 0.02, 0.0]}},
    {"tip_wrench": {"moment": [0.0, 0.005, 0.0]}},
    {"plane_offset": [0.1, 0.0, 0.0]},
    {"tendon_radius_error": [[0.0005, 0.0, 0.0], [0.0] * 3, [0.0] * 3]},
    {"helix_rate": [0.0, 1.0, 0.0], "torsion": {"enabled": True}},
    {"ei_profile": [[1.5, 0.5], [1.0, 1.0], [1.0, 1.0]]},
    {"friction": {"coefficient": 0.1}},
    {"constitutive": {"moment_law": "textbook"}},
]


def test_each_effect_switched_off_is_exactly_the_baseline(arm):
    t = np.array([25.0, 3.0, 0.0, 0.0, 9.0, 1.0, 2.0, 0.0, 1.0])
    baseline = solve(arm, t)
    for block in EFFECTS_OFF:
        shape = solve(arm, t, physics=PhysicsParams.from_dict(block))
        assert np.array_equal(shape.positions, baseline.positions), block
        assert np.array_equal(shape.rotations, baseline.rotations), block
    for block in EFFECTS_ON:
        shape = solve(arm, t, physics=PhysicsParams.from_dict(block))
        assert np.abs(shape.positions - baseline.positions).max() >= 1e-5, block


def test_constitutive_choices_are_explicit(arm):
    """docs/design.md §3: the textbook moment law differs by millimetres, reading K as
    EA/L by tens of centimetres."""
    t = np.array([60.0, 0.0, 20.0, 0.0, 40.0, 10.0, 30.0, 0.0, 10.0])
    base = solve(arm, t)
    textbook = solve(arm, t, physics=PhysicsParams.from_dict(
        {"constitutive": {"moment_law": "textbook"}}))
    k_reading = solve(arm, t, physics=PhysicsParams.from_dict(
        {"constitutive": {"axial_reading": "K"}}))
    d_textbook = np.abs(textbook.section_end_positions - base.section_end_positions).max()
    d_k = np.abs(k_reading.section_end_positions - base.section_end_positions).max()
    assert 1e-3 <= d_textbook <= 2e-2
    assert d_k >= 0.05


def test_warm_start_agrees_and_saves_iterations(arm):
    physics = PhysicsParams.from_dict({"gravity": {"vector": [9.81, 0.0, 0.0],
                                                   "linear_density": [0.06, 0.04, 0.02]}})
    t0 = np.array([20.0, 0.0, 5.0, 0.0, 8.0, 0.0, 3.0, 0.0, 1.0])
    first = solve(arm, t0, physics=physics)
    t1 = t0 + 0.5
    warm = solve(arm, t1, initial=first, physics=physics)
    cold = solve(arm, t1, physics=physics)
    assert warm.converged and cold.converged
    assert np.abs(warm.positions - cold.positions).max() <= 2e-6
    assert warm.iterations <= cold.iterations
    assert "warm" in warm.message


def test_continuation_when_the_direct_solve_fails(arm, monkeypatch):
    physics = PhysicsParams.from_dict({"gravity": {"vector": [9.81, 0.0, 0.0],
                                                   "linear_density": [0.6, 0.4, 0.2]}})
    t = np.array([20.0, 0.0, 5.0, 0.0, 8.0, 0.0, 3.0, 0.0, 1.0])
    direct = solve(arm, t, physics=physics)
    monkeypatch.setattr(solver_module, "DIRECT_ITERATIONS", 1)
    continued = solve(arm, t, physics=physics)
    assert "continuation" in continued.message and continued.converged
    assert np.abs(continued.positions - direct.positions).max() <= 2e-6


def test_non_convergence_is_reported(arm):
    physics = PhysicsParams.from_dict({
        "gravity": {"vector": [9.81, 0.0, 0.0], "linear_density": [6.0, 4.0, 2.0]},
        "solver": {"max_iterations": 1}})
    shape = solve(arm, np.full(9, 10.0), physics=physics)
    assert not shape.converged
    assert "did not converge" in shape.message
    assert np.all(np.isfinite(shape.positions))


def test_shape_layout_and_markers(arm):
    t = np.array([20.0, 0.0, 5.0, 0.0, 8.0, 0.0, 3.0, 0.0, 1.0])
    physics = PhysicsParams.from_dict({"gravity": {"vector": [9.81, 0.0, 0.0],
                                                   "linear_density": [0.06, 0.04, 0.02]}})
    shape = solve(arm, t, physics=physics)
    n_stations = 1 + 3 * 20
    assert shape.positions.shape == (n_stations, 3) and shape.rotations.shape == (n_stations, 3, 3)
    assert shape.arc[0] == 0.0 and np.all(np.diff(shape.arc) > 0)
    assert np.array_equal(shape.positions[0], np.zeros(3))
    assert np.allclose(shape.rotations @ np.swapaxes(shape.rotations, 1, 2), np.eye(3), atol=1e-12)
    assert np.array_equal(shape.section_end_positions[-1], shape.tip_position)
    on_stations = shape.markers(np.array([[1, 0.5], [2, 1.0], [3, 0.05]]))
    assert np.allclose(on_stations, shape.positions[[10, 40, 41]], atol=1e-14)
    fine = solve(arm, t, physics=physics.replace(
        solver=physics.solver.__class__(steps_per_section=40)))
    between = shape.markers(np.array([[1, 0.525], [3, 0.975]]))
    assert np.abs(between - fine.positions[[21, 119]]).max() <= 1e-7
    with pytest.raises(ValueError, match=r"section in 1\.\.3"):
        shape.markers(np.array([[4, 0.5]]))


def test_multi_segment_sections_are_piecewise_stiffness(arm):
    """The paper's Section V option (a section of segments with their own B): the rod
    takes EI piecewise along the section, steps aligned to the segment boundaries,
    and agrees with the consistent model."""
    data = arm.to_dict()
    data["arm"]["sections"][0]["segments"] = [{"fraction": 0.4, "bending_stiffness": 1.5},
                                              {"fraction": 0.6, "bending_stiffness": 3.0}]
    data["arm"]["sections"][1]["segments"] = [{"fraction": 1 / 3, "bending_stiffness": 1.0},
                                              {"fraction": 2 / 3, "bending_stiffness": 1.4}]
    segmented = params_from_dict(data, source="segmented")
    t = np.array([30.0, 0.0, 10.0, 0.0, 12.0, 3.0, 4.0, 0.0, 2.0])
    shape = solve(segmented, t)
    assert shape.positions.shape[0] == 1 + 20 + 21 + 20  # 21: a step edge at 1/3
    model = kin.section_end_frames(segmented, t, variant="consistent").position[0]
    assert np.abs(shape.section_end_positions - model).max() <= 1e-12
    uniform = kin.section_end_frames(arm, t, variant="consistent").position[0]
    assert np.abs(shape.section_end_positions - uniform).max() >= 1e-3


def test_batched_solves_match_single_solves(arm):
    physics = PhysicsParams.from_dict({"gravity": {"vector": [0.0, 9.81, 0.0],
                                                   "linear_density": [0.06, 0.04, 0.02]}})
    t = np.random.default_rng(5).uniform(0.0, 40.0, size=(4, 9))
    batch = solve_many(arm, t, physics=physics)
    for k in range(4):
        single = solve(arm, t[k], physics=physics)
        assert batch[k].converged and single.converged
        assert np.abs(batch[k].positions - single.positions).max() <= 2e-6
    with pytest.raises(ValueError, match="initial: expected 4 shapes"):
        solve_many(arm, t, initial=[None], physics=physics)
