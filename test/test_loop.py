"""``tendon-arm loop --quick``: the whole loop on the mock (hidden gravity and
friction): the line and the helix (60 waypoints each; the smaller runs did not hold the
claim, see ``quick_options``) with the nominal model, recorded; the doctor on that
recording and an identification session; both paths again with the doctor's model.
The measured improvement on each path is held against the one the diagnosis claimed on
its own held-out samples."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# The claim is the doctor's held-out RMS on the samples it read; the tracking adds what
# the driver misses at the waypoint times on the mock and what the fitted model misses
# between the samples it was fitted on and the paths it plans (full runs on a quiet
# machine: 0.93-0.97 mm claimed, 1.48-1.63 mm tracked on the line, 1.24-1.26 mm on the
# helix; the suite's other processes share the two cores and add to it).
AFTER_ALLOWANCE_MM = 2.5
REDUCTION_ALLOWANCE_PCT = 15.0


# the loop takes 250-310 s on a quiet 2-core machine and more beside the suite's other
# processes; the default 300 s per test is for tests that do one thing
@pytest.mark.timeout(900)
def test_quick_loop_improves_the_tracking_as_the_diagnosis_claims(ros, tmp_path):
    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; "
           "sys.exit(main())", "loop", "--quick", "--work-dir", str(tmp_path / "loop"),
           "--output", str(tmp_path / "loop.png"), "--log-dir", str(tmp_path / "logs"),
           # the test's claim is against the diagnosis, not the full run's fixed targets
           "--min-reduction", "0", "--max-after-mm", "1000"]
    result = subprocess.run(cmd, env=ros.env, capture_output=True, text=True, timeout=840,
                            cwd=tmp_path)
    out = result.stdout
    print(out)
    assert result.returncode == 0, f"loop exit {result.returncode}\n{result.stderr[-3000:]}"
    rows = dict((m.group(1), (float(m.group(2)), float(m.group(3)))) for m in re.finditer(
        r"^\s+(line|helix)\s+([\d.]+) mm\s+([\d.]+) mm\s+(-?\d+) %", out, re.M))
    claim = re.search(r"the doctor's claim \(its held-out samples\): ([\d.]+) mm -> "
                      r"([\d.]+) mm RMS \((-?\d+) % lower\)", out)
    assert set(rows) == {"line", "helix"} and claim, out
    claimed_before, claimed_after = float(claim.group(1)), float(claim.group(2))
    claimed_pct = 100.0 * (1.0 - claimed_after / claimed_before)
    assert "doctor's verdict: none" not in out, "the doctor found nothing on hidden physics"
    for path, (_before, after) in rows.items():
        assert after <= claimed_after + AFTER_ALLOWANCE_MM, (path, after, claimed_after)
    # the share, on both paths: the claim is the doctor's own held-out reduction (88-90 %
    # over the runs); the tracking sat 4-7 points under it on the line and 2-4 on the
    # helix once the mock's tendons stuck before sliding (before that, the line's tip
    # jumped whenever its tension loop wobbled and its share sat 9-15 points under)
    for path, (before, after) in rows.items():
        measured_pct = 100.0 * (1.0 - after / before)
        assert measured_pct >= claimed_pct - REDUCTION_ALLOWANCE_PCT, (path, measured_pct,
                                                                       claimed_pct)
    assert (tmp_path / "loop.png").stat().st_size > 10_000
    fitted = (tmp_path / "loop" / "fitted_arm.yaml").read_text()
    assert "gravity:" in fitted  # the hidden tilt and weight, named and exported
