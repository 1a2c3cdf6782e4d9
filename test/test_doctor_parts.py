"""The doctor's parts one by one: settings, the fitting problem, fits, intervals, the
registry of fits and decisions, the worst-groups memo, the effect rules and the search
strategies; and that no part but the effect rules names an effect."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from test_doctor_data import nominal_arm, recording_with

from tendon_arm_ros.bench.shortlist_search import ShortlistSearch
from tendon_arm_ros.calibration.uncertainty import Z95
from tendon_arm_ros.diagnosis.doctor import (
    Decision,
    Doctor,
    DoctorSettings,
    EffectFitter,
    Fit,
    FitRegistry,
    FittingProblem,
    WorstGroups,
    cluster_robust_intervals,
)
from tendon_arm_ros.diagnosis.doctor import effect_rules as rules_of_effects
from tendon_arm_ros.diagnosis.doctor.nuisance import NuisanceCalibration
from tendon_arm_ros.diagnosis.doctor.samples import choose_samples
from tendon_arm_ros.model.augmented import EFFECT_NAMES
from tendon_arm_ros.model.effects.gravity import gravity_direction

ROOT = Path(__file__).resolve().parents[1] / "tendon_arm_ros"
BIAS = [0.0, 0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def bias_problem():
    rec = recording_with({"load_cell_bias": {"bias": BIAS}}, seed=9)
    return FittingProblem(rec, nominal_arm())


# ---------------------------------------------------------------- settings
def test_settings_are_checked_once_and_frozen():
    s = DoctorSettings(candidates=["gravity", "friction"])
    assert s.candidates == ("gravity", "friction") and s.search is None
    assert DoctorSettings(candidates=None).candidates == EFFECT_NAMES
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3
    for bad, match in (({"candidates": ["wind"]}, "unknown effect 'wind'"),
                       ({"candidates": ["gravity", "gravity"]}, "twice"),
                       ({"arm_tolerance": 1.5}, "arm_tolerance"),
                       ({"loss": "square"}, "loss must be one of"),
                       ({"holdout_fraction": 1.0}, "holdout_fraction"),
                       ({"beam_width": 0}, "beam_width")):
        with pytest.raises(ValueError, match=match):
            DoctorSettings(**bad)
    with pytest.raises(TypeError):
        Doctor(["gravity"], selection="shortlist")  # the search is a strategy object now


# ---------------------------------------------------------------- samples
def test_whole_pose_groups_are_held_out_and_the_training_rows_drawn_once():
    rec = recording_with({}, seed=3)
    kw = {"settle": True, "holdout_fraction": 0.3, "seed": 4, "max_fit_samples": 50}
    a = choose_samples(rec, nominal_arm(), None, **kw)
    b = choose_samples(rec, nominal_arm(), None, **kw)
    np.testing.assert_array_equal(a.fit_rows, b.fit_rows)
    assert a.fit_rows.size == 50 and np.all(np.diff(a.fit_rows) > 0)
    assert not set(a.groups[a.fit_rows]) & set(a.groups[a.test_rows])
    given = np.zeros(rec.n_samples, dtype=bool)
    given[-40:] = True
    c = choose_samples(rec, nominal_arm(), given, **kw)
    np.testing.assert_array_equal(c.test_rows, np.flatnonzero(given))


# ---------------------------------------------------------------- the fitting problem
def test_smoothing_is_an_argument_not_a_state(bias_problem):
    """The smooth model (a corrected reading below zero pulls) differs from the clipped
    one where the bias makes a reading negative, and asking for it leaves the next
    clipped evaluation as it was."""
    p = bias_problem
    too_large = [5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # tendon 1_1 reads below 5 N
    block = p.block(["load_cell_bias"], np.array(too_large))
    assert p.recording.tensions[:, 0].min() < 5.0
    rows = np.arange(p.recording.n_samples)
    clipped = p.residuals(block, rows, False)
    smooth = p.residuals(block, rows, False, smooth=True)
    assert np.max(np.abs(smooth - clipped)) > 1e-4
    np.testing.assert_allclose(p.residuals(block, rows, False), clipped, atol=1e-12)


def test_rows_and_history(bias_problem):
    p = bias_problem
    rows = np.array([3, 10, 40])
    block = p.block(["friction"], np.array([0.1]))
    in_order = p.predict(block, rows, history=True)
    alone = p.predict(block, rows, history=False)
    assert in_order.shape == alone.shape == (3, p.recording.n_markers, 3)
    whole = p.predict(block, np.arange(p.recording.n_samples), history=True)
    np.testing.assert_allclose(in_order, whole[rows], atol=1e-12)
    assert p.parameter_slice(["gravity", "friction"], "friction") == slice(5, 6)


def test_an_arm_files_own_history_effects_are_evaluated_in_time_order(bias_problem):
    # friction and a time offset in the arm file itself: every model on that arm reads
    # the whole recording in time order, whatever is fitted beside them (on a few rows
    # alone a delay would interpolate between them, a friction state skip the moves)
    rec = bias_problem.recording
    arm = nominal_arm().replace(effects={"friction": {"coefficient": 0.1},
                                         "time_offset": {"delay": 0.05}})
    p = FittingProblem(rec, arm)
    rows = np.array([3, 10, 40])
    assert p.needs_history(["load_cell_bias"])
    whole = p.predict({}, np.arange(rec.n_samples), history=True)
    np.testing.assert_allclose(p.predict({}, rows, history=False), whole[rows], atol=1e-12)
    block = p.block(["load_cell_bias"], np.array(BIAS))
    np.testing.assert_allclose(p.predict(block, rows, history=False),
                               p.predict(block, np.arange(rec.n_samples), True)[rows],
                               atol=1e-12)
    # without friction the shape is solved for the rows alone, after the terms that read
    # the sequence (a dead band on the tensions, a delay)
    lean = FittingProblem(rec, nominal_arm().replace(effects={
        "backlash": {"width": 2.0}, "time_offset": {"delay": 0.05}}))
    np.testing.assert_allclose(lean.predict({}, rows, history=False),
                               lean.predict({}, np.arange(rec.n_samples), True)[rows],
                               atol=1e-12)
    # the doctor on such an arm: its baseline reads the samples' times (it raised
    # "a delay ... needs the samples' times" before)
    doc = Doctor(["load_cell_bias"], max_fit_samples=40, seed=1).fit(rec, arm)
    assert math.isfinite(doc.diagnosis_.baseline["heldout_rms_m"])


def test_a_displacement_driven_sequence_is_read_whole_and_solved_on_its_rows():
    # a servo play and a delay read the servo stream in time order; the rows' markers
    # equal the whole sequence's at those rows
    from tendon_arm_ros.model.arm_file import load_arm
    from tendon_arm_ros.model.augmented import AugmentedModel

    arm = load_arm(ROOT.parent / "config" / "robots" / "opencr_v4.yaml")
    time = np.arange(120) * 0.05
    phase = np.arange(arm.n_tendons)[None, :]
    q = 2e-3 * np.maximum(np.sin(0.7 * time[:, None] + phase), 0.0)
    model = AugmentedModel(arm, {"servo_play": {"width": 2e-4}, "time_offset": {"delay": 0.08}})
    stations = np.array([[3, 1.0]])
    rows = np.array([5, 17, 60, 119])
    whole = model.markers(q, stations, time=time)
    np.testing.assert_allclose(model.markers(q, stations, time=time, rows=rows), whole[rows],
                               atol=1e-12)
    # and the rows alone are not the same thing (the play and the delay need the sequence)
    assert not np.allclose(model.markers(q[rows], stations, time=time[rows]), whole[rows])


# ---------------------------------------------------------------- fits and intervals
def test_a_fit_is_a_value(bias_problem):
    p = bias_problem
    rows = np.arange(0, p.recording.n_samples, 2)
    test = np.arange(1, p.recording.n_samples, 2)
    fitter = EffectFitter(p, test, p.recording.pose_groups(), 3e-4 * math.sqrt(3), 0.005)
    fit = fitter.fit(["load_cell_bias"], rows)
    assert fit.names == ("load_cell_bias",) and fit.label == "load_cell_bias"
    assert set(fit.parameters) == set(fit.intervals) and fit.heldout_rms_m < 1e-3
    with pytest.raises(dataclasses.FrozenInstanceError):
        fit.heldout_rms_m = 0.0
    assert fit.parameters["bias_1_3"] - fit.parameters["bias_1_1"] == pytest.approx(-3.0, abs=0.3)


def test_the_nuisance_calibration_returns_a_new_fit(bias_problem):
    """B and the radii known to 2 %: the chosen fit's intervals widen in a new value;
    the fit it started from is as it was; with no tolerance nothing is calibrated."""
    p = bias_problem
    rows = np.arange(0, p.recording.n_samples, 2)
    test = np.arange(1, p.recording.n_samples, 2)
    floor = 3e-4 * math.sqrt(3)
    fit = EffectFitter(p, test, p.recording.pose_groups(), floor, 0.02).fit(["stiffness"], rows)
    before = {k: list(v) for k, v in fit.intervals.items()}
    calibrated = NuisanceCalibration(p, test, floor, 0.02).calibrate(fit)
    assert calibrated is not fit and fit.intervals == before
    widths = [np.diff(calibrated.intervals[k])[0] - np.diff(before[k])[0] for k in before]
    assert min(widths) >= -1e-12 and max(widths) > 0
    assert NuisanceCalibration(p, test, floor, 0.0).calibrate(fit) is fit


def test_cluster_robust_intervals_of_a_linear_fit():
    """Independent noise: the half-width is Z95 standard errors, the correlation is the
    plain covariance's (two correlated columns)."""
    rng = np.random.default_rng(5)
    J = rng.normal(size=(600, 2))
    J[:, 1] += 0.6 * J[:, 0]
    r = rng.normal(0.0, 0.01, 600)
    groups = np.repeat(np.arange(50), 4)  # 200 samples x one marker x 3 coordinates
    iv = cluster_robust_intervals(J, r, groups, n_markers=1)
    cov = np.linalg.inv(J.T @ J) * float(r @ r) / (600 - 2)
    np.testing.assert_allclose(iv.half_widths, Z95 * np.sqrt(np.diag(cov)), rtol=0.5)
    assert np.all(iv.half_widths >= Z95 * np.sqrt(np.diag(cov)) * (1 - 1e-9))
    expected = cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1])
    assert iv.correlation[0, 1] == pytest.approx(expected, rel=1e-6) and abs(expected) > 0.4


