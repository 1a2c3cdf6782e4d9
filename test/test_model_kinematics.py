"""The model against the golden vectors, the conventions of docs/design.md §3 and its
own properties."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tendon_arm_ros.model import (
    TensionError,
    backbone,
    central_difference_jacobian,
    curve_parameters,
    default_arm,
    forward_kinematics,
    jacobian,
    section_end_frames,
)
from tendon_arm_ros.model import kinematics as kin
from tendon_arm_ros.model.kinematics import tendon_lengths
from tendon_arm_ros.model.task_paths import coupling_demonstration

ARM = default_arm()
VARIANTS = ("paper", "consistent")


def _golden_rows(shared_data):
    with open(shared_data / "fk_golden.csv") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    assert len(rows) == 80
    return rows


def _golden_table(shared_data, variant: str):
    """Tensions (M, 9), tip positions (M, 3), quaternions (M, 4, w >= 0), arc lengths,
    bending and plane angles (M, 3) of every golden row of ``variant``."""
    rows = [r for r in _golden_rows(shared_data) if r["variant"] == variant]
    assert len(rows) == 40

    def cols(*names):
        return np.array([[float(r[k]) for k in names] for r in rows])

    t = cols(*(f"t_{i}_{j}" for i in (1, 2, 3) for j in (1, 2, 3)))
    q = cols("qx", "qy", "qz", "qw")
    q = np.where(q[:, 3:] < 0, -q, q)
    return (t, cols("tip_x", "tip_y", "tip_z"), q,
            cols("arc_length_1", "arc_length_2", "arc_length_3"),
            cols("bending_angle_1", "bending_angle_2", "bending_angle_3"),
            cols("plane_angle_1", "plane_angle_2", "plane_angle_3"))


def _segmented(arm):
    """The same arm with every section cut into two segments of its own stiffness: the
    general (per-segment) FK path instead of the uniform kernel, same shapes."""
    return arm.replace(segment_fractions=tuple(np.array([0.5, 0.5]) for _ in range(3)),
                       segment_stiffness=tuple(np.array([b, b]) for b in arm.bending_stiffness))


def _fk_by_path(path: str, variant: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tip positions (M, 3) and rotations (M, 3, 3) of every row through one FK path."""
    if path == "batched kernel":
        pose = forward_kinematics(ARM, t, variant)
        assert kin._kernel(ARM, variant) is not None
        return pose.position, pose.rotation
    if path == "single path":
        poses = [forward_kinematics(ARM, row, variant) for row in t]
        return (np.array([p.position[0] for p in poses]),
                np.array([p.rotation[0] for p in poses]))
    if path == "forward_kinematics_single":
        arm = ARM.with_variant(variant)
        out = [kin.forward_kinematics_single(arm, row.tolist()) for row in t]
        return np.array([p for p, _ in out]), np.array([r for _, r in out])
    if path == "complex batch":  # the Jacobian's complex-step evaluation
        pose = forward_kinematics(ARM, t + 0j, variant)
        return pose.position.real, pose.rotation.real
    assert path == "segmented"
    arm = _segmented(ARM)
    assert kin._kernel(arm, variant) is None
    pose = forward_kinematics(arm, t, variant)
    return pose.position, pose.rotation


FK_PATHS = ("batched kernel", "single path", "forward_kinematics_single", "complex batch",
            "segmented")


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("path", FK_PATHS)
def test_every_fk_path_matches_every_golden_row(shared_data, variant, path):
    t, tip, q_ref, *_ = _golden_table(shared_data, variant)
    position, rotation = _fk_by_path(path, variant, t)
    np.testing.assert_allclose(position, tip, atol=1e-10, rtol=0)
    np.testing.assert_allclose(kin.rotation_to_quaternion(rotation), q_ref, atol=1e-10, rtol=0)


@pytest.mark.parametrize("variant", VARIANTS)
def test_curve_parameters_match_every_golden_row(shared_data, variant):
    t, _, _, arc, phi_ref, theta_ref = _golden_table(shared_data, variant)
    for arm in (ARM, _segmented(ARM)):
        cp = curve_parameters(arm, t, variant)
        np.testing.assert_allclose(cp.arc_length, arc, atol=1e-11, rtol=0)
        np.testing.assert_allclose(cp.bending_angle, phi_ref, atol=1e-11, rtol=0)
        bent = phi_ref > 1e-9
        d = np.remainder(cp.plane_angle - theta_ref + np.pi, 2 * np.pi) - np.pi
        assert np.abs(d[bent]).max() < 1e-9
    # the kernel's own bending (the batched path's curve parameters)
    s, wx, wy = kin._kernel(ARM, variant).bending(t)
    np.testing.assert_allclose(s.T, arc, atol=1e-11, rtol=0)
    np.testing.assert_allclose(np.hypot(wx, wy).T, phi_ref, atol=1e-11, rtol=0)


