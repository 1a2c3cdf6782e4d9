"""The Doctor: verdicts, recovered parameters, the JSON schema, export, bad input,
and the concealment (the doctor's code path never reaches the prover)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_doctor_data import STATIONS, nominal_arm, recording_with, schedule_tensions

from tendon_arm_ros.calibration.uncertainty import Z95
from tendon_arm_ros.cli import main
from tendon_arm_ros.diagnosis.doctor import (
    DiagnosisError,
    Doctor,
    EffectFitter,
    FittingProblem,
    estimate_noise_floor,
)
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.model.effects import effect
from tendon_arm_ros.model.effects.gravity import gravity_angles
from tendon_arm_ros.model.factory import load_model
from tendon_arm_ros.recordings import Recording, write_csv

FAST = ["gravity", "tip_load", "stiffness", "load_cell_bias", "friction"]
GRAVITY = {"gravity": {"vector": [3.0, -1.0, -9.2], "linear_density": [0.03, 0.02, 0.012]}}


@pytest.fixture(scope="module")
def gravity_doctor():
    rec = recording_with(GRAVITY, seed=1)
    return Doctor(FAST).fit(rec, nominal_arm())


def test_gravity_is_found_with_its_parameters_inside_the_intervals(gravity_doctor):
    d = gravity_doctor.diagnosis_
    assert d.verdict == "gravity"
    chosen = next(f for f in d.findings if f.accepted)
    tilt, azimuth = gravity_angles(np.array([3.0, -1.0, -9.2]))
    truth = {"linear_density_1": 0.03, "linear_density_2": 0.02, "linear_density_3": 0.012,
             "tilt_deg": tilt, "azimuth_deg": azimuth}
    # the direction as angles: the report carries the gravity effect's own reading of its
    # fit, and reading it again changes nothing
    intervals = chosen.intervals
    assert effect("gravity").readable(chosen.parameters, intervals, None, Z95) == \
        (chosen.parameters, intervals)
    for name, value in truth.items():
        lo, hi = intervals[name]
        assert lo <= value <= hi, (name, value, lo, hi)
    assert d.final_model["heldout_rms_m"] < 0.2 * d.baseline["heldout_rms_m"]
    assert "self-weight" in d.statement and "mm ->" in d.statement
    assert "common world offset" in " ".join(d.location["sentences"])


def test_json_schema(gravity_doctor, tmp_path):
    d = json.loads(json.dumps(gravity_doctor.diagnosis_.to_dict()))
    assert {"verdict", "findings", "baseline", "final_model", "location"} <= set(d)
    for f in d["findings"]:
        assert set(f) == {"effect", "parameters", "intervals", "train_rms_m", "heldout_rms_m",
                          "delta_ic", "accepted", "reason"}
        assert set(f["parameters"]) == set(f["intervals"])
        assert isinstance(f["accepted"], bool) and f["reason"]
    assert set(d["baseline"]) == {"train_rms_m", "heldout_rms_m", "per_section_rms_m"}
    assert set(d["baseline"]["per_section_rms_m"]) == {"1", "2", "3"}
    assert set(d["final_model"]) == {"effects", "heldout_rms_m", "file", "calibration"}
    assert sum(f["accepted"] for f in d["findings"]) == 1
    assert d["final_model"]["effects"].keys() == {"gravity"}


def test_export_is_a_model_file_the_fk_node_loads(gravity_doctor, tmp_path):
    path = gravity_doctor.export(tmp_path / "fitted.yaml")
    assert gravity_doctor.diagnosis_.final_model["file"] == str(path)
    model = load_model(path)
    assert isinstance(model, AugmentedModel)
    rec = gravity_doctor.recording_
    np.testing.assert_allclose(model.markers(rec.tensions, STATIONS),
                               gravity_doctor.predict(rec.tensions, STATIONS), atol=1e-9)


def test_the_final_fit_calibrates_the_arm_files_stiffness_within_its_tolerance(tmp_path):
    """The arm that recorded has B 0.4 % off the file's (inside the 0.5 % tolerance): the
    final fit moves B toward the truth, the densities stay inside their intervals, and the
    exported file carries the calibrated B."""
    scale = np.array([1.004, 0.996, 1.003])
    nominal = nominal_arm()
    true_arm = nominal.replace(
        bending_stiffness=nominal.bending_stiffness * scale,
        segment_stiffness=tuple(b * k for b, k in zip(nominal.segment_stiffness, scale,
                                                      strict=True)))
    t, seg = schedule_tensions()
    rng = np.random.default_rng(11)
    markers = AugmentedModel(true_arm, GRAVITY).markers(t, STATIONS) \
        + rng.normal(0.0, 3e-4, (t.shape[0], 4, 3))
    rec = Recording(time=np.arange(t.shape[0]) * 0.25, tensions=t, marker_stations=STATIONS,
                    markers=markers, segment=seg, source="synthetic.csv")
    doc = Doctor(FAST).fit(rec, nominal)
    d = doc.diagnosis_
    assert d.verdict == "gravity"
    calibration = d.final_model["calibration"]
    assert calibration is not None, d.statement
    fitted = np.asarray(calibration["bending_stiffness_scale"])
    assert np.all(np.sign(fitted - 1.0) == np.sign(scale - 1.0)), fitted  # toward the truth
    assert np.sqrt(np.mean((fitted - scale) ** 2)) < 0.6 * np.sqrt(np.mean((1.0 - scale) ** 2)), \
        fitted
    assert "calibrated the arm file's B" in d.statement
    chosen = next(f for f in d.findings if f.accepted)
    for k, value in enumerate(GRAVITY["gravity"]["linear_density"], start=1):
        lo, hi = chosen.intervals[f"linear_density_{k}"]
        assert lo <= value <= hi, (k, value, lo, hi)
    # the calibrated fit is a new value: the search's fit of gravity is as it was
    searched = doc.registry_.fit(doc.registry_.find(["gravity"]))
    assert searched.calibration is None and searched.arm is None
    assert not np.array_equal(searched.x, doc.chosen_fit_.x)
    assert doc.chosen_fit_.arm is doc.final_arm_
    exported = load_arm(doc.export(tmp_path / "fitted.yaml"))
    np.testing.assert_allclose(exported.bending_stiffness / nominal.bending_stiffness, fitted,
                               rtol=1e-9)


def test_null_recording_gives_none():
    rec = recording_with({}, seed=2)
    doc = Doctor(FAST).fit(rec, nominal_arm())
    assert doc.diagnosis_.verdict == "none"
    assert doc.diagnosis_.final_model["effects"] == {}
    assert all(not f.accepted for f in doc.diagnosis_.findings)
    assert "none" in doc.diagnosis_.statement


def test_noise_floor_is_measured_from_repeated_samples():
    rec = recording_with({}, noise=4e-4, seed=3)
    assert estimate_noise_floor(rec) == pytest.approx(4e-4 * np.sqrt(3), rel=0.1)


def test_two_effects_by_forward_selection():
    effects = {"plane_offset": {"offset": [0.0, 0.1, 0.0]},
               "stiffness": {"scale": [1.0, 0.85, 1.0]}}
    rec = recording_with(effects, seed=4)
    doc = Doctor(["plane_offset", "stiffness", "load_cell_gain"]).fit(rec, nominal_arm())
    assert sorted(doc.diagnosis_.verdict) == ["plane_offset", "stiffness"]
    assert set(doc.diagnosis_.final_model["effects"]) == {"plane_offset", "stiffness"}


def test_cli_diagnose_json_export_and_report(tmp_path, capsys):
    rec = recording_with({"stiffness": {"scale": [1.0, 1.1, 0.9]}}, seed=5)
    csv = write_csv(rec, tmp_path / "rec.csv")
    arm_path = tmp_path / "arm.yaml"
    nominal_arm().save(arm_path)
    out = tmp_path / "fitted.yaml"
    code = main(["diagnose", str(csv), "--arm", str(arm_path), "--json", "--export", str(out),
                 "--effects", "stiffness,routing_radius", "--report", str(tmp_path / "rep")])
    assert code == 0
    d = json.loads(capsys.readouterr().out)
    assert d["verdict"] == "stiffness"
    assert d["final_model"]["file"] == str(out)
    assert isinstance(load_model(out), AugmentedModel)
    html = (tmp_path / "rep" / "diagnosis.html").read_text()
    assert "stiffness" in html and "data:image/png;base64," in html
    assert (tmp_path / "rep" / "diagnosis_residual_map.png").stat().st_size > 1000


def test_bad_inputs_give_clear_errors(tmp_path, capsys):
    arm_path = tmp_path / "arm.yaml"
    nominal_arm().save(arm_path)
    rec = recording_with({}, seed=6)
    good = write_csv(rec, tmp_path / "good.csv")
    broken = tmp_path / "broken.csv"
    lines = good.read_text().splitlines()
    broken.write_text("\n".join([*lines[:5], lines[5].replace(",", ",x", 1), *lines[6:]]))
    assert main(["diagnose", str(broken), "--arm", str(arm_path)]) == 2
    err = capsys.readouterr().err
    assert "broken.csv" in err and "error" in err
    bad_arm = tmp_path / "bad_arm.yaml"
    bad_arm.write_text(arm_path.read_text().replace("bending_stiffness: 2.2",
                                                    "bending_stiffness: -2.2"))
    assert main(["diagnose", str(good), "--arm", str(bad_arm)]) == 2
    assert "bending_stiffness" in capsys.readouterr().err
    assert main(["diagnose", str(tmp_path / "missing.csv"), "--arm", str(arm_path)]) == 2
    assert "missing.csv" in capsys.readouterr().err
    assert main(["diagnose", str(good), "--arm", str(arm_path), "--effects", "wind"]) == 2
    assert "unknown effect 'wind'" in capsys.readouterr().err
    assert main(["diagnose", str(good), "--arm", str(arm_path), "--arm-tolerance", "-0.1"]) == 2
    assert "arm_tolerance must be a relative uncertainty" in capsys.readouterr().err
    with pytest.raises(DiagnosisError, match="pose groups"):
        Doctor(FAST).fit(rec.select(rec.pose_groups() < 2), nominal_arm())
    with pytest.raises(DiagnosisError, match="ArmParams"):
        Doctor(FAST).fit(rec, str(arm_path))


DOCTOR_MODULES = ("diagnosis/doctor", "diagnosis/effects.py", "diagnosis/locate.py",
                  "recordings", "diagnosis/arm_report.py", "diagnosis/doctor_report.py",
                  "calibration")


def test_the_doctor_never_imports_the_prover():
    """Concealment: no module on the doctor's path mentions the prover, and
    diagnosing a file in a fresh interpreter never loads it."""
    root = Path(__file__).resolve().parents[1] / "tendon_arm_ros"
    files = [f for name in DOCTOR_MODULES  # a package name stands for all its modules
             for f in ([root / name] if name.endswith(".py")
                       else sorted((root / name).glob("*.py")))]
    assert len(files) > len(DOCTOR_MODULES)
    for path in files:
        name = path.name
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert "prove" not in (node.module or ""), name
                assert all("prove" not in a.name for a in node.names), name
            if isinstance(node, ast.Import):
                assert all("prove" not in a.name for a in node.names), name
    code = ("import sys\n"
            "from tendon_arm_ros.diagnosis import doctor\n"
            "from tendon_arm_ros.commands import doctor as cmd\n"
            "assert 'tendon_arm_ros.diagnosis.prove' not in sys.modules, 'prover loaded'\n"
            "print('clean')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=str(root.parent))
    assert out.returncode == 0 and "clean" in out.stdout, out.stderr


def test_noise_floor_of_a_recording_without_holds():
    """A tension path that never holds still: no repeated samples, segments that keep
    moving (nothing to settle into); the floor comes from second differences of the
    residual along straight stretches, even with a real effect in the residual."""
    from tendon_arm_ros.diagnosis.doctor import settled_samples
    from tendon_arm_ros.diagnosis.doctor.noise import neighbour_noise_floor
    from tendon_arm_ros.recordings import Recording

    arm = nominal_arm()
    rng = np.random.default_rng(8)
    ends = 2.0 + rng.uniform(0.0, 40.0, (21, 9)) * (rng.random((21, 9)) < 0.4)
    frac = np.arange(10)[:, None] / 10
    t = np.concatenate([ends[k] + frac * (ends[k + 1] - ends[k]) for k in range(20)])
    truth = AugmentedModel(arm, {"stiffness": {"scale": [1.0, 0.9, 1.1]}})
    noise = 4e-4
    markers = truth.markers(t, STATIONS) + rng.normal(0.0, noise, (t.shape[0], 4, 3))
    rec = Recording(time=np.arange(t.shape[0]) * 0.1, tensions=t, marker_stations=STATIONS,
                    markers=markers, segment=np.repeat(np.arange(20), 10), source="path.csv")
    assert estimate_noise_floor(rec) is None and settled_samples(rec) is None
    assert neighbour_noise_floor(rec, arm) == pytest.approx(noise * np.sqrt(3), rel=0.15)
    doc = Doctor(["stiffness"]).fit(rec, arm)
    assert doc.noise_floor_ == neighbour_noise_floor(rec, arm)
    assert "second differences" in " ".join(doc.warnings_)


def test_load_cell_readings_below_zero_are_data():
    """A negative bias makes a slack tendon read below zero: the recording loads, the
    doctor warns and load_cell_bias explains it; absurd readings stay a clear error."""
    bias = [0.0, 0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    rec = recording_with({"load_cell_bias": {"bias": bias}}, seed=9)
    assert rec.tensions.min() < -0.5
    d = Doctor(["load_cell_bias", "stiffness"]).fit(rec, nominal_arm()).diagnosis_
    assert d.verdict == "load_cell_bias"
    assert any("below zero" in w for w in d.warnings)
    # what the data sees is the bias relative to the section's other channels (equal
    # biases on a section's three tendons bend nothing)
    p = next(f for f in d.findings if f.accepted).parameters
    assert p["bias_1_3"] - 0.5 * (p["bias_1_1"] + p["bias_1_2"]) == pytest.approx(-3.0, abs=0.3)
    rec.tensions[3, 2] = -25.0
    with pytest.raises(DiagnosisError, match="more than 20 N below zero"):
        Doctor(["load_cell_bias"]).fit(rec, nominal_arm())


def test_holds_of_a_real_driver_are_settled_although_its_tension_loop_creeps():
    """A session through the real driver: each pose ramps in, then holds while the
    tension loop still creeps by a fraction of a newton, with load-cell noise on top.
    Those holds are poses (their second halves are used); the same segments moving
    from pose to pose all the way are not."""
    from tendon_arm_ros.diagnosis.doctor import settled_samples
    from tendon_arm_ros.recordings import Recording

    rng = np.random.default_rng(3)
    poses = 2.0 + rng.uniform(0.0, 200.0, (16, 9)) * (rng.random((16, 9)) < 0.4)
    n = 60
    u = np.arange(n)[:, None] / n
    held, moving = [], []
    for k in range(1, 16):
        ramp = np.clip(u / 0.3, 0.0, 1.0)
        creep = 0.8 * (1.0 - np.exp(-u / 0.4))  # N, still settling during the hold
        held.append(poses[k - 1] + ramp * (poses[k] - poses[k - 1]) + creep
                    + rng.normal(0.0, 0.3, (n, 9)))
        moving.append(poses[k - 1] + u * (poses[k] - poses[k - 1])
                      + rng.normal(0.0, 0.3, (n, 9)))
    segment = np.repeat(np.arange(15), n)
    for tensions, expect_holds in ((np.concatenate(held), True),
                                   (np.concatenate(moving), False)):
        rec = Recording(time=np.arange(len(tensions)) * 0.02, tensions=tensions,
                        marker_stations=STATIONS, markers=np.zeros((len(tensions), 4, 3)),
                        segment=segment, source="session.csv")
        mask = settled_samples(rec)
        assert (mask is not None) == expect_holds
        if expect_holds:
            assert mask.sum() == 15 * (n - n // 2)
            assert not mask[segment == 0][: n // 2].any()


def _noisy_friction_recording(mu: float, tension_noise: float, per_hold: int = 6,
                              seed: int = 11):
    """Friction behind load cells with noise: each hold streams ``per_hold`` samples whose
    reported tensions wobble by ``tension_noise`` N while the arm holds still."""
    from test_doctor_data import schedule_tensions

    from tendon_arm_ros.recordings import Recording

    t, seg = schedule_tensions()
    t, seg = np.repeat(t[::2], per_hold, axis=0), np.repeat(seg[::2], per_hold)
    rng = np.random.default_rng(seed)
    # a real tendon sticks through a tension wobble (the mock's device: 0.05 N)
    truth = AugmentedModel(nominal_arm(), {"friction": {"coefficient": mu, "dead_band": 0.05}})
    markers = truth.markers(t, STATIONS) + rng.normal(0.0, 3e-4, (t.shape[0], 4, 3))
    reported = t + rng.normal(0.0, tension_noise, t.shape)
    return Recording(time=np.arange(t.shape[0]) * 0.05, tensions=reported,
                     marker_stations=STATIONS, markers=markers, segment=seg,
                     source="noisy_cells.csv")


def test_tension_noise_is_estimated_from_second_differences():
    from tendon_arm_ros.diagnosis.doctor import estimate_tension_noise

    rec = _noisy_friction_recording(0.1, 0.05)
    assert estimate_tension_noise(rec.tensions) == pytest.approx(0.05, rel=0.15)
    exact = _noisy_friction_recording(0.1, 0.0)
    assert estimate_tension_noise(exact.tensions) == 0.0


def test_friction_behind_noisy_load_cells_is_found_with_or_without_the_dead_band(
        monkeypatch):
    """Noisy cells: under the +-1 friction direction every noisy sample of a hold
    flipped it and averaged the effect out, which the doctor's dead band (5 sigma of the
    cells' noise) prevented.  Under the stick law a noisy sample moves a tendon's state
    by its own share of the stick band only, so the fit needs no dead band; the doctor
    still filters the noise below it, and both fits find mu."""
    from tendon_arm_ros.diagnosis.doctor import noise

    rec = _noisy_friction_recording(0.1, 0.05)
    doc = Doctor(["friction", "stiffness"], settle=False).fit(rec, nominal_arm())
    assert doc.diagnosis_.verdict == "friction"
    chosen = next(f for f in doc.diagnosis_.findings if f.accepted)
    # within 5 %: the tension noise the model reads is an error in its inputs, which
    # biases mu by a little more than its (noise-only) interval allows
    assert chosen.parameters["coefficient"] == pytest.approx(0.1, rel=0.05)
    band = doc.diagnosis_.final_model["effects"]["friction"]["dead_band"]
    assert band == pytest.approx(5 * 0.05, rel=0.2)

    monkeypatch.setattr(noise, "REVERSAL_DEAD_BAND_SIGMAS", 0.0)
    unfiltered = Doctor(["friction"], settle=False).fit(rec, nominal_arm())
    fit = next(f for f in unfiltered.diagnosis_.findings if f.effect == "friction")
    assert "dead_band" not in unfiltered.diagnosis_.final_model["effects"]["friction"]
    assert fit.parameters["coefficient"] == pytest.approx(0.1, rel=0.05)
    assert fit.heldout_rms_m < 1.1 * chosen.heldout_rms_m


def test_equal_biases_on_the_stiff_base_section_get_a_wide_honest_interval():
    """Equal load-cell biases on the base section's three tendons bend nothing (its
    axial stiffness hides them): the fit cannot place them, and their intervals must
    say so rather than pin them (the slack clip's kink used to)."""
    bias = [-2.5, -2.0, -2.2, 1.5, -1.0, 0.8, 0.0, 0.6, -0.4]
    rec = recording_with({"load_cell_bias": {"bias": bias}}, seed=21)
    doc = Doctor(["load_cell_bias", "load_cell_gain", "stiffness"]).fit(rec, nominal_arm())
    assert doc.diagnosis_.verdict == "load_cell_bias"
    chosen = next(f for f in doc.diagnosis_.findings if f.accepted)
    names = [f"bias_{s}_{k}" for s in (1, 2, 3) for k in (1, 2, 3)]
    inside = [chosen.intervals[n][0] <= b <= chosen.intervals[n][1]
              for n, b in zip(names, bias, strict=True)]
    assert all(inside[:3]), {n: chosen.intervals[n] for n in names[:3]}
    half = [(chosen.intervals[n][1] - chosen.intervals[n][0]) / 2 for n in names[:3]]
    assert min(half) > 2.0, half  # the weak prior's width: the data cannot see it
    assert sum(inside) >= 8


def test_a_rescaling_within_the_arm_files_tolerance_is_no_finding():
    """Load-cell gains off by at most 0.4 % (inside the arm file's 0.5 % tolerance, which
    a radius error of that size also is): the verdict is none; with no tolerance
    (``arm_tolerance=0``) the same recording is called a gain error.  Gains 2-3 % off
    are still found."""
    candidates = ["stiffness", "load_cell_gain", "tip_load", "gravity"]
    small = [1.003, 0.997, 1.0, 0.998, 1.004, 1.0, 0.997, 1.003, 1.0]
    rec = recording_with({"load_cell_gain": {"gain": small}}, noise=2e-4, seed=5)
    assert Doctor(candidates).fit(rec, nominal_arm()).diagnosis_.verdict == "none"
    blind = Doctor(candidates, arm_tolerance=0.0).fit(rec, nominal_arm())
    assert blind.diagnosis_.verdict == "load_cell_gain"
    large = [1.03, 0.98, 1.0, 0.98, 1.02, 1.0, 0.97, 1.03, 1.0]
    rec = recording_with({"load_cell_gain": {"gain": large}}, noise=2e-4, seed=5)
    assert Doctor(candidates).fit(rec, nominal_arm()).diagnosis_.verdict == "load_cell_gain"


def test_a_large_negative_bias_is_reached_through_the_smooth_problem():
    """A -4.5 N bias on a tendon that is often slack: from the zero start, the clipped
    model's kinks (a tendon turning slack or taut as its bias moves) held the fit at a
    local minimum half-way (the prover's trial 4: -2.2 N, outside its interval).  The
    smooth model's solution, as one more start, reaches the global one."""
    bias = [0.0, 0.0, 0.0, 0.33, 0.0, -4.506, 0.0, -0.81, -1.163]
    rec = recording_with({"load_cell_bias": {"bias": bias}}, seed=4)
    doc = Doctor(["load_cell_bias"]).fit(rec, nominal_arm())
    chosen = doc.chosen_fit_
    assert chosen is not None and chosen.names == ("load_cell_bias",)
    names = [f"bias_{s}_{k}" for s in (1, 2, 3) for k in (1, 2, 3)]
    # no better minimum: a fit started at the truth, on the same rows, ends no lower
    problem = FittingProblem(doc.recording_, doc.arm_, reversal_dead_band=doc.dead_band_)
    fitter = EffectFitter(problem, doc.test_rows_, doc.groups_, doc.noise_floor_,
                          doc.settings.arm_tolerance)
    from_truth = fitter.fit(["load_cell_bias"], doc.fit_rows_, [np.array(bias)])
    assert chosen.solution.cost <= from_truth.solution.cost * (1 + 1e-6)
    for n, b in zip(names[3:], bias[3:], strict=True):  # sections 2 and 3: seen
        lo, hi = chosen.intervals[n]
        assert lo <= b <= hi, (n, b, chosen.intervals[n])


def test_the_arm_files_tolerance_widens_the_intervals():
    """The fit holds B and the tendon radii at the arm file's values; what their
    tolerance allows moves the estimate, and the intervals carry it."""
    rec = recording_with({"plane_offset": {"offset": [0.0, 0.1, 0.0]}}, seed=4)
    widths = {}
    for tol in (0.0, 0.005, 0.02):
        d = Doctor(["plane_offset"], arm_tolerance=tol).fit(rec, nominal_arm()).diagnosis_
        f = next(f for f in d.to_dict()["findings"] if f["accepted"])
        widths[tol] = np.array([hi - lo for lo, hi in f["intervals"].values()])
    assert np.all(widths[0.0] <= widths[0.005] * (1 + 1e-9)), widths
    assert np.all(widths[0.005] <= widths[0.02] * (1 + 1e-9)), widths
    assert np.any(widths[0.02] > 1.5 * widths[0.0]), widths


def test_a_mismatch_left_on_the_worst_poses_is_looked_for_and_found(tmp_path):
    """A closed-loop session on the mock (`tendon-arm loop`; hidden: gravity 10 deg from
    -z, 0.06 / 0.04 / 0.02 kg/m, friction 0.03).  Gravity alone misses the held-out poses
    by 1.30 mm against a 0.88 mm floor, within 1.5x, but by 1.99 mm on its worst quarter
    of held-out groups: the search goes on, and the addition must not then be refused as
    "already within the noise" (gravity + friction: 0.88 mm)."""
    import gzip

    from tendon_arm_ros.recordings import read_recording

    data = Path(__file__).parent / "data"
    csv = tmp_path / "loop_session.csv"
    csv.write_bytes(gzip.decompress((data / "loop_session_gravity_friction.csv.gz").read_bytes()))
    doc = Doctor(["gravity", "tip_load", "friction", "backlash", "plane_offset"],
                 settle=False).fit(read_recording(csv), load_arm(data / "loop_nominal_arm.yaml"))
    d = doc.diagnosis_
    assert sorted(d.verdict) == ["friction", "gravity"], d.statement
    assert d.status == "explained", d.statement
    chosen = next(f for f in d.findings if f.accepted)
    lo, hi = chosen.intervals["coefficient"]
    assert lo <= 0.03 <= hi, (lo, hi)
