"""Start the arm stack as ``bringup`` does: the mock hardware on a pty (or a real serial
port instead), the driver on it, and the fk and ik nodes, each in a process of its own
in the namespace, with the package's parameter files (docs/ros.md, "bringup").

    ros2 launch tendon_arm_ros bringup.launch.py
    ros2 launch tendon_arm_ros bringup.launch.py port:=/dev/ttyACM0
    ros2 launch tendon_arm_ros bringup.launch.py namespace:=/arm2 arm_file:=/path/arm.yaml
    ros2 launch tendon_arm_ros bringup.launch.py respawn:=false params_file:=/path/extra.yaml

As bringup: with the mock, the driver starts once the mock serves its pty (its log line
"mock hardware serving the arm on ..."), with ``autostart`` (configure and activate);
a node that exits is restarted after ``respawn_delay`` seconds (launch's ``respawn``:
no limit and no back-off, unlike bringup's ``--respawn-limit``).  ``bringup --compose``
has no launch counterpart here (the nodes are Python processes, not components).
"""

import os
import shutil
import tempfile

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessIO, OnShutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "tendon_arm_ros"

#: executable -> its parameter files in share/tendon_arm_ros/config, in bringup's order
#: (nodes/bringup.py, StackConfig.specs; test_console_scripts checks the two agree).
NODES = {
    "mock_hardware_node": (),
    "driver_node": ("driver.yaml",),
    "fk_node": ("fk.yaml",),
    "ik_node": ("ik.yaml",),
}

#: argument -> (default, description); each is one of bringup's options.
ARGUMENTS = {
    "namespace": ("/tendon_arm", "ROS namespace of every node (bringup --namespace)"),
    "port": ("", "a real serial device or pyserial URL; empty: the mock hardware on a pty "
                 "(bringup --port)"),
    "arm_file": ("", "arm YAML for every node; empty: the package's Table I arm "
                     "(bringup --arm-file)"),
    "params_file": ("", "an extra ros__parameters YAML for every node (bringup "
                        "--params-file)"),
    "respawn": ("true", "restart a node that exits (bringup --respawn-limit; false = 0)"),
    "respawn_delay": ("1.0", "seconds before a restart (bringup --respawn-delay)"),
}

#: What the mock logs once its pty is up (nodes/mock_hardware_node.py).
MOCK_READY = "mock hardware serving the arm on"


def _stack(context, *args, **kwargs):
    def arg(name):
        return LaunchConfiguration(name).perform(context)

    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    namespace, port, arm_file = arg("namespace"), arg("port"), arg("arm_file")
    extra = [arg("params_file")] if arg("params_file") else []
    respawn = arg("respawn").strip().lower() in ("true", "1", "yes", "on")
    delay = float(arg("respawn_delay"))
    arm = {"arm_file": arm_file} if arm_file else {}

    def node(executable, params):
        files = [os.path.join(config, f) for f in NODES[executable]]
        return Node(package=PACKAGE, executable=executable, namespace=namespace,
                    output="screen", respawn=respawn, respawn_delay=delay,
                    parameters=[*files, *extra, params])

    fk, ik = node("fk_node", dict(arm)), node("ik_node", dict(arm))
    if port:  # a real arm: no mock
        return [node("driver_node", {"port": port, "autostart": True}), fk, ik]
    link_dir = tempfile.mkdtemp(prefix="tendon_arm_")
    link = os.path.join(link_dir, "mcu")
    mock = node("mock_hardware_node", {"port_link": link, **arm})
    driver = node("driver_node", {"port": link, "autostart": True})
    started = []

    def driver_once_the_pty_is_up(event):
        if not started and MOCK_READY.encode() in event.text:
            started.append(True)
            return [driver]
        return None

    return [
        mock,
        RegisterEventHandler(OnProcessIO(target_action=mock,
                                         on_stdout=driver_once_the_pty_is_up,
                                         on_stderr=driver_once_the_pty_is_up)),
        fk, ik,
        RegisterEventHandler(OnShutdown(on_shutdown=lambda event, context: shutil.rmtree(
            link_dir, ignore_errors=True))),
    ]


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in ARGUMENTS.items()),
        OpaqueFunction(function=_stack),
    ])
