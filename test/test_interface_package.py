"""The generated interface package tendon_arm_interfaces over DDS: an rclpy action server
and client of FollowTensionTrajectory exchange goal, feedback, result and cancel, and the
types have the shapes the docs promise (docs/ros.md, "Interfaces")."""

from __future__ import annotations

import threading

import pytest
from conftest import wait_for

pytestmark = [pytest.mark.ros, pytest.mark.multithreaded]

JOINTS = [f"tendon_{s}_{k}" for s in (1, 2, 3) for k in (1, 2, 3)]
ACTION = "follow_tension_trajectory"


def test_result_codes_and_fields_match_follow_joint_trajectory():
    from tendon_arm_interfaces.action import FollowTensionTrajectory as Follow
    from tendon_arm_interfaces.msg import PlanStatus
    from tendon_arm_interfaces.srv import PlanPath

    result = Follow.Result
    # control_msgs/FollowJointTrajectory's codes, then the driver's own (all distinct)
    assert (result.SUCCESSFUL, result.INVALID_GOAL, result.INVALID_JOINTS,
            result.OLD_HEADER_TIMESTAMP, result.PATH_TOLERANCE_VIOLATED,
            result.GOAL_TOLERANCE_VIOLATED) == (0, -1, -2, -3, -4, -5)
    own = [result.NOT_ENABLED, result.FAULTED, result.LINK_LOST, result.REPLACED]
    assert len(set(own)) == 4 and all(c < -5 for c in own)
    assert Follow.Goal.get_fields_and_field_types() == {
        "trajectory": "trajectory_msgs/JointTrajectory",
        "path_tolerance": "sequence<tendon_arm_interfaces/TensionTolerance>",
        "goal_tolerance": "sequence<tendon_arm_interfaces/TensionTolerance>",
        "goal_time_tolerance": "builtin_interfaces/Duration",
    }
    assert Follow.Feedback.get_fields_and_field_types() == {
        "header": "std_msgs/Header",
        "joint_names": "sequence<string>",
        "desired": "trajectory_msgs/JointTrajectoryPoint",
        "actual": "trajectory_msgs/JointTrajectoryPoint",
        "error": "trajectory_msgs/JointTrajectoryPoint",
    }
    codes = {name: getattr(PlanStatus, name) for name in (
        "OK", "PARTIAL", "UNREACHABLE", "INVALID_INPUT", "WRONG_FRAME", "EMPTY_PATH",
        "INVALID_TOLERANCE", "INVALID_ORIENTATION", "UNSUPPORTED_ORIENTATION",
        "INVALID_OPTION")}
    assert len(set(codes.values())) == len(codes)
    assert codes["OK"] == 0 and codes["PARTIAL"] > 0
    assert all(v < 0 for k, v in codes.items() if k not in ("OK", "PARTIAL"))
    assert set(PlanPath.Response.get_fields_and_field_types()) == {
        "status", "achieved_path", "residuals", "kept", "trajectory"}


