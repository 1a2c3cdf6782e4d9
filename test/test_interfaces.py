"""``tendon_arm_ros.interfaces``: one ROS-free source of the names every process uses."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from tendon_arm_ros import interfaces as api

REPO = Path(__file__).resolve().parents[1]
ENDPOINT_CALLS = {"create_publisher", "create_lifecycle_publisher", "create_subscription",
                  "create_service", "create_client"}


def test_the_interface_names_import_without_ros_or_numpy():
    code = ("import sys; import tendon_arm_ros.interfaces; "
            "print(sorted(m for m in ('rclpy', 'numpy', 'yaml') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"


def test_joint_names_are_the_conventions_and_shared_by_model_and_driver():
    from tendon_arm_ros.hardware.driver import JOINT_NAMES as DRIVER_JOINTS
    from tendon_arm_ros.model.params import joint_names

    assert tuple(f"tendon_{i}_{j}" for i in (1, 2, 3) for j in (1, 2, 3)) == api.JOINT_NAMES
    assert tuple(joint_names(3)) == api.JOINT_NAMES == DRIVER_JOINTS


def test_absolute_names():
    assert api.absolute(api.TENDON_STATES) == "/tendon_arm/tendon_states"
    assert api.absolute(api.TIP_POSE, "/other/") == "/other/tip_pose"
    assert api.absolute(api.DIAGNOSTICS, "/other") == "/diagnostics"


def test_the_recordings_reader_reads_the_topics_the_recorder_writes():
    from tendon_arm_ros import recordings as recs

    assert recs.FRAME_ID == api.FRAME_ID
    assert {recs.TOPIC_STATES, recs.TOPIC_MARKERS, recs.TOPIC_TIP, recs.TOPIC_STATIONS,
            recs.TOPIC_SEGMENT} == {api.absolute(n) for n in (
                api.TENDON_STATES, api.MEASURED_MARKERS, api.MEASURED_TIP,
                api.MARKER_STATIONS, api.SCHEDULE_SEGMENT)}


def test_qos_settings_become_the_rclpy_profiles():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    from tendon_arm_ros.nodes import messages as m

    for profile, settings in ((m.COMMAND_QOS, api.COMMAND_QOS), (m.STATE_QOS, api.STATE_QOS),
                              (m.PLAN_QOS, api.LATCHED_QOS), (m.RECORD_QOS, api.RECORD_QOS)):
        assert profile.depth == settings.depth
        assert profile.history == HistoryPolicy.KEEP_LAST
        assert profile.reliability == ReliabilityPolicy.RELIABLE
        assert (profile.durability == DurabilityPolicy.TRANSIENT_LOCAL) \
            == settings.transient_local
    assert m.PLAN_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert m.COMMAND_QOS.durability == DurabilityPolicy.VOLATILE


def test_no_node_or_application_spells_a_topic_or_service_name_itself():
    """Every publisher, subscription, service and client takes its name from
    interfaces (a literal would drift from the other side's name)."""
    literals = []
    for path in sorted((REPO / "tendon_arm_ros").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ENDPOINT_CALLS and len(node.args) >= 2
                    and isinstance(node.args[1], ast.Constant)):
                literals.append(f"{path.relative_to(REPO)}:{node.lineno} "
                                f"{node.args[1].value!r}")
    assert not literals, literals


def _classes() -> dict[str, list[str]]:
    classes: dict[str, list[str]] = {}
    for path in sorted((REPO / "tendon_arm_ros").rglob("*.py")):
        rel = str(path.relative_to(REPO))
        tree = ast.parse(path.read_text(), rel)
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                classes.setdefault(node.name, []).append(rel)
    return classes


def test_no_two_errors_share_a_name():
    """One name, one meaning: an error caught by name is the one meant."""
    classes = _classes()
    twice = {name: files for name, files in classes.items()
             if len(files) > 1 and name.endswith(("Error", "Exception"))}
    assert not twice, twice


def test_citations_point_at_sections_of_the_projects_own_design_document():
    """Code, docs and tests cite docs/design.md §n (a section that exists), never the
    design notes outside the repository."""
    import re

    headings = set(re.findall(r"^## (\d+)\. ", (REPO / "docs" / "design.md").read_text(),
                              re.MULTILINE))
    outside, dangling = [], []
    for folder in ("tendon_arm_ros", "test", "docs", "config", "scripts"):
        for path in sorted((REPO / folder).rglob("*")):
            if path.suffix not in (".py", ".md", ".yaml", ".sh"):
                continue
            text = path.read_text()
            rel = path.relative_to(REPO)
            if re.search(r"DESIGN(\.md)?\s*(section|§)", text):
                outside.append(str(rel))
            dangling += [f"{rel}: §{n}" for n in re.findall(r"docs/design\.md §(\d+)", text)
                         if n not in headings]
    readme = (REPO / "README.md").read_text()
    assert not re.search(r"DESIGN(\.md)?\s*(section|§)", readme)
    assert not outside, outside
    assert not dangling, dangling