# ---------------------------------------------------------------- registry and memo
def test_the_registry_keeps_the_latest_fit_and_decision_per_set_of_effects():
    reg = FitRegistry()
    a = reg.add(Fit(("gravity",), note="implausible fitted value(s): tilt_x"))
    b = reg.add(Fit(("gravity", "friction")))
    assert reg.find(["friction", "gravity"]) == b and reg.find(["friction"]) is None
    assert reg.reason(a).startswith("implausible") and not reg.accepted(a)
    reg.decide(a, Decision(True, "clears every test"))
    assert reg.accepted(a) and reg.reason(a) == "clears every test"
    better = Fit(("gravity",), heldout_rms_m=1e-4)
    reg.replace(a, better)  # a better fit of the same set: judged again
    assert reg.fit(a) is better and reg.decision(a) is None and reg.reason(a) == ""
    with pytest.raises(ValueError, match="recorded already"):
        reg.add(Fit(("gravity",)))
    hidden = reg.add(Fit(("gravity", "tip_load")), findable=False)
    assert reg.find(["gravity", "tip_load"]) is None and reg.records() == [a, b, hidden]


class _CountingProblem:
    def __init__(self) -> None:
        self.calls = 0

    def worst_groups_rms(self, block, history, arm, rows, groups):
        self.calls += 1
        return 1e-3 * self.calls


