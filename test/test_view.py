"""The live 3D view (docs/ros.md, "The live view"): its state and TF composition without
ROS, its reading of the driver's /diagnostics, and the page in a real browser (Debian's
chromium, headless, software WebGL) following the stack on the mock: from the pixels, the
arm is drawn, and it moves between two screenshots when the stack bends it."""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest
from browser import (
    INSTALL_HINT,
    NOTICES,
    Browser,
    find_chromium,
    lowest_columns,
    orange_mask,
)
from scipy.spatial.transform import Rotation

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.apps.view_scene import (
    Transform,
    ViewState,
    polyline_segments,
    root_poses,
    tension_colour,
)


def test_root_poses_compose_the_tf_tree_from_its_root():
    mount = Rotation.from_euler("xyz", [180.0, 0.0, 30.0], degrees=True)
    s1 = Rotation.from_rotvec([0.0, 0.2, 0.0])
    edges = {
        api.FRAME_ID: Transform("world", np.array([0.0, 0.0, 2.0]), mount.as_quat()),
        api.SECTION_FRAMES[0]: Transform(api.FRAME_ID, np.array([0.0, 0.1, -0.4]),
                                         s1.as_quat()),
        api.TIP_FRAME: Transform(api.SECTION_FRAMES[2], np.zeros(3), [0, 0, 0, 1]),
        "elsewhere": Transform("unknown_parent", np.zeros(3), [0, 0, 0, 1]),
    }
    root, poses = root_poses(edges)
    assert root == "world"
    p, R = poses[api.SECTION_FRAMES[0]]
    np.testing.assert_allclose(p, mount.apply([0.0, 0.1, -0.4]) + np.array([0.0, 0.0, 2.0]))
    np.testing.assert_allclose(R, (mount * s1).as_matrix(), atol=1e-15)
    # frames whose chain does not reach the root (yet) are left out, not guessed
    assert api.TIP_FRAME not in poses and "elsewhere" not in poses
    # no TF at all: the base is the root
    assert root_poses({})[0] == api.FRAME_ID


def test_view_state_keeps_a_decimated_trail_and_tensions_by_name():
    state = ViewState(trail_length=5, trail_step_m=0.01)
    for x in np.linspace(0.0, 0.1, 101):  # 1 mm steps: a trail point every 10 mm
        state.add_tip(np.array([x, 0.0, -1.4]))
    trail = state.snapshot()["trail"]
    assert trail.shape == (5, 3)  # the newest five of eleven
    np.testing.assert_allclose(np.diff(trail[:, 0]), 0.01, atol=1.5e-3)
    state.set_tensions(["tendon_3_3", "tendon_1_1", "elbow"], [7.0, 2.0, 99.0])
    t = state.snapshot()["tensions"]
    assert t[0] == 2.0 and t[8] == 7.0 and np.isnan(t[1])
    assert polyline_segments(np.zeros((1, 3))).shape == (0, 2, 3)
    assert polyline_segments(np.arange(9.0).reshape(3, 3)).shape == (2, 2, 3)
    assert [tension_colour(f) for f in (0.1, 0.85, 0.99, float("nan"))] == [
        "green", "orange", "red", "red"]


def test_the_driver_summary_reads_its_diagnostics():
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    from tendon_arm_ros.apps.view import driver_summary

    control = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="tendon_arm driver: control",
                               message="fault: tension above the abort limit on tendon_2_1")
    link = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="tendon_arm driver: link",
                            message="lost: no reply", values=[KeyValue(key="link_losses",
                                                                       value="3")])
    level, text, losses = driver_summary([control, link])
    assert level == 2 and losses == 3
    assert "fault: tension above" in text and "link lost: no reply" in text
    assert driver_summary([DiagnosticStatus(name="other")]) is None


