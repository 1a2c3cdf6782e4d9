"""``tendon-arm loop --quick``: the whole loop at small scale on the mock (hidden gravity
and friction): the helix with the nominal model, recorded; the doctor on that recording
and an identification session; the helix again with the doctor's model.  The measured
improvement is held against the one the diagnosis claimed on its own held-out samples."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# The claim is the doctor's held-out RMS on the samples it read; the tracking adds what
# the driver misses at the waypoint times on the mock (0.7-0.8 mm on a quiet machine,
# more while the suite shares the two cores) and what the fitted model misses between
# the paths it was fitted on and the path it plans (measured: 1.35 mm claimed, 3.12 mm
# tracked, 85 % vs 82 % lower).
AFTER_ALLOWANCE_MM = 2.5
REDUCTION_ALLOWANCE_PCT = 15.0


def test_quick_loop_improves_the_tracking_as_the_diagnosis_claims(ros, tmp_path):
    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; "
           "sys.exit(main())", "loop", "--quick", "--work-dir", str(tmp_path / "loop"),
           "--output", str(tmp_path / "loop.png"), "--log-dir", str(tmp_path / "logs"),
           # the test's claim is against the diagnosis, not the full run's fixed targets
           "--min-reduction", "0", "--max-after-mm", "1000"]
    result = subprocess.run(cmd, env=ros.env, capture_output=True, text=True, timeout=600,
                            cwd=tmp_path)
    out = result.stdout
    print(out)
    assert result.returncode == 0, f"loop exit {result.returncode}\n{result.stderr[-3000:]}"
    row = re.search(r"^\s+helix\s+([\d.]+) mm\s+([\d.]+) mm\s+(-?\d+) %", out, re.M)
    claim = re.search(r"the doctor's claim \(its held-out samples\): ([\d.]+) mm -> "
                      r"([\d.]+) mm RMS \((-?\d+) % lower\)", out)
    assert row and claim, out
    before, after = float(row.group(1)), float(row.group(2))
    claimed_before, claimed_after = float(claim.group(1)), float(claim.group(2))
    measured_pct = 100.0 * (1.0 - after / before)
    claimed_pct = 100.0 * (1.0 - claimed_after / claimed_before)
    assert "doctor's verdict: none" not in out, "the doctor found nothing on hidden physics"
    assert after <= claimed_after + AFTER_ALLOWANCE_MM, (after, claimed_after)
    assert measured_pct >= claimed_pct - REDUCTION_ALLOWANCE_PCT, (measured_pct, claimed_pct)
    assert (tmp_path / "loop.png").stat().st_size > 10_000
    fitted = (tmp_path / "loop" / "fitted_arm.yaml").read_text()
    assert "gravity:" in fitted  # the hidden tilt and weight, named and exported
