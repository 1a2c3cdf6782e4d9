"""Closing the loop at small scale (``tendon-arm loop``): the mock with hidden physics
(a tilted base with self-weight, and friction), the nominal runs, an identification
session, the doctor, the ik and fk nodes switched to its export, the reruns; the
tracking improves by what the diagnosis claimed."""

from __future__ import annotations

import json

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# The diagnosis claims a held-out RMS on the identification poses; the paths add the
# driver's own tracking error (about a millimetre on the mock) on top of the model's.
TRACKING_ALLOWANCE_M = 2.5e-3
# ... and the fraction of the claimed reduction the paths must show at least
REDUCTION_SHARE = 0.8


def test_the_doctors_model_makes_the_arm_track_better(ros, tmp_path):
    from tendon_arm_ros.apps.closed_loop import LoopOptions, run_closed_loop, summary_lines

    options = LoopOptions(points=16, work_dir=tmp_path / "loop", output=tmp_path / "loop.png",
                          log_dir=tmp_path / "logs", env=ros.env, combined_poses=3)
    result = run_closed_loop(options, log=print)
    print("\n".join(summary_lines(result)))
    verdict = result.verdict if isinstance(result.verdict, list) else [result.verdict]
    assert "gravity" in verdict, result.statement
    diagnosis = json.loads((tmp_path / "loop" / "diagnosis.json").read_text())
    assert diagnosis["verdict"] == result.verdict
    claimed_before = result.claimed_rms_m["baseline"]
    claimed_after = result.claimed_rms_m["final"]
    assert claimed_after < claimed_before
    claimed_reduction = 1.0 - claimed_after / claimed_before
    rows = result.rows()
    assert [r[0] for r in rows] == ["line", "helix"]
    for name, before_mm, after_mm, reduction_pct, scored, _total in rows:
        assert scored >= 10, name
        assert after_mm * 1e-3 <= claimed_after + TRACKING_ALLOWANCE_M, (name, after_mm)
        assert reduction_pct / 100.0 >= REDUCTION_SHARE * claimed_reduction, (
            name, before_mm, after_mm, claimed_reduction)
    assert result.figure is not None and result.figure.stat().st_size > 10_000
