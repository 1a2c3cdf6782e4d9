"""The blind prover: a small run through joblib, and the same code on a local
dask.distributed cluster."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tendon_arm_ros.diagnosis.prove import (
    FAMILIES,
    TrialResult,
    TrialSpec,
    effect_groups,
    generate,
    plan_trials,
    prove,
    report_json,
    run_trial,
    simulated_block,
)
from tendon_arm_ros.model.arm_file import load_arm

CANDIDATES = ("gravity", "tip_load", "stiffness", "plane_offset")


def _specs():
    return [TrialSpec(0, 11, (), 3e-4, quick=True, candidates=CANDIDATES),
            TrialSpec(1, 12, ("gravity",), 3e-4, quick=True, candidates=CANDIDATES),
            TrialSpec(2, 13, ("stiffness",), 3e-4, quick=True, candidates=CANDIDATES)]


def test_plan_covers_every_effect_family_and_null():
    specs = plan_trials(160, 0)
    assert len(specs) == 160
    kinds = [s.effects for s in specs]
    singles = {s.effects[0] for s in specs if s.family == "single"}
    assert len(singles) == 13 and () in kinds
    assert {s.family for s in specs} == set(FAMILIES)
    for s in specs:
        if s.family == "paper":  # the paper nominal with an effect on top
            assert s.effects[0] == "coupling" and len(s.effects) == 2
        if s.family == "pair":  # two effects from two different groups
            groups = [g for e in s.effects for g, members in effect_groups().items()
                      if e in members]
            assert len(s.effects) == 2 and len(set(groups)) == 2
    assert {s.markers for s in specs if s.family == "tip_only"} == {"tip"}
    assert {s.schedule for s in specs if s.family == "no_holds"} == {"random"}
    nulls = [s for s in specs if s.family == "null"]
    assert {s.markers for s in nulls} == {"four", "two", "tip"}


def test_random_schedule_has_no_holds_and_tip_only_has_one_marker():
    spec = TrialSpec(7, 23, ("tip_load",), 3e-4, family="tip_only", markers="tip",
                     schedule="random")
    rec, _arm, _truth, _source = generate(spec, load_arm(), source="augmented")
    assert rec.n_markers == 1
    assert np.all(np.max(np.abs(np.diff(rec.tensions, axis=0)), axis=1) > 0)


def test_paper_nominal_with_an_effect_on_top():
    spec = TrialSpec(8, 24, ("coupling", "gravity"), 3e-4, quick=True, family="paper")
    _rec, arm, truth, source = generate(spec, load_arm(), source="physics")
    assert arm.variant == "paper" and truth.effects == ["coupling", "gravity"]
    assert set(simulated_block(truth)) == {"gravity"} and source == "physics+paper nominal"


def test_generated_recording_hides_the_truth():
    spec = TrialSpec(5, 21, ("plane_offset",), 3e-4, quick=True)
    rec, arm, truth, source = generate(spec, load_arm(), source="physics")
    assert source == "physics" and truth.effects == ["plane_offset"]
    assert arm.variant == "consistent" and not arm.physics and not arm.effects
    assert set(rec.metadata) == {"generator", "trial"}
    coupling = generate(TrialSpec(6, 22, ("coupling",), 3e-4, quick=True), load_arm(),
                        source="physics")
    assert coupling[1].variant == "paper"


def test_small_prover_run_with_joblib(capsys):
    specs = [_specs()[0], _specs()[2]]
    report = prove(specs=specs, jobs=2, source="physics")
    s = report.summary()
    assert s["trials"] == 2 and not s["errors"]
    assert s["sources"] == {"physics": 2}  # the rod simulates stiffness too (one vocabulary)
    by_truth = {r.truth_label: r for r in report.results}
    assert by_truth["none"].verdict == []
    assert by_truth["stiffness"].verdict == ["stiffness"]
    for label in ("stiffness",):
        r = by_truth[label]
        assert r.final_heldout_m < 0.5 * r.baseline_heldout_m
        assert r.recovered and sum(r.recovered.values()) >= len(r.recovered) - 1
    assert math.isfinite(by_truth["stiffness"].noise_floor_m)
    assert by_truth["stiffness"].excess_reduction >= 0.5
    text = report.text()
    assert "Confusion matrix" in text and "null false-positive rate: 0.0 %" in text
    assert "the error above the noise floor reduced >= 50 % in 100.0 %" in text
    assert '"confusion"' in report_json(report)


def test_prover_on_a_local_dask_cluster():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        report = prove(specs=_specs()[1:2], backend="dask", scheduler=cluster.scheduler_address,
                       source="physics")
    s = report.summary()
    assert s["backend"] == "dask" and s["trials"] == 1 and not s["errors"]
    assert report.results[0].verdict == ["gravity"]
    assert math.isfinite(report.results[0].final_heldout_m)


def test_dask_backend_needs_a_scheduler():
    with pytest.raises(ValueError, match="--scheduler"):
        prove(specs=_specs()[:1], backend="dask")


def test_excess_reduction_is_measured_above_the_noise_floor():
    """A near-floor effect modelled perfectly halves its excess, not its RMS."""
    def result(before, after, floor):
        return TrialResult(0, ["friction"], ["friction"], True, "physics",
                           baseline_heldout_m=before, final_heldout_m=after,
                           noise_floor_m=floor)

    perfect = result(1.0e-3, 0.6e-3, 0.6e-3)
    assert 1 - perfect.final_heldout_m / perfect.baseline_heldout_m == pytest.approx(0.4)
    assert perfect.excess_reduction == pytest.approx(1.0)
    half = result(math.sqrt(0.6e-3 ** 2 + 4 * 0.1e-6), math.sqrt(0.6e-3 ** 2 + 0.1e-6), 0.6e-3)
    assert half.excess_reduction == pytest.approx(0.5)
    assert math.isnan(result(0.5e-3, 0.5e-3, 0.6e-3).excess_reduction)  # within the floor
    assert result(2e-3, 2e-3, math.nan).excess_reduction == pytest.approx(0.0)


def test_an_estimate_moved_by_the_arm_files_errors_stays_inside_its_interval():
    """The selection holds B and the tendon radii at the arm file's values; the prover's
    truth has them off by 0.1 % (the file's tolerance is 0.5 %).  Here (trial 59 of the
    default run: an EI taper of 0.23 on section 1) that moved the estimate by 5.7 of its
    statistical standard errors, over any noise draw.  The final fit calibrates B and the
    radii within the tolerance: the truth is inside an interval that is still narrow (the
    uncalibrated estimate needed a half-width of 0.17 to reach it)."""
    r = run_trial(TrialSpec(59, 38421533, ("nonconstant_curvature",), 2.573e-4))
    assert r.correct, r.verdict
    assert all(r.recovered.values()), r.checks
    lo, hi = r.checks["ei_gradient_1"][2:]  # [truth, estimate, low, high]
    assert lo > 0.0, r.checks  # still a taper, not "anything"
    assert hi - lo < 0.1, r.checks


def test_a_stand_in_that_collapses_hands_the_fit_to_the_effect_beside_it():
    """Prove trial 144: an EI taper of 0.9 / -0.12 / 1.15 fitted alone from no taper
    stalls at 3.3 mm (a local minimum); a routing-radius scale imitates part of it and is
    picked first.  With the taper beside it the radius scale falls back to 0.999: the
    second look refits the taper alone from there and finds it at the noise floor."""
    r = run_trial(TrialSpec(144, 1325045125, ("nonconstant_curvature",), 3.148514026693565e-4))
    assert r.verdict == ["nonconstant_curvature"], r.verdict
    assert r.final_heldout_m < 1.5 * r.noise_floor_m, (r.final_heldout_m, r.noise_floor_m)
    assert all(r.recovered.values()), r.checks
