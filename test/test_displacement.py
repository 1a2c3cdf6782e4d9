"""Displacement-driven arms: (D1) of model/displacement.py, its Jacobian, slack,
the measurement block (tip marker offset, registration) and IK in displacements."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tendon_arm_ros.model import displacement as disp
from tendon_arm_ros.model import kinematics as kin
from tendon_arm_ros.model import load_arm, model_from_params
from tendon_arm_ros.model.arm_file import params_from_dict
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.model.ik import IKSolver
from tendon_arm_ros.model.measurement import parse_measurement, to_base_frame
from tendon_arm_ros.model.params import ArmParamsError

ROBOT = Path(__file__).resolve().parents[1] / "config" / "robots" / "opencr_v4.yaml"


@pytest.fixture(scope="module")
def arm():
    return load_arm(ROBOT)


def _displacements(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.006, 0.008, (n, 9))


def test_solution_satisfies_d1_with_slack(arm):
    q = _displacements(200)
    t = disp.solve_tensions(arm, q)
    act = disp.actuation_of(arm)
    h = act.pretension + act.series_stiffness * (
        q - disp.rest_path_lengths(arm) + disp.path_lengths(arm, t))
    np.testing.assert_allclose(t, np.maximum(h, 0.0), atol=1e-8)
    assert np.all(t >= 0)
    slack = h < 0
    assert 0.05 < slack.mean() < 0.9  # the sample has slack and taut tendons
    np.testing.assert_array_less(t[slack], 1e-8)


def test_straight_arm_at_zero_displacement_keeps_the_pretension_less_compression(arm):
    t = disp.solve_tensions(arm, np.zeros(9))[0]
    act = disp.actuation_of(arm)
    # the arm's axial compression (eq. (6)) gives back a little of every tendon's stretch,
    # more for the distal tendons (they cross more compressed sections)
    through = np.array([t.sum(), t[3:].sum(), t[6:].sum()])
    shortening = np.cumsum(through / (3.0 * arm.axial_stiffness))
    expected = act.pretension - act.series_stiffness * np.repeat(shortening, 3)
    np.testing.assert_allclose(t, expected, atol=1e-9)
    assert t[0] > t[3] > t[6]
    tip = model_from_params(arm).tip_pose(np.zeros(9)).position[0]
    np.testing.assert_allclose(tip[:2], 0.0, atol=1e-12)


def test_path_length_matches_the_geometric_tendon_path(arm):
    """s - r phi cos(theta - a) per section against the length of the polyline through
    the tendon's eyelets, built from the backbone frames (an independent computation)."""
    tensions = np.array([6.0, 0.5, 1.0, 0.2, 4.0, 0.3, 1.0, 0.1, 3.0])
    stations = np.linspace(0.0, 1.0, 2001)[1:]
    bb = kin.backbone(disp.tension_arm(arm), tensions, stations=stations)
    want = disp.path_lengths(arm, tensions)[0]
    crosses, offsets = disp._routing(arm)
    n_st = stations.size
    for q in range(9):
        pts = []
        for k in range(arm.n_sections):
            if not crosses[k, q]:
                continue
            sl = slice(1 + k * n_st, 1 + (k + 1) * n_st)
            d = np.array([offsets[k, q, 0], offsets[k, q, 1], 0.0])
            start = bb.rotation[0, k * n_st] if k else np.eye(3)
            # the tendon in section k sits at d in the section's frame; the section's
            # frames include the joint rotation Rz(-beta_k) at its base (zero here)
            if k == 0:
                pts.append(bb.position[0, 0] + start @ d)
            pts.extend(bb.position[0, sl] + np.einsum("sij,j->si", bb.rotation[0, sl], d))
        pts = np.array([p for p in pts])
        length = np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))
        assert length == pytest.approx(want[q], rel=1e-6)


def test_quadratic_paths_equal_the_complex_step_ones(arm):
    t = np.abs(np.random.default_rng(3).normal(0.0, 8.0, (20, 9)))
    for a in (arm, arm.replace(variant="paper")):  # closed form for both variants
        fast = disp.QuadraticPaths(a)
        np.testing.assert_allclose(fast.lengths(t), disp.path_lengths(a, t), atol=1e-15)
        np.testing.assert_allclose(fast.jacobian(t), disp.path_length_jacobian(a, t),
                                   atol=1e-15)
    fast = disp.QuadraticPaths(arm)
    # symmetric: the compliance of a conservative arm (consistent variant)
    J = fast.jacobian(t)
    L0 = disp.path_length_jacobian(arm, np.zeros((1, 9)))[0]
    np.testing.assert_allclose(L0, L0.T, atol=1e-15)
    assert J.shape == (20, 9, 9)


