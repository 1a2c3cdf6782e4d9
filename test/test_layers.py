"""The layers of the package import only downwards (docs/design.md, section 2).

``model/`` is the paper's mechanics and imports no other layer; ``hardware/`` is the host
side of the serial link and imports nothing of the simulator (``physics/``, ``sim/``); no
core package imports rclpy or the layers above it.  Above the core: ``nodes/`` imports no
application, benchmark or command; ``apps/`` no benchmark or command; the pure
benchmarks (``bench/`` outside ``bench/ros/``) no rclpy and no node; the benchmarks that
run nodes (``bench/ros/``) no application or command; nothing imports ``cli.py``.  Only
``nodes/``, ``apps/`` and ``bench/ros/`` import rclpy.  Checked twice: statically, every
import statement of every module (also those inside functions, and module names given to
``importlib``), and by importing every module of a layer in a fresh interpreter and
looking at what got loaded.

No two modules of the package import each other, directly or round a loop: an import
inside a function that closes a loop only hides it until the function runs, so those
count too.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "tendon_arm_ros"
CORE = ("model", "physics", "hardware", "sim", "recordings", "calibration", "diagnosis",
        "real_robot")
UPWARD = ("nodes", "commands", "bench", "bench.ros", "apps", "cli")  # above the core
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
    "nodes": ("apps", "bench", "bench.ros", "commands", "cli"),
    "apps": ("bench", "bench.ros", "commands", "cli"),
    # the pure benchmarks; bench/suite.py runs the bench/ros modules by name
    "bench": ("nodes", "apps", "commands", "cli"),
    "bench.ros": ("apps", "commands", "cli"),
    "commands": ("cli",),
}
ROS_LAYERS = ("nodes", "apps", "bench.ros")  # the only layers that import rclpy
ROS_MODULES = ("rclpy", "rcl_", "std_msgs", "sensor_msgs", "geometry_msgs", "nav_msgs",
               "trajectory_msgs", "diagnostic_msgs", "visualization_msgs", "std_srvs",
               "builtin_interfaces", "tendon_arm_interfaces")


def _module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, name: str | None = None,
             modules: Iterable[str] = ()) -> set[str]:
    """Absolute names of every module ``path`` (module ``name``) imports, relative
    imports resolved.  ``from pkg import name`` gives ``pkg`` and ``pkg.name``, or only
    ``pkg.name`` when that is one of ``modules`` (a submodule, not a name in ``pkg``)."""
    modules = set(modules)
    name = name or _module_name(path)
    top = re.escape(name.split(".")[0])
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    tree = ast.parse(path.read_text(), str(path))
    # [python, "-m", "tendon_arm_ros.sim"] starts a process; it imports nothing here
    child_process = {id(b) for node in ast.walk(tree) if isinstance(node, ast.List | ast.Tuple)
                     for a, b in zip(node.elts, node.elts[1:], strict=False)
                     if isinstance(a, ast.Constant) and a.value == "-m"}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # "from .. import sim" imports the module tendon_arm_ros.sim
            names = {f"{module}.{a.name}" for a in node.names}
            found.update(names)
            if not names <= modules:
                found.add(module)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and re.fullmatch(rf"{top}(\.\w+)+", node.value) and id(node) not in child_process:
            found.add(node.value)  # importlib.import_module("tendon_arm_ros.physics")
    return found


def _layer(module: str) -> str | None:
    """The layer of a module of the package: its subpackage (``bench.ros`` for the
    benchmarks that run nodes), or the module itself (``cli``, ``interfaces``)."""
    parts = module.split(".")
    if len(parts) < 2 or parts[0] != "tendon_arm_ros":
        return None
    if parts[1] == "bench" and len(parts) > 2 and parts[2] == "ros":
        return "bench.ros"
    return parts[1]


def _violations(layer: str, modules: set[str]) -> list[str]:
    ros = () if layer in ROS_LAYERS else ROS_MODULES
    return [m for m in sorted(modules) if _layer(m) in FORBIDDEN.get(layer, ())
            or m.split(".")[0] in ros or m.startswith(tuple(r for r in ros if r.endswith("_")))]


def test_the_import_graph_goes_only_downwards():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        layer = _layer(_module_name(path))
        found += [f"{path.relative_to(ROOT)} imports {m}"
                  for m in _violations(layer, _imports(path))]
    assert not found, "\n".join(found)


def _missing_targets(path: Path, modules: set[str], top: str = "tendon_arm_ros") -> list[str]:
    """The package modules ``path``'s import statements name (inside functions too) that
    do not exist: ``from X import y`` needs the module X, ``import X`` the module X."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    missing = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                targets = [".".join(base + ([node.module] if node.module else []))]
            elif node.module:
                targets = [node.module]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        missing += [f"{path.relative_to(ROOT)}:{node.lineno} imports {t}, which does not exist"
                    for t in targets if t.split(".")[0] == top and t not in modules]
    return missing


def test_every_import_of_the_package_names_a_module_that_exists():
    # an import inside a function runs only when the function does: a module moved
    # without it (bench/ros/nodes.py's "from ..nodes") breaks only that call
    modules = set(_all_modules())
    missing = [m for path in sorted(PACKAGE.rglob("*.py")) for m in _missing_targets(path,
                                                                                    modules)]
    assert not missing, "\n".join(missing)


