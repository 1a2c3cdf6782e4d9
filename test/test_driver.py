"""Driver + mock end to end over DDS and a real pty, and every driver fault.

The mock hardware node runs in the test's context (its simulated device runs in a
process of its own, as a microcontroller would); the driver is a child process started
like a user would start it, in the test's domain.  Ground truth (the true tendon
tensions, the duty the device applies) comes from the device's telemetry.
"""

from __future__ import annotations

import itertools
import os
import re
import signal
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from tendon_arm_ros.hardware.driver import JOINT_NAMES
from tendon_arm_ros.interfaces import DRIVER_NODE
from tendon_arm_ros.nodes.mock_hardware_node import MockHardwareNode

pytestmark = [pytest.mark.ros, pytest.mark.stack]
_rigs = itertools.count()
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE)


def tolerance(command: np.ndarray) -> np.ndarray:
    return np.maximum(0.02 * np.asarray(command), 0.2)


class Rig:
    """Mock node + driver process + a tester node with every topic and service."""

    def __init__(self, ros, tmp_path, driver_params: dict | None = None,
                 mock_params: dict | None = None, wait_motors: bool = True) -> None:
        self.ros = ros
        # a namespace of its own: other engineers' stacks may share a domain id
        self.ns = NS = f"tendon_arm_test_{os.getpid()}_{next(_rigs)}"
        self.link = str(tmp_path / "tty_tendon_arm")
        overrides = [Parameter("port_link", value=self.link)]
        overrides += [Parameter(k, value=v) for k, v in (mock_params or {}).items()]
        self.mock = ros.add(MockHardwareNode(context=ros.context, namespace=NS,
                                             parameter_overrides=overrides))
        # 150 ms link timeout: on this shared machine a 50 ms gap in the mock's stream is
        # the scheduler, and a lost link now keeps the motors off until enable; the link
        # fault tests set the 50 ms default back
        params = {"port": self.link, "autostart": True, "diagnostics_rate": 5.0,
                  "link_timeout": 0.15}
        params.update(driver_params or {})
        args = [sys.executable, "-m", "tendon_arm_ros.nodes.driver_node", "--ros-args",
                "-r", f"__ns:=/{NS}"]
        for k, v in params.items():
            args += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        env = dict(ros.env, PYTHONPATH=os.pathsep.join(
            [str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]))
        self.driver = subprocess.Popen(args, env=env, stdout=subprocess.PIPE,
                                       stderr=subprocess.STDOUT, text=True)
        self.node = ros.node("driver_tester", namespace=NS)
        self.states: deque = deque(maxlen=4000)
        self.received = 0
        self.malformed: list = []
        self.stamped: deque = deque(maxlen=4000)  # (driver wall-clock stamp, efforts)
        self.diag: dict[str, tuple[int, str, dict]] = {}
        self.node.create_subscription(JointState, "tendon_states", self._on_state, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.command_pub = self.node.create_publisher(JointState, "tension_command",
                                                      COMMAND_QOS)
        self.trajectory_pub = self.node.create_publisher(JointTrajectory,
                                                         "tension_trajectory", COMMAND_QOS)
        self.clients = {name: self.node.create_client(kind, name) for name, kind in
                        (("enable", SetBool), ("estop", Trigger), ("reset_fault", Trigger),
                         ("tare", Trigger))}
        if wait_motors:
            ok = wait_for(lambda: len(self.states) > 20
                          and self.diag_value("control", "motors_on") == "True", 30.0)
        else:
            ok = wait_for(lambda: self.diag_level("link") is not None, 30.0)
        if not ok:
            self.close()
            raise AssertionError(f"driver did not come up: {self.output()}")

    # ---------------------------------------------------------------- io
    def _on_state(self, msg: JointState) -> None:
        if msg.header.frame_id != "tendon_arm_base" or list(msg.name) != list(JOINT_NAMES):
            self.malformed.append(msg)
        self.states.append((time.monotonic(), np.array(msg.effort), np.array(msg.position)))
        self.received += 1  # the deque keeps the last 4000: its length stops growing
        self.stamped.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                             np.array(msg.effort)))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        # one message's statuses replace the old ones in one assignment: a test reading
        # two statuses never sees one from this message and one from the previous
        statuses = {s.name.removeprefix("tendon_arm driver: "): (
            s.level[0] if isinstance(s.level, bytes) else int(s.level), s.message,
            {kv.key: kv.value for kv in s.values})
            for s in msg.status if s.hardware_id == f"tendon_arm@{self.link}"}
        self.diag = {**self.diag, **statuses}

    def diag_level(self, name: str) -> int | None:
        return self.diag.get(name, (None,))[0]

    def diag_message(self, name: str) -> str:
        return self.diag.get(name, (None, ""))[1]

    def diag_value(self, name: str, key: str) -> str | None:
        return self.diag.get(name, (None, "", {}))[2].get(key)

    def tension(self) -> np.ndarray:
        return self.states[-1][1]

    def true_tension(self) -> np.ndarray:
        return self.mock.device.latest.true_tensions

    def device_motors_on(self) -> bool:
        return self.mock.device.latest.motors_enabled

    def command(self, efforts, names=JOINT_NAMES) -> None:
        msg = JointState()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = "tendon_arm_base"
        msg.name = list(names)
        msg.effort = [float(e) for e in efforts]
        self.command_pub.publish(msg)

    def node_set(self, params: dict):
        """Set the driver's parameters atomically over its parameter service."""
        from rcl_interfaces.srv import SetParametersAtomically

        client = self.node.create_client(SetParametersAtomically,
                                         f"{DRIVER_NODE}/set_parameters_atomically")
        assert client.wait_for_service(timeout_sec=10.0)
        request = SetParametersAtomically.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in params.items()])
        future = client.call_async(request)
        assert wait_for(future.done, 15.0)
        return future.result().result

    def transition(self, transition_id: int) -> bool:
        """A lifecycle transition through the driver's standard change_state service."""
        from lifecycle_msgs.srv import ChangeState

        client = self.node.create_client(ChangeState, f"{DRIVER_NODE}/change_state")
        assert client.wait_for_service(timeout_sec=10.0)
        request = ChangeState.Request()
        request.transition.id = transition_id
        future = client.call_async(request)
        assert wait_for(future.done, 15.0)
        return future.result().success

    def call(self, name: str, request=None):
        client = self.clients[name]
        assert client.wait_for_service(timeout_sec=10.0), f"service {name} missing"
        request = request if request is not None else (
            SetBool.Request(data=True) if name == "enable" else Trigger.Request())
        future = client.call_async(request)
        assert wait_for(future.done, 15.0), f"service {name} did not answer"
        return future.result()

    def reached(self, command, use_truth: bool = True) -> bool:
        t = self.true_tension() if use_truth else self.tension()
        return bool(np.all(np.abs(t - command) <= tolerance(command)))

    def why(self) -> str:
        """What a failed assertion should show."""
        latest = self.mock.device.latest
        return (f"true {np.round(self.true_tension(), 2)} measured "
                f"{np.round(self.tension(), 2) if self.states else None}; device motors "
                f"{latest.motors_enabled}, watchdog trips {latest.watchdog_trips}; "
                f"link {self.diag.get('link', ('', ''))[1]}; control "
                f"{self.diag.get('control', ('', ''))[1]} {self.diag.get('control')}")

    def disturbances(self) -> tuple[str | None, str | None, int]:
        """Counters that a machine stall moves: link losses, host stalls, watchdog trips."""
        return (self.diag_value("link", "link_losses"), self.diag_value("control", "host_stalls"),
                self.mock.device.latest.watchdog_trips)

    def hold(self, command, seconds: float = 15.0) -> bool:
        """Publish ``command`` at 10 Hz until reached (true tension) or the deadline."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.command(command)
            if wait_for(lambda: self.reached(command), 0.1):
                return True
        return False

    def output(self) -> str:
        if self.driver.poll() is None:
            return "(driver still running)"
        return self.driver.stdout.read()[-3000:]

    def close(self) -> str:
        out = ""
        if self.driver.poll() is None:
            self.driver.send_signal(signal.SIGINT)
            try:
                out, _ = self.driver.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                self.driver.kill()
                out, _ = self.driver.communicate()
        return out or ""


@pytest.fixture
def rig_factory(ros, tmp_path):
    rigs = []

    def make(**kw) -> Rig:
        rigs.append(Rig(ros, tmp_path, **kw))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def set_mock(rig: Rig, **faults) -> None:
    result = rig.mock.set_parameters([Parameter(k, value=v) for k, v in faults.items()])
    assert all(r.successful for r in result), [r.reason for r in result]


# ---------------------------------------------------------------------- behaviour
def settle_time(samples: list[tuple[float, np.ndarray]], command: np.ndarray, t0: float,
                hold: float = 0.5) -> float | None:
    """Time from ``t0`` to the last sample outside the band, once the tensions have stayed
    inside it for ``hold`` seconds; None while not settled."""
    window = [(t, e) for t, e in samples if t > t0]
    if not window or window[-1][0] - t0 < hold:
        return None
    inside = np.all(np.abs(np.array([e for _, e in window]) - command) <= tolerance(command),
                    axis=1)
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        return 0.0
    if window[-1][0] - window[outside.max()][0] < hold:
        return None
    return window[outside.max() + 1][0] - t0


def test_all_nine_tensions_reached_and_settled(rig_factory) -> None:
    """Commanded tensions on all nine tendons reached within 2 % (or 0.2 N) and settled
    within 1 s, on every one of four steps.  The settle time is measured on the true
    tensions in the device's own time (its tick counter), so that a stall of the device
    process cannot stretch it; the driver-side settle time (wall clock, published
    tensions) is printed beside it.  A step during which the motors went off because the
    host stalled for longer than the link timeout or the device watchdog (a link loss or
    a watchdog trip: what a loaded machine does, not the control law) measures the safety
    reaction, so that step is repeated, up to ``attempts`` times per command, and every
    command must settle within 1 s on an attempt without one.  The same holds for a
    step that took longer than 1 s while the driver's host stalled (its loop unscheduled
    for more than 10 ms); a slow step without a stall is not repeated."""
    rig = rig_factory(driver_params={"link_timeout": 0.05})  # a stall is a link loss: repeated
    steps = [np.array([40, 10, 25, 15, 30, 5, 8, 12, 20.0]),
             np.array([12, 30, 6, 25, 8, 18, 15, 5, 10.0]),
             np.array([25, 25, 25, 10, 10, 10, 6, 6, 6.0]),
             np.array([8, 8, 8, 20, 20, 20, 12, 12, 12.0])]
    attempts = 6
    log = []  # (step, attempt, device settle s, published settle s, disturbances)
    settled_clean: dict[int, float] = {}
    for attempt in range(attempts):
        for k, command in enumerate(steps):
            if k in settled_clean:
                continue
            if not rig.device_motors_on():
                # a link loss or watchdog trip keeps the motors off until enable: as a user
                assert rig.call("enable").success, rig.why()
            if attempt > 0:  # a repeated step starts where it started the first time
                assert rig.hold(steps[k - 1], 20.0), rig.why()
            before = rig.disturbances()
            rig.command(command)
            t0_wall = time.monotonic()
            t0_dev = rig.mock.device.latest.sample * 1e-3

            def went_safe(b=before) -> bool:
                a = rig.disturbances()
                return a[0] != b[0] or a[2] != b[2]  # link losses, watchdog trips

            def settled(c=command, t=t0_dev) -> bool:
                rig.command(c)
                hist = [(s * 1e-3, e) for s, e in list(rig.mock.device.history)]
                return settle_time(hist, c, t) is not None or went_safe()
            assert wait_for(settled, 20.0, period=0.1), f"not settled on {command}: {rig.why()}"
            if went_safe():  # the motors went off before the step settled: repeated
                log.append((k, attempt, float("nan"), float("nan"), ["went safe"]))
                continue
            hist = [(s * 1e-3, e) for s, e in list(rig.mock.device.history)]
            device = settle_time(hist, command, t0_dev)
            assert wait_for(lambda c=command, t=t0_wall: settle_time(
                [(tt, e) for tt, e, _ in list(rig.states)], c, t) is not None, 10.0)
            published = settle_time([(t, e) for t, e, _ in list(rig.states)], command, t0_wall)
            after = rig.disturbances()
            changed = [name for name, b, a in zip(("link losses", "host stalls",
                                                   "watchdog trips"), before, after,
                                                  strict=True) if b != a]
            log.append((k, attempt, device, published, changed))
            # host stalls (> 10 ms without the loop) are reported and usually cost little;
            # a step that missed the second while the host stalled the driver is repeated
            # (on a loaded VM a stall of tens of ms mid-step costs hundreds); one that
            # missed it without a stall is the control law's and fails below
            slowed = "host stalls" in changed and device > 1.0
            if not ({"link losses", "watchdog trips"} & set(changed) or slowed):
                settled_clean[k] = device
        if len(settled_clean) == len(steps):
            break
    print("settle times (step, attempt, device s, published s, disturbed by):\n  "
          + "\n  ".join(f"{k} {a} {d:.3f} {p:.3f} {x or ''}" for k, a, d, p, x in log))
    assert not rig.malformed, rig.malformed[0]  # frame id and joint names on every state
    missing = [k for k in range(len(steps)) if k not in settled_clean]
    assert not missing, (f"steps {missing} were disturbed by the machine in all {attempts} "
                         f"attempts: {log}")
    assert max(settled_clean.values()) <= 1.0, f"settle times {settled_clean}: {log}"


def trajectory(points, stamp: float | None = None) -> JointTrajectory:
    """A tension trajectory of (time_from_start, effort for all nine) points."""
    traj = JointTrajectory()
    traj.header.frame_id = "tendon_arm_base"
    if stamp is not None:
        traj.header.stamp.sec = int(stamp)
        traj.header.stamp.nanosec = int((stamp % 1) * 1e9)
    traj.joint_names = list(JOINT_NAMES)
    for t, e in points:
        pt = JointTrajectoryPoint()
        pt.time_from_start.sec, pt.time_from_start.nanosec = int(t), int((t % 1) * 1e9)
        pt.effort = [float(e)] * 9
        traj.points.append(pt)
    return traj


def test_trajectory_is_interpolated_in_time(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 5.0)), rig.why()
    traj = trajectory(((0.0, 5.0), (1.5, 20.0), (2.0, 20.0)))
    t0 = time.time()  # the driver stamps its states with the node's clock (system time)
    rig.trajectory_pub.publish(traj)
    assert wait_for(lambda: rig.reached(np.full(9, 20.0)), 15.0), rig.why()
    # interpolated over the 1.5 s from 5 to 20 N: 0.9 s from 20 to 80 % (ramp_rise_time)
    rise = ramp_rise_time(rig, t0, 5.0, 20.0)
    assert 0.6 <= rise <= 1.5, f"20-80 % of the ramp took {rise:.3f} s (0.9 s planned)"


def _states_after(rig: Rig, t: float) -> list[np.ndarray]:
    return [e for s, e in list(rig.stamped) if s > t]


def ramp_rise_time(rig: Rig, t0: float, low: float, high: float) -> float:
    """Seconds the published mean tension took from 20 % to 80 % of a ramp from ``low``
    to ``high``, in the driver's own stamps after ``t0``.  Interpolated over T seconds
    that is 0.6 T; a jump (the slew limit, then the ~0.08 s loop) takes ~0.15 s.  The
    delivery delay of the message and stalls of the test do not enter.  A driver loop
    starved on a loaded machine stretches it (1.77 s measured for a planned 1.2 s, 1.2 s
    when not loaded): the callers allow from 2/3 of the planned time (a jump fails) to
    5/3 of it (a trajectory timed twice too slow fails)."""
    rows = [(t, float(np.mean(e))) for t, e in list(rig.stamped) if t > t0]

    def crossing(level: float) -> float:
        return next(t for t, e in rows if e >= level)
    rise = crossing(low + 0.8 * (high - low)) - crossing(low + 0.2 * (high - low))
    print(f"20-80 % of the ramp {low:g} -> {high:g} N in {rise:.3f} s")
    return rise


def test_trajectory_ramps_to_its_first_point_and_holds_the_last(rig_factory) -> None:
    """As joint_trajectory_controller: from the command in force to points[0] over its
    time_from_start (not a jump at the slew limit), then the last point held long after
    command_timeout (a trajectory is not a dead-man command)."""
    rig = rig_factory(driver_params={"command_timeout": 0.5})
    assert rig.hold(np.full(9, 5.0)), rig.why()
    t0 = time.time()
    rig.trajectory_pub.publish(trajectory(((2.0, 25.0),)))  # one point, 2 s out
    goal = np.full(9, 25.0)
    assert wait_for(lambda: rig.reached(goal), 15.0), rig.why()
    # ramped over the point's 2 s (1.2 s from 20 to 80 %), not a jump at the slew limit
    rise = ramp_rise_time(rig, t0, 5.0, 25.0)
    assert 0.8 <= rise <= 2.0, f"20-80 % of the ramp to points[0] took {rise:.3f} s (1.2 s)"
    # long after the last point (4x command_timeout): still holding the goal
    assert wait_for(lambda: _states_after(rig, t0 + 2.0 + 4 * 0.5)
                    and rig.diag_value("control", "command") == "holding", 15.0), rig.why()
    assert rig.reached(goal), rig.why()
    assert rig.diag_level("control") == 0, rig.diag.get("control")
    assert "holding the trajectory's last point" in rig.diag_message("control")


def test_trajectory_stamps_far_in_the_past_start_now_far_ahead_are_rejected(
        rig_factory) -> None:
    rig = rig_factory(driver_params={"command_timeout": 60.0})
    assert rig.hold(np.full(9, 6.0)), rig.why()
    rejected = int(rig.diag_value("control", "rejected_commands"))
    # an hour ahead: rejected with the reason, the previous command holds
    rig.trajectory_pub.publish(trajectory(((1.0, 30.0),), stamp=time.time() + 3600.0))
    assert wait_for(lambda: rig.diag_value("control", "rejected_commands")
                    == str(rejected + 1), 10.0), rig.diag.get("control")
    assert "s ahead of the driver's clock" in rig.diag_value("control", "last_rejection")
    assert rig.diag_value("control", "command") == "active"
    assert wait_for(lambda: rig.reached(np.full(9, 6.0)), 10.0), rig.why()
    # an hour in the past: starts now from the command in force, ramping to points[0]
    t0 = time.time()
    rig.trajectory_pub.publish(trajectory(((2.0, 26.0),), stamp=t0 - 3600.0))
    assert wait_for(lambda: rig.reached(np.full(9, 26.0)), 15.0), rig.why()
    # ramped over the point's 2 s from now (1.2 s from 20 to 80 %), not jumped to its end
    rise = ramp_rise_time(rig, t0, 6.0, 26.0)
    assert 0.8 <= rise <= 2.0, f"20-80 % of the ramp took {rise:.3f} s (1.2 s planned)"


def test_link_loss_drops_the_trajectory_and_nothing_moves_until_enable(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 5.0)), rig.why()
    rig.trajectory_pub.publish(trajectory(((4.0, 40.0), (8.0, 40.0))))
    assert wait_for(lambda: rig.diag_value("control", "command") == "trajectory"
                    and rig.true_tension().min() > 10.0, 10.0), rig.why()  # mid-motion
    set_mock(rig, fault_unplugged=True)
    assert wait_for(lambda: rig.diag_level("link") == 2, 10.0), rig.diag.get("link")
    set_mock(rig, fault_unplugged=False)
    assert wait_for(lambda: rig.diag_level("link") == 0, 15.0), rig.diag.get("link")
    # reconnected: the motors stay off, the old trajectory is gone
    n = rig.received
    assert wait_for(lambda: rig.received > n + 400, 15.0)  # 2 s of fresh readings (200 Hz)
    assert rig.diag_value("control", "motors_on") == "False"
    assert not rig.device_motors_on() and np.all(rig.mock.device.latest.duty == 0)
    assert "link lost" in rig.diag_value("control", "dropped")
    assert "call enable" in rig.diag_message("control")
    refused = int(rig.diag_value("control", "rejected_commands"))
    rig.trajectory_pub.publish(trajectory(((1.0, 30.0),)))  # motors off: refused
    assert wait_for(lambda: rig.diag_value("control", "rejected_commands")
                    == str(refused + 1), 10.0), rig.diag.get("control")
    assert "motors off" in rig.diag_value("control", "last_rejection")
    # enable: the pretension, not the old trajectory's 40 N (resumed, its points now in
    # the past, it would command its last point at once)
    assert rig.call("enable").success
    t0 = time.time()
    assert wait_for(lambda: _states_after(rig, t0 + 3.0), 20.0), rig.why()
    assert rig.diag_value("control", "command") == "none"
    assert rig.reached(np.full(9, 2.0)), rig.why()
    assert max(e.max() for e in _states_after(rig, t0)) < 10.0


def test_trajectory_during_estop_is_refused_and_never_runs(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 5.0)), rig.why()
    assert rig.call("estop").success
    refused = int(rig.diag_value("control", "rejected_commands"))
    rig.trajectory_pub.publish(trajectory(((1.0, 30.0),)))
    assert wait_for(lambda: rig.diag_value("control", "rejected_commands")
                    == str(refused + 1), 10.0), rig.diag.get("control")
    assert "emergency stop" in rig.diag_value("control", "last_rejection")
    assert rig.call("reset_fault").success and rig.call("enable").success
    t0 = time.time()
    assert wait_for(lambda: _states_after(rig, t0 + 2.0), 20.0), rig.why()
    assert max(e.max() for e in _states_after(rig, t0)) < 10.0  # the 30 N never ran


# ---------------------------------------------------------------------- faults
def test_invalid_commands_rejected_previous_setpoint_holds(rig_factory) -> None:
    rig = rig_factory(driver_params={"command_timeout": 60.0})  # the good one stays fresh
    good = np.full(9, 15.0)
    assert rig.hold(good), rig.why()
    bad = [
        ([float("nan")] + [15.0] * 8, JOINT_NAMES, "finite"),
        ([float("inf")] * 9, JOINT_NAMES, "finite"),
        ([15.0] * 8, JOINT_NAMES[:8], "missing joint"),
        ([15.0] * 9, [*JOINT_NAMES[:8], "tendon_4_1"], "unknown joint"),
        ([15.0] * 8 + [400.0], JOINT_NAMES, "outside"),
        ([15.0] * 8 + [-1.0], JOINT_NAMES, "outside"),
        ([15.0] * 8, (), "expected 9 efforts"),
    ]
    for k, (efforts, names, reason) in enumerate(bad, start=1):
        rig.command(efforts, names)
        assert wait_for(lambda k=k: rig.diag_value("control", "rejected_commands") == str(k),
                        5.0), f"command {k} not rejected: {rig.diag.get('control')}"
        assert reason in rig.diag_value("control", "last_rejection")
    traj = JointTrajectory()
    traj.joint_names = list(JOINT_NAMES)
    for t in (1.0, 0.5):  # time going backwards
        pt = JointTrajectoryPoint(effort=[15.0] * 9)
        pt.time_from_start.sec = int(t)
        pt.time_from_start.nanosec = int((t % 1) * 1e9)
        traj.points.append(pt)
    rig.trajectory_pub.publish(traj)
    assert wait_for(lambda: "strictly increasing" in (rig.diag_value(
        "control", "last_rejection") or ""), 10.0)
    # the previous setpoint held throughout
    assert wait_for(lambda: rig.reached(good), 10.0), rig.true_tension()
    assert rig.diag_value("control", "motors_on") == "True"
    assert rig.hold(np.full(9, 22.0)), rig.why()  # a valid command is obeyed again


def test_stale_command_holds_safe_pretension(rig_factory) -> None:
    rig = rig_factory(driver_params={"command_timeout": 1.5})
    command = np.full(9, 25.0)
    rig.command(command)  # once, never refreshed
    assert wait_for(lambda: "stale" in rig.diag_message("control"), 10.0)
    # it was obeyed while fresh: the tensions came close before the timeout
    assert max(e.min() for _, e in list(rig.mock.device.history)) > 15.0
    assert rig.diag_level("control") == 1  # WARN
    pretension = np.full(9, 2.0)  # tension_min
    assert wait_for(lambda: rig.reached(pretension), 10.0), rig.true_tension()
    assert rig.diag_value("control", "motors_on") == "True"  # holding, not dropped
    assert rig.hold(np.full(9, 10.0)), rig.why()
    assert wait_for(lambda: rig.diag_value("control", "command") == "active", 10.0)


def _link_fault_and_recovery(rig: Rig, fault: dict, clear: dict, expect: str) -> None:
    command = np.full(9, 20.0)
    assert rig.hold(command), rig.why()
    losses = int(rig.diag_value("link", "link_losses"))
    set_mock(rig, **fault)
    assert wait_for(lambda: rig.diag_level("link") == 2, 10.0), rig.diag.get("link")
    message = rig.diag_message("link")
    assert expect in message, message
    # safe state: the driver stopped the motors and the device applies no duty
    assert wait_for(lambda: rig.diag_value("control", "motors_on") == "False", 10.0)
    assert wait_for(lambda: not rig.device_motors_on(), 10.0)
    assert np.all(rig.mock.device.latest.duty == 0)
    assert int(rig.diag_value("link", "link_losses")) == losses + 1
    detected = re.search(r"no valid frame for (\d+) ms", message)
    if detected:  # the detection delay behind the safe state (link_timeout 50 ms)
        assert int(detected.group(1)) <= 250, message
    set_mock(rig, **clear)
    assert wait_for(lambda: rig.diag_level("link") == 0, 10.0), rig.diag.get("link")
    # never move unasked: the motors stay off until enable
    assert wait_for(lambda: "call enable" in rig.diag_message("control"), 10.0), \
        rig.diag.get("control")
    assert not rig.device_motors_on()
    assert rig.call("enable").success
    assert wait_for(lambda: rig.diag_value("control", "motors_on") == "True", 10.0)
    assert rig.hold(command), f"no recovery of the tensions: {rig.why()}"


def test_no_reply_goes_safe_and_recovers(rig_factory) -> None:
    rig = rig_factory(driver_params={"link_timeout": 0.05})
    _link_fault_and_recovery(rig, {"fault_drop_fraction": 1.0}, {"fault_drop_fraction": 0.0},
                             "no reply")


def test_corrupt_reply_goes_safe_and_recovers(rig_factory) -> None:
    rig = rig_factory(driver_params={"link_timeout": 0.05})
    _link_fault_and_recovery(rig, {"fault_corrupt_fraction": 1.0},
                             {"fault_corrupt_fraction": 0.0}, "corrupt reply")
    assert int(rig.diag_value("link", "bad_crc")) + int(rig.diag_value("link", "bad_cobs")) \
        + int(rig.diag_value("link", "truncated")) > 50


def test_port_vanishing_reconnects_without_restart(rig_factory) -> None:
    rig = rig_factory(driver_params={"link_timeout": 0.05})
    reconnects = int(rig.diag_value("link", "reconnects"))
    _link_fault_and_recovery(rig, {"fault_unplugged": True}, {"fault_unplugged": False},
                             "vanished")
    assert int(rig.diag_value("link", "reconnects")) == reconnects + 1
    assert rig.driver.poll() is None  # the same driver process


def test_over_tension_abort_latches_until_reset(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 10.0)), rig.why()
    set_mock(rig, fault_stuck_load_cell=5, fault_stuck_load_cell_newtons=400.0)
    assert wait_for(lambda: "abort limit" in rig.diag_message("control"), 10.0)
    assert rig.diag_level("control") == 2
    # the latch can come from a frame read between two states: the channels' status
    # names the reading with the next state's diagnostics
    assert wait_for(lambda: rig.diag_level("channels") == 2, 2.0), rig.diag.get("channels")
    assert "tendon_2_2" in rig.diag_message("channels")
    assert wait_for(lambda: not rig.device_motors_on(), 10.0)
    assert not rig.call("enable").success  # latched
    refused = rig.call("reset_fault")
    assert not refused.success and "still above" in refused.message
    set_mock(rig, fault_stuck_load_cell=0)
    assert wait_for(lambda: rig.tension()[4] < 50.0, 10.0)
    assert rig.diag_value("control", "motors_on") == "False"  # still latched
    assert rig.call("reset_fault").success
    assert rig.call("enable").success
    assert wait_for(lambda: rig.diag_value("control", "motors_on") == "True"
                    and rig.diag_level("control") != 2 and rig.diag_level("channels") == 0, 10.0)
    assert rig.hold(np.full(9, 10.0)), rig.why()


def test_estop_turns_motors_off_until_reset(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 15.0)), rig.why()
    response = rig.call("estop")
    assert response.success and "emergency stop" in response.message
    assert wait_for(lambda: not rig.device_motors_on(), 10.0)
    assert np.all(rig.mock.device.latest.duty == 0)
    assert wait_for(lambda: rig.diag_message("control") == "emergency stop", 10.0)
    assert rig.diag_level("control") == 2
    enable = rig.call("enable")
    assert not enable.success and "reset_fault" in enable.message
    assert rig.call("reset_fault").success and rig.call("enable").success
    assert rig.hold(np.full(9, 15.0)), rig.why()


def test_stalled_motor_faults_and_recovers(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 5.0)), rig.why()
    set_mock(rig, fault_stall_motor=2)

    def stalled() -> bool:
        rig.command(np.full(9, 40.0))  # tendon_1_2 cannot follow: full duty, no motion
        return "stalled" in rig.diag_message("control")
    assert wait_for(stalled, 10.0, period=0.1), rig.diag.get("control")
    assert "tendon_1_2" in rig.diag_message("control")
    assert rig.diag_level("channels") == 2 and rig.diag_level("control") == 2
    assert wait_for(lambda: not rig.device_motors_on(), 10.0)
    assert not rig.call("enable").success  # latched
    set_mock(rig, fault_stall_motor=0)
    assert rig.call("reset_fault").success and rig.call("enable").success
    assert rig.hold(np.full(9, 12.0)), rig.why()


def test_stuck_load_cell_faults_and_recovers(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 8.0)), rig.why()
    set_mock(rig, fault_stuck_load_cell=7)  # tendon_3_1 repeats its last reading
    assert wait_for(lambda: "load cell stuck" in rig.diag_message("control"), 10.0), \
        rig.diag.get("control")
    assert "tendon_3_1" in rig.diag_message("control") and rig.diag_level("channels") == 2
    assert wait_for(lambda: not rig.device_motors_on(), 10.0)
    set_mock(rig, fault_stuck_load_cell=0)
    assert rig.call("reset_fault").success and rig.call("enable").success
    assert rig.hold(np.full(9, 8.0)), rig.why()


def test_device_watchdog_stops_the_motors_when_the_host_dies(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 15.0)), rig.why()
    trips = rig.mock.device.latest.watchdog_trips
    rig.driver.kill()  # no goodbye frame: only the firmware-side watchdog can act
    assert wait_for(lambda: rig.mock.device.latest.watchdog_trips > trips, 10.0)
    assert not rig.device_motors_on() and np.all(rig.mock.device.latest.duty == 0)
    # the tendons relax (the back-driven motors pay out): nothing is wound any further
    assert wait_for(lambda: np.all(rig.true_tension() < 15.0 * 0.9), 10.0), rig.true_tension()


def _median_interval(stamps: list[float]) -> float:
    return float(np.median(np.diff(np.asarray(stamps))))


def test_parameters_hold_while_active(rig_factory) -> None:
    """Run-time parameters take effect at once; configure-time ones are refused while the
    driver is configured, with the reason, and the old value holds."""
    rig = rig_factory()
    result = rig.node_set({"kp": [1e-3] * 9})
    assert not result.successful and "read at configure" in result.reason, result.reason
    # tendon_states at 20 Hz instead of 200 Hz: the stamps are 50 ms apart, not 5 ms
    assert rig.node_set({"state_publish_rate": 20.0}).successful
    n = len(rig.stamped)
    assert wait_for(lambda: len(rig.stamped) > n + 25, 20.0)
    assert _median_interval([s for s, _ in list(rig.stamped)[n + 5:]]) > 0.03
    assert rig.node_set({"state_publish_rate": 200.0}).successful
    n = len(rig.stamped)
    assert wait_for(lambda: len(rig.stamped) > n + 200, 20.0)
    assert _median_interval([s for s, _ in list(rig.stamped)[n + 50:]]) < 0.02
    # the dead-man timeout of a streamed command, changed at run time
    assert rig.node_set({"command_timeout": 0.3}).successful
    rig.command(np.full(9, 12.0))  # once
    assert wait_for(lambda: rig.diag_value("control", "command") == "stale", 10.0), \
        rig.diag.get("control")


def test_lifecycle_and_tare_zeroes_load_cell_offsets(rig_factory) -> None:
    """Configure only (port open, motors never on, tendons slack), tare, then activate."""
    rig = rig_factory(driver_params={"autostart": False}, wait_motors=False)
    assert rig.diag_message("link") == "not configured"
    assert not rig.call("enable").success  # not active yet
    assert rig.transition(1)  # configure: open + handshake
    assert wait_for(lambda: rig.diag_value("link", "state") == "ok", 10.0)
    refused = rig.call("enable")  # configured, not active: refused with the reason
    assert not refused.success and "not active" in refused.message, refused.message
    assert rig.diag_value("control", "motors_on") == "False"
    assert np.all(rig.true_tension() == 0.0)
    shifted = [o + 500.0 for o in rig.mock.get_parameter("load_cell_offset").value]
    set_mock(rig, load_cell_offset=shifted)  # the load cells drift by +0.5 N
    response = rig.call("tare")
    assert response.success, response.message
    assert rig.transition(3)  # activate: motors on
    assert wait_for(lambda: len(rig.states) > 20, 10.0)  # states only while active
    assert rig.diag_value("control", "motors_on") == "True" or wait_for(
        lambda: rig.diag_value("control", "motors_on") == "True", 10.0)
    refused = rig.call("tare")
    assert not refused.success and "disabled" in refused.message
    command = np.full(9, 10.0)
    assert rig.hold(command), rig.why()  # the tared calibration reads true tensions
    assert wait_for(lambda: np.all(np.abs(rig.tension() - command) < 0.3), 10.0)


def test_with_enable_on_activate_false_activate_leaves_the_motors_off_until_enable(
        rig_factory) -> None:
    """What a respawned driver runs with (bringup): active, streaming, motors off."""
    rig = rig_factory(driver_params={"enable_on_activate": False}, wait_motors=False)
    assert wait_for(lambda: len(rig.states) > 20 and rig.diag_value("link", "state") == "ok",
                    30.0), rig.why()
    assert rig.diag_value("control", "motors_on") == "False"
    assert "call enable" in rig.diag_message("control")
    assert not rig.device_motors_on()
    assert rig.call("enable").success
    assert wait_for(lambda: rig.diag_value("control", "motors_on") == "True", 10.0)
    assert rig.hold(np.full(9, 6.0)), rig.why()


# ---------------------------------------------------------------------- the action
def _send_goal(rig: Rig, traj: JointTrajectory, feedback: list | None = None, **goal_fields):
    """Send a FollowTensionTrajectory goal; (goal handle, result future)."""
    from tendon_arm_interfaces.action import FollowTensionTrajectory

    from tendon_arm_ros.nodes.action_client import SafeActionClient as ActionClient

    client = getattr(rig, "_follow", None) or ActionClient(
        rig.node, FollowTensionTrajectory, "follow_tension_trajectory")
    rig._follow = client
    assert client.wait_for_server(timeout_sec=10.0)
    goal = FollowTensionTrajectory.Goal(trajectory=traj, **goal_fields)
    sent = client.send_goal_async(goal, feedback_callback=(
        (lambda fb: feedback.append(fb.feedback)) if feedback is not None else None))
    assert wait_for(sent.done, 15.0)
    handle = sent.result()
    assert handle.accepted
    return handle, handle.get_result_async()


def test_action_runs_a_trajectory_with_feedback_and_a_result(rig_factory) -> None:
    from tendon_arm_interfaces.action import FollowTensionTrajectory
    from tendon_arm_interfaces.msg import TensionTolerance

    r = FollowTensionTrajectory.Result
    rig = rig_factory()
    assert rig.hold(np.full(9, 5.0)), rig.why()
    feedback: list = []
    handle, result = _send_goal(
        rig, trajectory(((1.0, 15.0), (1.5, 15.0))), feedback,
        goal_tolerance=[TensionTolerance(name=n, tension=1.0) for n in JOINT_NAMES])
    assert wait_for(result.done, 30.0), rig.why()
    assert result.result().result.error_code == r.SUCCESSFUL, result.result().result
    assert feedback and list(feedback[-1].joint_names) == list(JOINT_NAMES)
    last = feedback[-1]
    np.testing.assert_allclose(last.desired.effort, 15.0)
    np.testing.assert_allclose(np.array(last.desired.effort) - np.array(last.actual.effort),
                               last.error.effort)
    assert rig.reached(np.full(9, 15.0)), rig.why()  # and it holds there
    # cancel mid-motion: the goal ends cancelled, the command in force is held
    handle, result = _send_goal(rig, trajectory(((4.0, 35.0),)))
    assert wait_for(lambda: rig.diag_value("control", "command") == "trajectory"
                    and rig.true_tension().min() > 20.0, 15.0), rig.why()
    cancel = handle.cancel_goal_async()
    assert wait_for(cancel.done, 10.0) and wait_for(result.done, 15.0)
    assert "cancelled" in result.result().result.error_string
    assert wait_for(lambda: rig.diag_value("control", "command") == "holding", 10.0)
    held = rig.true_tension()
    assert np.all(held < 34.0) and np.all(held > 19.0), held  # not at 35 N, not dropped
    # a newer goal replaces the running one; a path tolerance that cannot hold aborts
    _first, first_result = _send_goal(rig, trajectory(((5.0, 10.0),)))
    _second, second_result = _send_goal(
        rig, trajectory(((0.5, 40.0),)),
        path_tolerance=[TensionTolerance(name="tendon_1_1", tension=0.01)])
    assert wait_for(first_result.done, 15.0) and wait_for(second_result.done, 15.0)
    assert first_result.result().result.error_code == r.REPLACED
    aborted = second_result.result().result
    assert aborted.error_code == r.PATH_TOLERANCE_VIOLATED, aborted
    assert "tendon_1_1" in aborted.error_string


def test_action_refuses_with_the_reason_while_the_driver_cannot_run(rig_factory) -> None:
    from tendon_arm_interfaces.action import FollowTensionTrajectory

    r = FollowTensionTrajectory.Result
    rig = rig_factory()
    assert rig.call("estop").success
    _, result = _send_goal(rig, trajectory(((1.0, 20.0),)))
    assert wait_for(result.done, 15.0)
    refused = result.result().result
    assert refused.error_code == r.FAULTED and "emergency stop" in refused.error_string
    assert rig.call("reset_fault").success  # motors still off: not enabled
    _, result = _send_goal(rig, trajectory(((1.0, 20.0),)))
    assert wait_for(result.done, 15.0)
    refused = result.result().result
    assert refused.error_code == r.NOT_ENABLED and "call enable" in refused.error_string
    assert rig.call("enable").success
    _, result = _send_goal(rig, trajectory(((1.0, 20.0),), stamp=time.time() + 3600.0))
    assert wait_for(result.done, 15.0)
    refused = result.result().result
    assert refused.error_code == r.INVALID_GOAL and "ahead" in refused.error_string
    bad = trajectory(((1.0, 20.0),))
    bad.joint_names[0] = "tendon_9_9"
    _, result = _send_goal(rig, bad)
    assert wait_for(result.done, 15.0)
    assert result.result().result.error_code == r.INVALID_JOINTS


# ---------------------------------------------------------------------- staleness
def test_during_a_link_outage_nothing_old_is_published_as_current(rig_factory) -> None:
    """No tendon_states (and so no fk tip) without a fresh reading; the link status says
    since when; after the recovery the stream resumes with fresh stamps."""
    from geometry_msgs.msg import PoseStamped

    from tendon_arm_ros.nodes.fk_node import FkNode

    rig = rig_factory()
    rig.ros.add(FkNode(context=rig.ros.context, namespace=rig.ns))
    tips: deque = deque(maxlen=4000)
    rig.node.create_subscription(PoseStamped, "tip_pose", lambda msg: tips.append(
        msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9), 10)
    assert wait_for(lambda: len(tips) > 20, 20.0), "fk node not publishing"
    set_mock(rig, fault_drop_fraction=1.0)
    assert wait_for(lambda: "tendon_states paused" in rig.diag_message("link"), 10.0), \
        rig.diag.get("link")
    last_good = float(rig.diag_value("link", "state_stamp"))
    # two more diagnostics later (>= 2 periods of the outage), still nothing newer
    seen = []
    assert wait_for(lambda: seen.append(rig.diag_value("link", "state_age_s")) or
                    len({s for s in seen if s}) >= 3, 10.0)
    assert float(rig.diag_value("link", "state_age_s")) > 0.2
    assert max(s for s, _ in list(rig.stamped)) <= last_good + 1e-6
    assert max(tips) <= last_good + 1e-6
    assert rig.diag_level("link") == 2
    set_mock(rig, fault_drop_fraction=0.0)
    assert wait_for(lambda: rig.diag_level("link") == 0, 15.0), rig.diag.get("link")
    assert wait_for(lambda: max(tips) > last_good + 0.2, 10.0)  # fresh again


# ---------------------------------------------------------------------- node clock
def test_trajectory_times_are_on_the_node_clock_with_sim_time(ros, rig_factory) -> None:
    """use_sim_time: the test's /clock runs at a quarter of real time; the trajectory's
    ramp follows it (half-way at 1 of 2 simulated seconds), where wall time would be 4 s
    on and long past the ramp's end."""
    import threading

    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

    sim_start = 1000.0
    sim_now = [sim_start]
    sim_rate = 0.25  # simulated seconds per wall second
    stop = threading.Event()

    def run_clock(pub) -> None:
        t0 = time.monotonic()
        while not stop.wait(0.005):
            sim_now[0] = sim_start + sim_rate * (time.monotonic() - t0)
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = int(sim_now[0]), int((sim_now[0] % 1) * 1e9)
            pub.publish(msg)

    # the clock runs before the driver starts: its timers are on sim time
    pub = ros.node("sim_clock").create_publisher(Clock, "/clock", QoSProfile(depth=10))
    ticker = threading.Thread(target=run_clock, args=(pub,), daemon=True)
    ticker.start()
    try:
        rig = rig_factory(driver_params={"use_sim_time": True})
        assert rig.hold(np.full(9, 5.0)), rig.why()
        assert abs(max(s for s, _ in list(rig.stamped)) - sim_now[0]) < 1.0  # sim stamps
        start = sim_now[0] + 0.5
        rig.trajectory_pub.publish(trajectory(((2.0, 25.0),), stamp=start))
        assert wait_for(lambda: _states_after(rig, start + 1.1), 60.0), rig.why()
        mid = [e for s, e in list(rig.stamped) if start + 0.9 < s < start + 1.1]
        assert mid, "no states half-way"
        assert np.all((np.mean(mid, axis=0) > 12.0) & (np.mean(mid, axis=0) < 18.0)), mid[-1]
    finally:
        stop.set()
        ticker.join(timeout=2.0)


def test_deactivate_drops_the_trajectory_and_activate_does_not_resume_it(rig_factory) -> None:
    rig = rig_factory()
    assert rig.hold(np.full(9, 5.0)), rig.why()
    rig.trajectory_pub.publish(trajectory(((4.0, 30.0), (10.0, 30.0))))
    assert wait_for(lambda: rig.diag_value("control", "command") == "trajectory"
                    and rig.true_tension().min() > 8.0, 10.0), rig.why()
    assert rig.transition(4)  # deactivate: motors off
    assert wait_for(lambda: not rig.device_motors_on(), 10.0)
    assert wait_for(lambda: rig.diag_value("control", "dropped") == "motors disabled", 10.0)
    assert rig.transition(3)  # activate: motors on, holding the pretension only
    t0 = time.time()
    assert wait_for(lambda: _states_after(rig, t0 + 3.0), 20.0), rig.why()
    assert rig.diag_value("control", "command") == "none"
    assert max(e.max() for e in _states_after(rig, t0 + 2.0)) < 10.0, rig.why()
