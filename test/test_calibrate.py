"""Calibration: parameter recovery with honest intervals, the Section V two-segment result,
identifiability warnings, robust loss and the ``tendon-arm calibrate`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tendon_arm_ros.calibration.arm_fit import (
    CalibrationError,
    Calibrator,
    apply_values,
    parse_fit_spec,
    split_sections,
)
from tendon_arm_ros.cli import main as cli_main
from tendon_arm_ros.model.arm_file import default_arm, load_arm
from tendon_arm_ros.model.constant_curvature import ConstantCurvatureModel
from tendon_arm_ros.model.factory import load_model
from tendon_arm_ros.recordings import Recording, write_csv
from tendon_arm_ros.recordings.excitation_schedule import ScheduleOptions, build_schedule

STATIONS = np.array([[1, 0.5], [1, 1.0], [2, 0.5], [2, 1.0], [3, 0.5], [3, 1.0]])
ARM = load_arm()


def schedule_tensions(arm, n_poses: int, seed: int, repeats: int = 3):
    """Poses from the excitation schedule (its combined part plus sweeps), each sampled
    ``repeats`` times; returns tensions (T, 9) and pose ids (T,)."""
    sched = build_schedule(arm, ScheduleOptions(steps=2, sweep_angles=6, combined=n_poses,
                                                cycles=1, seed=seed,
                                                parts=("plane_sweep", "combined")))
    poses = np.array([p.tensions for p in sched.poses])
    ids = np.repeat(np.arange(len(poses)), repeats)
    return poses[ids], ids


def simulate(truth_arm, tensions, ids, stations=STATIONS, noise=1e-3, seed=0, source="sim"):
    rng = np.random.default_rng(seed)
    markers = ConstantCurvatureModel(truth_arm).markers(tensions, stations)
    markers = markers + rng.normal(0.0, noise, markers.shape)
    return Recording(time=np.arange(len(tensions)) * 0.02, tensions=tensions,
                     marker_stations=stations, markers=markers, source=source, segment=ids)


def perturbed(arm, rng):
    B = arm.bending_stiffness * rng.uniform(0.7, 1.3, arm.n_sections)
    off = rng.uniform(-0.15, 0.15, arm.n_sections)
    return arm.replace(bending_stiffness=B, plane_offsets=off,
                       segment_stiffness=tuple(np.array([b]) for b in B))


def test_fit_spec_parsing():
    assert parse_fit_spec("B,plane_offset3", 3) == [("B", 1), ("B", 2), ("B", 3),
                                                      ("plane_offset", 3)]
    with pytest.raises(CalibrationError, match="unknown parameter 'stifness'"):
        parse_fit_spec("stifness", 3)
    # the series springs exist only on displacement-driven arms
    with pytest.raises(CalibrationError, match="driven by tension"):
        Calibrator(default_arm(), "stiffness")
    with pytest.raises(CalibrationError, match="section 4 does not exist"):
        parse_fit_spec("B4", 3)
    with pytest.raises(CalibrationError, match="expected SECTION:K"):
        Calibrator(ARM, "B", segments="1-2")


def test_split_keeps_the_shape_until_fitted():
    split = split_sections(ARM, {1: 2})
    t = np.random.default_rng(0).uniform(0, 100, (20, 9))
    np.testing.assert_allclose(ConstantCurvatureModel(split).markers(t, STATIONS),
                               ConstantCurvatureModel(ARM).markers(t, STATIONS), atol=1e-12)


def test_recovery_rate_of_b_and_plane_offsets():
    """Over seeded trials, the true B and plane offsets fall inside the reported 95 %
    Jacobian intervals at about the nominal rate (and the fit reaches the noise floor)."""
    inside, total, rms = 0, 0, []
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        truth = perturbed(ARM, rng)
        t, ids = schedule_tensions(ARM, 10, seed)
        rec = simulate(truth, t, ids, seed=seed)
        res = Calibrator(ARM, "B,plane_offset", n_folds=0).fit(rec).result_
        for p in res.parameters:
            true = (truth.bending_stiffness if p.kind == "B" else truth.plane_offsets)[
                p.section - 1]
            inside += p.contains(true)
            total += 1
        rms.append(res.train_rms)
    rate = inside / total
    print(f"\nJacobian 95 % interval coverage of true B and plane offsets: {inside}/{total} "
          f"= {rate:.0%}; train RMS {np.mean(rms) * 1e3:.3f} mm (noise floor "
          f"{np.sqrt(3) * 1e3 * 1e-3:.3f} mm)")
    assert rate >= 0.8
    assert np.mean(rms) == pytest.approx(np.sqrt(3) * 1e-3, rel=0.05)


def test_bootstrap_over_pose_groups_covers_truth_and_heldout_error():
    rng = np.random.default_rng(7)
    truth = perturbed(ARM, rng)
    K3 = ARM.axial_stiffness * np.array([1.0, 1.0, 1.25])
    truth = truth.replace(axial_stiffness=K3)
    t, ids = schedule_tensions(ARM, 14, 3)
    rec = simulate(truth, t, ids, seed=3)
    cal = Calibrator(ARM, "B,K3,plane_offset", n_bootstrap=20, n_folds=3).fit(rec)
    res = cal.result_
    hits = 0
    for p in res.parameters:
        true = {"B": truth.bending_stiffness, "K": truth.axial_stiffness,
                "plane_offset": truth.plane_offsets}[p.kind][p.section - 1]
        assert p.ci95_bootstrap is not None and p.ci95_bootstrap[0] < p.ci95_bootstrap[1]
        hits += p.contains(true, "bootstrap")
        assert abs(p.value - true) < 5 * p.std_error + 1e-12
    assert hits >= len(res.parameters) - 1
    assert res.heldout_folds == 3
    assert res.heldout_rms < 0.3 * res.heldout_rms_before
    assert res.heldout_rms == pytest.approx(res.train_rms, rel=0.2)
    pred = cal.predict(rec.tensions[:3])
    np.testing.assert_allclose(pred, ConstantCurvatureModel(res.arm).markers(rec.tensions[:3],
                                                                             STATIONS))


def test_two_segment_base_beats_one_on_heldout_poses():
    """Section V: shapes from a base with non-uniform stiffness (soft proximal half)."""
    stations = np.array([[1, 0.25], [1, 0.5], [1, 0.75], [1, 1.0], [2, 1.0], [3, 1.0]])
    truth = ARM.replace(segment_fractions=(np.array([0.5, 0.5]), *ARM.segment_fractions[1:]),
                        segment_stiffness=(np.array([1.1, 4.4]), *ARM.segment_stiffness[1:]))
    t, ids = schedule_tensions(ARM, 16, 5)
    rec = simulate(truth, t, ids, stations=stations, noise=0.3e-3, seed=5)
    one = Calibrator(ARM, "B", n_folds=5).fit(rec).result_
    two = Calibrator(ARM, "B", segments={1: 2}, n_folds=5).fit(rec).result_
    print(f"\nheld-out RMS: one base segment {one.heldout_rms * 1e3:.3f} mm, "
          f"two {two.heldout_rms * 1e3:.3f} mm")
    assert two.heldout_rms < 0.6 * one.heldout_rms
    b11, b12 = two.parameter("B1.1"), two.parameter("B1.2")
    assert b11.contains(1.1) and b12.contains(4.4)
    assert two.arm.segment_fractions[0].tolist() == [0.5, 0.5]


def test_identifiability_warning_for_radius_and_b():
    """When only the base's own tendons are pulled, only r1/B1 enters the shape: fitting
    both must say they cannot be separated.  (Loading distal tendons separates them: the
    distal moment reaches the base without r1, eqs. (12)-(14).)"""
    sched = build_schedule(ARM, ScheduleOptions(steps=3, cycles=1, parts=("tendon_steps",)))
    poses = np.array([p.tensions for p in sched.poses if p.label.startswith("tendon_1_")])
    ids = np.arange(len(poses))
    res = Calibrator(ARM, "B1,radius1", n_folds=3).fit(simulate(ARM, poses, ids)).result_
    text = " ".join(res.warnings)
    assert "B1 and radius1 are not separable" in text, res.warnings
    assert abs(res.correlation[0, 1]) > 0.95
    t, ids = schedule_tensions(ARM, 8, 1)
    rec = simulate(ARM, t, ids)
    both = Calibrator(ARM, "B1,radius1", n_folds=0).fit(rec).result_
    assert not any("not separable" in w for w in both.warnings)
    # A common scale of every r and every B never changes a shape (each bending vector is
    # a moment, so phi = b / B is invariant): one warning names the whole cluster.
    scale = Calibrator(ARM, "B,radius", n_folds=0).fit(rec).result_
    clusters = [w for w in scale.warnings if "not separable" in w]
    assert len(clusters) == 1
    assert clusters[0].startswith("B1, B2, B3, radius1, radius2 and radius3 are not separable")


def test_robust_loss_resists_outliers():
    rng = np.random.default_rng(11)
    truth = perturbed(ARM, rng)
    t, ids = schedule_tensions(ARM, 10, 2)
    rec = simulate(truth, t, ids, seed=2)
    bad = rng.choice(rec.n_samples, rec.n_samples // 12, replace=False)
    rec.markers[bad, -1] += 0.05  # a mis-labelled tip marker now and then
    plain = Calibrator(ARM, "B,plane_offset", n_folds=0).fit(rec).result_
    robust = Calibrator(ARM, "B,plane_offset", loss="soft_l1", f_scale=0.003,
                        n_folds=0).fit(rec).result_

    def b_errors(res):
        return np.abs([p.value / truth.bending_stiffness[p.section - 1] - 1
                       for p in res.parameters if p.kind == "B"])

    assert b_errors(robust).max() < 0.3 * b_errors(plain).max()
    assert b_errors(robust).max() < 0.01


def test_apply_values_rejects_nothing_silently():
    spec = Calibrator(ARM, "B1").specs_
    with pytest.raises(ValueError, match="bending_stiffness"):
        apply_values(ARM, spec, np.array([-1.0]))
    rec = simulate(ARM, np.ones((1, 9)), np.zeros(1, int), stations=np.array([[3, 1.0]]))
    with pytest.raises(CalibrationError, match="cannot determine"):
        Calibrator(ARM, "B,plane_offset").fit(rec)


def test_calibrate_command_writes_loadable_arm_and_json(tmp_path, capsys):
    rng = np.random.default_rng(21)
    truth = perturbed(ARM, rng)
    t, ids = schedule_tensions(ARM, 8, 4)
    write_csv(simulate(truth, t, ids, seed=4), tmp_path / "rec.csv")
    out_arm, out_json = tmp_path / "fitted.yaml", tmp_path / "cal.json"
    code = cli_main(["calibrate", str(tmp_path / "rec.csv"), "--fit", "B,plane_offset",
                     "--segments", "3:2", "--bootstrap", "2", "--folds", "2",
                     "--out-arm", str(out_arm), "--json", str(out_json)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "B3.2" in printed and "held-out" in printed
    summary = json.loads(out_json.read_text())
    fitted = load_model(out_arm)  # what the fk node does with its arm_file parameter
    assert len(fitted.arm.segment_fractions[2]) == 2
    b31 = next(p for p in summary["parameters"] if p["name"] == "B3.1")
    assert fitted.arm.segment_stiffness[2][0] == pytest.approx(b31["value"], rel=1e-12)
    assert summary["heldout_folds"] == 2 and summary["n_bootstrap"] == 2
    assert cli_main(["calibrate", str(tmp_path / "rec.csv"), "--fit", "Q"]) == 2
    assert "unknown parameter 'Q'" in capsys.readouterr().err


def test_two_segment_base_on_cosserat_shapes_with_an_ei_taper():
    """The same, with shapes from the physics simulator (a Cosserat rod whose base EI rises
    linearly from 0.5x to 2x along the section, no other effect) and the consistent variant,
    which is that rod's constant-EI limit: splitting the base generalises better."""
    from tendon_arm_ros.model.arm_file import params_from_dict
    from tendon_arm_ros.physics.solver import solve_many

    arm = ARM.with_variant("consistent")
    d = arm.to_dict()
    d["physics"] = {"ei_profile": [[0.5, 2.0], [1.0, 1.0], [1.0, 1.0]]}
    rod = params_from_dict(d, "ei-taper")
    stations = np.array([[1, 0.25], [1, 0.5], [1, 0.75], [1, 1.0], [2, 1.0], [3, 1.0]])
    t, ids = schedule_tensions(arm, 16, 6, repeats=2)
    shapes = solve_many(rod, t)
    assert all(s.converged for s in shapes)
    rng = np.random.default_rng(6)
    markers = np.array([s.markers(stations) for s in shapes])
    markers += rng.normal(0, 0.3e-3, markers.shape)
    rec = Recording(time=np.arange(len(t)) * 0.02, tensions=t, marker_stations=stations,
                    markers=markers, source="cosserat", segment=ids)
    one = Calibrator(arm, "B", n_folds=5).fit(rec).result_
    two = Calibrator(arm, "B", segments={1: 2}, n_folds=5).fit(rec).result_
    print(f"\nCosserat EI taper, held-out RMS: one base segment {one.heldout_rms * 1e3:.3f} mm, "
          f"two {two.heldout_rms * 1e3:.3f} mm")
    assert two.heldout_rms < 0.7 * one.heldout_rms
    # The proximal segment comes out softer than the distal one, as the taper says.
    assert two.parameter("B1.1").value < two.parameter("B1.2").value
