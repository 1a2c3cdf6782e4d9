"""Shared fixtures.  ROS tests get a fresh rclpy Context, a domain id of their
own, a spinning executor in a thread, and tear down nodes → executor → thread
→ context (docs/design.md §9)."""

from __future__ import annotations

import contextlib
import itertools
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

_domain_counter = itertools.count()


def next_domain_id() -> int:
    """A domain id unlikely to be in use by another test process on this machine."""
    return 1 + (os.getpid() * 7 + next(_domain_counter)) % 100


def wait_for(predicate: Callable[[], bool], timeout: float = 5.0, period: float = 0.005) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` seconds pass (a deadline, not a sleep)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())


class RosHarness:
    """A context with a multi-threaded executor spinning in a thread."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor

        self.domain_id = domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.nodes: list = []
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        with contextlib.suppress(ExternalShutdownException):
            self.executor.spin()

    def node(self, name: str, **kwargs):
        import rclpy

        n = rclpy.create_node(name, context=self.context, **kwargs)
        return self.add(n)

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    @property
    def env(self) -> dict[str, str]:
        """Environment for child processes that must join this test's domain."""
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(self.domain_id)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return env

    def close(self) -> None:
        # the spinning stops before any node goes: a handler still queued in the pool
        # for a destroyed node fails ("exception was never retrieved") at exit
        self.executor.shutdown(timeout_sec=5.0)
        self._thread.join(timeout=5.0)
        for n in reversed(self.nodes):
            n.destroy_node()
        self.nodes.clear()
        if self.context.ok():
            self.context.shutdown()


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    harness = RosHarness(next_domain_id())
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.fail(f"shared reference data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def paper_reference(shared_data) -> dict:
    """paper_reference.yaml as a whole; a file that does not parse fails the tests that
    need it, with the parser's message (line and column)."""
    import yaml

    path = shared_data / "paper_reference.yaml"
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        pytest.fail(f"{path.name} is not valid YAML: {exc}")
    if not isinstance(data, dict):
        pytest.fail(f"{path.name}: expected a mapping at the top level, got {type(data).__name__}")
    return data
