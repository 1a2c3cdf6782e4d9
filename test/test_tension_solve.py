"""(D1), the tension solve of displacement-driven arms (model/displacement.py): it
converges for every parameter set a fit can visit (a sweep of the shared real
recordings, every solution checked against (D1) itself), agrees with the previous
solver where that one converged, and a sample it cannot solve is named and set aside,
never the end of a calibration or of ``tendon-arm real-chain`` (issue 22, section 1)."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from tendon_arm_ros.bench import tension_solve as ts
from tendon_arm_ros.calibration.arm_fit import Calibrator
from tendon_arm_ros.model import displacement as disp
from tendon_arm_ros.model import load_arm
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.real_robot.chain import center_registration
from tendon_arm_ros.recordings import Recording
from tendon_arm_ros.recordings.third_party import read_third_party

REPO = Path(__file__).resolve().parents[1]
ARM = REPO / "config" / "robots" / "opencr_v4.yaml"
MAPPING = REPO / "config" / "robots" / "opencr_v4_mapping.yaml"
PREFIX = "tdcr_sysid_20260511-183002_"
# the samples of val on which the previous solver stopped with k = 60000 N/m, t0 = 20 N
REPRODUCER_ROWS = (204, 355, 407, 416)


@pytest.fixture(scope="module")
def data_dir(shared_data) -> Path:
    return shared_data / "real" / "opencr_mujoco_v4"


@pytest.fixture(scope="module")
def arm():
    return load_arm(ARM)


@pytest.fixture(scope="module")
def val(data_dir) -> Recording:
    return read_third_party(data_dir / f"{PREFIX}val.csv", MAPPING)


@pytest.fixture(scope="module")
def both_q(data_dir) -> np.ndarray:
    return ts.shared_displacements(data_dir)


def _stiff(arm, bending: float = 1.0, smoothing: float = 0.0):
    """The reproducer of issue 22: the calibration's bound on the series stiffness
    (20x the file's), 20 N of pretension, optionally a softer arm."""
    return arm.replace(
        actuation={**arm.actuation, "series_stiffness": 60000.0, "pretension": 20.0,
                   "slack_smoothing": smoothing},
        bending_stiffness=arm.bending_stiffness * bending,
        segment_stiffness=tuple(b * bending for b in arm.segment_stiffness))


def _assert_d1(a, q, t, atol=1e-9):
    v = ts.d1_violation(a, q, t)
    assert v["fixed_point"] < atol, v
    assert v["negative_tension"] == 0.0, v
    assert v.get("slack_but_pulled", 0.0) < atol, v


@pytest.mark.parametrize(("bending", "failing"), [(1.0, 4), (0.3, 2)])
def test_the_reproducer_of_issue_22_is_solved(arm, val, bending, failing):
    a = _stiff(arm, bending)
    old, ok = ts.previous_newton(a, val.displacements)
    assert int(np.count_nonzero(~ok)) == failing  # where the previous solver stopped
    sol = disp.solve_d1(a, val.displacements)
    assert sol.solved.all() and not sol.reasons
    _assert_d1(a, val.displacements, sol.tensions)
    np.testing.assert_allclose(sol.tensions[ok], old[ok], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(disp.solve_tensions(a, val.displacements), sol.tensions)


def test_sweep_of_the_recordings_over_the_fit_range(arm, both_q):
    """Every 60th sample of train and val, on the whole grid: series stiffness 300 N/m
    to the bound 60000 N/m, pretension 0-30 N, B 0.1-10x, the distal section half or
    twice as long, both variants, exact and smoothed slack (the full sweep: ``python -m
    tendon_arm_ros.bench.tension_solve``)."""
    q = both_q[::60]
    res = ts.sweep(q, arm)
    assert res.parameter_sets == 1200 and res.samples == 1200 * q.shape[0]
    assert res.failures == 0, res.failed[:5]
    assert res.worst_fixed_point_n < 1e-9
    assert res.worst_negative_n == 0.0 and res.worst_slack_pulled_n < 1e-9
    # dG/dt = I + k C with the compliance's symmetric part >= 0: a P-matrix everywhere
    assert res.min_sym_eigenvalue >= 1.0 - 1e-9


def test_the_same_numbers_as_before_where_the_previous_solver_converged(arm, both_q):
    """At nominal parameters the tensions (and so every prediction the doctor's prover
    judges) do not move: the v4 arm on its recordings, and the default arm (Table I)
    behind series springs, both variants."""
    rng = np.random.default_rng(7)
    t_true = rng.uniform(0.0, 30.0, (300, 9))
    t_true[rng.random(t_true.shape) < 0.3] = 0.0
    default = load_arm().replace(actuation={"mode": "displacement", "series_stiffness": 3000.0,
                                            "pretension": 2.0})
    cases = [(arm, both_q), (arm.replace(variant="paper"), both_q[::3])]
    for variant in ("paper", "consistent"):
        a = default.replace(variant=variant)
        q = disp.displacements_for(a, t_true)
        # a slack tendon's servo paid out beyond where it becomes taut
        cases.append((a, q - np.where(t_true == 0, rng.uniform(0.0, 0.003, q.shape), 0.0)))
    for a, q in cases:
        old, ok = ts.previous_newton(a, q)
        assert ok.all()
        sol = disp.solve_d1(a, q)
        assert sol.solved.all()
        np.testing.assert_allclose(sol.tensions, old, rtol=0, atol=1e-9)
        _assert_d1(a, q, sol.tensions)
    # and the closed-form inverse round-trips through it, slack tendons at exactly 0
    a = default
    q = disp.displacements_for(a, t_true)
    np.testing.assert_allclose(disp.solve_d1(a, q).tensions, t_true, rtol=0, atol=1e-9)


@pytest.mark.parametrize("smoothing", [0.0, 0.5])
def test_any_start_reaches_the_one_solution(arm, val, smoothing):
    a = _stiff(arm, 0.3, smoothing)
    q = val.displacements[::9]
    ref = disp.solve_d1(a, q)
    assert ref.solved.all()
    rng = np.random.default_rng(1)
    for start in (np.zeros_like(q), np.full(q.shape, 1e4), np.full(q.shape, -50.0),
                  rng.uniform(-100.0, 500.0, q.shape)):
        sol = disp.solve_d1(a, q, initial=start)
        assert sol.solved.all()
        np.testing.assert_allclose(sol.tensions, ref.tensions, rtol=0, atol=1e-9)
    _assert_d1(a, q, ref.tensions)  # with w > 0: t = w log(1 + exp(h / w))


def test_a_sample_without_solution_is_named_and_the_others_kept(arm):
    q = np.random.default_rng(2).uniform(-0.006, 0.008, (6, 9))
    q[1, 4] = np.nan
    q[3, 0] = 5.0  # 5 m pulled in (a unit error): only a negative path length "solves" it
    sol = disp.solve_d1(arm, q)
    assert sol.solved.tolist() == [True, False, True, False, True, True]
    assert sol.reasons[1] == "displacement tendon_2_2 is not finite"
    assert sol.reasons[3].startswith("no physical solution") and "path length" in \
        sol.reasons[3]
    good = [0, 2, 4, 5]
    np.testing.assert_allclose(sol.tensions[good], disp.solve_d1(arm, q[good]).tensions,
                               rtol=0, atol=1e-12)
    with pytest.raises(disp.DisplacementError, match=r"tendon_2_2 is not finite \(sample 1\)"):
        disp.solve_tensions(arm, q)
    with pytest.raises(disp.DisplacementError, match=r"sample 1: .*no physical solution"):
        disp.solve_tensions(arm, q[2:4])
    assert np.isnan(disp.solve_tensions(arm, q, strict=False)[[1, 3]]).all()
    model = disp.DisplacementModel(arm, strict=False)
    stations = np.array([[3, 1.0], [1, 0.5]])
    m = model.markers(q, stations)
    assert [row for row, _ in model.unsolved_] == [1, 3]
    assert np.isnan(m[[1, 3]]).all()
    np.testing.assert_allclose(m[good], disp.DisplacementModel(arm).markers(q[good], stations),
                               rtol=0, atol=1e-12)
    assert np.isnan(model.tip_pose(q).position[3]).all()
    assert np.isfinite(model.jacobian(q)[good]).all()


def test_the_augmented_model_solves_the_reproducer(arm, val):
    """The doctor's model: with no mechanical effect it calls the same solve; with one
    (self-weight) the quasi-Newton on its own path lengths; both used to stop here."""
    a = _stiff(arm)
    q = val.displacements[[*REPRODUCER_ROWS, 0, 100, 300]]
    plain = AugmentedModel(a, {})
    np.testing.assert_allclose(plain._prepare(q), disp.solve_tensions(a, q), rtol=0,
                               atol=1e-9)
    assert plain.unsolved_ == []
    heavy = AugmentedModel(a, {"gravity": {"vector": [0, 0, 9.8],
                                           "linear_density": [0.03] * 3}})
    t = heavy._prepare(q)
    assert heavy.unsolved_ == [] and np.all(t >= 0)
    heavy._want_lengths = True
    heavy._shape(t, [np.array([1.0])] * 3)
    act = disp.actuation_of(a)
    h = act.pretension + act.series_stiffness * (q - disp.rest_path_lengths(a)
                                                 + heavy._lengths_out)
    np.testing.assert_allclose(t, np.maximum(h, 0.0), rtol=0, atol=1e-8)


def test_calibration_sets_an_unsolvable_sample_aside_and_finishes(arm, data_dir):
    train = read_third_party(data_dir / f"{PREFIX}train.csv", MAPPING)
    rec = train.select(np.arange(0, train.n_samples, 20))
    rec.displacements[5, 0] = 5.0
    rec.displacements[9, 7] = np.inf
    nominal = center_registration(arm, rec)
    cal = Calibrator(nominal, "stiffness,pretension", n_folds=0, max_nfev=4).fit(rec)
    res = cal.result_
    unused = res.unused_samples
    assert [u["row"] for u in unused] == [5, 9]
    assert unused[0]["time_s"] == rec.time[5] and unused[0]["stage"] == "start"
    assert unused[0]["pattern"] and unused[0]["reason"].startswith("no physical solution")
    assert unused[1]["reason"] == "displacement tendon_3_2 is not finite"
    assert res.n_samples == rec.n_samples - 2 and np.isfinite(res.after.rms)
    assert any(w.startswith(f"2 of {rec.n_samples} samples not used (sample 5")
               for w in res.warnings)
    assert json.loads(json.dumps(res.to_dict()))["unused_samples"][1]["row"] == 9


def _scratch_csv(src: Path, dst: Path, step: int, edits: dict[int, tuple[str, str]]
                 ) -> list[dict[str, str]]:
    """Every ``step``-th row of ``src``; ``edits`` {row of the slice: (column, text)}.
    Returns the edited rows as read."""
    with src.open() as f:
        rows = list(csv.DictReader(f))[::step]
    changed = []
    for i, (col, text) in edits.items():
        rows[i][col] = text
        changed.append(dict(rows[i]))
    with dst.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return changed


def test_real_chain_names_what_it_could_not_use_and_finishes(data_dir, tmp_path, monkeypatch,
                                                             capsys):
    """One deliberately unsolvable row in each recording (a servo reading 5 m), one
    non-finite one in val: the chain runs to the end and says so, in the printed output
    and in report.json (through the command, the chain kept small)."""
    from tendon_arm_ros.cli import main
    from tendon_arm_ros.real_robot import chain as real_chain

    # tendon_1_1 is the column servo_4_mm (the mapping), in mm
    bad_train = _scratch_csv(data_dir / f"{PREFIX}train.csv", tmp_path / "train.csv", 6,
                             {40: ("servo_4_mm", "5000")})[0]
    bad_val = _scratch_csv(data_dir / f"{PREFIX}val.csv", tmp_path / "val.csv", 6,
                           {10: ("servo_4_mm", "5000"), 20: ("servo_9_mm", "nan")})[0]
    run = real_chain.run_chain
    monkeypatch.setattr(real_chain, "run_chain", lambda *a, **k: run(
        *a, **{**k, "max_fit_samples": 120, "doctor_options": {"candidates": ["stiffness"]}}))
    out = tmp_path / "out"
    assert main(["real-chain", "--train", str(tmp_path / "train.csv"), "--val",
                 str(tmp_path / "val.csv"), "--mapping", str(MAPPING), "--arm", str(ARM),
                 "--out", str(out), "--no-figures"]) == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    samples = report["samples"]
    pattern = re.compile(r"^(.*?)(_hold)?$")
    for name, bad in (("train", bad_train), ("val", bad_val)):
        s = samples[name]
        assert len(s["not_used"]) == 1 and s["used"] == s["read"] - 1
        u = s["not_used"][0]
        assert u["time_s"] == pytest.approx(float(bad["timestamp"]))
        assert u["pattern"] == pattern.match(bad["pattern_label"]).group(1)
        assert u["reason"].startswith("no physical solution")
        assert f"pattern {u['pattern']!r}: no physical solution" in printed
    assert samples["train"]["skipped_reading"] == 0
    assert samples["val"]["skipped_reading"] == 1  # the reader's skip of the 'nan' row
    assert "1 skipped: 1 missing time or actuation value" in printed
    assert all(r["val_samples_scored"] == samples["val"]["used"] for r in report["table"])
    assert report["diagnosis"]["verdict"] is not None
    rows = {r["model"]: r["val_rmse_offset_free_mm"] for r in report["table"]}
    assert rows["after calibration"] < rows["nominal arm file"] < 12.0