def test_the_page_gets_only_what_a_person_could_see_change():
    """Sensor noise below the tolerance (1 mm) sends nothing, a real move does; the panel
    is refreshed at most ``panel_rate`` a second, and shows the last state once the
    stream stops."""
    from tendon_arm_ros.apps.view_scene import ArmView

    state = ViewState()
    view = ArmView(state, port=0, rate=0.01, panel_rate=2.0)  # drawn here, not by its thread
    try:
        line = np.column_stack([np.zeros(5), np.zeros(5), np.linspace(0.0, -1.4, 5)])
        state.set_backbone(line)
        view.draw(now=0.0)
        sent = np.array(view.backbone.points)
        state.set_backbone(line + 4e-4)  # noise: a tenth of a pixel from the camera
        view.draw(now=0.1)
        np.testing.assert_array_equal(view.backbone.points, sent)
        state.set_backbone(line + np.array([2e-3, 0.0, 0.0]))
        view.draw(now=0.2)
        np.testing.assert_allclose(np.array(view.backbone.points)[..., 0], 2e-3, rtol=1e-6)
        state.set_tensions(["tendon_1_1"], [10.0])
        view.draw(now=0.3)  # 0.3 s after the last panel: not yet
        assert "10.0 N" not in view.tension_rows[0][1].content
        view.draw(now=0.6)  # nothing new came, but the panel is behind: drawn
        assert "10.0 N" in view.tension_rows[0][1].content
    finally:
        view.close()


def test_the_base_label_moves_aside_when_the_mount_arrives():
    """Before /tf_static the base is the root of what the view knows (its label above
    it); once the mount's parent comes, the parent is the root and the base's label moves
    beside the base, so an identity mount does not draw the two labels over each other."""
    from tendon_arm_ros.apps.view_scene import ArmView

    state = ViewState()
    view = ArmView(state, port=0, rate=0.01)
    try:
        section = Transform(api.FRAME_ID, np.array([0.0, 0.0, -0.4]), [0, 0, 0, 1])
        state.set_transforms({api.SECTION_FRAMES[0]: section})
        view.draw(now=0.0)
        assert tuple(view._labels[api.FRAME_ID][0].position) == (0.0, 0.0, 0.12)
        state.set_transforms({api.FRAME_ID: Transform("world", np.zeros(3), [0, 0, 0, 1])})
        view.draw(now=0.1)
        positions = {name: tuple(label.position) for name, (label, _) in view._labels.items()}
        assert positions["world"] == (0.0, 0.0, 0.12)
        assert positions[api.FRAME_ID] == (0.03, 0.0, 0.0)
    finally:
        view.close()


# --- the page in a real browser ---------------------------------------------------------

#: The 3D scene's part of the 1000 x 700 page: left of the control panel (fixed, on the
#: right, from x = 676 px), whose tension bars turn orange above 80 % of the limit.  The
#: backbone is the scene's only orange (browser.orange_mask) with viser's notices hidden.
SCENE_COLUMNS = slice(0, 640)
#: Backbone pixels for "the arm is drawn": the 1.4 m backbone at 7 px from the initial
#: camera covers ~2900 px; an empty scene none.
MIN_ARM_PIXELS = 600
#: ... over more rows than this: a hanging line (~420 px tall), not a blob.
MIN_ARM_ROWS = 150
#: Backbone pixels that must differ between the two screenshots for "it moved" (the bend
#: below changes ~4700).
MIN_MOVED_PIXELS = 400
#: The bend the test commands: each section pulled by its third tendon (240 deg about +z,
#: away from the camera's right), straight arm -> tip about 0.26 m aside, which from the
#: initial camera moves the backbone's lower end ~70 px to the left.
BENT = np.array([5.0, 5.0, 120.0, 5.0, 5.0, 80.0, 5.0, 5.0, 40.0])
MIN_TIP_SHIFT_PX = 30.0
#: How far the fk node's tip must go before the arm counts as bent in the stack (m).
MIN_TIP_TRAVEL = 0.15