def test_paper_variant_solves_too(arm):
    paper = arm.replace(variant="paper")
    q = _displacements(30, seed=4)
    t = disp.solve_tensions(paper, q)
    act = disp.actuation_of(paper)
    h = act.pretension + act.series_stiffness * (
        q - disp.rest_path_lengths(paper) + disp.path_lengths(paper, t))
    np.testing.assert_allclose(t, np.maximum(h, 0.0), atol=1e-8)


def test_inverse_round_trip(arm):
    q = _displacements(100, seed=1)
    t = disp.solve_tensions(arm, q)
    back = disp.displacements_for(arm, t)
    taut = t > 1e-6
    np.testing.assert_allclose(back[taut], q[taut], atol=1e-12)
    # a slack tendon maps to the displacement at which it becomes taut: pulled in less
    assert np.all(back[~taut] >= q[~taut] - 1e-12)


@pytest.mark.parametrize("smoothing", [0.0, 0.2])
def test_jacobian_in_displacements_matches_central_differences(arm, smoothing):
    a = arm.replace(actuation={**arm.actuation, "slack_smoothing": smoothing})
    model = model_from_params(a)
    q = np.array([0.004, -0.002, -0.003, 0.002, -0.001, 0.001, 0.003, -0.002, 0.0])
    J = model.jacobian(q)
    h = 1e-7
    Jn = np.stack([(model.tip_pose(q + h * e).position[0] - model.tip_pose(q - h * e)
                    .position[0]) / (2 * h) for e in np.eye(9)], axis=1)
    np.testing.assert_allclose(J, Jn, atol=2e-6 * np.abs(J).max())
    slack = model.tensions(q)[0] < 1e-9
    if smoothing == 0.0:
        assert slack.any()  # the point has a slack tendon: its column is zero
        np.testing.assert_allclose(J[:, slack], 0.0, atol=1e-12)


def test_ik_plans_in_displacements(arm):
    """IK solves in tensions; the closed-form inverse turns them into displacements that
    drive the displacement model to the target."""
    target = model_from_params(arm).tip_pose(
        np.array([0.004, -0.002, -0.002, 0.001, 0.0, -0.001, 0.002, 0.0, -0.001])).position[0]
    ik = IKSolver(disp.tension_arm(arm))
    res = ik.solve(target + np.array([0.002, -0.001, 0.0]))
    assert res.ok
    q = disp.displacements_for(arm, res.tensions)
    tip = model_from_params(arm).tip_pose(q[0]).position[0]
    np.testing.assert_allclose(tip, kin.forward_kinematics(disp.tension_arm(arm),
                                                           res.tensions).position[0], atol=1e-9)


def test_augmented_model_takes_displacements(arm):
    q = _displacements(40, seed=2)
    stations = np.array([[3, 1.0], [1, 0.5]])
    ref = model_from_params(arm).markers(q, stations)
    np.testing.assert_allclose(AugmentedModel(arm, {}).markers(q, stations), ref, atol=1e-12)
    zero_mass = AugmentedModel(arm, {"gravity": {"vector": [0, 0, 9.8],
                                                 "linear_density": [0.0] * 3}})
    np.testing.assert_allclose(zero_mass.markers(q, stations), ref, atol=1e-9)
    heavy = AugmentedModel(arm, {"gravity": {"vector": [0, 0, 9.8],
                                             "linear_density": [0.03] * 3}})
    t = heavy._prepare(q)
    heavy._want_lengths = True
    heavy._shape(t, [np.array([1.0])] * 3)
    act = disp.actuation_of(arm)
    h = act.pretension + act.series_stiffness * (q - disp.rest_path_lengths(arm)
                                                 + heavy._lengths_out)
    # the tensions follow from the loaded shape's own path lengths, not the unloaded one
    np.testing.assert_allclose(t, np.maximum(h, 0.0), atol=1e-5)
    assert np.abs(t - disp.solve_tensions(arm, q)).max() > 0.05


