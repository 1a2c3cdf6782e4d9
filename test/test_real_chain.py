"""``real-chain`` on an arm it has never seen, and what it may read.

A second displacement-driven arm, different from the v4 robot in every way the files
can say (two sections, other lengths, radii and stiffness, lying on its side in the
capture frame), is written as a user would from published geometry; its recordings are
simulated with the project's augmented model carrying a few concealed real-arm effects
(a servo play, zero offsets, a pre-bent section, off-nominal stiffness, springs and
registration), written in a third-party CSV layout of their own (ms, micrometres paid
out, mm) with a mapping in the documented format, a marker dropout the reader skips and
servo rows in the wrong unit that (D1) cannot solve.  The chain must finish, name what
it could not use, and predict ``val`` better than the nominal file does; the doctor
must never read ``val`` (a hugely perturbed ``val`` changes nothing it chose)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from tendon_arm_ros.diagnosis.doctor.noise import local_fit_noise_floor
from tendon_arm_ros.model import load_arm
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.model.displacement import displacements_for
from tendon_arm_ros.real_robot.chain import (
    default_fit,
    measure_noise_floor,
    pattern_family,
    run_chain,
    selection_mask,
)
from tendon_arm_ros.recordings.third_party import read_third_party

NOMINAL = {
    "arm": {"name": "second_arm", "variant": "consistent", "sections": [
        {"name": "base", "length": 0.09, "tendon_radius": 0.006, "axial_stiffness": 3.0e5,
         "bending_stiffness": 4.0e-3, "plane_offset": 0.0},
        {"name": "tip", "length": 0.07, "tendon_radius": 0.005, "axial_stiffness": 3.5e5,
         "bending_stiffness": 2.5e-3, "plane_offset": 0.4}]},
    "actuation": {"mode": "displacement", "series_stiffness": 5000.0, "pretension": 1.0},
    # lying on its side in the capture frame (the arm's -z along the frame's +x)
    "measurement": {"frame": "capture", "tip_marker_offset": 0.005,
                    "registration": {"translation": [0.0, 0.0, 0.0],
                                     "rotation": [0.0, -math.pi / 2, 0.0]}},
    "limits": {"tension_min": 0.0, "tension_max": 40.0, "arc_length_min_fraction": 0.5},
}
# what the real arm is: stiffer and softer sections, tighter springs, more pretension, a
# registration nobody measured, and three effects of real arms
TRUE_CHANGES = {"B": (1.4, 0.8), "k": 20000.0, "t0": 4.0,
                "translation": [0.31, -0.12, 0.05], "rotation": [0.03, -math.pi / 2 + 0.05, -0.02],
                "marker": 0.007}
TRUE_EFFECTS = {"servo_play": {"width": 2.0e-4},
                "zero_offset": {"offset": [1.5e-4, 0, -1.0e-4, 0, 1.2e-4, 0]},
                "rest_curvature": {"curvature": [[1.5, -0.8], [0.0, 0.0]]}}
NOISE = 2.0e-4  # m per coordinate
COLUMNS = [f"motor{c}_um" for c in "ABCDEF"]
# the file's motor order is its own: motor A..F are tendons 2_1, 1_1, 1_3, 2_3, 1_2, 2_2
ORDER = ["tendon_2_1", "tendon_1_1", "tendon_1_3", "tendon_2_3", "tendon_1_2", "tendon_2_2"]


def _true_arm(nominal_path: Path):
    c = TRUE_CHANGES
    data = yaml.safe_load(nominal_path.read_text())
    for sec, f in zip(data["arm"]["sections"], c["B"], strict=True):
        sec["bending_stiffness"] *= f
    data["actuation"].update(series_stiffness=c["k"], pretension=c["t0"])
    data["measurement"].update(tip_marker_offset=c["marker"],
                               registration={"translation": c["translation"],
                                             "rotation": c["rotation"]})
    p = nominal_path.with_name("truth.yaml")
    p.write_text(yaml.safe_dump(data))
    return load_arm(p)


def _patterns(arm, kind: str, rng: np.random.Generator):
    """(labels, tensions) of the patterns of one recording: a pull out and back (22
    samples each) in a bending plane, per section or both together."""
    n = 22
    ramp = np.sin(np.linspace(0.0, np.pi, n))
    labels, tens = [], []
    ang = np.arange(3) * 2 * np.pi / 3
    if kind == "train":
        plans = [(f"seg{s + 1}_dir{d}", {s: (d, 1.0)}) for s in range(2)
                 for d in (0, 60, 120, 180, 240, 300)]
        plans += [(f"pull{j}", {j // 3: (np.degrees(ang[j % 3]), 0.7)}) for j in range(6)]
    else:
        plans = [(f"both_same_dir{d}", {0: (d, 0.8), 1: (d, 0.8)}) for d in (30, 150, 270)]
        plans += [(f"both_opp_dir{d}", {0: (d, 0.8), 1: (d + 180, 0.8)}) for d in (90, 210, 330)]
    for label, secs in plans:
        t = np.full((n, 6), 1.0)
        for s, (deg, amp) in secs.items():
            pull = np.maximum(np.cos(np.radians(deg) - ang), 0.0) * 12.0 * amp
            t[:, 3 * s:3 * s + 3] += ramp[:, None] * pull[None, :]
        t += rng.normal(0.0, 0.05, t.shape).clip(-0.9, 0.9)
        labels += [label] * n
        tens.append(t)
    return labels, np.vstack(tens)


def _write_recording(path: Path, arm_nominal, truth, kind: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    labels, t = _patterns(arm_nominal, kind, rng)
    q = displacements_for(arm_nominal, t)  # the servo commands a user's planner sends
    time = 1000.0 * (np.arange(q.shape[0]) * 0.5 + 10.0)  # ms
    model = AugmentedModel(truth, TRUE_EFFECTS)
    tip = model.markers(q, np.array([[2, 1.0]]), time=time / 1000.0)[:, 0]
    tip = tip + rng.normal(0.0, NOISE, tip.shape)
    idx = [ORDER.index(j) for j in arm_nominal.joint_names]
    lines = ["t_ms,label," + ",".join(COLUMNS) + ",X_mm,Y_mm,Z_mm"]
    for k in range(q.shape[0]):
        motors = np.empty(6)
        motors[idx] = -1e6 * q[k]  # the file's + is paid out, in micrometres
        cells = [f"{time[k]:.1f}", labels[k], *(f"{v:.3f}" for v in motors),
                 *(f"{1e3 * v:.4f}" for v in tip[k])]
        if kind == "train" and k == 40:
            cells[3] = ""  # a dropped servo reading: the reader skips the row
        if k in (70, q.shape[0] - 12):
            cells[2 + 1] = f"{-1e6 * 0.3:.1f}"  # a servo in the wrong unit: (D1) fails
        if kind == "val" and k == 100:
            cells[-3:] = ["", "", ""]  # the marker not seen
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")


MAPPING = {
    "source": "a simulated second arm (test/test_real_chain.py)",
    "time": {"column": "t_ms", "unit": "ms"},
    "group": {"column": "label"},
    "displacement": {"unit": "um", "sign": -1,
                     "columns": {j: COLUMNS[ORDER.index(j)] for j in ORDER}},
    "markers": [{"station": [2, 1.0], "columns": ["X_mm", "Y_mm", "Z_mm"], "unit": "mm"}],
    "frame": "capture",
}
# the suite's budget on a loaded 2-core host: the effects concealed here and two others
# (the chain's default list is longer), fitted on 100 rows
FAST = {"max_fit_samples": 100, "max_effects": 2,
        "candidates": ["servo_play", "zero_offset", "rest_curvature", "time_offset",
                       "stiffness"]}


@pytest.fixture(scope="module")
def second_arm(tmp_path_factory):
    d = tmp_path_factory.mktemp("second_arm")
    nominal_path = d / "arm.yaml"
    nominal_path.write_text(yaml.safe_dump(NOMINAL))
    nominal = load_arm(nominal_path)
    truth = _true_arm(nominal_path)
    _write_recording(d / "train.csv", nominal, truth, "train", 1)
    _write_recording(d / "val.csv", nominal, truth, "val", 2)
    (d / "map.yaml").write_text(yaml.safe_dump(MAPPING))
    report = run_chain(d / "train.csv", d / "val.csv", d / "map.yaml", nominal_path, d / "out",
                       max_fit_samples=200, doctor_options=FAST, figures=False)
    return d, report


@pytest.mark.timeout(1500)  # builds the fixture: the whole chain on a loaded machine
def test_the_mapping_reads_a_two_section_arm(second_arm):
    d, _ = second_arm
    rec = read_third_party(d / "train.csv", d / "map.yaml")
    assert rec.displacements.shape[1] == 6 and rec.tensions.shape[1] == 6
    assert rec.skipped.total == 1  # the dropped servo reading


@pytest.mark.timeout(1500)
def test_the_chain_finishes_on_an_arm_it_has_never_seen(second_arm):
    d, report = second_arm
    rows = {r["model"]: r["val_rmse_offset_free_mm"] for r in report.rows}
    nominal, calibrated, doctor = (rows["nominal arm file"], rows["after calibration"],
                                   rows["after the doctor"])
    # what it could not use is said: the reader's skipped row, the unsolvable servo rows
    train, val = report.samples["train"], report.samples["val"]
    assert train["skipped_reading"] == 1
    assert len(train["not_used"]) == 2 and len(val["not_used"]) == 2
    assert all("row" in u and "reason" in u for u in train["not_used"] + val["not_used"])
    assert val["used"] == val["read"] - 2
    assert report.calibration["fit"] == default_fit(2)
    # it predicts val better than the arm file it was given, and the doctor does not lose
    # what calibration gained
    assert calibrated < 0.6 * nominal
    assert doctor <= calibrated * 1.02
    assert report.noise_floor["measured_on"] == "train"
    assert report.selection["val_seen_by_doctor"] is False
    assert (d / "out" / "report.json").is_file() and (d / "out" / "diagnosed_arm.yaml").is_file()
    # the chosen effects are refitted on every train pattern (the doctor fitted them on
    # 100 rows of two folds): the exported arm carries the refit, not the fold fit
    refit = report.diagnosis["refit"]
    assert report.diagnosis["final_model"]["effects"] and not refit["failed"]
    # every k-th training sample, at most the chain's 200 (max_fit_samples)
    assert refit["rows"] == len(range(0, train["used"], math.ceil(train["used"] / 200))) > 100
    exported = load_arm(d / "out" / "diagnosed_arm.yaml").effects
    assert set(exported) == set(report.diagnosis["final_model"]["effects"])
    assert exported != report.diagnosis["final_model"]["effects"]
    assert math.isfinite(refit["val_rmse_fitted_on_folds_mm"])
    print(f"second arm: val nominal {nominal:.2f} / calibrated {calibrated:.2f} / doctor "
          f"{doctor:.2f} mm; verdict {report.diagnosis['verdict']}; noise floor "
          f"{1e3 * report.noise_floor['floor_m']:.3f} mm (true {1e3 * NOISE * math.sqrt(3):.3f})")


@pytest.mark.timeout(1500)  # the whole chain again
def test_the_doctor_never_sees_val(second_arm):
    """A val with every marker moved by centimetres at random changes neither the
    calibration nor anything the doctor chose; only the final scores move."""
    d, report = second_arm
    lines = (d / "val.csv").read_text().splitlines()
    rng = np.random.default_rng(5)
    out = [lines[0]]
    for ln in lines[1:]:
        cells = ln.split(",")
        for c in (-3, -2, -1):
            if cells[c]:
                cells[c] = f"{float(cells[c]) + rng.normal(0.0, 40.0):.4f}"
        out.append(",".join(cells))
    bad = d / "val_perturbed.csv"
    bad.write_text("\n".join(out) + "\n")
    other = run_chain(d / "train.csv", bad, d / "map.yaml", d / "arm.yaml", d / "out2",
                      max_fit_samples=200, doctor_options=FAST, figures=False)
    assert other.calibration["parameters"] == report.calibration["parameters"]
    assert other.diagnosis["verdict"] == report.diagnosis["verdict"]
    assert other.diagnosis["final_model"]["effects"] == report.diagnosis["final_model"]["effects"]
    assert other.noise_floor["floor_m"] == report.noise_floor["floor_m"]
    assert other.diagnosis["refit"]["parameters"] == report.diagnosis["refit"]["parameters"]
    assert [f["heldout_rms_m"] for f in other.diagnosis["findings"]] == \
        [f["heldout_rms_m"] for f in report.diagnosis["findings"]]
    assert other.rows[-1]["val_rmse_offset_free_mm"] > 5 * report.rows[-1][
        "val_rmse_offset_free_mm"]


def test_the_noise_floor_is_the_scatter_about_a_local_quadratic():
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 20.0, 1200)
    smooth = 0.01 * np.stack([np.sin(t), np.cos(0.7 * t), 0.02 * t ** 2], axis=1)
    groups = np.repeat(np.arange(40), 30)
    smooth[groups % 2 == 1] += 0.02  # a jump between patterns is not noise
    for sigma in (1e-4, 4e-4):
        est = local_fit_noise_floor(smooth + rng.normal(0.0, sigma, smooth.shape), groups)
        assert est.floor_m == pytest.approx(sigma * math.sqrt(3.0), rel=0.08)
        assert est.second_differences_m == pytest.approx(sigma * math.sqrt(3.0), rel=0.15)
        assert "quadratic" in est.method and est.windows == 40 * 26
    assert local_fit_noise_floor(smooth[:20], groups[:20]) is None


def test_the_v4_noise_floor_is_measured_from_train(shared_data):
    d = shared_data / "real" / "opencr_mujoco_v4"
    mapping = Path(__file__).resolve().parents[1] / "config" / "robots" / \
        "opencr_v4_mapping.yaml"
    train = read_third_party(d / "tdcr_sysid_20260511-183002_train.csv", mapping)
    arm = load_arm(Path(__file__).resolve().parents[1] / "config" / "robots" / "opencr_v4.yaml")
    from tendon_arm_ros.real_robot.chain import center_registration

    est = measure_noise_floor(center_registration(arm, train), train)
    # the nominal model's residual is smooth along a pattern too: the capture's noise is
    # a few tenths of a millimetre, not the 0.5 mm assumed before
    assert 1.5e-4 < est.floor_m < 4.0e-4
    mask = selection_mask(train)
    groups = train.pose_groups()
    assert not set(groups[mask]) & set(groups[~mask])  # no pattern on both sides
    assert 0.2 < mask.mean() < 0.5


def test_pattern_families():
    assert pattern_family("rep1_all3_same_dir60") == "all3_same"
    assert pattern_family("rep2_seg1_circle") == "seg1_circle"
    assert pattern_family("both_opp_dir210") == "both_opp"
    assert pattern_family("pull3") == "pull3"  # no separator: a family of its own


def test_a_refit_that_fails_leaves_the_doctors_fit_and_says_why(shared_data, monkeypatch):
    from types import SimpleNamespace

    from tendon_arm_ros.diagnosis.doctor.fit_result import Fit
    from tendon_arm_ros.diagnosis.doctor.fitting import EffectFitter
    from tendon_arm_ros.real_robot.chain import center_registration, in_base_frame, refit_on_train

    d = shared_data / "real" / "opencr_mujoco_v4"
    repo = Path(__file__).resolve().parents[1]
    train = read_third_party(d / "tdcr_sysid_20260511-183002_train.csv",
                             repo / "config" / "robots" / "opencr_v4_mapping.yaml")
    train = train.select(np.arange(0, 200))
    arm = load_arm(repo / "config" / "robots" / "opencr_v4.yaml")
    base, rec = in_base_frame(center_registration(arm, train), train)
    block = {"servo_play": {"width": 1e-4}}
    doctor = SimpleNamespace(chosen_fit_=Fit(("servo_play",), block=block, x=np.array([1e-4])),
                             settings=SimpleNamespace(loss="linear", arm_tolerance=0.05),
                             dead_band_=0.0)
    nothing = SimpleNamespace(chosen_fit_=None, settings=doctor.settings, dead_band_=0.0)
    assert refit_on_train(nothing, base, rec, 3e-4) == ({}, {})

    def broken(*args, **kwargs):
        raise ValueError("a bound crossed")

    monkeypatch.setattr(EffectFitter, "fit", broken)
    effects, info = refit_on_train(doctor, base, rec, 3e-4)
    assert effects == block
    assert info["failed"] and "ValueError: a bound crossed" in info["error"]
