"""``execute`` drives the real driver and mock over a pty: the mock's measured tip
follows the planned path."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import wait_for
from stack_helpers import Inbox, call

pytestmark = [pytest.mark.ros, pytest.mark.stack, pytest.mark.multithreaded,
              pytest.mark.slow]

GOAL = (0.15, 0.10, -1.30)
EXECUTE_RMS_M = 0.003  # planned vs measured tip at the waypoint times (docs/ros.md)
EXECUTE_SETTLED_M = 0.0006  # held at the goal after the motion (docs/ros.md)


def test_execute_makes_the_mock_follow_the_planned_path(ros, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.srv import GetPlan
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_srvs.srv import SetBool, Trigger
    from trajectory_msgs.msg import JointTrajectory

    from tendon_arm_ros.nodes import messages as m
    from tendon_arm_ros.nodes.bringup import Stack, StackConfig
    from tendon_arm_ros.nodes.ik_node import IkNode

    # 150 ms link timeout as in the demo: a 50 ms gap in the mock's stream on this shared
    # machine is the scheduler, and a lost link keeps the motors off until enable
    stack = Stack(StackConfig(nodes=("mock_hardware_node", "driver_node"),
                              overrides={"driver_node": {"link_timeout": 0.15}}),
                  env=ros.env, log_dir=tmp_path / "logs")
    stack.start()
    try:
        ik = ros.add(IkNode(context=ros.context, parameter_overrides=[
            Parameter("waypoints", value=40), Parameter("speed", value=0.05),
            Parameter("lead_time", value=1.0)]))
        probe = ros.node("execute_probe", namespace="/tendon_arm")
        measured = Inbox(probe, PoseStamped, "measured_tip", m.STATE_QOS)
        states = Inbox(probe, JointState, "tendon_states", m.STATE_QOS)
        sent = Inbox(probe, JointTrajectory, "executed_trajectory", m.PLAN_QOS)
        assert wait_for(lambda: len(states) > 20 and len(measured) > 20, timeout=40), \
            f"driver/mock not streaming; logs in {tmp_path / 'logs'}"
        # the ik node knows the arm's current tensions from the driver
        assert wait_for(lambda: ik.current_tensions() is not None, timeout=10)

        diagnostics = Inbox(probe, DiagnosticArray, "/diagnostics", 10)
        plan_client = probe.create_client(GetPlan, "plan")
        execute_client = probe.create_client(Trigger, "execute")
        enable_client = probe.create_client(SetBool, "enable")
        attempts = []
        for _attempt in range(3):
            outcome = _plan_execute_measure(ik, plan_client, execute_client, enable_client,
                                            measured, sent, diagnostics)
            attempts.append(outcome)
            if outcome["link_losses"] == 0:
                break
        print("\n" + "\n".join(
            f"tracking error along the path: RMS {a['rms'] * 1e3:.2f} mm, max "
            f"{a['max'] * 1e3:.2f} mm; settled at the goal: {a['final'] * 1e3:.2f} mm; "
            f"driver link losses during the motion: {a['link_losses']}" for a in attempts))
        clean = [a for a in attempts if a["link_losses"] == 0]
        # the driver went safe (motors off) in every attempt: what was measured is its
        # safety reaction, not the tracking; a failure, with what happened
        assert clean, (f"the driver lost its link to the mock during every attempt "
                       f"({[a['link_losses'] for a in attempts]} link losses); driver log in "
                       f"{tmp_path / 'logs'}")
        a = clean[0]
        # At the claims (docs/ros.md): the measured tip is on the plan at the waypoint
        # times to <= 3 mm RMS (0.77 mm measured on a quiet machine; before the driver kept
        # the trajectory's start stamp and learned its load following while moving, 1.9-2.8
        # mm quiet and 7.7 mm in a full-suite run), and holds the goal to <= 0.6 mm
        # (0.1-0.4 mm measured; the mock's capture adds 0.5 mm noise per sample).
        assert a["final"] <= EXECUTE_SETTLED_M
        assert a["rms"] <= EXECUTE_RMS_M
        # and it really moved: the goal is 14 cm from the straight arm's tip
        assert a["moved"] > 0.1
    finally:
        codes = stack.stop()
    assert all(c == 0 for c in codes.values()), codes


def _link_losses(diagnostics) -> int | None:
    for msg in reversed(diagnostics.messages):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if "link_losses" in values:
                return int(values["link_losses"])
    return None


def _plan_execute_measure(ik, plan_client, execute_client, enable_client, measured, sent,
                          diagnostics):
    """Plan from the arm's current tip to GOAL, execute, and measure along the path and
    5 s after arriving (the driver holds the last point); first wait until the arm hangs
    straight (at the start, or after the driver went safe in an earlier attempt)."""
    from nav_msgs.srv import GetPlan
    from std_srvs.srv import SetBool, Trigger

    from tendon_arm_ros.nodes import messages as m

    assert wait_for(lambda: _link_losses(diagnostics) is not None, timeout=10)
    assert wait_for(lambda: np.linalg.norm(m.position_of(measured.latest())[:2]) < 0.01,
                    timeout=15)
    # a lost link in an earlier attempt left the motors off until enable
    enabled = call(enable_client, SetBool.Request(data=True))
    assert enabled.success, enabled.message
    losses_before = _link_losses(diagnostics)
    request = GetPlan.Request()  # unset start: from the arm's current tip
    request.goal.header.frame_id = m.FRAME_ID
    request.goal.pose = m.pose(np.array(GOAL))
    response = call(plan_client, request)
    planned = np.array([m.position_of(p) for p in response.plan.poses])
    assert planned.shape == (40, 3)
    assert np.linalg.norm(planned[-1] - GOAL) < 1e-3
    plan = ik.last_plan
    n_sent = len(sent)
    result = call(execute_client, Trigger.Request())
    assert result.success, result.message
    assert wait_for(lambda: len(sent) > n_sent, timeout=10)
    start = m.stamp_to_seconds(sent.latest().header.stamp)
    end = start + plan.times[-1]
    # held: the samples 5 s to 5.5 s after the last point (the driver holds it); waits
    # for them, however late they arrive
    assert wait_for(lambda: m.stamp_to_seconds(measured.latest().header.stamp) > end + 5.5,
                    timeout=plan.times[-1] + 40)
    n_diag = len(diagnostics)
    assert wait_for(lambda: len(diagnostics) > n_diag, timeout=5)  # covers the motion
    samples = [(m.stamp_to_seconds(msg.header.stamp), m.position_of(msg))
               for msg in measured.messages]
    t = np.array([s for s, _ in samples])
    p = np.array([q for _, q in samples])
    tracked = np.stack([np.interp(start + plan.times, t, p[:, k]) for k in range(3)], axis=1)
    errors = np.linalg.norm(tracked - plan.tip_positions, axis=1)
    after = p[(t > end + 5.0) & (t <= end + 5.5)]
    assert len(after) >= 3, f"{len(after)} measured tips in the 0.5 s, 5 s after the motion"
    settled = after.mean(axis=0)
    before = p[t <= start]
    return {
        "rms": float(np.sqrt(np.mean(errors ** 2))),
        "max": float(errors.max()),
        "final": float(np.linalg.norm(settled - np.array(GOAL))),  # the goal itself
        "moved": float(np.linalg.norm(settled - before[-1])) if len(before) else 0.0,
        "link_losses": _link_losses(diagnostics) - losses_before,
    }


def test_execute_during_estop_is_refused_with_the_reason_and_never_runs(ros, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.srv import GetPlan
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_srvs.srv import SetBool, Trigger

    from tendon_arm_ros.nodes import messages as m
    from tendon_arm_ros.nodes.bringup import Stack, StackConfig
    from tendon_arm_ros.nodes.ik_node import IkNode

    stack = Stack(StackConfig(nodes=("mock_hardware_node", "driver_node"),
                              overrides={"driver_node": {"link_timeout": 0.15}}),
                  env=ros.env, log_dir=tmp_path / "logs")
    stack.start()
    try:
        ik = ros.add(IkNode(context=ros.context, parameter_overrides=[
            Parameter("waypoints", value=20), Parameter("speed", value=0.1)]))
        probe = ros.node("estop_probe", namespace="/tendon_arm")
        states = Inbox(probe, JointState, "tendon_states", m.STATE_QOS)
        measured = Inbox(probe, PoseStamped, "measured_tip", m.STATE_QOS)
        # the mock's motion capture too: the check below reads it (a separate topic,
        # discovered on its own)
        assert wait_for(lambda: len(states) > 20 and len(measured) > 5
                        and ik.current_tensions() is not None, 40), \
            f"driver or mock not streaming; logs in {tmp_path / 'logs'}"
        request = GetPlan.Request()
        request.goal.header.frame_id = m.FRAME_ID
        request.goal.pose = m.pose(np.array(GOAL))
        assert len(call(probe.create_client(GetPlan, "plan"), request).plan.poses) == 20
        execute = probe.create_client(Trigger, "execute")
        assert call(probe.create_client(Trigger, "estop"), Trigger.Request()).success
        refused = call(execute, Trigger.Request())
        assert not refused.success, refused.message
        assert "refused" in refused.message and "emergency stop" in refused.message, \
            refused.message
        # after reset_fault + enable nothing of that plan runs: the arm stays straight
        assert call(probe.create_client(Trigger, "reset_fault"), Trigger.Request()).success
        assert call(probe.create_client(SetBool, "enable"), SetBool.Request(data=True)).success
        t0 = m.stamp_to_seconds(measured.latest().header.stamp)
        assert wait_for(lambda: m.stamp_to_seconds(measured.latest().header.stamp)
                        > t0 + ik.last_plan.times[-1] + 1.0, 60)
        after = [m.position_of(p) for p in measured.messages
                 if m.stamp_to_seconds(p.header.stamp) > t0]
        assert max(np.linalg.norm(np.array(after)[:, :2], axis=1)) < 0.01  # never moved
        # and an execute the driver can run is answered as accepted
        accepted = call(execute, Trigger.Request())
        assert accepted.success and "the driver runs 20 points" in accepted.message, \
            accepted.message
    finally:
        stack.stop()