class LaggingFollower:
    """A test action server: the "arm" reaches each point's tensions with a first-order
    lag of ``lag`` (the fraction of the remaining error left after a step), checks the
    per-joint path tolerance every step and the goal tolerance at the end."""

    DEFAULT_TOLERANCE = 5.0  # N

    def __init__(self, node, lag: float = 0.5, step_s: float = 0.01) -> None:
        from rclpy.action import ActionServer, CancelResponse, GoalResponse
        from rclpy.callback_groups import ReentrantCallbackGroup
        from tendon_arm_interfaces.action import FollowTensionTrajectory

        self.lag, self.step_s = lag, step_s
        self.node = node
        self.goals: list = []
        self._stop = threading.Event()
        self.server = ActionServer(
            node, FollowTensionTrajectory, ACTION, execute_callback=self._execute,
            goal_callback=lambda goal: (self.goals.append(goal), GoalResponse.ACCEPT)[1],
            cancel_callback=lambda handle: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup())

    @staticmethod
    def _tolerances(entries, names) -> list[float]:
        given = {t.name: t.tension for t in entries}
        return [given.get(n, 0.0) or LaggingFollower.DEFAULT_TOLERANCE for n in names]

    def _execute(self, handle):
        import numpy as np
        from tendon_arm_interfaces.action import FollowTensionTrajectory
        from trajectory_msgs.msg import JointTrajectoryPoint

        goal = handle.request
        result = FollowTensionTrajectory.Result()
        names = list(goal.trajectory.joint_names)
        if sorted(names) != sorted(JOINTS):
            handle.abort()
            result.error_code = result.INVALID_JOINTS
            result.error_string = f"joint names {names} are not the arm's {JOINTS}"
            return result
        path_tol = np.array(self._tolerances(goal.path_tolerance, names))
        goal_tol = np.array(self._tolerances(goal.goal_tolerance, names))
        actual = np.zeros(len(names))
        for point in goal.trajectory.points:
            if handle.is_cancel_requested:
                handle.canceled()
                result.error_string = "canceled by the client"
                return result
            desired = np.asarray(point.effort, dtype=float)
            actual = desired - self.lag * (desired - actual)
            error = desired - actual
            feedback = FollowTensionTrajectory.Feedback()
            feedback.header.stamp = self.node.get_clock().now().to_msg()
            feedback.header.frame_id = "tendon_arm_base"
            feedback.joint_names = names
            feedback.desired = JointTrajectoryPoint(effort=desired.tolist())
            feedback.actual = JointTrajectoryPoint(effort=actual.tolist())
            feedback.error = JointTrajectoryPoint(effort=error.tolist())
            handle.publish_feedback(feedback)
            over = np.flatnonzero(np.abs(error) > path_tol)
            if over.size:
                handle.abort()
                result.error_code = result.PATH_TOLERANCE_VIOLATED
                k = int(over[0])
                result.error_string = (f"{names[k]}: |error| {abs(error[k]):.2f} N > "
                                       f"{path_tol[k]:g} N")
                return result
            self._stop.wait(self.step_s)
        final = np.asarray(goal.trajectory.points[-1].effort, dtype=float)
        if np.any(np.abs(final - actual) > goal_tol):
            handle.abort()
            result.error_code = result.GOAL_TOLERANCE_VIOLATED
            result.error_string = "goal tolerance missed"
            return result
        handle.succeed()
        result.error_code = result.SUCCESSFUL
        return result

    def destroy(self) -> None:
        self._stop.set()
        self.server.destroy()


def _goal(points: list[list[float]], path_tolerance: float = 0.0, names=JOINTS):
    from builtin_interfaces.msg import Duration
    from tendon_arm_interfaces.action import FollowTensionTrajectory
    from tendon_arm_interfaces.msg import TensionTolerance
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    goal = FollowTensionTrajectory.Goal()
    goal.trajectory = JointTrajectory(joint_names=list(names))
    goal.trajectory.header.frame_id = "tendon_arm_base"
    for k, effort in enumerate(points):
        goal.trajectory.points.append(JointTrajectoryPoint(
            effort=[float(e) for e in effort], time_from_start=Duration(sec=k)))
    goal.path_tolerance = [TensionTolerance(name=n, tension=path_tolerance) for n in names]
    goal.goal_tolerance = [TensionTolerance(name=n, tension=1.0) for n in names]
    goal.goal_time_tolerance = Duration(sec=0, nanosec=500_000_000)
    return goal