class _Latest:
    """The latest message of one topic, and how many came."""

    def __init__(self, node, msg_type, topic: str, qos) -> None:
        self.msg, self.count = None, 0
        node.create_subscription(msg_type, topic, self._on_msg, qos)

    def _on_msg(self, msg) -> None:
        self.msg, self.count = msg, self.count + 1


# not ``stack``: its stack runs without real-time threads and with the link and the
# device watchdog at 0.5 s, and the test paces itself on what the browser shows, so it
# shares the machine with another worker's stack
@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(1500)  # the suite's 300 s, and the two waits on the renderer below
def test_the_view_shows_the_arm_drawn_and_moving_in_a_browser(ros, tmp_path):
    """The stack on the mock (mock, driver, fk: processes), ``tendon-arm view`` beside it,
    both over DDS, and the page in headless chromium.  The test paces the motion on what
    the browser shows, so a slow software renderer only makes it wait: first the arm
    drawn at rest, then the bend commanded (a tension trajectory, held by the driver),
    then a screenshot in which the arm has moved, each step with a generous deadline."""
    if find_chromium() is None:
        pytest.fail(f"the browser test needs chromium: {INSTALL_HINT}")
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from std_srvs.srv import SetBool, Trigger
    from trajectory_msgs.msg import JointTrajectory

    from tendon_arm_ros.apps.view import driver_summary, view_beside
    from tendon_arm_ros.nodes import messages as m
    from tendon_arm_ros.nodes.bringup import Stack, StackConfig

    t0 = time.monotonic()
    log: list[str] = []

    def stamp(what: str) -> None:
        print(f"{time.monotonic() - t0:6.1f} s  {what}", flush=True)

    shots = tmp_path / "shots"
    shots.mkdir()
    # the stack without its real-time threads: at SCHED_FIFO its device loop and driver
    # would take the cores from the browser under test (measured: ~75 % of a core, the
    # page's first frame not within 540 s at load 35).  Without them the loops stall
    # longer on a loaded host, so the link and the device's watchdog get 0.5 s.
    config = StackConfig(nodes=("mock_hardware_node", "driver_node", "fk_node"),
                         overrides={"driver_node": {"link_timeout": 0.5,
                                                    "realtime_priority": 0},
                                    "mock_hardware_node": {"watchdog_ms": 500,
                                                           "realtime_priority": 0}})
    stack = Stack(config, env=ros.env, log_dir=tmp_path / "logs")
    codes: dict[str, int] = {}
    with contextlib.ExitStack() as cleanup:
        cleanup.callback(lambda: codes.update(stack.stop()))
        stack.start()
        url = cleanup.enter_context(view_beside(port=0, env=ros.env, log=log.append))
        browser = Browser(tmp_path / "chromium-profile")
        cleanup.callback(browser.close)
        stamp(f"stack started, view at {url}, browser up")

        probe = ros.node("view_test_probe", namespace=api.NAMESPACE)
        tip = _Latest(probe, PoseStamped, api.TIP_POSE, m.STATE_QOS)
        diagnostics = _Latest(probe, DiagnosticArray, api.DIAGNOSTICS, m.DIAGNOSTICS_QOS)
        trajectories = probe.create_publisher(JointTrajectory, api.TENSION_TRAJECTORY,
                                              m.COMMAND_QOS)
        enable = probe.create_client(SetBool, api.ENABLE)
        reset_fault = probe.create_client(Trigger, api.RESET_FAULT)

        def driver_state() -> str:
            msg = diagnostics.msg
            summary = None if msg is None else driver_summary(msg.status)
            return "no /diagnostics" if summary is None else \
                f"level {summary[0]}: {summary[1]} ({summary[2]} link losses)"

        deadline = [0.0]  # of the step under way: a screenshot may take up to its end

        def wait(predicate, timeout: float, what: str, period: float = 0.05):
            deadline[0] = time.monotonic() + timeout
            while time.monotonic() < deadline[0]:
                value = predicate()
                if value is not None and value is not False:
                    return value
                assert not stack.exited(), f"{what}: {stack.exited()} stopped"
                time.sleep(period)
            value = predicate()
            what = what() if callable(what) else what
            assert value is not None and value is not False, (
                f"{what} within {timeout:g} s; driver {driver_state()}; "
                f"view log: {log[-20:]}; node logs in {tmp_path / 'logs'}")
            return value

        def call(client, request):
            wait(client.service_is_ready, 60.0, f"{client.srv_name} ready")
            future = client.call_async(request)
            return wait(lambda: future.result() if future.done() else None, 60.0,
                        f"{client.srv_name} answered")

        wait(lambda: tip.count > 5 and diagnostics.msg is not None, 120.0,
             "the fk node's tip_pose and the driver's /diagnostics")
        rest = m.position_of(tip.msg)
        stamp(f"stack up, tip at rest at {np.round(rest, 3)}")

        browser.open(url, hidden=NOTICES)

        def backbone():
            image, png = browser.screenshot(timeout=max(10.0, deadline[0] - time.monotonic()))
            return png, orange_mask(image[:, SCENE_COLUMNS])

        def drawn():
            png, mask = backbone()
            rows = np.flatnonzero(mask.any(axis=1))
            if mask.sum() >= MIN_ARM_PIXELS and rows.max() - rows.min() >= MIN_ARM_ROWS:
                return png, mask
            return None

        # 1. the arm drawn at rest: however long software WebGL takes to its first frame
        # (a screenshot a second at most: each one makes the browser draw a frame)
        first_png, first = wait(drawn, 540.0, "the arm drawn in the page", period=1.0)
        (shots / "rest.png").write_bytes(first_png)
        stamp(f"the arm drawn at rest, {int(first.sum())} px")

        # 2. only now the motion, in the stack: a ramp to BENT over 1.5 s, held by the
        # driver until the next command
        call(enable, SetBool.Request(data=True))
        wait(lambda: trajectories.get_subscription_count() > 0, 60.0,
             "the driver subscribed to tension_trajectory")

        def command() -> None:
            trajectories.publish(m.trajectory_from_tensions(
                BENT[None, :], np.array([1.5]), api.JOINT_NAMES,
                probe.get_clock().now().to_msg()))

        command()
        recovered = [diagnostics.count]  # the /diagnostics count at the last (re)command

        def bent():
            travel = float(np.linalg.norm(m.position_of(tip.msg) - rest))
            if travel >= MIN_TIP_TRAVEL:
                return travel
            msg = diagnostics.msg
            summary = None if msg is None else driver_summary(msg.status)
            fresh = diagnostics.count > recovered[-1] + 1  # published after the last one
            if summary is not None and summary[0] >= 2 and fresh:
                assert len(recovered) <= 3, f"the driver kept failing: {driver_state()}"
                # a fault or lost link drops the trajectory and turns the motors off
                # (docs/ros.md): the driver's reaction, not the view's; recover, say
                # so, and command the bend again
                stamp(f"driver {driver_state()}: reset_fault, enable, the bend again")
                call(reset_fault, Trigger.Request())
                call(enable, SetBool.Request(data=True))
                command()
                recovered.append(diagnostics.count)
            return None

        travel = wait(bent, 120.0, "the tip bent aside in the stack")
        stamp(f"the stack's tip moved {travel:.3f} m")

        # 3. the page shows the bend: its backbone differs, its lower end went left
        shift: list[float] = []

        def moved():
            png, mask = backbone()
            rows = np.flatnonzero(mask.any(axis=1))
            if mask.sum() < MIN_ARM_PIXELS or rows.max() - rows.min() < MIN_ARM_ROWS:
                return None
            shift[:] = [lowest_columns(mask) - lowest_columns(first)]
            if (mask ^ first).sum() >= MIN_MOVED_PIXELS and shift[0] <= -MIN_TIP_SHIFT_PX:
                return png, mask
            return None

        second_png, second = wait(moved, 540.0, lambda: "the arm moved in the page "
                                  f"(the last shift of its lower end: {shift} px)", period=1.0)
        (shots / "bent.png").write_bytes(second_png)
        stamp(f"the arm moved in the page: {int((second ^ first).sum())} px changed, its "
              f"lower end {shift[0]:+.0f} px; screenshots in {shots}")
    # every process of the stack stopped cleanly with the test
    assert all(c == 0 for c in codes.values()), codes