@pytest.mark.parametrize("variant", VARIANTS)
def test_fk_paths_agree_near_straight(variant):
    """Bending angles from 1e-5 to 3e-3 rad, across the switch to the even series of
    sin x / x and (1 - cos x) / x^2 at x^2 = 1e-6: the single path's series, the batched
    kernel's and the segmented path's agree to rounding (the golden rows bend a section
    either not at all or far more, so they never reach the series)."""
    pattern = np.array([0.3, 0.0, 0.1, 0.0, 0.2, 0.05, 0.1, 0.0, 0.02])
    t = np.geomspace(0.05, 6.0, 40)[:, None] * pattern
    phi = curve_parameters(ARM, t, variant).bending_angle
    assert phi.min() < 5e-5 and phi.max() > 2e-3 and np.any((phi > 8e-4) & (phi < 1e-3))
    single = [kin._kernel(ARM, variant).single(row.tolist()) for row in t]
    p_single = np.array([p for p, _ in single])
    r_single = np.array([r for _, r in single])
    for pose in (forward_kinematics(ARM, t, variant),
                 forward_kinematics(_segmented(ARM), t, variant)):
        np.testing.assert_allclose(p_single, pose.position, atol=1e-12, rtol=0)  # 2.5e-14
        np.testing.assert_allclose(r_single, pose.rotation, atol=1e-12, rtol=0)


def test_golden_rows_tell_the_variants_apart(shared_data):
    """Each variant's rows fail the other variant's FK (so a path that computes the wrong
    coupling, e.g. an inverted ``consistent`` ratio, cannot pass by accident)."""
    t, tip, *_ = _golden_table(shared_data, "consistent")
    wrong = forward_kinematics(ARM, t, "paper").position
    assert np.abs(wrong - tip).max() > 1e-3


@pytest.mark.parametrize("variant", VARIANTS)
def test_zero_tension_hangs_straight_down(variant):
    pose = forward_kinematics(ARM, np.zeros(9), variant)
    assert pose.position[0].tolist() == [0.0, 0.0, -1.40]
    cp = curve_parameters(ARM, np.zeros(9), variant)
    assert np.all(cp.bending_angle == 0) and np.all(np.isfinite(cp.plane_angle))


