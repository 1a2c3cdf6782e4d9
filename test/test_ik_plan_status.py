"""Plan errors a client can read: the ik node's ``plan_path`` service answers every
failure with its PlanStatus code, reason and waypoint; ``plan`` (nav_msgs/GetPlan) and
``path_request`` report theirs on ``plan_status``, keyed to the request's stamp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import wait_for
from stack_helpers import Inbox, call

from tendon_arm_ros.model import plan_request as pr

# in-process ik (and driver) nodes: their blocking callbacks run beside the others
pytestmark = pytest.mark.multithreaded

START = (-0.05, 0.4, -1.0)        # reachable (the paper's line start)
REACHABLE = (0.1, 0.2, -1.05)
UNREACHABLE = (0.9, 0.0, -0.5)
QUARTER_TURN_Z = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))


# --- the pure checks ---------------------------------------------------------------------

def test_identity_in_either_sign_and_float32_round_off_is_unspecified():
    float32_identity = np.array([1e-8, -2e-8, 0.0, 1.0 - 6e-8])
    pr.check_orientations(np.array([[0, 0, 0, 1.0], [0, 0, 0, -1.0], float32_identity]))


@pytest.mark.parametrize(("q", "status"), [
    ((0.0, 0.0, 0.0, 0.0), pr.INVALID_ORIENTATION),
    ((math.nan, 0.0, 0.0, 1.0), pr.INVALID_ORIENTATION),
    ((0.0, 0.0, 0.0, 2.0), pr.INVALID_ORIENTATION),
    (QUARTER_TURN_Z, pr.UNSUPPORTED_ORIENTATION),
    ((0.0, 0.01, 0.0, math.sqrt(1 - 1e-4)), pr.UNSUPPORTED_ORIENTATION),  # 1.15 deg
])
def test_orientations_that_are_not_rotations_or_not_the_identity_are_refused(q, status):
    quaternions = np.array([[0, 0, 0, 1.0], q])
    with pytest.raises(pr.PlanRequestError) as caught:
        pr.check_orientations(quaternions)
    assert caught.value.status == status and caught.value.waypoint == 1
    assert caught.value.reason.startswith("waypoint 1: orientation")


def test_positions_frames_and_tolerance_checks_name_the_waypoint():
    with pytest.raises(pr.PlanRequestError) as caught:
        pr.check_positions(np.array([[0, 0, -1.0], [0, math.inf, -1.0]]))
    assert (caught.value.status, caught.value.waypoint) == (pr.INVALID_INPUT, 1)
    with pytest.raises(pr.PlanRequestError) as caught:
        pr.check_positions(np.zeros((0, 3)))
    assert caught.value.status == pr.EMPTY_PATH
    with pytest.raises(pr.PlanRequestError) as caught:
        pr.check_frames(["", "tendon_arm_base", "world"], "tendon_arm_base",
                        ["the path", "waypoint 0", "waypoint 1"])
    assert (caught.value.status, caught.value.waypoint) == (pr.WRONG_FRAME, 1)
    assert "'world'" in caught.value.reason
    for bad in (-1e-3, math.nan, math.inf):
        with pytest.raises(pr.PlanRequestError) as caught:
            pr.check_tolerance(bad, 1e-3)
        assert caught.value.status == pr.INVALID_TOLERANCE
    assert pr.check_tolerance(0.0, 1e-3) == 1e-3
    assert pr.check_tolerance(2e-3, 1e-3) == 2e-3


def test_every_status_name_is_a_plan_status_constant():
    from tendon_arm_interfaces.msg import PlanStatus

    codes = {name: getattr(PlanStatus, name) for name in pr.STATUSES}
    assert len(set(codes.values())) == len(pr.STATUSES)
    with pytest.raises(ValueError, match="unknown plan status"):
        pr.PlanRequestError("SOMETHING_ELSE", "no")


# --- over DDS ---------------------------------------------------------------------------

def _pose(position, orientation=(0.0, 0.0, 0.0, 1.0), frame="tendon_arm_base", sec=0):
    from geometry_msgs.msg import PoseStamped

    ps = PoseStamped()
    ps.header.frame_id = frame
    ps.header.stamp.sec = sec
    ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = (float(v) for v in position)
    o = ps.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in orientation)
    return ps


def _path(points, frame="tendon_arm_base", sec=0):
    from nav_msgs.msg import Path

    path = Path()
    path.header.frame_id = frame
    path.header.stamp.sec = sec
    path.poses = [_pose(p) for p in points]
    return path


def _plan_path(waypoints, tolerance=0.0, policy=0, dry_run=False):
    from tendon_arm_interfaces.srv import PlanPath

    return PlanPath.Request(waypoints=waypoints, tolerance=tolerance,
                            unreachable_policy=policy, dry_run=dry_run)


@pytest.fixture
def ik(ros):
    from nav_msgs.msg import Path
    from nav_msgs.srv import GetPlan
    from tendon_arm_interfaces.msg import PlanReport
    from tendon_arm_interfaces.srv import PlanPath
    from trajectory_msgs.msg import JointTrajectory

    from tendon_arm_ros.nodes.ik_node import IkNode
    from tendon_arm_ros.nodes.messages import PLAN_QOS, PLAN_STATUS_QOS

    node = ros.add(IkNode(context=ros.context))
    probe = ros.node("plan_status_probe", namespace="/tendon_arm")
    return {
        "node": node,
        "plan_path": probe.create_client(PlanPath, "plan_path"),
        "plan": probe.create_client(GetPlan, "plan"),
        "path_request": probe.create_publisher(Path, "path_request", 1),
        "reports": Inbox(probe, PlanReport, "plan_status", PLAN_STATUS_QOS),
        "trajectory": Inbox(probe, JointTrajectory, "planned_trajectory", PLAN_QOS),
    }


def _report(s, request: str, sec: int):
    """The plan_status report of one request, found by its key (the request stamp)."""
    def find():
        return [r for r in s["reports"].messages
                if r.request == request and r.request_stamp.sec == sec]
    assert wait_for(lambda: len(find()) == 1, timeout=30), [
        (r.request, r.request_stamp.sec) for r in s["reports"].messages]
    return find()[0]


def test_plan_path_answers_ok_and_partial_with_residuals_and_what_was_kept(ik):
    from tendon_arm_interfaces.msg import PlanStatus
    from tendon_arm_interfaces.srv import PlanPath

    ok = call(ik["plan_path"], _plan_path(_path([START, REACHABLE]), tolerance=1e-3))
    assert ok.status.code == PlanStatus.OK, ok.status.reason
    assert ok.status.waypoint == -1 and "within 1 mm" in ok.status.reason
    assert len(ok.residuals) == 2 and max(ok.residuals) <= 1e-3
    assert ok.kept == [True, True]
    assert len(ok.achieved_path.poses) == 2 and len(ok.trajectory.points) == 2
    assert ok.achieved_path.header.frame_id == "tendon_arm_base"
    assert len(ok.trajectory.points[0].effort) == 9

    clipped = call(ik["plan_path"], _plan_path(_path([START, UNREACHABLE]),
                                               policy=PlanPath.Request.POLICY_CLIP))
    assert clipped.status.code == PlanStatus.PARTIAL and clipped.status.waypoint == 1
    assert "unreachable" in clipped.status.reason
    assert clipped.residuals[0] <= 1e-3 < 0.05 < clipped.residuals[1]
    assert clipped.kept == [True, True] and len(clipped.achieved_path.poses) == 2

    dropped = call(ik["plan_path"], _plan_path(_path([START, REACHABLE, UNREACHABLE]),
                                               policy=PlanPath.Request.POLICY_DROP))
    assert dropped.status.code == PlanStatus.PARTIAL and dropped.status.waypoint == 2
    assert dropped.kept == [True, True, False]
    assert len(dropped.achieved_path.poses) == 2 and len(dropped.trajectory.points) == 2
    assert len(dropped.residuals) == 3


def test_plan_path_refuses_each_bad_request_with_its_code_and_publishes_nothing(ik):
    from tendon_arm_interfaces.msg import PlanStatus
    from tendon_arm_interfaces.srv import PlanPath

    def status(request):
        response = call(ik["plan_path"], request)
        assert len(response.achieved_path.poses) == 0 and len(response.trajectory.points) == 0
        assert response.status.reason
        return response

    reject = status(_plan_path(_path([START, UNREACHABLE]),
                               policy=PlanPath.Request.POLICY_REJECT))
    assert (reject.status.code, reject.status.waypoint) == (PlanStatus.UNREACHABLE, 1)
    assert len(reject.residuals) == 2 and reject.residuals[1] > 0.05  # how far, per waypoint
    assert "closest reachable tip" in reject.status.reason
    drop_all = status(_plan_path(_path([UNREACHABLE]), policy=PlanPath.Request.POLICY_DROP))
    assert drop_all.status.code == PlanStatus.UNREACHABLE
    assert "nothing left" in drop_all.status.reason

    nan = status(_plan_path(_path([START, (math.nan, 0.0, -1.0)])))
    assert (nan.status.code, nan.status.waypoint) == (PlanStatus.INVALID_INPUT, 1)
    assert len(nan.residuals) == 0

    wrong_pose = _path([START, REACHABLE])
    wrong_pose.poses[1].header.frame_id = "world"
    got = status(_plan_path(wrong_pose))
    assert (got.status.code, got.status.waypoint) == (PlanStatus.WRONG_FRAME, 1)
    assert "'world'" in got.status.reason
    got = status(_plan_path(_path([START], frame="map")))
    assert (got.status.code, got.status.waypoint) == (PlanStatus.WRONG_FRAME, -1)
    assert got.status.reason.startswith("the path is in frame 'map'")

    assert status(_plan_path(_path([]))).status.code == PlanStatus.EMPTY_PATH
    for tolerance in (-1.0, math.nan, math.inf):
        got = status(_plan_path(_path([START]), tolerance=tolerance))
        assert got.status.code == PlanStatus.INVALID_TOLERANCE
    got = status(_plan_path(_path([START]), policy=7))
    assert got.status.code == PlanStatus.INVALID_OPTION and "7" in got.status.reason

    for q, code in (((0.0, 0.0, 0.0, 0.0), PlanStatus.INVALID_ORIENTATION),
                    ((0.0, 0.0, 0.0, math.nan), PlanStatus.INVALID_ORIENTATION),
                    (QUARTER_TURN_Z, PlanStatus.UNSUPPORTED_ORIENTATION)):
        turned = _path([START, REACHABLE])
        o = turned.poses[1].pose.orientation
        o.x, o.y, o.z, o.w = q
        got = status(_plan_path(turned))
        assert (got.status.code, got.status.waypoint) == (code, 1), got.status.reason

    assert len(ik["trajectory"]) == 0 and ik["node"].last_plan is None


def test_a_dry_run_answers_the_plan_without_making_it_the_one_execute_sends(ik):
    from tendon_arm_interfaces.msg import PlanStatus

    dry = call(ik["plan_path"], _plan_path(_path([START, REACHABLE]), dry_run=True))
    assert dry.status.code == PlanStatus.OK and len(dry.trajectory.points) == 2
    assert ik["node"].last_plan is None
    real = call(ik["plan_path"], _plan_path(_path([START, REACHABLE], sec=7)))
    assert real.status.code == PlanStatus.OK
    assert wait_for(lambda: len(ik["trajectory"]) == 1, timeout=10)
    assert [p.effort for p in ik["trajectory"].latest().points] == \
        [p.effort for p in real.trajectory.points]
    assert ik["node"].last_plan is not None
    assert _report(ik, "plan_path", 7).status.code == PlanStatus.OK


def test_get_plan_failures_are_reported_on_plan_status_keyed_to_the_request(ik):
    from nav_msgs.srv import GetPlan
    from tendon_arm_interfaces.msg import PlanStatus

    def plan(goal, tolerance=0.0):
        request = GetPlan.Request(start=_pose(START), goal=goal, tolerance=tolerance)
        return call(ik["plan"], request).plan.poses

    assert len(plan(_pose(UNREACHABLE, sec=101))) == 0
    report = _report(ik, "plan", 101)
    assert report.status.code == PlanStatus.UNREACHABLE and report.status.waypoint >= 0
    assert len(report.residuals) == ik["node"].get_parameter("waypoints").value
    assert report.goal.pose.position.x == pytest.approx(UNREACHABLE[0])

    assert len(plan(_pose(REACHABLE, frame="world", sec=102))) == 0
    assert _report(ik, "plan", 102).status.code == PlanStatus.WRONG_FRAME
    assert len(plan(_pose((math.nan, 0.0, -1.0), sec=103))) == 0
    assert _report(ik, "plan", 103).status.code == PlanStatus.INVALID_INPUT
    assert len(plan(_pose(REACHABLE, sec=104), tolerance=-1.0)) == 0
    assert _report(ik, "plan", 104).status.code == PlanStatus.INVALID_TOLERANCE
    # the (0, 0, 0, 0) quaternion, and an orientation the plan cannot honour
    assert len(plan(_pose(REACHABLE, (0.0, 0.0, 0.0, 0.0), sec=105))) == 0
    report = _report(ik, "plan", 105)
    assert report.status.code == PlanStatus.INVALID_ORIENTATION
    assert report.status.reason.startswith("goal: orientation")
    assert len(plan(_pose(REACHABLE, QUARTER_TURN_Z, sec=106))) == 0
    assert _report(ik, "plan", 106).status.code == PlanStatus.UNSUPPORTED_ORIENTATION
    assert len(ik["trajectory"]) == 0

    achieved = plan(_pose(REACHABLE, sec=107))
    assert len(achieved) == ik["node"].get_parameter("waypoints").value
    report = _report(ik, "plan", 107)
    assert report.status.code == PlanStatus.OK and max(report.residuals) <= 1e-3


def test_path_request_failures_are_reported_on_plan_status(ik):
    from tendon_arm_interfaces.msg import PlanStatus

    assert wait_for(lambda: ik["path_request"].get_subscription_count() > 0, timeout=10)
    ik["path_request"].publish(_path([], sec=201))
    assert _report(ik, "path_request", 201).status.code == PlanStatus.EMPTY_PATH
    ik["path_request"].publish(_path([START, UNREACHABLE], sec=202))  # policy clip
    report = _report(ik, "path_request", 202)
    assert report.status.code == PlanStatus.PARTIAL and report.status.waypoint == 1
    assert report.residuals[1] > 0.05
    assert report.goal.pose.position.x == pytest.approx(UNREACHABLE[0])