@pytest.mark.ros
def test_the_follower_hears_the_stack_over_dds(ros):
    """The view's node against a real fk node: backbone, tip trail, tensions, TF (the tip
    placed through the mount), and the plan's and driver's status from their topics."""
    from conftest import wait_for
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from stack_helpers import publish_until
    from tendon_arm_interfaces.msg import PlanReport, PlanStatus

    from tendon_arm_ros.apps.view import ViewFollower
    from tendon_arm_ros.model.factory import load_model
    from tendon_arm_ros.nodes import messages as m
    from tendon_arm_ros.nodes.fk_node import FkNode

    ros.add(FkNode(context=ros.context, parameter_overrides=[
        Parameter("mount_translation", value=[0.0, 0.0, 2.0])]))
    probe = ros.node("view_probe", namespace=api.NAMESPACE)
    states = probe.create_publisher(JointState, api.TENDON_STATES, m.STATE_QOS)
    reports = probe.create_publisher(PlanReport, api.PLAN_STATUS, m.PLAN_STATUS_QOS)
    diagnostics = probe.create_publisher(DiagnosticArray, api.DIAGNOSTICS, m.DIAGNOSTICS_QOS)
    state = ViewState()
    follower = ViewFollower(state, api.NAMESPACE, domain_id=ros.domain_id)
    try:
        tensions = np.array([60.0, 15.0, 0.0, 0.0, 30.0, 5.0, 8.0, 0.0, 2.5])
        msg = m.joint_state_from_tensions(tensions, api.JOINT_NAMES,
                                          probe.get_clock().now().to_msg())

        def heard() -> bool:
            snap = state.snapshot()
            return (snap["backbone"] is not None and snap["tensions"] is not None
                    and len(snap["trail"]) > 0
                    and api.SECTION_FRAMES[-1] in snap["transforms"]
                    and api.TIP_FRAME in snap["transforms"])

        assert publish_until(states, msg, heard, timeout=20)
        snap = state.snapshot()
        tip = load_model().tip_pose(tensions).position[0]
        np.testing.assert_allclose(snap["backbone"][-1], tip, atol=1e-12)
        np.testing.assert_allclose(snap["trail"][-1], tip, atol=1e-12)
        np.testing.assert_allclose(snap["tensions"], tensions)
        root, poses = root_poses(snap["transforms"])
        assert root == api.WORLD_FRAME
        np.testing.assert_allclose(poses[api.TIP_FRAME][0], tip + np.array([0.0, 0.0, 2.0]),
                                   atol=1e-12)

        report = PlanReport(request="path_request", residuals=[0.0, 0.02, 0.0])
        report.status.code = PlanStatus.PARTIAL
        report.status.reason = "1 waypoint clipped"
        reports.publish(report)
        control = DiagnosticStatus(level=DiagnosticStatus.ERROR, message="emergency stop",
                                   name="tendon_arm driver: control")
        link = DiagnosticStatus(level=DiagnosticStatus.OK, message="ok",
                                name="tendon_arm driver: link",
                                values=[KeyValue(key="link_losses", value="0")])
        assert publish_until(diagnostics, DiagnosticArray(status=[control, link]),
                             lambda: state.snapshot()["driver"] is not None)
        assert wait_for(lambda: state.snapshot()["plan"] is not None, timeout=10)
        snap = state.snapshot()
        assert snap["plan"] == (PlanStatus.PARTIAL, "path_request: PARTIAL, 3 waypoints, "
                                "1 clipped (1 waypoint clipped)")
        assert snap["driver"] == (2, "emergency stop") and snap["link_losses"] == 0
    finally:
        follower.close()
