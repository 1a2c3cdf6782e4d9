"""bringup starts mock, driver, fk and ik (as processes, or composed in one) and stops
them all cleanly on SIGINT (Ctrl-C) or SIGTERM."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading

import pytest
from conftest import wait_for
from stack_helpers import Inbox

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NODES = {"mock_hardware_node", "driver_node", "fk_node", "ik_node"}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purposes (its parent has not reaped it yet)
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize(("compose", "sig"), [(False, signal.SIGINT), (True, signal.SIGTERM)],
                         ids=["processes-sigint", "composed-sigterm"])
def test_bringup_runs_the_stack_and_stops_every_process(ros, tmp_path, compose, sig):
    from geometry_msgs.msg import PoseStamped

    from tendon_arm_ros.nodes.messages import STATE_QOS

    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.nodes.bringup import main; "
           "sys.exit(main())", "--log-dir", str(tmp_path)] + (["--compose"] if compose else [])
    proc = subprocess.Popen(cmd, env=ros.env, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")),
                              daemon=True)
    reader.start()
    try:
        probe = ros.node("bringup_probe", namespace="/tendon_arm")
        tips = Inbox(probe, PoseStamped, "tip_pose", STATE_QOS)
        measured = Inbox(probe, PoseStamped, "measured_tip", STATE_QOS)

        def graph() -> set[str]:
            return {n for n, ns in probe.get_node_names_and_namespaces() if ns == "/tendon_arm"}

        assert wait_for(lambda: graph() >= NODES, timeout=60), (graph(), lines)
        # the driver streams states, the fk node turns them into tip poses, the mock
        # publishes its motion capture
        assert wait_for(lambda: len(tips) > 5 and len(measured) > 5, timeout=30), lines
        assert proc.poll() is None
        pids = [int(p) for p in re.findall(r"started \S+ \(pid (\d+)\)", "".join(lines))]
        assert len(pids) == (0 if compose else 4)
        if not compose:
            # `tendon-arm watch` sees the live tip pose and its tracking error
            watch = subprocess.run(
                [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; "
                 "sys.exit(main())", "watch", "--count", "20", "--rate", "10", "--wait", "30"],
                env=ros.env, capture_output=True, text=True, timeout=60)
            assert watch.returncode == 0, watch.stderr
            rows = [ln for ln in watch.stdout.splitlines() if ln.startswith("t=")]
            assert len(rows) == 20 and all("tip [" in r for r in rows), rows
            # once the mock's measured_tip has arrived, every row gives the tracking error
            assert re.search(r"measured \[.*\] m  error +\d+\.\d+ mm", rows[-1]), rows
    finally:
        proc.send_signal(sig)
        try:
            code = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
        reader.join(timeout=5)
    text = "".join(lines)
    assert code == 0, text
    assert "shutting down" in text
    assert not [p for p in pids if _alive(p)], f"children still running: {pids}"
    assert wait_for(lambda: not (NODES & graph()), timeout=20), graph()


def test_bringup_port_drives_an_existing_device_without_starting_a_mock(ros, tmp_path):
    """``--port``: a device that is already there (here a mock started on its own,
    standing in for the real arm's serial port); bringup starts driver, fk and ik only."""
    from geometry_msgs.msg import PoseStamped

    from tendon_arm_ros.nodes.bringup import Stack, StackConfig
    from tendon_arm_ros.nodes.messages import STATE_QOS

    device = Stack(StackConfig(nodes=("mock_hardware_node",), link_dir=tmp_path / "dev"),
                   env=ros.env, log_dir=tmp_path / "device")
    device.start()
    link = device.config.pty_link
    try:
        assert wait_for(link.exists, timeout=30)
        cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.nodes.bringup import "
               "main; sys.exit(main())", "--port", str(link), "--log-dir", str(tmp_path)]
        proc = subprocess.Popen(cmd, env=ros.env, stderr=subprocess.PIPE, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")),
                                  daemon=True)
        reader.start()
        try:
            probe = ros.node("port_probe", namespace="/tendon_arm")
            tips = Inbox(probe, PoseStamped, "tip_pose", STATE_QOS)
            # the driver found the device: states flow and the fk node turns them into poses
            assert wait_for(lambda: len(tips) > 5, timeout=60), lines
        finally:
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=30)
            reader.join(timeout=5)
        text = "".join(lines)
        assert code == 0, text
        started = re.findall(r"started (\S+) \(pid", text)
        assert sorted(started) == ["driver_node", "fk_node", "ik_node"], text
        log = (tmp_path / "driver_node.log").read_text()
        assert str(link) in log, log[-2000:]
    finally:
        device.stop()


def test_bringup_stops_everything_when_a_child_dies(ros, tmp_path):
    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.nodes.bringup import main; "
           "sys.exit(main())", "--log-dir", str(tmp_path)]
    proc = subprocess.Popen(cmd, env=ros.env, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")),
                              daemon=True)
    reader.start()
    try:
        assert wait_for(lambda: "stack up" in "".join(lines), timeout=60), lines
        pids = dict(re.findall(r"started (\S+) \(pid (\d+)\)", "".join(lines)))
        os.kill(int(pids["fk_node"]), signal.SIGKILL)
        code = proc.wait(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
        reader.join(timeout=5)
    text = "".join(lines)
    assert code == 1, text
    assert re.search(r"fk_node exited with -9; stopping the rest", text), text
    assert not [p for p in map(int, pids.values()) if _alive(p)], text
