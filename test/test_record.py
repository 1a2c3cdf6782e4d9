"""``tendon-arm record``: the schedule (pure), and the recorder over real DDS: against a
test-side arm (echoing commands, publishing markers and their stations), and end to end
against the real driver_node + mock_hardware_node it starts itself.  Both are stopped
mid-way with SIGINT, and the bag must read back."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for

from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.constant_curvature import ConstantCurvatureModel
from tendon_arm_ros.model.kinematics import curve_parameters
from tendon_arm_ros.recordings import read_bag
from tendon_arm_ros.recordings.excitation_schedule import (
    ScheduleError,
    ScheduleOptions,
    build_schedule,
    default_levels,
)

ARM = load_arm()
STATIONS = [[1, 0.5], [2, 1.0], [3, 1.0]]
CLI = [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; sys.exit(main())"]


# ----------------------------------------------------------------------------- schedule

def test_schedule_parts_levels_and_limits():
    s = build_schedule(ARM)
    parts = [p.part for p in s.poses]
    assert parts.count("pretension") == 1
    assert parts.count("tendon_steps") == 9 * (4 + 3 + 1)
    assert parts.count("plane_sweep") == 3 * 12 and parts.count("combined") == 16
    t = np.array([p.tensions for p in s.poses])
    assert t.min() >= ARM.limits.tension_min and t.max() <= ARM.limits.tension_max
    # Every pose keeps every arc length within the arm's limit (eq. (6), 3K).
    per_section = t.reshape(-1, 3, 3).sum(axis=2)
    through = np.cumsum(per_section[:, ::-1], axis=1)[:, ::-1]
    assert np.all(through <= ARM.max_through_tension() + 1e-9)
    # Each tendon is loaded and unloaded through the same levels (hysteresis is visible).
    steps = [p for p in s.poses if p.label.startswith("tendon_1_1 ")]
    values = [p.tensions[0] for p in steps]
    lv = default_levels(ARM)[0]
    assert values == pytest.approx([2 + f * (lv - 2) for f in (0.25, 0.5, 0.75, 1.0, 0.75,
                                                               0.5, 0.25)] + [2.0])
    # The sweep's bending plane really goes round: the model's plane angle of section 1
    # is the commanded angle (the pretension is symmetric and adds no moment).
    sweep = [p for p in s.poses if p.part == "plane_sweep" and p.label.startswith("section 1 ")]
    assert len(sweep) == 12
    theta = curve_parameters(ARM, np.array([p.tensions for p in sweep])).plane_angle[:, 0]
    np.testing.assert_allclose(np.mod(theta, 2 * np.pi), np.arange(12) * np.pi / 6, atol=1e-9)
    # Cycles repeat pose ids, times map to poses, ramps interpolate.
    assert len(s) == 2 * len(s.poses) and s.sequence[len(s.poses)].pose_id == 0
    tt, ids = s.at(np.array([0.0, 0.25, 1.4, s.step_duration * 3 + 1.0, s.duration + 5]))
    assert ids.tolist()[:4] == [0, 0, 0, 3] and ids[-1] == s.sequence[-1].pose_id
    np.testing.assert_allclose(tt[1], s.poses[0].tensions)  # pretension to pretension
    mid = s.at(s.step_duration + 0.25)[0][0]
    np.testing.assert_allclose(mid, 0.5 * (s.poses[0].tensions + s.poses[1].tensions))


def test_schedule_rejects_bad_options():
    with pytest.raises(ScheduleError, match="hold > 0"):
        build_schedule(ARM, ScheduleOptions(hold=0))
    with pytest.raises(ScheduleError, match="exceed tension_max"):
        build_schedule(ARM, ScheduleOptions(levels=(400.0, 10.0, 10.0)))
    with pytest.raises(ScheduleError, match="unknown schedule part"):
        build_schedule(ARM, ScheduleOptions(parts=("wiggle",)))


# ----------------------------------------------------------------------------- recorder

class FakeArm:
    """A test-side arm over DDS: tendon_states echo the latest command (100 Hz), markers
    are the model's at STATIONS (50 Hz), and the stations are latched on marker_stations."""

    def __init__(self, ros) -> None:
        from geometry_msgs.msg import Pose, PoseArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        self.Pose, self.PoseArray, self.JointState = Pose, PoseArray, JointState
        self.node = ros.node("fake_arm", namespace="/tendon_arm")
        self.model = ConstantCurvatureModel(ARM)
        self.tensions = np.full(9, 2.0)
        self.commands: list[np.ndarray] = []
        self.published: dict[tuple[str, int], tuple] = {}  # (kind, stamp ns) -> values
        self.lock = threading.Lock()
        rel = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.states = self.node.create_publisher(JointState, "tendon_states", rel)
        self.markers = self.node.create_publisher(PoseArray, "measured_markers", rel)
        self.node.create_publisher(String, "marker_stations", latched).publish(
            String(data=json.dumps({"stations": STATIONS})))
        self.node.create_subscription(JointState, "tension_command", self._on_cmd,
                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_timer(0.01, self._pub_state)
        self.node.create_timer(0.02, self._pub_markers)

    def _on_cmd(self, msg) -> None:
        assert list(msg.name) == ARM.joint_names
        with self.lock:
            self.tensions = np.array(msg.effort)
            self.commands.append(self.tensions)

    def _header(self, msg) -> None:
        msg.header.frame_id = "tendon_arm_base"
        msg.header.stamp = self.node.get_clock().now().to_msg()

    @staticmethod
    def _ns(msg) -> int:
        return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec

    def _pub_state(self) -> None:
        msg = self.JointState(name=ARM.joint_names, effort=[float(v) for v in self.tensions])
        self._header(msg)
        self.published[("states", self._ns(msg))] = tuple(msg.effort)
        self.states.publish(msg)

    def _pub_markers(self) -> None:
        pts = self.model.markers(self.tensions, np.array(STATIONS))[0]
        msg = self.PoseArray()
        self._header(msg)
        for p in pts:
            q = self.Pose()
            q.position.x, q.position.y, q.position.z = (float(v) for v in p)
            msg.poses.append(q)
        self.published[("markers", self._ns(msg))] = tuple(map(tuple, pts))
        self.markers.publish(msg)


def _start(cmd: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """Output to a file, not a pipe: the started nodes inherit it and may log a lot, and a
    full pipe nobody reads would block them."""
    with log.open("w") as fh:
        return subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT, text=True)


def _record_cmd(out: Path, *extra: str) -> list[str]:
    return [*CLI, "record", "--out", str(out), "--hold", "0.15", "--ramp", "0.05",
            "--steps", "1", "--sweep-angles", "3", "--combined", "2", "--cycles", "1",
            "--timeout", "30", *extra]


def test_record_against_dds_arm_then_sigint_leaves_a_readable_bag(ros, tmp_path):
    arm = FakeArm(ros)
    out = tmp_path / "session"
    log = tmp_path / "record.log"
    proc = _start(_record_cmd(out, "--cycles", "5"), ros.env, log)
    try:
        # Interrupt once the recorder has driven us through several poses.
        assert wait_for(lambda: len({tuple(c) for c in arm.commands}) > 20, timeout=60), \
            f"recorder did not drive the arm (exit code {proc.poll()})"
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    output = log.read_text()
    assert proc.returncode == 130, output
    assert "interrupted; wrote" in output
    rec = read_bag(out)
    assert rec.n_samples > 10
    assert rec.marker_names == ["m_1_50", "m_2_100", "m_3_100"]
    assert rec.metadata["recorded_by"] == "tendon-arm record"
    # Markers are the model's at the recorded tensions (matched within 50 ms while the arm
    # moves at most one ramp step: compare loosely), and segments follow the schedule.
    model = ConstantCurvatureModel(ARM).markers(rec.tensions, np.array(STATIONS))
    assert np.median(np.abs(model - rec.markers)) < 2e-3
    seen = rec.segment[rec.segment >= 0]
    # pose ids rise through a cycle and start again with the next one (cycles keep ids)
    assert seen.size and seen.max() >= 3
    assert np.sum(np.diff(seen) < 0) <= 4, seen  # at most one restart per further cycle
    # The last command was the safe pretension.
    assert wait_for(lambda: np.allclose(arm.commands[-1], 2.0), timeout=5)


def test_record_killed_with_sigkill_leaves_a_salvageable_bag(ros, tmp_path):
    """SIGKILL cannot be caught: the bag is never closed.  The recorder flushes once a
    second, so read_bag recovers everything up to the last flush (and says so)."""
    arm = FakeArm(ros)
    out = tmp_path / "killed"
    # A schedule long enough (30 s) that it cannot end before the kill.
    proc = _start(_record_cmd(out, "--cycles", "5"), ros.env, tmp_path / "record.log")
    try:
        first: list[float] = []

        def driven_for_a_while() -> bool:
            if arm.commands and not first:
                first.append(time.monotonic())
            return bool(first) and time.monotonic() - first[0] > 3.0  # flushed 2-3 times

        assert wait_for(driven_for_a_while, timeout=60)
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "metadata.yaml").exists()
    rec = read_bag(out)
    assert rec.n_samples > 50
    assert any("not closed" in n for n in rec.skipped.notes)
    assert rec.marker_names == ["m_1_50", "m_2_100", "m_3_100"]


