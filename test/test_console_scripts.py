"""colcon build of a clean clone of HEAD: both packages (the repository root and the
interface package under ``interfaces/``) build, the install tree has every executable
where ``ros2 run`` looks (via the ament index), and each node's executable starts and
appears in the ROS graph with the environment of ``install/setup.sh``."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PACKAGE = "tendon_arm_ros"
INTERFACES = "tendon_arm_interfaces"
EXECUTABLES = {"driver_node", "mock_hardware_node", "fk_node", "ik_node", "bringup",
               "tendon-arm"}


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> dict[str, object]:
    if shutil.which("git") is None:
        pytest.fail("git is needed to clone the repository")
    root = tmp_path_factory.mktemp("colcon")
    src = root / "src" / PACKAGE
    subprocess.run(["git", "clone", "--quiet", "--depth", "1", f"file://{REPO}", str(src)],
                   check=True)
    env = dict(os.environ)
    env.pop("AMENT_PREFIX_PATH", None)
    # ROS from PyPI: the interface package finds ament_cmake and rosidl in the venv
    env["CMAKE_PREFIX_PATH"] = sys.prefix
    # colcon uses the python it runs with: the venv's, so scripts get its shebang
    colcon = [sys.executable, "-m", "colcon"]
    # the repository root is a package, and colcon does not look inside a package
    base_paths = ["--base-paths", "src", f"src/{PACKAGE}/interfaces"]
    listed = subprocess.run([*colcon, "list", *base_paths], cwd=root, env=env,
                            capture_output=True, text=True, check=True)
    build = subprocess.run([*colcon, "build", *base_paths], cwd=root, env=env,
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stdout + build.stderr
    prefix = root / "install" / PACKAGE
    # the environment a user gets from `. install/setup.sh` (setup.bash needs colcon-bash)
    sourced = subprocess.run(["sh", "-c", ". install/setup.sh && env -0"], cwd=root,
                             env=env, capture_output=True, check=True).stdout
    env = dict(line.split("=", 1) for line in sourced.decode().split("\0") if "=" in line)
    return {"root": root, "prefix": prefix, "env": env, "list": listed.stdout}


def test_colcon_sees_an_ament_python_package_and_installs_every_executable(install):
    assert f"{PACKAGE}\tsrc/{PACKAGE}\t(ros.ament_python)" in install["list"], install["list"]
    assert (f"{INTERFACES}\tsrc/{PACKAGE}/interfaces/{INTERFACES}\t(ros.ament_cmake)"
            in install["list"]), install["list"]
    env = install["env"]
    code = ("import json; from ament_index_python.packages import get_package_prefix, "
            "get_package_share_directory; import tendon_arm_ros; "
            "from tendon_arm_ros.hardware import _kernel; print(json.dumps(["
            f"get_package_prefix('{PACKAGE}'), get_package_share_directory('{PACKAGE}'), "
            "tendon_arm_ros.__file__, _kernel.__file__]))")
    # run outside the source tree: `python -c` puts the working directory on sys.path
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True, cwd=install["root"]).stdout
    import json

    prefix, share, module, kernel = json.loads(out)
    assert Path(prefix) == install["prefix"]
    assert (Path(share) / "config" / "fk.yaml").is_file()
    assert (Path(share) / "config" / "ik.yaml").is_file()
    assert (Path(share) / "package.xml").is_file()
    # the clone's code, not the editable install this test runs from
    assert Path(module).is_relative_to(install["root"])
    # colcon built the driver's compiled tick (hardware/_kernel.pyx) into the install tree
    assert Path(kernel).is_relative_to(install["prefix"]), kernel
    lib = Path(prefix) / "lib" / PACKAGE
    found = {p.name for p in lib.iterdir() if os.access(p, os.X_OK)}
    assert found >= EXECUTABLES, found
    for name in ("bringup", "tendon-arm"):
        result = subprocess.run([str(lib / name), "--help"], env=env, capture_output=True,
                                text=True, timeout=60, cwd=install["root"])
        assert result.returncode == 0 and "usage" in result.stdout.lower(), result.stderr


def test_the_interface_package_is_installed_and_its_types_serialise(install):
    code = ("import json; from ament_index_python.packages import get_package_prefix; "
            "import tendon_arm_interfaces; from rclpy.serialization import "
            "serialize_message, deserialize_message; "
            "from tendon_arm_interfaces.action import FollowTensionTrajectory as F; "
            "g = F.Goal(); g.trajectory.joint_names = ['tendon_1_1']; "
            "b = serialize_message(g); "
            "print(json.dumps([get_package_prefix('tendon_arm_interfaces'), "
            "tendon_arm_interfaces.__file__, "
            "deserialize_message(b, F.Goal).trajectory.joint_names]))")
    out = subprocess.run([sys.executable, "-c", code], env=install["env"],
                         capture_output=True, text=True, cwd=install["root"])
    assert out.returncode == 0, out.stderr
    import json

    prefix, module, names = json.loads(out.stdout)
    assert Path(prefix) == install["root"] / "install" / INTERFACES
    assert Path(module).is_relative_to(Path(prefix))
    assert names == ["tendon_1_1"]


def test_each_node_executable_starts_and_joins_the_graph(install, ros, tmp_path):
    env = dict(install["env"])
    env.update({k: v for k, v in ros.env.items() if k.startswith("ROS_")})
    lib = Path(install["prefix"]) / "lib" / PACKAGE
    link = tmp_path / "mcu"
    commands = {
        "mock_hardware_node": [lib / "mock_hardware_node", "-p", f"port_link:={link}"],
        "fk_node": [lib / "fk_node"],
        "ik_node": [lib / "ik_node"],
        "driver_node": [lib / "driver_node", "-p", f"port:={link}", "-p", "autostart:=true"],
    }
    probe = ros.node("scripts_probe")
    procs: dict[str, subprocess.Popen] = {}
    logs = {name: open(tmp_path / f"{name}.log", "w") for name in commands}  # noqa: SIM115
    try:
        for name, (exe, *params) in commands.items():
            args = [str(exe), "--ros-args", "-r", "__ns:=/tendon_arm", *params]
            procs[name] = subprocess.Popen(args, env=env, stdout=logs[name],
                                           stderr=subprocess.STDOUT, cwd=install["root"])
            if name == "mock_hardware_node":
                assert wait_for(link.exists, timeout=30), "the mock opened no pty"

        def graph() -> set[str]:
            return {n for n, ns in probe.get_node_names_and_namespaces()
                    if ns == "/tendon_arm"}

        assert wait_for(lambda: graph() >= set(commands), timeout=60), graph()
        assert all(p.poll() is None for p in procs.values())
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = {}
        for name, p in procs.items():
            try:
                codes[name] = p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        for f in logs.values():
            f.close()
    assert all(c == 0 for c in codes.values()), {
        n: (c, (tmp_path / f"{n}.log").read_text()[-2000:]) for n, c in codes.items() if c}


# --- launch/bringup.launch.py ---------------------------------------------------------

LAUNCH_FILE = "bringup.launch.py"
#: a launch argument -> the bringup option it stands for
BRINGUP_OPTION = {"namespace": "--namespace", "port": "--port", "arm_file": "--arm-file",
                  "params_file": "--params-file", "respawn": "--respawn-limit",
                  "respawn_delay": "--respawn-delay"}


def _read_launch_file(path: Path) -> dict[str, object]:
    """The launch file's tables and the names it uses, read without importing it (here
    ``launch`` and ``launch_ros`` cannot be installed)."""
    import ast
    import contextlib

    tree = ast.parse(path.read_text(), str(path))
    found: dict[str, object] = {}
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 \
                and isinstance(stmt.targets[0], ast.Name):
            with contextlib.suppress(ValueError):  # not a literal: not a table
                found[stmt.targets[0].id] = ast.literal_eval(stmt.value)
    calls = [c for c in ast.walk(tree) if isinstance(c, ast.Call)
             and isinstance(c.func, ast.Name) and c.args
             and isinstance(c.args[0], ast.Constant)]
    found["used_arguments"] = {c.args[0].value for c in calls
                               if c.func.id in ("arg", "LaunchConfiguration")}
    found["started"] = {c.args[0].value for c in calls if c.func.id == "node"}
    found["imports"] = {(n.module if isinstance(n, ast.ImportFrom) else a.name).split(".")[0]
                        for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))
                        for a in n.names}
    return found


def test_the_launch_file_names_only_what_the_install_has_and_what_bringup_starts(
        install, ros, tmp_path):
    from tendon_arm_ros.nodes.bringup import StackConfig, build_parser

    share = Path(install["prefix"]) / "share" / PACKAGE
    installed = share / "launch" / LAUNCH_FILE
    assert installed.is_file(), f"{LAUNCH_FILE} is not installed under {share}/launch"
    assert installed.read_text() == (REPO / "launch" / LAUNCH_FILE).read_text()
    table = _read_launch_file(installed)
    assert table["PACKAGE"] == PACKAGE
    # what a ROS install has: the launch system and the ament index, nothing of this repo
    assert table["imports"] <= {"os", "shutil", "tempfile", "ament_index_python", "launch",
                                "launch_ros"}, table["imports"]
    # every executable it starts is where `ros2 run` / launch_ros look
    lib = Path(install["prefix"]) / "lib" / PACKAGE
    nodes: dict[str, tuple[str, ...]] = table["NODES"]
    assert table["started"] == set(nodes)
    for exe, files in nodes.items():
        assert os.access(lib / exe, os.X_OK), f"{exe} is not an executable in {lib}"
        for f in files:
            assert (share / "config" / f).is_file(), f"{f} is not in {share}/config"
    # the same nodes, in the same order, with the same parameter files as bringup
    specs = StackConfig(link_dir=tmp_path / "link").specs()
    assert list(nodes) == [s.name for s in specs]
    assert {s.name: tuple(p.name for p in s.params_files) for s in specs} == nodes
    # every argument it reads is declared, and is one of bringup's options, with its default
    arguments: dict[str, tuple[str, str]] = table["ARGUMENTS"]
    assert table["used_arguments"] <= set(arguments), table["used_arguments"] - set(arguments)
    options = {o: a for a in build_parser()._actions for o in a.option_strings}
    for name, (default, _text) in arguments.items():
        assert BRINGUP_OPTION[name] in options, (name, BRINGUP_OPTION[name])
        ours = options[BRINGUP_OPTION[name]].default
        if name == "respawn":
            assert (default == "true") == (ours > 0)
        elif name == "params_file":
            assert default == "" and ours == []
        else:
            assert default == ("" if ours is None else str(ours)), (name, default, ours)
    # the driver starts once the mock logs this: the mock still says it
    mock_source = (REPO / PACKAGE / "nodes" / "mock_hardware_node.py").read_text()
    assert table["MOCK_READY"] in mock_source

    import importlib.util

    if importlib.util.find_spec("launch_ros") is None:
        return  # here: ROS from PyPI has no launch; on a ROS install it runs, below
    env = dict(install["env"])
    env.update({k: v for k, v in ros.env.items() if k.startswith("ROS_")})
    code = ("import sys; from launch import LaunchDescription, LaunchService; "
            "from launch.actions import IncludeLaunchDescription; "
            "from launch.launch_description_sources import PythonLaunchDescriptionSource; "
            "ls = LaunchService(); ls.include_launch_description(LaunchDescription(["
            f"IncludeLaunchDescription(PythonLaunchDescriptionSource({str(installed)!r}))]));"
            " sys.exit(ls.run())")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=install["root"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = ros.node("launch_probe")
    try:
        def graph() -> set[str]:
            return {n for n, ns in probe.get_node_names_and_namespaces()
                    if ns == "/tendon_arm"}

        assert wait_for(lambda: graph() >= set(nodes), timeout=90), graph()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            output = proc.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            output = proc.communicate()[0]
    assert proc.returncode == 0, output[-3000:]
