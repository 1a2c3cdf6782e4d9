"""``tendon-arm loop --quick``: the whole loop at small scale on the mock (hidden gravity
and friction): the line and the helix (30 waypoints each) with the nominal model,
recorded; the doctor on that recording and an identification session; both paths again
with the doctor's model.  The measured improvement on each path is held against the one
the diagnosis claimed on its own held-out samples."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# The claim is the doctor's held-out RMS on the samples it read; the tracking adds what
# the driver misses at the waypoint times on the mock (0.7-0.8 mm on a quiet machine,
# more while the suite shares the two cores) and what the fitted model misses between
# the samples it was fitted on and the paths it plans (measured on the full runs:
# 1.00-1.10 mm claimed, 1.97-2.08 mm tracked on the line, 1.27-1.36 mm on the helix).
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
    # the share, on the helix: the line's execution error on the mock (about 1.5 mm over
    # the 0.8-0.9 mm its fitted model misses it by quasi-statically) is about 17 points
    # of its 9 mm, so its share sits 9-15 points under the claim (74-80 % against 88-90 %
    # over this stop's runs); its millimetres are held above
    before, after = rows["helix"]
    measured_pct = 100.0 * (1.0 - after / before)
    assert measured_pct >= claimed_pct - REDUCTION_ALLOWANCE_PCT, (measured_pct, claimed_pct)
    assert (tmp_path / "loop.png").stat().st_size > 10_000
    fitted = (tmp_path / "loop" / "fitted_arm.yaml").read_text()
    assert "gravity:" in fitted  # the hidden tilt and weight, named and exported
