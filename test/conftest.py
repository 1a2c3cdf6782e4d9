"""Shared fixtures.  ROS tests get a fresh rclpy Context, a domain id of their
own, a spinning executor in a thread, and tear down nodes → executor → thread
→ context (docs/design.md §9)."""

from __future__ import annotations

import contextlib
import gc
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
    """A domain id unlikely to be in use by another test process on this machine; under
    pytest-xdist each worker draws from a range of its own, so two workers' tests never
    share a domain at the same time."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    if worker.startswith("gw") and workers > 1:
        span = 100 // workers
        return 1 + int(worker[2:]) % workers * span + next(_domain_counter) % span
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
    """A context with an executor spinning in a thread: single-threaded, or with
    ``threads`` > 1 a MultiThreadedExecutor, for nodes whose callbacks wait on each
    other (the ik node's execute, the driver's action).  rclpy's multi-threaded
    executor costs a few times the single-threaded one's CPU at the state rate, which a
    test's stack on a small machine feels as delays."""

    def __init__(self, domain_id: int, threads: int = 1) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

        self.domain_id = domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = MultiThreadedExecutor(num_threads=threads, context=self.context) \
            if threads > 1 else SingleThreadedExecutor(context=self.context)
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
        errors = []
        for n in reversed(self.nodes):
            try:
                n.destroy_node()
            except Exception as exc:  # the others are still destroyed
                errors.append(f"{n.get_name()}: {exc}")
        self.nodes.clear()
        if self.context.ok():
            self.context.shutdown()
        # rcl keeps one /rosout publisher per logger name for the whole process, and a
        # node handle freed by the garbage collector unregisters its name: collected
        # here, a node some test dropped cannot silence a later test's node of the
        # same name
        gc.collect()
        assert not errors, f"nodes that did not destroy cleanly: {errors}"


@pytest.fixture
def ros(request) -> Iterator[RosHarness]:
    """A ROS harness of its own domain; a test marked ``multithreaded`` gets four
    executor threads."""
    threads = 4 if request.node.get_closest_marker("multithreaded") is not None else 1
    harness = RosHarness(next_domain_id(), threads)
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



def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (scripts/test.sh) the tests that run the driver or the simulated
    device (marked ``stack``) go to one worker, one at a time: their 1 kHz loops and link
    timeouts are measured against the wall clock, and two stacks at once on a small
    machine turn the scheduler's delays into link losses.  Everything else spreads over
    the other workers."""
    for item in items:
        if item.get_closest_marker("stack") is not None:
            item.add_marker(pytest.mark.xdist_group("stack"))
