"""The mock hardware node: pty path, motion capture, parameters, fault service."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial
from conftest import wait_for
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from tendon_arm_ros.hardware import protocol as p
from tendon_arm_ros.nodes.mock_hardware_node import MockHardwareNode

pytestmark = [pytest.mark.ros, pytest.mark.stack]
# a namespace of its own: other engineers' stacks may share a domain id
NS = f"tendon_arm_mock_test_{os.getpid()}"


def _mock(ros, **params) -> MockHardwareNode:
    return ros.add(MockHardwareNode(context=ros.context, namespace=NS, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()]))


def test_serves_a_pty_publishes_markers_and_follows_the_motors(ros, tmp_path) -> None:
    link = tmp_path / "arm_tty"
    mock = _mock(ros, port_link=str(link), marker_noise=0.0)
    path = mock.get_parameter("port_path").value
    assert path.startswith("/dev/pts/") and os.path.realpath(link) == path
    tester = ros.node("mock_tester", namespace=NS)
    markers, tips = [], []
    tester.create_subscription(PoseArray, "measured_markers", markers.append, 10)
    tester.create_subscription(PoseStamped, "measured_tip", tips.append, 10)
    assert wait_for(lambda: len(markers) > 5 and len(tips) > 5, 10.0)
    m = markers[-1]
    assert m.header.frame_id == "tendon_arm_base" and len(m.poses) == 6
    assert tips[-1].header.frame_id == "tendon_arm_base"
    tip = tips[-1].pose.position
    assert (tip.x, tip.y, tip.z) == pytest.approx((0.0, 0.0, -1.40), abs=1e-6)

    # talk to the device over the real pty: wind tendon_3_1 in, the tip swings toward it;
    # in the base frame that tendon sits at -(beta_2 + beta_3) = -80 degrees (Table I)
    port = serial.serial_for_url(str(link), timeout=0.01)
    try:
        port.write(p.encode_message(p.Hello(1, 1), 0))
        duty = np.zeros(9)
        duty[6] = 0.03
        writer = p.FrameWriter()

        def pulled() -> bool:
            port.write(writer.encode(p.Command(True, 0, duty)))
            port.read(4096)
            t = tips[-1].pose.position
            return np.hypot(t.x, t.y) > 0.01
        assert wait_for(pulled, 10.0), tips[-1].pose.position
        t = tips[-1].pose.position
        assert np.degrees(np.arctan2(t.y, t.x)) == pytest.approx(-80.0, abs=10.0)
        assert mock.device.latest.true_tensions[6] > 0.5
    finally:
        port.close()


def test_parameters_validated_with_reasons(ros) -> None:
    mock = _mock(ros)
    for name, value, reason in (("fault_drop_fraction", 1.5, "must be in [0, 1]"),
                                ("fault_stall_motor", 12, "0 (none) or 1..9"),
                                ("port_path", "/dev/null", "output"),
                                ("marker_noise", -1.0, ">= 0")):
        result = mock.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and reason in result.reason, (name, result.reason)
    result = mock.set_parameters([Parameter("state_rate", value=10)])[0]
    assert not result.successful  # structural: read-only after start


def test_clear_faults_service(ros) -> None:
    mock = _mock(ros)
    assert all(r.successful for r in mock.set_parameters([
        Parameter("fault_drop_fraction", value=0.5), Parameter("fault_stall_motor", value=3)]))
    tester = ros.node("fault_tester", namespace=NS)
    client = tester.create_client(Trigger, "mock/clear_faults")
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    assert wait_for(future.done, 10.0) and future.result().success
    assert mock.get_parameter("fault_drop_fraction").value == 0.0
    assert mock.get_parameter("fault_stall_motor").value == 0


def test_bad_marker_stations_fail_at_start(ros) -> None:
    with pytest.raises(ValueError, match="marker_stations"):
        MockHardwareNode(context=ros.context, namespace=NS, parameter_overrides=[
            Parameter("marker_stations", value=[4.0, 0.5])])


def test_console_script_reports_a_bad_arm_file(ros, tmp_path) -> None:
    bad = tmp_path / "arm.yaml"
    bad.write_text("arm: {sections: []}\nbogus: 1\n")
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "tendon_arm_ros.nodes.mock_hardware_node",
                           "--ros-args", "-p", f"arm_file:={bad}"],
                          env=dict(ros.env, PYTHONPATH=str(Path(__file__).resolve().parents[1])),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "arm.yaml" in proc.stderr and time.monotonic() - start < 60


def test_physics_file_gives_the_mock_arm_gravity(ros, tmp_path) -> None:
    """With ``physics_file`` the shape comes from the Cosserat simulator: the hanging arm
    stretches under its own weight, which the paper's model leaves out."""
    pytest.importorskip("tendon_arm_ros.physics")
    import yaml

    from tendon_arm_ros.model.arm_file import load_arm

    data = load_arm().to_dict()
    data["physics"] = {"gravity": {"vector": [0.0, 0.0, -9.81],
                                   "linear_density": [0.3, 0.2, 0.1]}}
    path = tmp_path / "arm_with_gravity.yaml"
    path.write_text(yaml.safe_dump(data))
    mock = _mock(ros, physics_file=str(path), marker_noise=0.0)
    assert wait_for(lambda: mock.device.latest is not None
                    and mock.device.latest.shape_converged, 20.0)
    tip = mock.device.latest.tip_position
    assert tip[2] < -1.40 - 1e-5 and abs(tip[0]) < 1e-9 and abs(tip[1]) < 1e-9


def test_marker_stations_are_latched_for_late_recorders(ros) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from tendon_arm_ros.recordings import parse_stations_json

    _mock(ros, marker_stations=[1.0, 0.5, 3.0, 1.0])
    got: list[str] = []
    probe = ros.node("stations_probe", namespace=NS)  # subscribes after the mock published
    probe.create_subscription(String, "marker_stations", lambda m: got.append(m.data),
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert wait_for(lambda: got, 15.0)
    np.testing.assert_array_equal(parse_stations_json(got[0], "test"), [[1, 0.5], [3, 1.0]])