def test_measurement_offset_and_registration(arm):
    q = np.array([0.004, -0.002, -0.002, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    base = arm.replace(measurement={})
    pose = model_from_params(base).tip_pose(q)
    m = parse_measurement(arm.measurement, arm.source)
    got = model_from_params(arm).markers(q, np.array([[3, 1.0]]))[0, 0]
    beyond = pose.position[0] - m.tip_marker_offset * pose.rotation[0][:, 2]
    np.testing.assert_allclose(got, m.rotation @ beyond + m.translation, atol=1e-12)
    np.testing.assert_allclose(to_base_frame(m, got), beyond, atol=1e-12)
    # a marker that is not the tip gets no offset
    mid = model_from_params(arm).markers(q, np.array([[2, 0.5]]))[0, 0]
    mid_base = model_from_params(base).markers(q, np.array([[2, 0.5]]))[0, 0]
    np.testing.assert_allclose(to_base_frame(m, mid), mid_base, atol=1e-12)


def _arm_dict(**blocks):
    data = {"arm": {"sections": [{"length": 0.06, "tendon_radius": 0.0045,
                                  "axial_stiffness": 2e5, "bending_stiffness": 2.5e-3}] * 3}}
    data.update(blocks)
    return data


@pytest.mark.parametrize("block, words", [
    ({"mode": "servo"}, "actuation.mode"),
    ({"mode": "displacement", "pretension": 1.0}, "series_stiffness"),
    ({"mode": "displacement", "series_stiffness": [1.0, 2.0], "pretension": 1.0},
     "actuation.series_stiffness"),
    ({"mode": "displacement", "series_stiffness": 3000.0, "pretension": -1.0},
     "actuation.pretension"),
    ({"mode": "displacement", "series_stiffness": 0.0, "pretension": 1.0}, "> 0"),
    ({"mode": "displacement", "series_stiffness": 1.0, "pretension": 1.0, "spring": 1},
     "unknown key 'spring'"),
])
def test_bad_actuation_blocks_name_the_key(block, words):
    with pytest.raises(ArmParamsError, match=words):
        params_from_dict(_arm_dict(actuation=block), "robot.yaml")


@pytest.mark.parametrize("block, words", [
    ({"tip_marker_offset": "far"}, "tip_marker_offset"),
    ({"registration": {"translation": [0, 0]}}, "registration.translation"),
    ({"registration": {"scale": 2}}, "unknown key 'scale'"),
])
def test_bad_measurement_blocks_name_the_key(block, words):
    with pytest.raises(ArmParamsError, match=words):
        params_from_dict(_arm_dict(measurement=block), "robot.yaml")


def test_bad_displacements_are_refused(arm):
    model = model_from_params(arm)
    with pytest.raises(disp.DisplacementError, match="tendon_2_1 is not finite"):
        model.tip_pose(np.array([0, 0, 0, np.nan, 0, 0, 0, 0, 0.0]))
    with pytest.raises(disp.DisplacementError, match="expected 9 displacements"):
        model.tip_pose(np.zeros(8))


def test_round_trip_through_yaml(arm, tmp_path):
    arm.save(tmp_path / "robot.yaml")
    again = load_arm(tmp_path / "robot.yaml")
    q = _displacements(5)
    np.testing.assert_allclose(model_from_params(again).markers(q, np.array([[3, 1.0]])),
                               model_from_params(arm).markers(q, np.array([[3, 1.0]])))


def _displacement_session(arm, truth: dict, seed: int = 0, poses: int = 60,
                          noise: float = 2e-4):
    """A recording of a displacement-driven arm with one tip marker: poses of random
    section bends, each held for three samples, markers from ``truth`` plus noise;
    tensions solved by the nominal model (the robot has no load cells)."""
    from tendon_arm_ros.recordings import Recording

    rng = np.random.default_rng(seed)
    q = []
    for _ in range(poses):
        pose = np.zeros(9)
        for sec in range(3):
            angle, pull = rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 0.004)
            pose[3 * sec:3 * sec + 3] = pull * np.cos(angle - np.arange(3) * 2 * np.pi / 3)
        q.extend([pose] * 3)
    q = np.array(q)
    stations = np.array([[3, 1.0]])
    markers = AugmentedModel(arm, truth).markers(q, stations) \
        + rng.normal(0.0, noise / np.sqrt(3), (q.shape[0], 1, 3))
    return Recording(time=np.arange(q.shape[0]) * 0.5,
                     tensions=model_from_params(arm).tensions(q), marker_stations=stations,
                     markers=markers, segment=np.repeat(np.arange(poses), 3),
                     displacements=q)


def test_doctor_finds_gravity_on_a_displacement_driven_arm(arm):
    """The doctor through its public API on a displacement-driven arm with only a tip
    marker: hidden self-weight is found (over stiffness, which a hanging arm's weight
    mimics) and the accepted model predicts held-out poses near the noise.  The arm
    hangs (test_new_effects.py fits upright and lying arms)."""
    from tendon_arm_ros.diagnosis.doctor import Doctor

    plain = arm.replace(measurement={"tip_marker_offset": 0.008})
    truth = {"gravity": {"vector": [0.0, 0.0, -9.80665], "linear_density": [0.06] * 3}}
    rec = _displacement_session(plain, truth, poses=45)
    doc = Doctor(candidates=["gravity", "stiffness"], seed=1).fit(rec, plain)
    d = doc.diagnosis_
    verdict = d.verdict if isinstance(d.verdict, list) else [d.verdict]
    assert verdict[0] == "gravity"
    assert d.final_model["heldout_rms_m"] < 0.3 * d.baseline["heldout_rms_m"]
    held = doc.test_rows_
    pred = doc.predict(rec.displacements, rec.marker_stations)[held]
    err = np.sqrt(np.mean(np.sum((pred - rec.markers[held]) ** 2, axis=2)))
    assert err < 2.0 * d.noise_floor_m
