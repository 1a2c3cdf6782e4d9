"""The main job, ``tendon-arm demo --quick``: the whole stack on the mock, the paper's
line and (a quarter of) the reachable helix planned, executed and measured, the paper's
helix planned and reported; a PNG; every process stopped."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.stack, pytest.mark.slow]

# planned vs measured at the waypoint times, --quick (0.25 m/s): measured 0.82 mm (line)
# and 0.67 mm (quarter helix) on a quiet machine, no lag; the claim is the full run's own
# criterion, 3 mm, which leaves the driver room for the ticks it misses while the whole
# suite shares the two cores
QUICK_MAX_RMS_MM = 3.0


def _descendants_alive(pids: list[int]) -> list[int]:
    import os

    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split()[2] != "Z":
                    alive.append(pid)
        except (ProcessLookupError, OSError):
            pass
    return alive


def test_demo_quick_plans_executes_measures_and_cleans_up(ros, tmp_path):
    png = tmp_path / "demo.png"
    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; "
           "sys.exit(main())", "demo", "--quick", "--output", str(png), "--log-dir",
           str(tmp_path / "logs"), "--every", "1",
           # quick runs at 0.25 m/s: the full run's 3 mm at the waypoint times is for 0.15 m/s
           "--max-rms-mm", str(QUICK_MAX_RMS_MM)]
    result = subprocess.run(cmd, env=ros.env, capture_output=True, text=True, timeout=240,
                            cwd=tmp_path)
    out, err = result.stdout, result.stderr
    print(out)
    pids = [int(p) for p in re.findall(r"started \S+ \(pid (\d+)\)", err)]
    assert len(pids) >= 4, err
    assert not _descendants_alive(pids), f"processes left running: {pids}"
    # a latched fault (the 330 N abort), a lost link or a path off the criterion: a
    # failure, with the demo's own account of the driver during each motion (a motion is
    # never repeated)
    driver = "\n".join(ln.strip() for ln in out.splitlines() if "driver during the motion" in ln
                       or "FAILED" in ln)
    assert result.returncode == 0, f"demo exit {result.returncode}\n{driver}\n{err[-3000:]}"
    assert out.count("driver during the motion: 0 link losses, faults: none") == 2, driver
    # a row per waypoint for both paths, and the summaries
    from tendon_arm_ros.apps.demo import DemoOptions

    path_criterion_mm = DemoOptions.max_path_rms_m * 1e3
    for name in ("line", "helix"):
        assert f"== {name}: 30 waypoints" in out
        summary = re.search(rf"{name}: planned vs measured tip at the waypoint times: RMS "
                            r"([\d.]+) mm.*?from the planned path: RMS ([\d.]+) mm.*?"
                            r"peak measured tension ([\d.]+) N.*?(\d+) link losses, faults: "
                            r"none", out, re.S)
        assert summary, out
        # the demo's own criteria, on each path (its exit status holds them together)
        assert float(summary.group(1)) <= QUICK_MAX_RMS_MM, (name, summary.group(0))
        assert float(summary.group(2)) <= path_criterion_mm, (name, summary.group(0))
        assert float(summary.group(3)) <= 1.05 * 250.0
        assert summary.group(4) == "0"
    rows = [ln for ln in out.splitlines() if re.match(r"^\s*\d+\s+\d+\.\d+\s+[+-]", ln)]
    assert len(rows) == 60
    # the line's end lies outside the 250 N workspace: clipped, said so; the helix executed
    # is reached everywhere, the paper's own is planned and its reach reported
    assert re.search(r"line:.*? [1-9]\d* of 30 waypoints clipped to the reachable", out, re.S)
    assert re.search(r"helix:.*? 0 of 30 waypoints clipped", out, re.S)
    assert re.search(r"paper helix \(planned, not executed\): 0% of 150 waypoints reachable"
                     r".*?is [\d.]+ mm from the closest reachable tip", out)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "stopped mock_hardware_node (0), driver_node (0), fk_node (0), ik_node (0)" in err
    # the session's teardown leaves no callback behind (rclpy prints one it could not run)
    assert "never retrieved" not in err and "Destroyable" not in err, err[-3000:]
