"""One parameter style for every node: the tables (``nodes/parameters.py``) reach rclpy as
descriptors with their ranges, and every ``config/*.yaml`` key is a row of its node's
table with a value of the row's type, within its range and choices."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import wait_for
from rclpy.parameter import Parameter

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.hardware.defaults import DRIVER_DEFAULTS, MOCK_DEFAULTS
from tendon_arm_ros.nodes import driver_node, fk_node, ik_node, mock_hardware_node, recorder, run
from tendon_arm_ros.nodes.parameters import NodeParameter, table

# in-process ik (and driver) nodes: their blocking callbacks run beside the others
pytestmark = pytest.mark.multithreaded

REPO = Path(__file__).resolve().parents[1]
TABLES = {api.DRIVER_NODE: driver_node.PARAMETERS,
          api.MOCK_HARDWARE_NODE: mock_hardware_node.PARAMETERS,
          api.FK_NODE: fk_node.PARAMETERS, api.IK_NODE: ik_node.PARAMETERS,
          api.RECORDER_NODE: recorder.PARAMETERS}


def _parameter_files() -> list[Path]:
    return sorted(p for p in (REPO / "config").glob("*.yaml") if "ros__parameters" in
                  p.read_text())


def test_the_shipped_parameter_files_are_found():
    names = {p.name for p in _parameter_files()}
    assert {"driver.yaml", "fk.yaml", "ik.yaml"} <= names, names


@pytest.mark.parametrize("path", _parameter_files(), ids=lambda p: p.name)
def test_every_config_key_is_a_table_row_of_its_type_and_range(path):
    data = yaml.safe_load(path.read_text())
    assert data, f"{path.name} is empty"
    for key, block in data.items():
        node = key.rsplit("/", 1)[-1]
        assert node in TABLES, f"{path.name}: {key} is not a node of the package " \
                               f"({sorted(TABLES)})"
        params = block["ros__parameters"]
        rows = TABLES[node]
        unknown = sorted(set(params) - set(rows))
        assert not unknown, f"{path.name}: {node} has no parameters {unknown}"
        problems = [rows[name].violation(value) for name, value in params.items()]
        assert not any(problems), f"{path.name}: {[p for p in problems if p]}"


def test_the_driver_and_mock_tables_are_their_defaults():
    assert {n: s.default for n, s in driver_node.PARAMETERS.items()} == DRIVER_DEFAULTS
    assert {n: s.default for n, s in mock_hardware_node.PARAMETERS.items()} == MOCK_DEFAULTS


def test_a_spec_checks_type_range_and_choices():
    rate = NodeParameter("rate", 1.0, "a rate", range=(0.0, 10.0))
    assert rate.violation(2.5) == ""
    assert "outside [0.0, 10.0]" in rate.violation(11.0)
    assert "not of the type" in rate.violation(2)       # rclpy refuses an int for a double
    count = NodeParameter("count", 3, "a count", range=(1, 9))
    assert count.violation(True)                         # a bool is not an int here
    assert count.descriptor().integer_range[0].to_value == 9
    policy = NodeParameter("policy", "clip", "what to do", choices=("clip", "drop"))
    assert "not one of" in policy.violation("keep")
    assert policy.descriptor().additional_constraints == "one of: clip, drop"
    gains = NodeParameter("gains", [1.0, 2.0], "per channel")
    assert gains.violation([0.5] * 9) == ""
    assert gains.violation(["a"])
    with pytest.raises(ValueError, match="twice"):
        table([rate, rate])
    with pytest.raises(TypeError, match="a range needs a number"):
        NodeParameter("name", "x", "text", range=(0, 1)).descriptor()


@pytest.mark.ros
def test_the_nodes_declare_their_tables_with_ranges_that_rclpy_enforces(ros):
    ik = ros.add(ik_node.IkNode(context=ros.context, namespace="tendon_arm"))
    fk = ros.add(fk_node.FkNode(context=ros.context, namespace="tendon_arm"))
    driver = ros.add(driver_node.DriverNode(context=ros.context, namespace="tendon_arm"))
    for node, rows in ((ik, ik_node.PARAMETERS), (fk, fk_node.PARAMETERS),
                       (driver, driver_node.PARAMETERS)):
        for name, spec in rows.items():
            described = node.describe_parameter(name)
            assert described.description == spec.description, name
            assert described.read_only == spec.read_only, name
            if spec.range is not None:
                ranges = described.integer_range or described.floating_point_range
                assert (ranges[0].from_value, ranges[0].to_value) == spec.range, name
            assert node.get_parameter(name).value == spec.default, name
    result = ik.set_parameters([Parameter("speed", value=10.0)])[0]
    assert not result.successful  # outside (1e-4, 5.0): rclpy refuses it from the descriptor
    assert ik.get_parameter("speed").value == 0.05
    result = fk.set_parameters([Parameter("stations_per_section", value=0)])[0]
    assert not result.successful and fk.get_parameter("stations_per_section").value == 20


@pytest.mark.ros
@pytest.mark.parametrize("following", [False, True], ids=["idle", "following"])
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_node_main_ends_cleanly_on_a_signal(ros, signum, following, tmp_path):
    """Idle, or following a state stream for a listener (its states thread waiting in
    the middleware when the signal comes)."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState

    from tendon_arm_ros.model.params import joint_names
    from tendon_arm_ros.nodes import messages as m

    log = tmp_path / "fk.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "tendon_arm_ros.nodes.fk_node",
                                 "--ros-args", "-r", "__ns:=/tendon_arm"], env=ros.env,
                                stdout=out, stderr=subprocess.STDOUT)
        probe = ros.node("main_probe", namespace="/tendon_arm")
        try:
            assert wait_for(lambda: ("fk_node", "/tendon_arm") in
                            probe.get_node_names_and_namespaces(), timeout=60), log.read_text()
            if following:
                tips: list[PoseStamped] = []
                probe.create_subscription(PoseStamped, "tip_pose", tips.append, m.STATE_QOS)
                states = probe.create_publisher(JointState, "tendon_states", m.STATE_QOS)
                state = m.joint_state_from_tensions(np.full(9, 5.0), joint_names(3),
                                                    probe.get_clock().now().to_msg())
                probe.create_timer(0.01, lambda: states.publish(state))
                assert wait_for(lambda: len(tips) > 5, timeout=30), log.read_text()
            proc.send_signal(signum)
            code = proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = log.read_text()
    assert code == 0 and "Traceback" not in text and "terminate called" not in text, text