def test_record_only_commands_nothing(ros, tmp_path):
    arm = FakeArm(ros)
    out = tmp_path / "listen"
    proc = subprocess.run([*CLI, "record", "--out", str(out), "--record-only", "--duration", "2"],
                          env=ros.env, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr
    assert arm.commands == []
    rec = read_bag(out)
    assert rec.n_samples > 20 and rec.segment is None
    np.testing.assert_allclose(rec.tensions, 2.0)  # the fake arm's resting tensions
    # Every recorded message is, bit for bit, one that was published (raw CDR recording).
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    n = 0
    with Reader(out) as bag:
        for conn, _, raw in bag.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/tendon_arm/tendon_states":
                values = tuple(msg.effort)
                key = ("states", FakeArm._ns(msg))
            elif conn.topic == "/tendon_arm/measured_markers":
                values = tuple((q.position.x, q.position.y, q.position.z) for q in msg.poses)
                key = ("markers", FakeArm._ns(msg))
            else:
                continue
            assert arm.published[key] == values
            n += 1
    assert n > 60


def test_record_without_a_driver_fails_clearly_and_leaves_no_bag(ros, tmp_path):
    out = tmp_path / "nothing"
    proc = subprocess.run(_record_cmd(out, "--timeout", "1.5"),  # the last --timeout wins
                          env=ros.env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "no /tendon_arm/tendon_states within 1.5 s" in proc.stderr
    assert "--start-mock" in proc.stderr
    assert not out.exists()
    bad = subprocess.run([*CLI, "record", "--out", str(out), "--physics", "x.yaml"],
                         env=ros.env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--physics applies only with --start-mock" in bad.stderr


# ----------------------------------------------------------------------------- end to end

def _children(pid: int) -> set[int]:
    kids = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.add(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.stack
def test_record_end_to_end_with_started_mock_and_driver(ros, tmp_path):
    """--start-mock: the real mock_hardware_node and driver_node as subprocesses; the bag has
    the driver's measured tensions and the mock's markers at its configured stations."""
    from tendon_arm_ros.recordings import RecordingError

    out = tmp_path / "e2e"
    log = tmp_path / "record.log"
    proc = _start(_record_cmd(out, "--start-mock", "--rate", "40", "--cycles", "5"), ros.env,
                  log)

    def recorded_enough() -> bool:
        """Read the bag while it is being written (flushed every second, salvaged)."""
        try:
            partial = read_bag(out)
        except RecordingError:
            return False
        return partial.n_samples > 30 and partial.tensions.max() > 5

    try:
        assert wait_for(recorded_enough, timeout=90, period=0.5), proc.poll()
        kids = _children(proc.pid)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
    output = log.read_text()
    assert proc.returncode == 130, output[-3000:]
    assert kids and wait_for(lambda: not any(_alive(k) for k in kids), timeout=10), \
        "mock/driver subprocesses still running"
    rec = read_bag(out)
    assert rec.n_samples > 30, output[-3000:]
    assert not any("not closed" in n for n in rec.skipped.notes)  # closed cleanly on SIGINT
    # The mock's default stations, read from its parameter and stored in the bag.
    assert rec.marker_names == ["m_1_50", "m_1_100", "m_2_50", "m_2_100", "m_3_50", "m_3_100"]
    assert np.all(np.isfinite(rec.markers))
    # The driver's measured tensions left the 2 N pretension (the schedule drove them) and
    # the mock's markers moved with them.  A slack tendon reads its load cell's noise
    # (0.03 N) around zero, which the reader keeps as data: nothing far below zero.
    assert rec.tensions.max() > 5 and rec.tensions.min() >= -0.5
    tip = rec.markers[:, -1]
    assert np.ptp(tip[:, :2], axis=0).max() > 2e-3
