"""The live 3D view (docs/ros.md, "The live view"): its state and TF composition without
ROS, its reading of the driver's /diagnostics, and the page in a real browser (Debian's
chromium, headless, software WebGL) while ``tendon-arm demo --quick --view`` runs: from
the pixels, the arm is drawn and it moves between two screenshots."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from browser import INSTALL_HINT, Browser, close_notices, find_chromium, orange_mask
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


# --- the page in a real browser ---------------------------------------------------------

#: The 3D scene's part of the 1000 x 700 page: left of the control panel (fixed, on the
#: right, from x = 676 px), whose tension bars turn orange above 80 % of the limit.  The
#: backbone is the scene's only orange (browser.orange_mask) once the page's notice
#: about software WebGL (an orange stripe) is closed.
SCENE_COLUMNS = slice(0, 640)
#: Backbone pixels for "the arm is drawn": the 1.4 m backbone at 7 px from the initial
#: camera covers ~1300 px; an empty scene none.
MIN_ARM_PIXELS = 600
#: Backbone pixels that must differ between the two screenshots for "it moved".
MIN_MOVED_PIXELS = 400


@pytest.mark.ros
@pytest.mark.slow
def test_the_view_shows_the_arm_drawn_and_moving_in_a_browser_during_the_demo(ros,
                                                                               tmp_path):
    if find_chromium() is None:
        pytest.fail(f"the browser test needs chromium: {INSTALL_HINT}")
    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; "
           "sys.exit(main())", "demo", "--quick", "--view", "--view-port", "0",
           "--output", str(tmp_path / "demo.png"), "--log-dir", str(tmp_path / "logs")]
    t0 = time.monotonic()
    # the browser first (its start-up is not the view's), then the demo
    browser = Browser(tmp_path / "chromium-profile")
    demo = subprocess.Popen(cmd, env=ros.env, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    out: list[str] = []

    def read(stream, box) -> None:
        for line in stream:
            box.append(line)

    readers = [threading.Thread(target=read, args=(demo.stderr, lines), daemon=True),
               threading.Thread(target=read, args=(demo.stdout, out), daemon=True)]
    for r in readers:
        r.start()

    def seen(pattern: str) -> re.Match | None:
        return next((m for m in (re.search(pattern, ln) for ln in list(lines)) if m), None)

    def wait(predicate, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value is not None and value is not False:
                return value
            if demo.poll() is not None:
                break
            time.sleep(0.05)
        value = predicate()
        assert value is not None and value is not False, \
            f"{what} (demo exit {demo.poll()}):\n{''.join(lines)[-3000:]}"
        return value

    shots = tmp_path / "shots"
    shots.mkdir()

    def stamp(what: str) -> None:
        print(f"{time.monotonic() - t0:6.1f} s  {what}; the demo's last line: "
              f"{lines[-1].strip() if lines else '-'}")

    try:
        url = wait(lambda: seen(r"live view: open (\S+) in a browser"), 90.0,
                   "the demo printed no view address").group(1)
        stamp(f"view at {url}")
        browser.open(url)

        def arm_pixels():
            close_notices(browser)
            image, png = browser.screenshot()
            mask = orange_mask(image[:, SCENE_COLUMNS])
            return image, png, mask

        # drawn: the backbone's colour over a long, narrow region (a hanging arm, not a
        # blob)
        def drawn():
            image, png, mask = arm_pixels()
            return (image, png, mask) if mask.sum() >= MIN_ARM_PIXELS else None

        _first, first_png, first_mask = wait(drawn, 90.0, "the arm was not drawn")
        stamp(f"the arm drawn, {int(first_mask.sum())} px")
        (shots / "before.png").write_bytes(first_png)
        rows = np.flatnonzero(first_mask.any(axis=1))
        assert rows.max() - rows.min() > 150, "the backbone is not a long line"

        # moved: a later screenshot whose backbone differs (the line, then the quarter
        # helix, move the arm after the stack is up)
        def moved():
            image, png, mask = arm_pixels()
            if mask.sum() >= MIN_ARM_PIXELS and (mask ^ first_mask).sum() >= MIN_MOVED_PIXELS:
                return image, png, mask
            return None

        _second, second_png, second_mask = wait(moved, 120.0, "the arm did not move in "
                                                "the view while the demo ran")
        stamp("the arm moved")
        (shots / "moving.png").write_bytes(second_png)
        changed = int((second_mask ^ first_mask).sum())
        print(f"backbone pixels {int(first_mask.sum())} -> {int(second_mask.sum())}, "
              f"{changed} changed; screenshots in {shots}")
    finally:
        browser.close()
        try:
            code = demo.wait(timeout=180)
        except subprocess.TimeoutExpired:
            demo.kill()
            code = demo.wait()
        for r in readers:
            r.join(timeout=5)
    # the demo itself succeeded beside its view, and stopped the view with the stack
    assert code == 0, "".join(lines)[-3000:] + "".join(out)[-2000:]
    assert seen(r"stopped .*fk_node"), "".join(lines)[-2000:]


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
    from tendon_arm_ros.model.base import load_model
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