@pytest.fixture
def follower(ros):
    # rclpy (Jazzy) can drop a fast answer sent before its request is registered
    # (nodes/action_client.py); the package's client closes that race
    from tendon_arm_interfaces.action import FollowTensionTrajectory

    from tendon_arm_ros.nodes.action_client import SafeActionClient as ActionClient

    server_node = ros.node("follower", namespace="/tendon_arm")
    server = LaggingFollower(server_node)
    client_node = ros.node("follower_client", namespace="/tendon_arm")
    client = ActionClient(client_node, FollowTensionTrajectory, ACTION)
    assert client.wait_for_server(timeout_sec=30), "the action server was not discovered"
    try:
        yield server, client
    finally:
        client.destroy()
        server.destroy()


def _send(client, goal, feedback: list):
    future = client.send_goal_async(goal, feedback_callback=feedback.append)
    assert wait_for(future.done, timeout=30), "no goal response"
    return future.result()


def _result(handle):
    future = handle.get_result_async()
    assert wait_for(future.done, timeout=60), "no result"
    return future.result()


def test_goal_feedback_and_result_cross_dds(follower):
    from action_msgs.msg import GoalStatus

    server, client = follower
    ramp = [[2.0 + 0.5 * k] * 9 for k in range(6)] + [[5.0] * 9] * 20  # then settle
    feedback: list = []
    handle = _send(client, _goal(ramp, path_tolerance=2.0), feedback)
    assert handle.accepted
    outcome = _result(handle)
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.error_string
    assert outcome.result.error_code == outcome.result.SUCCESSFUL
    # the server saw the goal as sent: nested tolerances and the duration survive DDS
    sent = server.goals[-1]
    assert [t.name for t in sent.path_tolerance] == JOINTS
    assert [t.tension for t in sent.goal_tolerance] == [1.0] * 9
    assert (sent.goal_time_tolerance.sec, sent.goal_time_tolerance.nanosec) == (0, 5e8)
    assert len(sent.trajectory.points) == len(ramp)
    # feedback: desired follows the points in order, error = desired - actual
    assert feedback, "no feedback arrived"
    first = feedback[0].feedback
    assert first.joint_names == JOINTS and first.header.frame_id == "tendon_arm_base"
    desired = [f.feedback.desired.effort[0] for f in feedback]
    assert desired == sorted(desired) and set(desired) <= {p[0] for p in ramp}
    for f in feedback:
        fb = f.feedback
        for d, a, e in zip(fb.desired.effort, fb.actual.effort, fb.error.effort, strict=True):
            assert e == pytest.approx(d - a)


def test_a_violated_path_tolerance_aborts_with_its_code_and_joint(follower):
    from action_msgs.msg import GoalStatus

    _, client = follower
    step = [[2.0] * 9, [40.0] + [2.0] * 8]  # tendon_1_1 jumps 38 N: lag leaves 19 N error
    handle = _send(client, _goal(step, path_tolerance=1.0), [])
    outcome = _result(handle)
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert outcome.result.error_code == outcome.result.PATH_TOLERANCE_VIOLATED
    assert outcome.result.error_string.startswith("tendon_1_1:")


def test_wrong_joint_names_abort_with_invalid_joints(follower):
    from action_msgs.msg import GoalStatus

    _, client = follower
    names = [*JOINTS[:8], "elbow"]
    handle = _send(client, _goal([[2.0] * 9], names=names), [])
    outcome = _result(handle)
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert outcome.result.error_code == outcome.result.INVALID_JOINTS
    assert "elbow" in outcome.result.error_string


def test_cancel_stops_a_running_goal(follower):
    from action_msgs.msg import GoalStatus

    _, client = follower
    long_hold = [[3.0] * 9] * 5000  # 50 s at the server's 10 ms step
    feedback: list = []
    handle = _send(client, _goal(long_hold), feedback)
    assert wait_for(lambda: len(feedback) > 0, timeout=30), "no feedback before the cancel"
    cancel = handle.cancel_goal_async()
    assert wait_for(cancel.done, timeout=30)
    assert len(cancel.result().goals_canceling) == 1
    outcome = _result(handle)
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert outcome.result.error_string == "canceled by the client"
    assert len(feedback) < len(long_hold)
