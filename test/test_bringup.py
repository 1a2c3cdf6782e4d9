"""bringup starts mock, driver, fk and ik (as processes, or composed in one) and stops
them all cleanly on SIGINT (Ctrl-C) or SIGTERM."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
from conftest import wait_for
from stack_helpers import Inbox

pytestmark = [pytest.mark.ros, pytest.mark.stack, pytest.mark.slow]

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
                 "sys.exit(main())", "watch", "--count", "60", "--rate", "10", "--wait", "30"],
                env=ros.env, capture_output=True, text=True, timeout=60)
            assert watch.returncode == 0, watch.stderr
            rows = [ln for ln in watch.stdout.splitlines() if ln.startswith("t=")]
            assert len(rows) == 60 and all("tip [" in r for r in rows), rows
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
    # every child stopped, cleanly: bringup's own account, and no pid left (above).  (The
    # probe's DDS graph is not the judge: it kept listing a cleanly stopped driver_node
    # for over 45 s in a fresh clone's run, a discovery cache, not a process.)
    if not compose:
        assert re.search(r"stopped mock_hardware_node \(0\), driver_node \(0\), "
                         r"fk_node \(0\), ik_node \(0\)", text), text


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


def _start_bringup(ros, tmp_path, *extra: str):
    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.nodes.bringup import main; "
           "sys.exit(main())", "--log-dir", str(tmp_path), *extra]
    proc = subprocess.Popen(cmd, env=ros.env, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")),
                              daemon=True)
    reader.start()
    return proc, lines, reader


def _pids(lines: list[str], verb: str = "started") -> dict[str, int]:
    return {n: int(p) for n, p in re.findall(rf"{verb} (\S+) \(pid (\d+)\)", "".join(lines))}


def test_bringup_respawns_a_child_and_gives_up_after_its_limit(ros, tmp_path):
    proc, lines, reader = _start_bringup(ros, tmp_path, "--respawn-limit", "1",
                                         "--respawn-delay", "0.2")
    pids: list[int] = []
    try:
        assert wait_for(lambda: "stack up" in "".join(lines), timeout=60), lines
        started = _pids(lines)
        pids = list(started.values())
        os.kill(started["fk_node"], signal.SIGKILL)
        assert wait_for(lambda: "fk_node" in _pids(lines, "respawned"), timeout=30), lines
        text = "".join(lines)
        assert "fk_node exited with -9; respawning in 0.2 s (restart 1 of 1)" in text, text
        again = _pids(lines, "respawned")["fk_node"]
        pids.append(again)
        assert again != started["fk_node"] and proc.poll() is None
        os.kill(again, signal.SIGKILL)  # the limit is reached: the stack stops
        code = proc.wait(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
        reader.join(timeout=5)
    text = "".join(lines)
    assert code == 1, text
    assert re.search(r"fk_node exited with -9 and is not respawned \(1 restarts allowed\); "
                     r"stopping the rest", text), text
    assert not [p for p in pids if _alive(p)], text


def test_a_respawned_driver_comes_back_with_its_motors_off(tmp_path):
    """The first start enables the motors (autostart); a respawn does not: a driver that
    died comes back active with its motors off until enable."""
    from tendon_arm_ros.nodes.bringup import Stack, StackConfig

    stack = Stack(StackConfig(link_dir=tmp_path))
    spec = next(s for s in stack.config.specs() if s.name == "driver_node")
    first, again = stack.command(spec), stack.command(spec, respawn=True)
    assert "autostart:=true" in first and not any("enable_on_activate" in a for a in first)
    assert "autostart:=true" in again and "enable_on_activate:=false" in again


def test_mock_killed_mid_motion_is_respawned_and_nothing_moves_until_enable(ros, tmp_path):
    """The mock dies during a trajectory; bringup respawns it, the driver reconnects, and
    the motors stay off: no motion until enable, and the old trajectory never resumes."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from stack_helpers import call
    from std_srvs.srv import SetBool
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from tendon_arm_ros.interfaces import JOINT_NAMES
    from tendon_arm_ros.nodes.messages import COMMAND_QOS, STATE_QOS

    proc, lines, reader = _start_bringup(ros, tmp_path, "--respawn-delay", "0.5",
                                         "-p", "driver_node:link_timeout:=0.25")
    try:
        probe = ros.node("respawn_probe", namespace="/tendon_arm")
        states = Inbox(probe, JointState, "tendon_states", STATE_QOS)
        diagnostics = Inbox(probe, DiagnosticArray, "/diagnostics", 10)
        trajectories = probe.create_publisher(JointTrajectory, "tension_trajectory",
                                              COMMAND_QOS)
        enable = probe.create_client(SetBool, "enable")

        def control(key: str) -> str | None:
            for msg in reversed(diagnostics.messages):
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    if key in values:
                        return values[key]
            return None

        def stamp(msg) -> float:
            return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

        assert wait_for(lambda: control("motors_on") == "True" and len(states) > 20, 90), lines
        traj = JointTrajectory(joint_names=list(JOINT_NAMES))
        for t in (2.0, 5.0):
            point = JointTrajectoryPoint(effort=[30.0] * 9)
            point.time_from_start.sec = int(t)
            traj.points.append(point)
        t0 = time.time()
        trajectories.publish(traj)
        assert wait_for(lambda: min(states.latest().effort) > 8.0, 20), states.latest()
        reconnects = int(control("reconnects"))
        os.kill(_pids(lines)["mock_hardware_node"], signal.SIGKILL)  # mid-motion
        assert wait_for(lambda: "mock_hardware_node" in _pids(lines, "respawned"), 30), lines
        assert wait_for(lambda: int(control("reconnects")) > reconnects
                        and control("state") == "ok", 40), lines
        # reconnected to the new mock: fresh readings, motors off, the arm slack
        n = len(states)
        assert wait_for(lambda: len(states) > n + 200, 30)
        assert control("motors_on") == "False" and "link lost" in control("dropped")
        assert max(max(m.effort) for m in states.messages[n:]) < 5.0
        response = call(enable, SetBool.Request(data=True))
        assert response.success, response.message
        enabled = time.time()
        assert wait_for(lambda: control("motors_on") == "True", 20), lines
        # long past the old trajectory's end: the pretension only, never its 30 N
        settled = max(t0 + 7.0, enabled + 2.0)
        assert wait_for(lambda: stamp(states.latest()) > settled, 40)
        after = [m for m in states.messages if stamp(m) > t0 + 5.5]
        assert control("command") == "none"
        # (enabling a slack arm overshoots its 2 N pretension by a few newtons; the old
        # trajectory would hold 30 N here)
        assert after and max(max(m.effort) for m in after) < 20.0
        assert max(states.latest().effort) < 5.0, states.latest().effort
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=40)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
        reader.join(timeout=5)
    assert code == 0, "".join(lines)