def test_the_worst_groups_are_computed_once_per_model():
    problem = _CountingProblem()
    memo = WorstGroups(problem, np.arange(4), np.zeros(4, dtype=int))
    fit = Fit(("gravity",), block={"gravity": {}})
    assert memo(fit) == memo(fit) == 1e-3 and problem.calls == 1
    same_model = dataclasses.replace(fit, intervals={"x": [0.0, 1.0]})
    assert memo(same_model) == 1e-3 and problem.calls == 1  # only its intervals changed
    moved = dataclasses.replace(fit, block={"gravity": {"x": 1}})
    assert memo(moved) == 2e-3 and problem.calls == 2
    refit = dataclasses.replace(fit, block={"gravity": {"x": 2}})
    memo.carry(fit, refit)
    assert memo(refit) == 1e-3 and problem.calls == 2
    memo(None), memo(None)  # the arm file's model: asked twice, computed twice
    assert problem.calls == 4


# ---------------------------------------------------------------- effect rules
def test_the_effect_rules():
    assert rules_of_effects.nuisances_beside(["gravity"]) == ["B", "r"]
    assert rules_of_effects.nuisances_beside(["stiffness", "friction"]) == ["r"]
    assert rules_of_effects.nuisances_beside(["routing_radius", "stiffness"]) == []
    assert rules_of_effects.kinks_at_slack(["gravity", "load_cell_bias"])
    assert not rules_of_effects.kinks_at_slack(["load_cell_gain"])
    assert [n for n in EFFECT_NAMES if rules_of_effects.rescales_the_arm_file(n)] == \
        ["stiffness", "load_cell_gain", "routing_radius"]
    readings = np.array([[3.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]])
    block = {"load_cell_bias": {"bias": [1.0] + [0.0] * 8},
             "load_cell_gain": {"gain": [2.0] + [1.0] * 8}}
    np.testing.assert_allclose(rules_of_effects.corrected_readings(block, readings, 3),
                               [[1.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]])
    assert rules_of_effects.with_reversal_dead_band({"friction": {}}, 0.25) == \
        {"friction": {"dead_band": 0.25}}
    assert rules_of_effects.with_reversal_dead_band({"friction": {}}, 0.0) == {"friction": {}}
    arm = nominal_arm()
    lean = np.array([0.6, 0.0, -0.8])
    starts = rules_of_effects.start_values("gravity", arm, np.zeros(5), lean)
    # the first along the residual's lean; then hanging, upright and lying (none within
    # 30 deg of an earlier one)
    first = gravity_direction(*starts[0][3:])
    np.testing.assert_allclose(first, lean / np.linalg.norm(lean), atol=1e-9)
    np.testing.assert_allclose(starts[0][:3], [0.02, 0.02, 0.02])
    assert 3 <= len(starts) <= 7
    assert rules_of_effects.start_values("tip_load", arm, np.zeros(3), None) is None
    assert rules_of_effects.start_values("friction", arm, np.zeros(1), lean) is None


