"""``tendon-arm loop``: what the doctor reads from a run, how the runs are scored, and
the loop itself on the mock, short (``--quick``): the line with the nominal model,
recorded; an identification session; the doctor on both; the line again with the
doctor's model.  The measured improvement is held against the one the diagnosis
claimed on its own held-out samples.  The full run (both paths, hidden weight and
friction) is the demonstration, ``tendon-arm loop`` (docs/closed_loop.md)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tendon_arm_ros.apps.closed_loop import (
    LoopOptions,
    LoopResult,
    PhaseResult,
    compose_session,
    quick_options,
    summary_lines,
)
from tendon_arm_ros.apps.path_jobs import JobResult
from tendon_arm_ros.recordings import Recording

STATIONS = np.array([[1, 1.0], [2, 1.0], [3, 1.0]])

# The claim is the doctor's held-out RMS on the samples it read; the tracking adds what
# the driver misses at the waypoint times on the mock (the main job's 0.7 mm on a quiet
# machine, more beside the suite's other processes) and what the fitted model misses
# between the poses it was fitted on and the path it plans.
AFTER_ALLOWANCE_MM = 2.5
REDUCTION_ALLOWANCE_PCT = 15.0


def _recording(time: np.ndarray, segment: np.ndarray | None, source: str) -> Recording:
    tensions = 10.0 + np.arange(len(time))[:, None] * np.ones((1, 9)) * 0.01
    markers = np.zeros((len(time), len(STATIONS), 3))
    markers[:, :, 2] = -time[:, None]  # a stand-in signal: each sample knows its time
    return Recording(time=time, tensions=tensions, marker_stations=STATIONS,
                     markers=markers, source=source, segment=segment)


def test_the_session_is_the_path_runs_in_time_blocks_then_the_settled_holds():
    paths = _recording(np.arange(0.0, 10.0, 0.02), None, "paths")  # 50 Hz for 10 s
    n_pose, per_pose = 12, 40                                        # 40 Hz holds of 1 s
    hold_time = 20.0 + np.arange(n_pose * per_pose) / 40.0
    holds = _recording(hold_time, np.repeat(np.arange(n_pose), per_pose), "holds")
    # hold still in the second half of every pose, as settled_samples asks
    second = np.tile(np.arange(per_pose) >= per_pose // 2, n_pose)
    holds.tensions[second] = np.repeat(np.arange(n_pose), per_pose)[second, None] + 10.0
    options = LoopOptions(path_rate_hz=10.0, path_block_s=1.0, max_samples=200)
    session = compose_session(paths, holds, options)
    n_paths = int(session.metadata["path_samples"])
    assert n_paths == 100                                   # 10 a second for 10 s
    assert session.n_samples <= options.max_samples
    assert np.all(np.diff(session.time) > 0)               # one recording in time order
    from_paths = session.time < 20.0
    assert from_paths.sum() == n_paths
    np.testing.assert_allclose(np.diff(session.time[from_paths]), 0.1)
    # the path runs are held out in 1 s blocks; every hold pose is a group of its own
    assert len(np.unique(session.segment[from_paths])) == 10
    assert len(np.unique(session.segment[~from_paths])) == n_pose
    assert not set(session.segment[from_paths]) & set(session.segment[~from_paths])
    # of each pose, only its settled second half
    phase = np.round((session.time[~from_paths] - 20.0) * 40.0).astype(int) % per_pose
    assert np.all(phase >= per_pose // 2)


@pytest.mark.parametrize("options", [LoopOptions(), quick_options()], ids=["full", "quick"])
def test_the_identification_schedule_of_each_loop_is_one_record_runs(options):
    from tendon_arm_ros.model.arm_file import load_arm
    from tendon_arm_ros.recordings.excitation_schedule import (
        ScheduleOptions,
        build_schedule,
    )

    schedule = build_schedule(load_arm().with_variant("consistent"), ScheduleOptions(
        hold=options.hold_s, ramp=options.ramp_s, steps=options.steps,
        sweep_angles=options.sweep_angles, combined=options.combined_poses,
        parts=options.parts, cycles=1))
    assert {p.part for p in schedule.poses} == set(options.parts)


def _job(name: str, targets: np.ndarray, measured: np.ndarray,
         reach: np.ndarray) -> JobResult:
    n = len(targets)
    return JobResult(name=name, targets=targets, planned=targets, times=np.arange(n) * 0.1,
                     measured=measured, measured_track=measured, reach_residual=reach,
                     final_error_m=0.0)


def test_waypoints_either_plan_clips_are_not_scored_and_the_summary_says_so():
    targets = np.zeros((10, 3))
    before = targets + np.array([0.010, 0.0, 0.0])
    after = targets + np.array([0.001, 0.0, 0.0])
    clipped = np.zeros(10)
    clipped[8:] = 0.05                                     # the nominal plan clips two
    after[8:] += 0.1                                       # where the arm cannot go
    result = LoopResult(PhaseResult("nominal model", [_job("line", targets, before, clipped)]),
                        PhaseResult("doctor's model",
                                    [_job("line", targets, after, np.zeros(10))]),
                        verdict=["gravity"], statement="explained",
                        claimed_rms_m={"baseline": 0.0095, "final": 0.0009})
    np.testing.assert_array_equal(result.scored(0), np.arange(10) < 8)
    (name, rb, ra, red, scored, total), = result.rows()
    assert (name, scored, total) == ("line", 8, 10)
    assert rb == pytest.approx(10.0) and ra == pytest.approx(1.0) and red == pytest.approx(90.0)
    text = "\n".join(summary_lines(result))
    assert re.search(r"^\s+line\s+10\.00 mm\s+1\.00 mm\s+90 %\s+\(8 of 10 waypoints", text, re.M)
    assert "the doctor's claim (its held-out samples): 9.50 mm -> 0.90 mm RMS (91 % lower)" \
        in text
    assert "doctor's verdict: gravity" in text


@pytest.fixture(scope="module")
def quick_loop(tmp_path_factory):
    """One ``tendon-arm loop --quick`` on the mock, in a domain of its own, for the tests
    below: its output, its stderr and its work directory."""
    from conftest import next_domain_id

    tmp = tmp_path_factory.mktemp("loop")
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; "
           "sys.exit(main())", "loop", "--quick", "--friction", "0",
           "--effects", "gravity,tip_load,plane_offset",
           "--work-dir", str(tmp / "loop"), "--output", str(tmp / "loop.png"),
           "--log-dir", str(tmp / "logs"),
           # the test's claim is against the diagnosis, not the full run's fixed targets
           "--min-reduction", "0", "--max-after-mm", "1000"]
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=540,
                            cwd=tmp)
    print(result.stdout)
    assert result.returncode == 0, f"loop exit {result.returncode}\n{result.stderr[-3000:]}"
    return result, tmp


@pytest.mark.ros
@pytest.mark.stack
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_quick_loop_improves_the_tracking_as_the_diagnosis_claims(quick_loop):
    result, tmp_path = quick_loop
    out = result.stdout
    rows = {m.group(1): (float(m.group(2)), float(m.group(3))) for m in re.finditer(
        r"^\s+(line|helix)\s+([\d.]+) mm\s+([\d.]+) mm\s+(-?\d+) %", out, re.M)}
    claim = re.search(r"the doctor's claim \(its held-out samples\): ([\d.]+) mm -> "
                      r"([\d.]+) mm RMS \((-?\d+) % lower\)", out)
    assert set(rows) == {"line"} and claim, out
    claimed_before, claimed_after = float(claim.group(1)), float(claim.group(2))
    claimed_pct = 100.0 * (1.0 - claimed_after / claimed_before)
    assert "doctor's verdict: gravity" in out, "the hidden weight was not named"
    before, after = rows["line"]
    assert after <= claimed_after + AFTER_ALLOWANCE_MM, (after, claimed_after)
    assert 100.0 * (1.0 - after / before) >= claimed_pct - REDUCTION_ALLOWANCE_PCT, \
        (before, after, claimed_pct)
    assert (tmp_path / "loop.png").stat().st_size > 10_000
    assert "gravity:" in (tmp_path / "loop" / "fitted_arm.yaml").read_text()
    assert "never retrieved" not in result.stderr


def _fk_node_tips(ros, files: list[Path], tensions: np.ndarray) -> list[np.ndarray]:
    """Tip positions one real fk node publishes for each tension set, for each model
    file (switched with a parameter set, as an operator would)."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from stack_helpers import Inbox, publish_until, set_parameters

    from tendon_arm_ros.model.arm_file import load_arm
    from tendon_arm_ros.nodes.fk_node import FkNode

    ros.add(FkNode(context=ros.context, parameter_overrides=[
        Parameter("model_file", value=str(files[0]))]))
    probe = ros.node("loop_fk_probe", namespace="/tendon_arm")
    pub = probe.create_publisher(JointState, "tendon_states", 10)
    inbox = Inbox(probe, PoseStamped, "tip_pose")
    names = load_arm().joint_names
    out = []
    for k, path in enumerate(files):
        if k:
            results = set_parameters(probe, "/tendon_arm/fk_node", {"model_file": str(path)})
            assert all(r.successful for r in results), results
        tips = []
        for t in tensions:
            msg = JointState(name=names, effort=[float(v) for v in t])
            msg.header.frame_id = "tendon_arm_base"
            msg.header.stamp = probe.get_clock().now().to_msg()
            inbox.clear()
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)

            def answer(stamp=stamp):  # the tip computed from this very message
                return [m for m in inbox.messages
                        if (m.header.stamp.sec, m.header.stamp.nanosec) == stamp]

            assert publish_until(pub, msg, lambda: bool(answer()), timeout=10)
            p = answer()[-1].pose.position
            tips.append([p.x, p.y, p.z])
        out.append(np.array(tips))
    return out


