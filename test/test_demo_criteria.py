"""The main job's pass criteria (pure: no ROS): each target is checked per path and a
miss is named with its numbers."""

from __future__ import annotations

import numpy as np

from tendon_arm_ros.apps.demo import DemoOptions, DemoResult
from tendon_arm_ros.apps.path_jobs import JobResult, ReachReport


def _job(name: str = "line", timed_mm: float = 1.0, path_mm: float = 1.0,
         peak: float = 240.0, faults=(), losses: int = 0) -> JobResult:
    n = 50
    planned = np.zeros((n, 3))
    measured = planned + np.array([timed_mm * 1e-3, 0.0, 0.0])
    return JobResult(name=name, targets=planned, planned=planned, times=np.arange(n) * 0.1,
                     measured=measured, measured_track=measured, reach_residual=np.zeros(n),
                     final_error_m=0.0, link_losses=losses, faults=list(faults),
                     path_deviation=np.full(200, path_mm * 1e-3), peak_tension=peak,
                     peak_joint="tendon_1_1", tension_cap=250.0)


def test_a_run_within_every_target_passes():
    result = DemoResult(jobs=[_job("line"), _job("helix", 2.9, 1.9, 262.0)])
    assert result.failures(DemoOptions()) == []


def test_each_missed_target_is_named_with_its_numbers():
    options = DemoOptions()
    cases = {
        "waypoint times 3.20 mm RMS > 3 mm": _job(timed_mm=3.2),
        "2.10 mm RMS from the commanded path > 2 mm": _job(path_mm=2.1),
        "peak tension 263.0 N on tendon_1_1 > 262.5 N": _job(peak=263.0),
        "latched fault latched: tension above abort limit": _job(
            faults=["fault latched: tension above abort limit"]),
        "lost its link 1 times": _job(losses=1),
    }
    for expected, job in cases.items():
        failures = DemoResult(jobs=[_job("helix"), job]).failures(options)
        assert len(failures) == 1 and expected in failures[0], (expected, failures)
        assert failures[0].startswith("line: ")
    # a peak that was never measured is a failure, not a pass
    assert DemoResult(jobs=[_job(peak=float("nan"))]).failures(options)


def test_reach_report_of_a_planned_path():
    report = ReachReport("paper helix", np.zeros((4, 3)), np.array([0.0, 0.0005, 0.02, 0.3]))
    assert report.reachable_fraction == 0.5
    assert report.worst_index == 3
