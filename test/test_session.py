"""The stack session every application and the node benchmarks share
(``nodes/session.py``): the mock stack's configuration, recording, waiting and teardown."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.nodes.session import MockSettings, mock_stack_config


def test_the_mock_stack_is_the_main_jobs_with_overrides_on_top():
    config = mock_stack_config(arm_file="nominal.yaml", physics_file="hidden.yaml",
                               overrides={"ik_node": {"speed": 0.2},
                                          "driver_node": {"link_timeout": 0.3}})
    assert config.namespace == api.NAMESPACE
    assert config.arm_file == "nominal.yaml"
    assert config.nodes == ("mock_hardware_node", "driver_node", "fk_node", "ik_node")
    specs = {s.name: s.params for s in config.specs()}
    assert specs["mock_hardware_node"]["physics_file"] == "hidden.yaml"
    assert specs["mock_hardware_node"]["shape_rate"] == MockSettings.shape_rate
    assert specs["mock_hardware_node"]["marker_rate"] == MockSettings.marker_rate
    assert specs["driver_node"]["link_timeout"] == 0.3  # the override wins
    assert specs["ik_node"]["speed"] == 0.2
    assert all(specs[n]["arm_file"] == "nominal.yaml"
               for n in ("mock_hardware_node", "fk_node", "ik_node"))
    # the driver's own default link timeout when the mock settings say so
    plain = mock_stack_config(mock=MockSettings(link_timeout=None), nodes=("driver_node",))
    assert [s.name for s in plain.specs()] == ["driver_node"]
    assert "link_timeout" not in plain.specs()[0].params


@pytest.mark.ros
@pytest.mark.stack
def test_a_session_records_its_traffic_and_tears_down_without_rclpy_complaints(ros):
    """A session closed while 500 messages a second arrive: every callback has run or
    never will, so rclpy prints nothing ("The following exception was never
    retrieved: cannot use Destroyable ..." is a handler that outlived its executor)."""
    code = textwrap.dedent(f"""
        import numpy as np
        from sensor_msgs.msg import JointState
        from tendon_arm_ros import interfaces as api
        from tendon_arm_ros.nodes import messages as m
        from tendon_arm_ros.nodes.session import StackMonitor, StackSession

        for k in range(3):
            with StackSession(domain_id={ros.domain_id}) as session:
                monitor = StackMonitor(session)
                pub = session.publisher(JointState, api.TENDON_STATES, m.STATE_QOS)
                stamp = lambda: session.node.get_clock().now().to_msg()
                session.node.create_timer(0.002, lambda: pub.publish(
                    m.joint_state_from_tensions(np.full(9, 5.0), api.JOINT_NAMES, stamp())))
                session.wait(lambda: monitor.count("tensions") > 200, 30.0, "own states")
                t, tensions = monitor.between("tensions", 0.0, float("inf"))
                assert tensions.shape[1] == 9 and np.all(tensions == 5.0)
                assert np.all(np.diff(t) >= 0)
                peak, joint = monitor.peak_tension(t[0], t[-1])
                assert peak == 5.0 and joint == api.JOINT_NAMES[0]
                monitor.forget_before(t[-1])
                assert monitor.count("tensions") >= 1
                assert len(monitor.between("tensions", 0.0, t[-2])[0]) == 0
        print("sessions closed")
    """)
    out = subprocess.run([sys.executable, "-c", code], env=ros.env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "sessions closed" in out.stdout
    assert "never retrieved" not in out.stderr and "Destroyable" not in out.stderr, out.stderr


@pytest.mark.ros
@pytest.mark.stack
def test_a_wait_ends_as_soon_as_a_process_of_the_stack_stops(ros, tmp_path):
    from tendon_arm_ros.nodes.bringup import StackConfig
    from tendon_arm_ros.nodes.session import SessionError, StackSession

    config = StackConfig(nodes=("fk_node",), arm_file=str(tmp_path / "missing.yaml"))
    session = StackSession(config, env=ros.env, log_dir=tmp_path / "logs")
    try:
        session.start()
        with pytest.raises(SessionError, match=r"waiting for a tip pose: fk_node \(exit [1-9]"):
            session.wait(lambda: False, 120.0, "a tip pose")
    finally:
        codes = session.close()
    assert codes["fk_node"] != 0
    assert "missing.yaml" in (tmp_path / "logs" / "fk_node.log").read_text()
    session.close()  # twice is harmless


@pytest.mark.ros
@pytest.mark.stack
@pytest.mark.slow
def test_the_monitor_reads_when_the_driver_really_started_a_trajectory(ros, tmp_path):
    """A trajectory that reaches the driver after its start window starts on receipt,
    one stamped ahead starts at its stamp: the monitor takes the start from the driver's
    action feedback (the path jobs score the tip against the schedule the driver ran,
    so a late delivery on a loaded machine is a reported delay, not a tracking error)."""
    code = textwrap.dedent(f"""
        import numpy as np
        from builtin_interfaces.msg import Time
        from rclpy.action import ActionClient
        from tendon_arm_interfaces.action import FollowTensionTrajectory
        from tendon_arm_ros import interfaces as api
        from tendon_arm_ros.nodes import messages as m
        from tendon_arm_ros.nodes.session import (StackMonitor, StackSession,
                                                  mock_stack_config)

        config = mock_stack_config(nodes=("mock_hardware_node", "driver_node"))
        with StackSession(config, domain_id={ros.domain_id},
                          log_dir=r"{tmp_path / 'logs'}") as session:
            monitor = StackMonitor(session)
            session.wait(monitor.stack_ready, 90.0, "the mock stack")
            session.enable_motors(True)
            client = ActionClient(session.node, FollowTensionTrajectory,
                                  api.FOLLOW_TENSION_TRAJECTORY)
            assert client.wait_for_server(timeout_sec=20.0)

            def run(stamp):
                stamp_msg = Time(sec=int(stamp), nanosec=int((stamp % 1) * 1e9))
                trajectory = m.trajectory_from_tensions(np.full((2, 9), 8.0),
                                                        np.array([0.5, 1.0]),
                                                        api.JOINT_NAMES, stamp_msg)
                sent = client.send_goal_async(FollowTensionTrajectory.Goal(
                    trajectory=trajectory))
                session.wait(sent.done, 20.0, "the goal's answer")
                assert sent.result().accepted
                result = sent.result().get_result_async()
                session.wait(result.done, 30.0, "the goal's result")
                assert result.result().result.error_code == 0, result.result().result

            late = session.now() - 0.6
            run(late)
            started = monitor.started_at(late)
            assert started is not None and started - late > 0.5, (late, started)
            ahead = session.now() + 0.4
            run(ahead)
            started = monitor.started_at(ahead)
            assert started is not None and abs(started - ahead) < 0.02, (ahead, started)
            assert monitor.started_at(session.now() + 5.0) is None
        print("starts read")
    """)
    out = subprocess.run([sys.executable, "-c", code], env=ros.env, capture_output=True,
                         text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "starts read" in out.stdout