@pytest.mark.ros
@pytest.mark.stack
@pytest.mark.slow
def test_the_fk_node_runs_the_exported_model_and_its_tip_error_drops(quick_loop, ros):
    """The model the loop exported, loaded by a real fk node: on the doctor's held-out
    samples of the loop's session the node publishes exactly the file's model (before:
    the nominal arm, after: the export, switched at run time), the tip error against
    the mock's measured tip halves, and the exported file reproduces the held-out RMS
    the diagnosis reported, so the export is the model the doctor fitted."""
    from tendon_arm_ros.diagnosis.doctor.samples import held_out_groups
    from tendon_arm_ros.diagnosis.doctor.settings import DoctorSettings
    from tendon_arm_ros.model.arm_file import load_arm
    from tendon_arm_ros.model.factory import model_from_params
    from tendon_arm_ros.recordings import read_csv

    _result, tmp_path = quick_loop
    work = tmp_path / "loop"
    files = [work / "nominal_arm.yaml", work / "fitted_arm.yaml"]
    session = read_csv(work / "loop_session.csv")
    settings = DoctorSettings()
    held = np.flatnonzero(held_out_groups(session, settings.holdout_fraction, settings.seed))
    tip = session.tip_index()
    assert tip is not None and held.size >= 16
    # the tensions as the fk node reads them: a slack tendon's load-cell noise just below
    # zero is a slack tendon, 0 N
    felt = np.maximum(session.tensions[held], 0.0)
    arms = [model_from_params(load_arm(f)) for f in files]
    models = [arm.markers(felt, session.marker_stations) for arm in arms]
    reported = json.loads((work / "diagnosis.json").read_text())
    for key, arm in zip(("baseline", "final_model"), arms, strict=True):
        residual = arm.markers(session.tensions[held], session.marker_stations) \
            - session.markers[held]
        e2 = np.sum(residual ** 2, axis=2)
        rms = float(np.sqrt(np.mean(e2[np.isfinite(e2)])))
        assert rms == pytest.approx(reported[key]["heldout_rms_m"], rel=0.02), key
    pick = np.linspace(0, held.size - 1, 16).astype(int)
    nodes = _fk_node_tips(ros, files, felt[pick])
    measured = session.markers[held[pick], tip]
    errors = []
    for node, model in zip(nodes, models, strict=True):
        np.testing.assert_allclose(node, model[pick, tip], atol=1e-6)
        errors.append(float(np.median(np.linalg.norm(node - measured, axis=1))))
    print(f"tip error (median of 16 held-out samples): fk node {errors[0] * 1e3:.2f} -> "
          f"{errors[1] * 1e3:.2f} mm")
    assert errors[1] < 0.5 * errors[0], errors


