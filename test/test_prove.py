"""The blind prover: a small run through joblib, and the same code on a local
dask.distributed cluster."""

from __future__ import annotations

import math

import pytest

from tendon_arm_ros.diagnosis.prove import (
    TrialSpec,
    generate,
    plan_trials,
    prove,
    report_json,
)
from tendon_arm_ros.model.params import load_arm

CANDIDATES = ("gravity", "tip_load", "stiffness", "plane_offset")


def _specs():
    return [TrialSpec(0, 11, (), 3e-4, quick=True, candidates=CANDIDATES),
            TrialSpec(1, 12, ("gravity",), 3e-4, quick=True, candidates=CANDIDATES),
            TrialSpec(2, 13, ("stiffness",), 3e-4, quick=True, candidates=CANDIDATES)]


def test_plan_covers_every_effect_and_null():
    specs = plan_trials(104, 0)
    kinds = [s.effects for s in specs]
    singles = {k[0] for k in kinds if len(k) == 1}
    assert len(singles) == 13 and () in kinds and any(len(k) == 2 for k in kinds)
    assert len(specs) == 104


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
    assert s["sources"] == {"physics": 1, "physics+perturbed": 1}
    by_truth = {r.truth_label: r for r in report.results}
    assert by_truth["none"].verdict == []
    assert by_truth["stiffness"].verdict == ["stiffness"]
    for label in ("stiffness",):
        r = by_truth[label]
        assert r.final_heldout_m < 0.5 * r.baseline_heldout_m
        assert r.recovered and sum(r.recovered.values()) >= len(r.recovered) - 1
    text = report.text()
    assert "Confusion matrix" in text and "null false-positive rate: 0.0 %" in text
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
