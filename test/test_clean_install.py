"""The package installs with its own dependencies: into a fresh virtual environment
that holds nothing but ROS (what ``rosdep`` gives a ROS machine; here CI's ROS wheels from
requirements.txt, and the workspace's interface package), ``pip install`` resolves the
rest from setup.py's metadata, and every module and console-script entry point imports.
Statically, every third-party module the code imports (also inside functions) is
declared: in ``install_requires`` for pip and as an ``exec_depend`` in package.xml for
rosdep."""

from __future__ import annotations

import ast
import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "tendon_arm_ros"

# the module that imports each distribution -> its rosdep key in package.xml
ROSDEP_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "pyserial": "python3-serial",
               "PyYAML": "python3-yaml", "matplotlib": "python3-matplotlib",
               "joblib": "python3-joblib", "tqdm": "python3-tqdm",
               "rosbags": "python3-rosbags-pip", "cobs": "python3-cobs-pip",
               "viser": "python3-viser-pip"}
OPTIONAL = {"dask"}  # tendon-arm prove --backend dask: an extra, not a requirement


def _imported_top_level_modules() -> dict[str, str]:
    """Every absolute import in the package (module level or in a function): name -> file."""
    found: dict[str, str] = {}
    for path in sorted((REPO / PACKAGE).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], str(path.relative_to(REPO)))
    return found


def _install_requires() -> set[str]:
    """The distribution names in setup.py's install_requires (read, not executed)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "install_requires":
            return {re.split(r"[<>=!~\[; ]", ast.literal_eval(elt))[0]
                    for elt in node.value.elts}
    raise AssertionError("setup.py has no install_requires")


def _exec_depends() -> set[str]:
    root = ET.parse(REPO / "package.xml").getroot()
    return {e.text.strip() for e in root.iter("exec_depend")}


def test_every_third_party_import_is_declared_for_pip_and_rosdep():
    modules = _imported_top_level_modules()
    dists = packages_distributions()
    requires = {r.lower() for r in _install_requires()}
    depends = _exec_depends()
    missing_pip, missing_rosdep = [], []
    for module, where in sorted(modules.items()):
        if module in sys.stdlib_module_names or module in ("__future__", PACKAGE) \
                or module in OPTIONAL:
            continue
        owners = dists.get(module)
        assert owners, f"{where} imports {module!r}, which no installed distribution provides"
        owner = owners[0]
        if owner.startswith("ros-") or module in depends:
            # a ROS package (rclpy, the message packages): rosdep's job, by its own name
            if module not in depends:
                missing_rosdep.append(f"{module} ({where})")
            continue
        if owner.lower() not in requires:
            missing_pip.append(f"{owner} for {module} ({where})")
        if ROSDEP_KEYS.get(owner) not in depends:
            missing_rosdep.append(f"{ROSDEP_KEYS.get(owner, owner)} for {module} ({where})")
    assert not missing_pip, f"not in setup.py install_requires: {missing_pip}"
    assert not missing_rosdep, f"not an exec_depend of package.xml: {missing_rosdep}"


def _install_interface_package(venv: Path) -> None:
    """The workspace's own interface packages, as colcon gives them to a ROS machine: the
    files scripts/setup.sh built and installed into this venv (tendon_arm_interfaces, and
    tf2_msgs where ROS from PyPI has none), copied to the same places under ``venv`` (their
    libraries to lib/, where the ROS wheels' start-up hook looks)."""
    prefix = Path(sys.prefix)
    manifest = prefix / "build" / "tendon_arm_interfaces" / "install_manifest.txt"
    assert manifest.is_file(), "scripts/setup.sh has not built tendon_arm_interfaces"
    manifests = [manifest]
    tf2 = prefix / "build" / "tf2_msgs" / "install_manifest.txt"
    if tf2.is_file():  # built by setup.sh (a ROS install has its own tf2_msgs)
        manifests.append(tf2)
    for m in manifests:
        for line in m.read_text().splitlines():
            target = venv / Path(line).relative_to(prefix)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(line, target)


@pytest.mark.slow
@pytest.mark.timeout(900)  # two pip installs: minutes on a loaded machine, not the default 300 s
def test_a_clean_environment_with_only_ros_gets_every_entry_point_from_the_metadata(
        tmp_path):
    venv = tmp_path / "venv"
    # no --system-site-packages: only what is installed below is importable
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet"]
    ros = [line.strip() for line in (REPO / "requirements.txt").read_text().splitlines()
           if line.strip().startswith("ros-")]
    assert ros, "requirements.txt names no ROS wheels"
    result = subprocess.run([*pip, *ros], capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, "installing ROS: " + result.stderr[-3000:]
    _install_interface_package(venv)
    # the package from its own metadata; its dependencies resolved by pip.  From a copy
    # of the sources: a build/ left in the tree would put stale modules in the wheel.
    source = tmp_path / "source"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "*.egg-info", "__pycache__", ".pytest_cache", "out"))
    result = subprocess.run([*pip, "--no-build-isolation", str(source)],
                            capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert result.returncode == 0, "installing the package: " + result.stderr[-3000:]
    probe = f"""
import importlib, json, pkgutil
from importlib.metadata import distribution
import {PACKAGE}
# every module but the ``python -m`` scripts (running them is not importing them)
modules = [m.name for m in pkgutil.walk_packages({PACKAGE}.__path__, "{PACKAGE}.")
           if not m.name.endswith(".__main__")]
for name in modules:
    importlib.import_module(name)
scripts = {{ep.name: ep.value for ep in distribution("{PACKAGE}").entry_points
           if ep.group == "console_scripts"}}
for ep in distribution("{PACKAGE}").entry_points:
    if ep.group == "console_scripts":
        assert callable(ep.load()), ep
print(json.dumps({{"file": {PACKAGE}.__file__, "modules": modules, "scripts": scripts}}))
"""
    out = subprocess.run([str(python), "-c", probe], capture_output=True, text=True,
                         timeout=600, cwd=tmp_path)
    assert out.returncode == 0, "importing: " + out.stderr[-3000:]
    report = json.loads(out.stdout.splitlines()[-1])
    assert Path(report["file"]).is_relative_to(venv)  # the installed copy
    assert {"tendon-arm", "driver_node", "mock_hardware_node", "fk_node", "ik_node",
            "bringup"} <= set(report["scripts"])
    assert f"{PACKAGE}.nodes.driver_node" in report["modules"]
    # the console scripts themselves run (tendon-arm registers every subcommand)
    help_out = subprocess.run([str(venv / "bin" / "tendon-arm"), "--help"],
                              capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert help_out.returncode == 0 and "demo" in help_out.stdout, help_out.stderr
