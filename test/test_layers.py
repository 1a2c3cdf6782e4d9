"""The layers of the package import only downwards (docs/design.md, section 2).

``model/`` is the paper's mechanics and imports no other layer; ``hardware/`` is the host
side of the serial link and imports nothing of the simulator (``physics/``, ``sim/``); no
core package imports rclpy or the layers above it (nodes, commands, applications).
Checked twice: statically, every import statement of every module (also those inside
functions, and module names given to ``importlib``), and by importing every module of a
layer in a fresh interpreter and looking at what got loaded.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "tendon_arm_ros"
CORE = ("model", "physics", "hardware", "sim", "recordings", "calibration", "diagnosis",
        "real_robot")
UPWARD = ("nodes", "commands", "bench", "apps")  # the ROS and application layers
FORBIDDEN = {
    "model": ("physics", "hardware", "sim", "recordings", "calibration", "diagnosis",
              "real_robot", *UPWARD),
    "physics": UPWARD,
    "hardware": ("physics", "sim", *UPWARD),
    "sim": UPWARD,
    # recordings < calibration < diagnosis < real_robot: data, then what fits it
    "recordings": ("physics", "hardware", "sim", "calibration", "diagnosis", "real_robot",
                   *UPWARD),
    "calibration": ("physics", "hardware", "sim", "diagnosis", "real_robot", *UPWARD),
    "diagnosis": ("real_robot", *UPWARD),
    "real_robot": UPWARD,
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, name: str | None = None) -> set[str]:
    """Absolute names of every module ``path`` (module ``name``) imports, relative
    imports resolved."""
    name = name or _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            # "from .. import sim" imports the module tendon_arm_ros.sim
            found.update(f"{module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and re.fullmatch(r"tendon_arm_ros(\.\w+)+", node.value):
            found.add(node.value)  # importlib.import_module("tendon_arm_ros.physics")
    return found


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "tendon_arm_ros" else None


def _violations(layer: str, modules: set[str]) -> list[str]:
    return [m for m in sorted(modules) if _layer(m) in FORBIDDEN[layer]
            or m.split(".")[0] == "rclpy" or m.startswith(("rcl_", "std_msgs", "sensor_msgs"))]


def test_the_import_graph_goes_only_downwards():
    found = []
    for layer in CORE:
        for path in sorted((PACKAGE / layer).rglob("*.py")):
            found += [f"{path.relative_to(ROOT)} imports {m}"
                      for m in _violations(layer, _imports(path))]
    assert not found, "\n".join(found)


def test_the_static_check_sees_relative_and_lazy_imports(tmp_path):
    """The checker itself: imports inside functions, relative ones, and a subpackage
    imported by name (``from .. import sim``) are all found and resolved."""
    fake = tmp_path / "fake.py"
    fake.write_text("import numpy as np\n"
                    "from . import protocol\n"
                    "def f():\n"
                    "    from ..physics import solve\n"
                    "    from .. import sim\n"
                    "    import rclpy\n"
                    "    importlib.import_module('tendon_arm_ros.diagnosis')\n")
    names = _imports(fake, "tendon_arm_ros.hardware.fake")
    assert {"numpy", "tendon_arm_ros.hardware.protocol", "tendon_arm_ros.physics",
            "tendon_arm_ros.sim", "rclpy", "tendon_arm_ros.diagnosis"} <= names
    assert _violations("hardware", names) == ["rclpy", "tendon_arm_ros.physics",
                                              "tendon_arm_ros.physics.solve",
                                              "tendon_arm_ros.sim"]
    assert _violations("sim", names) == ["rclpy"]
    assert "tendon_arm_ros.diagnosis" in _violations("model", names)


@pytest.mark.parametrize("layer", CORE)
def test_importing_a_layer_loads_no_forbidden_layer_and_no_rclpy(layer):
    modules = sorted(_module_name(p) for p in (PACKAGE / layer).rglob("*.py")
                     if p.name != "__main__.py")
    forbidden = [f"tendon_arm_ros.{other}" for other in FORBIDDEN[layer]]
    code = ("import importlib, sys\n"
            f"for m in {modules!r}:\n"
            "    importlib.import_module(m)\n"
            f"bad = sorted(m for m in sys.modules if m == 'rclpy' or m.split('.')[:2] in "
            f"[f.split('.') for f in {forbidden!r}])\n"
            "print(' '.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=str(ROOT))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"importing {layer}/ loaded: {out.stdout.strip()}"