def test_the_interface_names_import_nothing_of_the_package():
    path = PACKAGE / "interfaces.py"
    assert not {m for m in _imports(path) if _layer(m)}, "interfaces.py is the bottom"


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
                    "    importlib.import_module('tendon_arm_ros.diagnosis')\n"
                    "CHILD = [sys.executable, '-m', 'tendon_arm_ros.nodes.run']\n")
    names = _imports(fake, "tendon_arm_ros.hardware.fake")
    assert {"numpy", "tendon_arm_ros.hardware.protocol", "tendon_arm_ros.physics",
            "tendon_arm_ros.sim", "rclpy", "tendon_arm_ros.diagnosis"} <= names
    assert "tendon_arm_ros.nodes.run" not in names  # started as a process, not imported
    assert _violations("hardware", names) == ["rclpy", "tendon_arm_ros.physics",
                                              "tendon_arm_ros.physics.solve",
                                              "tendon_arm_ros.sim"]
    assert _violations("sim", names) == ["rclpy"]
    assert "tendon_arm_ros.diagnosis" in _violations("model", names)
    upper = {"rclpy", "sensor_msgs.msg", "tendon_arm_ros.nodes.session",
             "tendon_arm_ros.bench.ros.nodes", "tendon_arm_ros.apps.demo",
             "tendon_arm_ros.cli"}
    assert _layer("tendon_arm_ros.bench.ros.nodes") == "bench.ros"
    assert _violations("bench", upper) == ["rclpy", "sensor_msgs.msg", "tendon_arm_ros.apps.demo",
                                           "tendon_arm_ros.cli", "tendon_arm_ros.nodes.session"]
    assert _violations("bench.ros", upper) == ["tendon_arm_ros.apps.demo", "tendon_arm_ros.cli"]
    assert _violations("apps", upper) == ["tendon_arm_ros.bench.ros.nodes",
                                          "tendon_arm_ros.cli"]
    assert _violations("commands", upper) == ["rclpy", "sensor_msgs.msg", "tendon_arm_ros.cli"]


@pytest.mark.parametrize("layer", (*CORE, "bench"))
def test_importing_a_layer_loads_no_forbidden_layer_and_no_rclpy(layer):
    modules = sorted(_module_name(p) for p in (PACKAGE / layer).rglob("*.py")
                     if p.name != "__main__.py" and _layer(_module_name(p)) == layer)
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


def _all_modules(root: Path = ROOT, package: str = "tendon_arm_ros") -> dict[str, Path]:
    return {_module_name(p, root): p for p in sorted((root / package).rglob("*.py"))}


def _module_graph(root: Path = ROOT, package: str = "tendon_arm_ros") -> dict[str, set[str]]:
    """Module -> the modules of the package it imports, at the top or inside a function.

    ``from pkg import name`` is an edge to ``pkg.name`` when that is a module and to
    ``pkg`` otherwise; importing ``a.b.c`` from outside ``a.b`` also runs ``a.b``'s
    ``__init__`` (and ``a``'s), so those are edges too.
    """
    modules = _all_modules(root, package)
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets: set[str] = set()
        for imported in _imports(path, name, modules):
            parts = imported.split(".")
            for k in range(1, len(parts) + 1):
                target = ".".join(parts[:k])
                # a module inside a package has that package's __init__ running already
                if target in modules and target != name and \
                        (k == len(parts) or not name.startswith(target + ".")):
                    targets.add(target)
        graph[name] = targets
    return graph


def _cycles(graph: dict[str, set[str]], within: Iterable[str] | None = None) -> list[list[str]]:
    """The import loops of ``graph`` (its strongly connected components of more than one
    module), restricted to the modules ``within`` when given."""
    nodes = set(graph) if within is None else set(within)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ()) & nodes):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return found


def _describe(graph: dict[str, set[str]], cycle: list[str]) -> str:
    members = set(cycle)
    return "; ".join(f"{m} imports {', '.join(sorted(graph[m] & members))}" for m in cycle)


def test_no_import_cycle_anywhere_in_the_package():
    graph = _module_graph()
    cycles = _cycles(graph)
    assert not cycles, "\n".join(_describe(graph, c) for c in cycles)


@pytest.mark.parametrize("package", CORE)
def test_no_import_cycle_inside_a_core_package(package):
    graph = _module_graph()
    members = [m for m in graph if m == f"tendon_arm_ros.{package}"
               or m.startswith(f"tendon_arm_ros.{package}.")]
    assert len(members) > 1
    cycles = _cycles(graph, members)
    assert not cycles, "\n".join(_describe(graph, c) for c in cycles)


def test_the_cycle_check_sees_a_loop_closed_inside_a_function(tmp_path):
    """The checker itself: a loop closed by an import inside a function is a cycle; a
    package's ``__init__`` importing its modules, and those modules importing each other
    by ``from . import x``, is not."""
    pkg = tmp_path / "fakepkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from .a import A\nfrom .factory import make\n")
    (pkg / "sub" / "a.py").write_text("from . import b\nA = 1\n")
    (pkg / "sub" / "b.py").write_text("import numpy\nB = 2\n")
    (pkg / "sub" / "factory.py").write_text("from .a import A\nfrom .b import B\n"
                                            "def make():\n    return A + B\n")
    (pkg / "other.py").write_text("from .sub.b import B\n")
    graph = _module_graph(tmp_path, "fakepkg")
    assert graph["fakepkg.sub.a"] == {"fakepkg.sub.b"}
    assert graph["fakepkg.other"] == {"fakepkg.sub", "fakepkg.sub.b"}  # runs sub/__init__
    assert _cycles(graph) == []
    (pkg / "sub" / "b.py").write_text("B = 2\ndef f():\n    from .factory import make\n"
                                      "    return make()\n")
    graph = _module_graph(tmp_path, "fakepkg")
    assert _cycles(graph) == [["fakepkg.sub.a", "fakepkg.sub.b", "fakepkg.sub.factory"]]
    assert _cycles(graph, ["fakepkg.sub.a", "fakepkg.sub.b"]) == []  # the loop needs factory
