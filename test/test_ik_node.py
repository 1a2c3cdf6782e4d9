"""The ik node over DDS: plan service, path_request, and callbacks answered during a solve."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import wait_for
from stack_helpers import Inbox, call, rosout_qos

from tendon_arm_ros.model.task_paths import paper_helix, paper_line

pytestmark = [pytest.mark.ros, pytest.mark.multithreaded]

START = (-0.05, 0.4, -1.0)        # the paper's line start (reachable)
REACHABLE_GOAL = (0.1, 0.2, -1.05)
UNREACHABLE_GOAL = (0.9, 0.0, -0.5)


def _pose(position, frame="tendon_arm_base"):
    from geometry_msgs.msg import PoseStamped

    ps = PoseStamped()
    ps.header.frame_id = frame
    ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = (float(v) for v in position)
    ps.pose.orientation.w = 1.0
    return ps


def _path(points):
    from nav_msgs.msg import Path

    path = Path()
    path.header.frame_id = "tendon_arm_base"
    path.poses = [_pose(p) for p in points]
    return path


def _positions(path):
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                     for p in path.poses]).reshape(-1, 3)


def _start(ros, **overrides):
    from nav_msgs.msg import Path
    from nav_msgs.srv import GetPlan
    from rcl_interfaces.msg import Log
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory

    from tendon_arm_ros.nodes.ik_node import IkNode
    from tendon_arm_ros.nodes.messages import PLAN_QOS

    ik = ros.add(IkNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))
    probe = ros.node("ik_probe", namespace="/tendon_arm")
    out = {
        "ik": ik,
        "probe": probe,
        "plan": probe.create_client(GetPlan, "plan"),
        "execute": probe.create_client(Trigger, "execute"),
        "path_request": probe.create_publisher(Path, "path_request", 1),
        "trajectory": Inbox(probe, JointTrajectory, "planned_trajectory", PLAN_QOS),
        "planned_path": Inbox(probe, Path, "planned_path", PLAN_QOS),
        "rosout": Inbox(probe, Log, "/rosout", rosout_qos()),
    }
    # the ik node's log lines reach the probe before the test makes it log one
    assert out["rosout"].wait_matched(probe, minimum=2)
    assert out["rosout"].wait_delivering(ik)
    return out


def _request(s, points) -> None:
    """Publish one path_request once the ik node subscribes (exactly one plan follows)."""
    assert wait_for(lambda: s["path_request"].get_subscription_count() > 0, timeout=10)
    s["path_request"].publish(_path(points))


def _plan_request(start, goal, tolerance=0.0):
    from nav_msgs.srv import GetPlan

    req = GetPlan.Request()
    req.start = _pose(start)
    req.goal = _pose(goal)
    req.tolerance = tolerance
    return req


def test_plan_reaches_a_reachable_goal_and_publishes_a_timed_trajectory(ros):
    s = _start(ros)
    response = call(s["plan"], _plan_request(START, REACHABLE_GOAL))
    achieved = _positions(response.plan)
    assert achieved.shape == (150, 3)
    assert response.plan.header.frame_id == "tendon_arm_base"
    assert np.linalg.norm(achieved[-1] - REACHABLE_GOAL) < 1e-3
    assert np.linalg.norm(achieved[0] - START) < 1e-3
    # the response is the FK of the planned tensions, not the request echoed back
    assert wait_for(lambda: len(s["trajectory"]) > 0, timeout=10)
    traj = s["trajectory"].latest()
    assert traj.joint_names == [f"tendon_{i}_{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
    assert len(traj.points) == 150
    from tendon_arm_ros.model.factory import load_model

    tensions = np.array([p.effort for p in traj.points])
    np.testing.assert_allclose(load_model().tip_pose(tensions).position, achieved, atol=1e-12)
    assert tensions.min() >= 0.0 and tensions.max() <= 300.0
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in traj.points])
    assert np.all(np.diff(times) > 0)
    # time-parameterised at the speed parameter (0.05 m/s) along the achieved path
    length = np.linalg.norm(np.diff(achieved, axis=0), axis=1).sum()
    assert times[-1] - times[0] == pytest.approx(length / 0.05, rel=0.05)
    assert wait_for(lambda: len(s["planned_path"]) > 0, timeout=10)
    assert len(s["planned_path"].latest().poses) == 150


def test_unreachable_or_invalid_requests_give_an_empty_path_and_a_logged_reason(ros):
    s = _start(ros, waypoints=40)
    response = call(s["plan"], _plan_request(START, UNREACHABLE_GOAL))
    assert len(response.plan.poses) == 0
    # a line the node logs after the reason has arrived: the reason came before it
    assert s["rosout"].wait_delivering(s["ik"])
    assert wait_for(lambda: any("plan rejected" in log.msg and "unreachable" in log.msg
                                for log in s["rosout"].messages), timeout=15)
    bad_frame = _plan_request(START, REACHABLE_GOAL)
    bad_frame.goal.header.frame_id = "world"
    assert len(call(s["plan"], bad_frame).plan.poses) == 0
    assert s["rosout"].wait_delivering(s["ik"])
    assert wait_for(lambda: any("'world'" in log.msg for log in s["rosout"].messages), timeout=15)
    nan_goal = _plan_request(START, (np.nan, 0.0, -1.0))
    assert len(call(s["plan"], nan_goal).plan.poses) == 0
    assert len(call(s["plan"], _plan_request(START, REACHABLE_GOAL, tolerance=-1.0)).plan.poses
               ) == 0
    # nothing was published for the failed requests, and the node still plans
    assert len(s["trajectory"]) == 0
    assert len(call(s["plan"], _plan_request(START, REACHABLE_GOAL)).plan.poses) == 40


def test_execute_answers_why_it_cannot_run_a_plan(ros):
    """No plan yet, and a plan but no driver serving the action: refused, with the reason
    (the driver's own refusals are test_ik_node_execute.py's)."""
    from std_srvs.srv import Trigger

    s = _start(ros, waypoints=20)
    refused = call(s["execute"], Trigger.Request())
    assert not refused.success and "no plan yet" in refused.message, refused.message
    assert len(call(s["plan"], _plan_request(START, REACHABLE_GOAL)).plan.poses) == 20
    refused = call(s["execute"], Trigger.Request())
    assert not refused.success and "no driver serves" in refused.message, refused.message


def test_path_request_of_the_paper_line_gives_a_150_point_trajectory(ros):
    s = _start(ros)
    line = paper_line(150)
    _request(s, line)
    assert wait_for(lambda: len(s["trajectory"]) > 0, timeout=60)
    traj = s["trajectory"].latest()
    assert len(traj.points) == 150
    plan = s["ik"].last_plan
    # the paper's line ends 4 cm outside the 300 N workspace (docs/design.md §10): clipped,
    # reported, and the reachable start is met
    assert plan.residuals_m[0] < 1e-6
    assert 0.01 < plan.residuals_m[-1] < 0.08
    # the outcome is reported on plan_status (transient local: nothing lost to discovery)
    from tendon_arm_interfaces.msg import PlanReport, PlanStatus

    from tendon_arm_ros.nodes.messages import PLAN_STATUS_QOS

    reports = Inbox(s["probe"], PlanReport, "plan_status", PLAN_STATUS_QOS)
    assert wait_for(lambda: any(r.status.code == PlanStatus.PARTIAL and "unreachable"
                                in r.status.reason for r in reports.messages), timeout=10)
    # a bad path is rejected with a reason and the last plan stays
    bad = _path(line[:3])
    bad.poses[1].header.frame_id = "camera"
    s["path_request"].publish(bad)
    assert wait_for(lambda: any(r.status.code == PlanStatus.WRONG_FRAME and "camera"
                                in r.status.reason for r in reports.messages), timeout=10)
    assert s["ik"].last_plan is plan


@pytest.mark.slow
def test_execute_plan_and_parameters_are_answered_while_a_long_plan_is_solved(ros, monkeypatch):
    import threading

    from rclpy.parameter_client import AsyncParameterClient
    from std_srvs.srv import Trigger

    s = _start(ros)
    params = AsyncParameterClient(s["probe"], "/tendon_arm/ik_node")
    assert params.wait_for_services(timeout_sec=10)
    assert s["execute"].wait_for_service(timeout_sec=10)
    assert s["plan"].wait_for_service(timeout_sec=10)
    # the helix's solve is held open until the test releases it, so that "while" does not
    # depend on how fast the IK is on this machine; the solve itself is the real one
    helix = paper_helix(150)
    release = threading.Event()
    path_planner = s["ik"]._planner.path_planner
    real_plan = path_planner.plan

    def held_plan(targets, **kwargs):
        if np.shape(targets) == helix.shape and np.allclose(targets, helix):
            assert release.wait(timeout=120), "the test never released the helix"
        return real_plan(targets, **kwargs)

    monkeypatch.setattr(path_planner, "plan", held_plan)
    _request(s, helix)
    assert wait_for(lambda: s["ik"].plans_in_progress > 0, timeout=10)
    ex = s["execute"].call_async(Trigger.Request())
    got = params.get_parameters(["waypoints", "speed"])
    short = s["plan"].call_async(_plan_request(START, REACHABLE_GOAL))
    try:
        assert wait_for(lambda: ex.done() and got.done() and short.done(), timeout=60)
        # all three came back while the helix was still being solved
        assert s["ik"].plans_in_progress == 1
        assert not any("requested waypoints" in log.msg for log in s["rosout"].messages)
        assert ex.result().success is False and "no plan yet" in ex.result().message
        assert [v.integer_value for v in got.result().values[:1]] == [150]
        assert len(short.result().plan.poses) == 150
    finally:
        release.set()
    # and the helix, released, is planned and published after the short plan
    assert wait_for(lambda: len(s["trajectory"]) >= 2, timeout=120)
    assert len(s["trajectory"].latest().points) == len(helix)
    assert s["ik"].plans_in_progress == 0


def test_unreachable_policy_drop_and_reject(ros):
    from stack_helpers import set_parameters

    s = _start(ros, unreachable_policy="drop")
    line = paper_line(150)
    _request(s, line)
    assert wait_for(lambda: len(s["trajectory"]) > 0, timeout=60)
    plan = s["ik"].last_plan
    dropped = int((~plan.kept).sum())
    # the line's last waypoints lie outside the 300 N workspace: left out, the rest kept
    assert 0 < dropped < 20 and len(s["trajectory"].latest().points) == 150 - dropped
    assert plan.residuals_m.max() <= 1e-3
    assert not plan.kept[-1] and plan.kept[0]

    results = set_parameters(s["probe"], "/tendon_arm/ik_node", {"unreachable_policy": "skip"})
    assert not results[0].successful and "unreachable_policy" in results[0].reason
    results = set_parameters(s["probe"], "/tendon_arm/ik_node", {"unreachable_policy": "reject"})
    assert results[0].successful
    n = len(s["trajectory"])
    assert n == 1
    from tendon_arm_interfaces.msg import PlanReport, PlanStatus

    from tendon_arm_ros.nodes.messages import PLAN_STATUS_QOS

    reports = Inbox(s["probe"], PlanReport, "plan_status", PLAN_STATUS_QOS)
    s["path_request"].publish(_path(line))
    # the refusal is reported on plan_status, which a client reads (transient local: a
    # subscriber that joins late still gets the last report)
    assert wait_for(lambda: any(r.status.code == PlanStatus.UNREACHABLE
                                for r in reports.messages), timeout=30)
    assert len(s["trajectory"]) == n and s["ik"].last_plan is plan


def test_time_parameterisation_limits_the_tension_rate():
    from tendon_arm_ros.model.timing import time_parameterise

    tips = np.array([[0.0, 0.0, -1.4], [0.01, 0.0, -1.4], [0.0101, 0.0, -1.4]])
    tensions = np.zeros((3, 9))
    tensions[2, 4] = 150.0  # a branch switch: the tip barely moves, one tension jumps
    plain = time_parameterise(tips, 0.05, 1.0)
    limited = time_parameterise(tips, 0.05, 1.0, tensions=tensions, tension_rate=100.0)
    assert plain[2] - plain[1] < 0.01
    assert limited[2] - limited[1] == pytest.approx(1.5)
    assert limited[1] - limited[0] == pytest.approx(0.2)  # 1 cm at 5 cm/s


def test_an_augmented_arm_file_is_planned_on_the_augmented_model(ros, tmp_path):
    """The doctor's export (an effects: block) loaded by the ik node: the published
    trajectory is what the augmented model needs (it reaches the waypoints on that
    model, evaluated independently here); the nominal plan misses by centimetres."""
    from tendon_arm_ros.model.arm_file import load_arm
    from tendon_arm_ros.model.augmented import AugmentedModel
    from tendon_arm_ros.nodes.messages import tensions_from_trajectory

    effects = {"gravity": {"vector": [1.7, 0.0, -9.66], "linear_density": [0.06, 0.04, 0.02]},
               "friction": {"coefficient": 0.04},
               "load_cell_bias": {"bias": [0.5, -0.3, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.4]}}
    arm = load_arm().with_variant("consistent").replace(effects=effects)
    fitted = tmp_path / "fitted.yaml"
    arm.save(fitted)
    line = paper_line(40)[:30]
    s = _start(ros, arm_file=str(fitted), tension_max=250.0)
    _request(s, line)
    assert wait_for(lambda: len(s["trajectory"]) > 0, timeout=60)
    traj = s["trajectory"].latest()
    commanded, _times = tensions_from_trajectory(traj, arm.joint_names)
    assert commanded.shape == (30, 9) and np.all(commanded <= 250.0 + 1e-9)
    reached = AugmentedModel(arm).tip_pose(commanded).position
    miss = np.linalg.norm(reached - line, axis=1)
    assert np.sqrt(np.mean(miss ** 2)) < 5e-4, miss
    # the path it publishes is the augmented model's prediction, not the nominal FK
    np.testing.assert_allclose(_positions(s["planned_path"].latest()), reached, atol=1e-6)
    # planned with the nominal model, the same arm misses by more than 3 mm
    from tendon_arm_ros.model.ik import IKSolver

    t_nom = IKSolver(arm.replace(effects={}), tension_max=250.0).solve_path(line).tensions
    miss_nominal = np.linalg.norm(AugmentedModel(arm).tip_pose(t_nom).position - line, axis=1)
    assert np.sqrt(np.mean(miss_nominal ** 2)) > 3e-3


def test_the_planned_trajectory_keeps_the_tension_rate_parameter(ros):
    """The node hands its tension_rate to the time parameterisation: no tendon's tension
    changes faster along the plan (the function's own test is the model's)."""
    s = _start(ros, waypoints=40, tension_rate=5.0)
    assert len(call(s["plan"], _plan_request(START, REACHABLE_GOAL)).plan.poses) == 40
    assert wait_for(lambda: len(s["trajectory"]) > 0, timeout=10)
    points = s["trajectory"].latest().points
    efforts = np.array([p.effort for p in points])
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in points])
    rates = np.abs(np.diff(efforts, axis=0)) / np.diff(times)[:, None]
    assert rates.max() <= 5.0 * (1 + 1e-6), rates.max()
    assert np.ptp(efforts, axis=0).max() > 20.0  # the line asks for real tension changes