def test_a_node_that_cannot_start_says_why_and_exits_1(tmp_path):
    missing = tmp_path / "nowhere.yaml"
    out = subprocess.run([sys.executable, "-m", "tendon_arm_ros.nodes.ik_node", "--ros-args",
                          "-p", f"arm_file:={missing}"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1, out.stderr
    assert out.stderr.startswith("ik_node: arm_file") and "nowhere.yaml" in out.stderr, \
        out.stderr
    assert "Traceback" not in out.stderr


_MISSED_WAKE = """
import threading, time
import rclpy
from rclpy.executors import Executor
from tendon_arm_ros.nodes.run import run_node

Executor.wake = lambda self: None  # the shutdown's wake-up is lost
def shut_down_later():
    time.sleep(1.0)
    rclpy.shutdown()
threading.Thread(target=shut_down_later, daemon=True).start()
t0 = time.monotonic()
code = run_node(lambda: rclpy.create_node("missed_wake"), name="missed_wake")
print(f"returned {code} after {time.monotonic() - t0:.1f} s")
"""


@pytest.mark.ros
def test_a_node_main_ends_when_the_shutdown_does_not_wake_its_executor(ros):
    """rclpy wakes the executor, then shuts the context down; a wake-up that comes
    before the shutdown is spent on a context still up, and a wait without a timeout
    then never ends (an fk node was alive 15 s after SIGTERM).  Here the wake-up is
    lost altogether: the node's main still ends within its poll."""
    out = subprocess.run([sys.executable, "-c", _MISSED_WAKE], env=ros.env,
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    seconds = float(out.stdout.split()[-2])
    assert seconds < 1.0 + 2 * run.SHUTDOWN_POLL_S + 1.0, out.stdout