@pytest.mark.ros
@pytest.mark.stack
@pytest.mark.slow
def test_the_doctor_reads_the_loops_recorded_bag_with_a_robust_loss(quick_loop):
    """The identification session as ``tendon-arm record`` wrote it through the real
    driver (a rosbag2 of a streamed session: ramps, settling), read back and diagnosed
    the way docs/doctor.md describes for streamed sessions: the settled halves of the
    holds, a robust loss.  The hidden weight is named, and the held-out score (the best
    90 % of points) drops below a fifth of the nominal arm's."""
    from tendon_arm_ros.diagnosis.doctor import Doctor
    from tendon_arm_ros.model.arm_file import load_arm
    from tendon_arm_ros.recordings import read_bag

    _result, tmp_path = quick_loop
    work = tmp_path / "loop"
    rec = read_bag(work / "identification_bag")
    assert rec.n_samples > 100 and rec.tip_index() is not None
    doc = Doctor(["gravity", "tip_load", "stiffness", "load_cell_bias"], loss="soft_l1",
                 max_effects=1).fit(rec, load_arm(work / "nominal_arm.yaml"))
    d = doc.diagnosis_
    assert d.verdict in ("gravity", ["gravity"]), d.statement
    assert any("settled second half" in w for w in doc.warnings_), doc.warnings_
    before, after = d.baseline["heldout_rms_m"], d.final_model["heldout_rms_m"]
    print(f"robust held-out RMS {before * 1e3:.2f} -> {after * 1e3:.2f} mm")
    assert after < 0.2 * before, (before, after)