def _tendon_azimuth(i: int, j: int) -> float:
    """Azimuth of tendon (i, j) (0-based) in the base frame of the straight arm."""
    return j * 2 * math.pi / 3 - float(np.sum(ARM.joint_offsets[: i + 1]))


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("k", range(9))
def test_pulling_one_tendon_moves_the_tip_toward_it(variant, k):
    t = np.zeros(9)
    t[k] = 40.0
    tip = forward_kinematics(ARM, t, variant).position[0]
    az = _tendon_azimuth(k // 3, k % 3)
    direction = np.array([math.cos(az), math.sin(az)])
    toward = tip[:2] @ direction
    sideways = abs(tip[0] * direction[1] - tip[1] * direction[0])
    assert toward > 1e-3
    assert sideways < 1e-9 + 1e-6 * toward
    cp = curve_parameters(ARM, t, variant)
    assert cp.bending_angle[0, k // 3] > 0
    assert abs(math.remainder(cp.plane_angle[0, k // 3] - (k % 3) * 2 * math.pi / 3,
                              2 * math.pi)) < 1e-12


@pytest.mark.parametrize("section", range(3))
def test_cyclic_permutation_rotates_the_bending_plane_by_120_degrees(section):
    t = np.zeros(9)
    t[3 * section:3 * section + 3] = [30.0, 12.0, 5.0]
    p = t.copy()
    p[3 * section:3 * section + 3] = np.roll(t[3 * section:3 * section + 3], 1)
    a, b = curve_parameters(ARM, t), curve_parameters(ARM, p)
    np.testing.assert_allclose(b.bending_angle, a.bending_angle, rtol=1e-12)
    for i in range(section + 1):
        d = b.plane_angle[0, i] - a.plane_angle[0, i] - 2 * math.pi / 3
        assert abs(math.remainder(d, 2 * math.pi)) < 1e-12


@pytest.mark.parametrize("variant", VARIANTS)
def test_equal_tensions_give_a_straight_compressed_arm(variant):
    t = np.full(9, 50.0)
    cp = curve_parameters(ARM, t, variant)
    assert np.all(np.isfinite(cp.bending_angle))
    assert np.allclose(cp.bending_angle, 0.0, atol=1e-15)
    through = np.array([450.0, 300.0, 150.0])
    expected = ARM.lengths - through / (3 * ARM.axial_stiffness)  # eq. (6), 3K
    np.testing.assert_allclose(cp.arc_length[0], expected, rtol=1e-14)
    pose = forward_kinematics(ARM, t, variant)
    np.testing.assert_allclose(pose.position[0], [0, 0, -expected.sum()], atol=1e-15)
    bb = backbone(ARM, t, variant)
    assert np.all(np.isfinite(bb.position)) and np.allclose(bb.position[..., :2], 0, atol=1e-15)


def test_distal_tension_bends_proximal_sections_fig5():
    for variant in VARIANTS:
        demo = coupling_demonstration(ARM, np.linspace(0, 40, 5), variant)
        phi = demo["bending_angle"]
        assert np.all(np.diff(phi[:, 2]) > 0)  # the tip section bends
        assert np.all(np.diff(phi[:, 1]) > 0)  # and, coupled, the mid section
        assert np.all(np.diff(phi[:, 0]) > 0)  # and the base
        # order of magnitude of Fig. 5: tip >> mid > base, each proximal plane at -beta
        assert phi[-1, 2] > 5 * phi[-1, 1] > 5 * phi[-1, 0] > 0
        assert 0.02 < phi[-1, 1] < 0.2
        assert demo["plane_angle"][-1, 1] == pytest.approx(-ARM.joint_offsets[2])
        assert demo["plane_angle"][-1, 0] == pytest.approx(-ARM.joint_offsets[2]
                                                           - ARM.joint_offsets[1])


def test_variants_agree_without_distal_tension_and_differ_with_it():
    rng = np.random.default_rng(3)
    t = rng.uniform(0, 150, (50, 9))
    t[:, 3:] = 0.0
    a = forward_kinematics(ARM, t, "paper").position
    b = forward_kinematics(ARM, t, "consistent").position
    np.testing.assert_allclose(a, b, atol=1e-15)
    t[:, 6:] = 20.0
    t[:, 6] = 40.0
    a = forward_kinematics(ARM, t, "paper").position
    b = forward_kinematics(ARM, t, "consistent").position
    assert np.min(np.linalg.norm(a - b, axis=1)) > 1e-4


@pytest.mark.parametrize("variant", VARIANTS)
def test_exact_jacobian_matches_central_differences(variant):
    rng = np.random.default_rng(7)
    for t in rng.uniform(0, 120, (5, 9)):
        J = jacobian(ARM, t, variant)
        Jc = central_difference_jacobian(ARM, t, variant=variant)
        np.testing.assert_allclose(J, Jc, atol=1e-9 * np.abs(J).max())
    J0 = jacobian(ARM, np.zeros(9), variant)  # straight arm: the series branch
    Jc0 = central_difference_jacobian(ARM, np.full(9, 1e-3), step=1e-4, variant=variant)
    assert np.all(np.isfinite(J0))
    np.testing.assert_allclose(J0, Jc0, atol=1e-6)


def test_orientation_jacobian_matches_finite_differences():
    t = np.random.default_rng(1).uniform(5, 80, 9)
    J = jacobian(ARM, t, orientation=True)
    from scipy.spatial.transform import Rotation

    R0 = forward_kinematics(ARM, t).rotation[0]
    h = 1e-4
    for k in range(9):
        e = np.zeros(9)
        e[k] = h
        Rp = forward_kinematics(ARM, t + e).rotation[0]
        Rm = forward_kinematics(ARM, t - e).rotation[0]
        w = (Rotation.from_matrix(Rp @ R0.T).as_rotvec()
             - Rotation.from_matrix(Rm @ R0.T).as_rotvec()) / (2 * h)
        np.testing.assert_allclose(J[3:, k], w, atol=1e-7)


def test_batch_equals_loop_and_backbone_ends_at_tip():
    rng = np.random.default_rng(11)
    T = rng.uniform(0, 200, (64, 9))
    batch = forward_kinematics(ARM, T)
    for k in range(0, 64, 7):
        one = forward_kinematics(ARM, T[k])
        np.testing.assert_allclose(batch.position[k], one.position[0], atol=1e-14)
        np.testing.assert_allclose(batch.rotation[k], one.rotation[0], atol=1e-14)
    bb = backbone(ARM, T, stations_per_section=10)
    assert bb.position.shape == (64, 31, 3)
    np.testing.assert_allclose(bb.position[:, -1], batch.position, atol=1e-14)
    np.testing.assert_allclose(bb.rotation[:, -1], batch.rotation, atol=1e-14)
    ends = section_end_frames(ARM, T)
    np.testing.assert_allclose(ends.position[:, 2], batch.position, atol=1e-14)
    # arc length between stations equals s_i / stations (constant curvature)
    cp = curve_parameters(ARM, T)
    np.testing.assert_allclose(bb.arc[:, -1], cp.arc_length.sum(axis=1), rtol=1e-14)


def test_segmented_section_with_equal_stiffness_is_the_plain_section():
    arm2 = ARM.replace(segment_fractions=(np.array([0.4, 0.6]), np.array([1.0]),
                                          np.array([1.0])),
                       segment_stiffness=(np.array([2.2, 2.2]), np.array([1.2]),
                                          np.array([0.12])))
    t = np.random.default_rng(2).uniform(0, 100, (20, 9))
    np.testing.assert_allclose(forward_kinematics(arm2, t).position,
                               forward_kinematics(ARM, t).position, atol=1e-14)
    stiff = ARM.replace(segment_fractions=(np.array([0.5, 0.5]), np.array([1.0]),
                                           np.array([1.0])),
                        segment_stiffness=(np.array([1.0, 4.0]), np.array([1.2]),
                                           np.array([0.12])))
    one = np.zeros(9)
    one[0] = 100.0
    bb = backbone(stiff, one, stations=[0.5, 1.0])
    # the soft first half bends four times as much as the stiff second half
    R_half = bb.rotation[0, 1]
    R_end = bb.rotation[0, 2]
    a1 = math.acos(np.clip(R_half[2, 2], -1, 1))
    a2 = math.acos(np.clip((R_half.T @ R_end)[2, 2], -1, 1))
    assert a1 == pytest.approx(4 * a2, rel=1e-9)


def test_tendon_lengths_shorten_the_pulled_tendon():
    t = np.zeros(9)
    t[4] = 60.0
    lengths = tendon_lengths(ARM, t)[0]
    unloaded = tendon_lengths(ARM, np.zeros(9))[0]
    np.testing.assert_allclose(unloaded, np.repeat(np.cumsum(ARM.lengths), 3))
    straight = tendon_lengths(ARM, [0, 0, 0, 20, 20, 20, 0, 0, 0])[0]  # same compression
    # phi_2 r_2 = (60 N * 3 mm * 0.45 m / 1.2) * 3 mm = 0.2 mm shorter; the others longer
    assert lengths[4] == pytest.approx(straight[4] - 60 * 0.003 * 0.44998 / 1.2 * 0.003, rel=1e-3)
    assert lengths[3] > straight[3] + 5e-5 and lengths[5] > straight[5] + 5e-5


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ([1.0] * 8, "expected 9 tensions, got 8"),
        ([1.0] * 8 + [float("nan")], "tension tendon_3_3 is not finite"),
        ([1.0] * 4 + [float("inf")] + [1.0] * 4, "tension tendon_2_2 is not finite"),
        ([1.0, -2.0] + [1.0] * 7, "tension tendon_1_2 is negative"),
        (np.zeros((2, 7)), "expected 9 tensions per row, got 7"),
        ([[1.0] * 9, [1.0] * 6 + [-0.5, 1.0, 1.0]],
         r"tension tendon_3_1 in row 1 is negative \(-0.5 N\)"),
        ([[1.0] * 9, [1.0] * 9, [1.0] * 2 + [float("nan")] + [1.0] * 6],
         "tension tendon_1_3 in row 2 is not finite"),
        (["a"] * 9, "tensions must be numbers"),
    ],
)
def test_invalid_tensions_are_rejected_clearly(bad, message):
    with pytest.raises(TensionError, match=message):
        forward_kinematics(ARM, bad)
    with pytest.raises(TensionError, match=message):
        backbone(ARM, bad)


tensions = st.lists(st.floats(0.0, 250.0, allow_nan=False), min_size=9, max_size=9)


@settings(max_examples=60, deadline=None)
@given(tensions, st.sampled_from(VARIANTS))
def test_property_finite_and_orthonormal(t, variant):
    bb = backbone(ARM, t, variant, stations_per_section=5)
    assert np.all(np.isfinite(bb.position)) and np.all(np.isfinite(bb.rotation))
    R = bb.rotation[0]
    np.testing.assert_allclose(R @ np.transpose(R, (0, 2, 1)), np.broadcast_to(np.eye(3),
                               R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(tensions, st.sampled_from(VARIANTS))
def test_property_120_degree_symmetry(t, variant):
    t = np.asarray(t)
    rolled = np.concatenate([np.roll(t[3 * i:3 * i + 3], 1) for i in range(3)])
    a = forward_kinematics(ARM, t, variant)
    b = forward_kinematics(ARM, rolled, variant)
    c, s = math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)
    Q = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(b.position[0], Q @ a.position[0], atol=1e-12)
    np.testing.assert_allclose(b.rotation[0], Q @ a.rotation[0] @ Q.T, atol=1e-12)
