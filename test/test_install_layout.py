"""The arm file is found after a plain (non-editable) pip install, not only in the
source tree."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_config_found_after_a_pip_install(tmp_path):
    prefix = tmp_path / "prefix"
    # --ignore-installed: without it pip would uninstall the venv's own (editable) copy
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--ignore-installed", "--no-build-isolation", "--prefix", str(prefix),
                    str(REPO)],
                   check=True, capture_output=True, timeout=300, cwd=tmp_path)
    site = next(prefix.glob("lib/python*/site-packages"))
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "PYTHONPATH")}
    env["PYTHONPATH"] = str(site)
    code = ("import tendon_arm_ros; from tendon_arm_ros.model.arm_file import default_arm, "
            "default_arm_path; a = default_arm(); print(tendon_arm_ros.__file__); "
            "print(default_arm_path()); print(a.n_sections)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, env=env, cwd=tmp_path, timeout=60).stdout.splitlines()
    assert out[0].startswith(str(site))  # the installed copy, not the source tree
    assert out[1] == str(prefix / "share" / "tendon_arm_ros" / "config" / "arm.yaml")
    assert out[2] == "3"
    # a pip install puts console scripts in <prefix>/bin (colcon: lib/tendon_arm_ros,
    # tested in test_console_scripts)
    scripts = {p.name for p in (prefix / "bin").iterdir()}
    assert {"tendon-arm", "driver_node", "mock_hardware_node", "fk_node", "ik_node",
            "bringup"} <= scripts
