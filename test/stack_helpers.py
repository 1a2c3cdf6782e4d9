"""Helpers for the node tests: collect messages, call services and set parameters
over DDS with deadlines (never sleeps)."""

from __future__ import annotations

import threading
import time
from typing import Any

from conftest import wait_for


def rosout_qos():
    """The QoS of a node's /rosout publisher (rcl's rosout default: reliable, transient
    local, depth 1000): a probe that subscribes just before the line is logged still gets
    it once discovery matches, instead of racing it."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Inbox:
    """Collects every message of one subscription (thread-safe)."""

    def __init__(self, node, msg_type, topic: str, qos=10) -> None:
        self._lock = threading.Lock()
        self._messages: list[Any] = []
        self.subscription = node.create_subscription(msg_type, topic, self._on_msg, qos)

    def _on_msg(self, msg) -> None:
        with self._lock:
            self._messages.append(msg)

    def wait_matched(self, node, minimum: int = 1, timeout: float = 10.0) -> bool:
        """Until the subscription is matched with every publisher ``node`` sees on its
        topic (at least ``minimum``).  A transient-local subscription can still miss a
        sample published before it matched (Fast DDS, eProsima/Fast-DDS#3822), so a test
        that waits for a log line matches first, then makes the node log it."""
        topic = self.subscription.topic_name
        return wait_for(lambda: self.subscription.get_publisher_count()
                        >= max(minimum, node.count_publishers(topic)), timeout=timeout)

    def wait_delivering(self, node, timeout: float = 20.0) -> bool:
        """Until a line that ``node`` (a node of this process) logs reaches this /rosout
        subscription.  Matching is not symmetric: the subscription can list the node's
        log writer while the writer has not matched the subscription yet, and a line it
        publishes then is delivered later as history, which a transient-local late
        joiner can miss (eProsima/Fast-DDS#3822).  A line logged after one has arrived
        goes to a writer that knows the reader.  A check line is logged every half
        second until one arrives."""
        deadline = time.monotonic() + timeout
        k = len(self.messages)
        while time.monotonic() < deadline:
            token = f"test probe: /rosout check {k}"
            node.get_logger().info(token)
            if wait_for(lambda t=token: any(m.msg == t for m in self.messages),
                        timeout=min(0.5, max(0.0, deadline - time.monotonic()))):
                return True
            k += 1
        return False

    @property
    def messages(self) -> list[Any]:
        with self._lock:
            return list(self._messages)

    def clear(self) -> None:
        with self._lock:
            self._messages.clear()

    def latest(self):
        with self._lock:
            return self._messages[-1] if self._messages else None

    def __len__(self) -> int:
        with self._lock:
            return len(self._messages)


def publish_until(publisher, msg, predicate, timeout: float = 10.0, period: float = 0.05) -> bool:
    """Publish ``msg`` every ``period`` until ``predicate()`` (covers discovery time)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        publisher.publish(msg)
        if wait_for(predicate, timeout=period):
            return True
    return bool(predicate())


def call(client, request, timeout: float = 30.0):
    """Call a service from a node spun by the harness executor; the response or None."""
    if not client.wait_for_service(timeout_sec=timeout):
        raise AssertionError(f"service {client.srv_name} not available within {timeout} s")
    future = client.call_async(request)
    wait_for(future.done, timeout=timeout)
    return future.result() if future.done() else None


def set_parameters(node, remote_node: str, params: dict[str, Any], timeout: float = 10.0):
    """Set parameters of ``remote_node`` over its parameter service; a list of results."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, remote_node)
    if not client.wait_for_services(timeout_sec=timeout):
        raise AssertionError(f"parameter services of {remote_node} not available")
    future = client.set_parameters([Parameter(k, value=v) for k, v in params.items()])
    assert wait_for(future.done, timeout=timeout), f"set_parameters on {remote_node} timed out"
    return future.result().results