def _effect_names_in(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    return sorted({node.value for node in ast.walk(tree) if isinstance(node, ast.Constant)
                   and node.value in EFFECT_NAMES})


def test_no_module_of_the_doctor_names_an_effect():
    package = ROOT / "diagnosis" / "doctor"
    named = {p.name: _effect_names_in(p) for p in sorted(package.glob("*.py"))}
    assert len(named) >= 10 and not any(named.values()), named
    assert _effect_names_in(ROOT / "bench" / "shortlist_search.py") == []


# ---------------------------------------------------------------- search strategies
def test_the_shortlist_search_runs_as_the_doctors_strategy():
    """The benchmarks' baseline search through the Doctor: its own training rows (400)
    and a lighter subset for the loads, fits recorded but not reused."""
    rec = recording_with({"gravity": {"vector": [3.0, -1.0, -9.2],
                                      "linear_density": [0.03, 0.02, 0.012]}}, seed=1,
                         cycles=4)
    doc = Doctor(["gravity", "stiffness"], search=ShortlistSearch()).fit(rec, nominal_arm())
    assert doc.diagnosis_.verdict == "gravity"
    assert 200 < doc.fit_rows_.size <= 400  # the conditional search would take 200
    gravity = doc.registry_.fit(doc.registry_.find(["gravity"]))
    assert gravity.rows.size == 100 and set(gravity.rows) <= set(doc.fit_rows_)
    stiffness = doc.registry_.fit(doc.registry_.find(["stiffness"]))
    assert stiffness.rows is doc.fit_rows_
