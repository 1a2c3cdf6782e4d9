"""nodes/offload.py: the plain-thread timer the driver publishes its states with, and
the polled subscription the ik node reads them with."""

from __future__ import annotations

import threading
import time

import pytest
from conftest import wait_for
from rclpy.qos import QoSProfile, ReliabilityPolicy

from tendon_arm_ros.nodes.offload import PeriodicThread


def test_periodic_thread_runs_at_its_rate_survives_errors_and_stops():
    calls: list[float] = []
    errors: list[BaseException] = []

    def tick() -> None:
        calls.append(time.monotonic())
        if len(calls) == 3:
            raise RuntimeError("one bad publish")

    timer = PeriodicThread(0.01, tick, name="test", on_error=errors.append)
    try:
        assert wait_for(lambda: len(calls) >= 20, timeout=10.0)
    finally:
        timer.stop()
    assert [str(e) for e in errors] == ["one bad publish"]
    n = len(calls)
    time.sleep(0.05)
    assert len(calls) == n, "it kept calling after stop()"
    assert not any(t.name == "test" and t.is_alive() for t in threading.enumerate())
    timer.period_s = 0.02  # a live rate change is read by the loop (here: already stopped)
    with pytest.raises(ValueError, match="period_s must be > 0"):
        PeriodicThread(0.0, tick, name="bad")


@pytest.mark.ros
def test_a_polled_subscription_hands_over_the_newest_message_only_when_polled(ros):
    """Nothing runs while messages arrive; a poll hands over the newest one (not the
    oldest a deeper history would keep), once; a poll with nothing new hands nothing."""
    from std_msgs.msg import Int32

    from tendon_arm_ros.nodes.offload import PolledSubscription

    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    owner = ros.node("owner", namespace="/polled")
    got: list[int] = []
    polled = PolledSubscription(owner, "side", Int32, "count", lambda msg: got.append(msg.data),
                                qos)
    try:
        source = ros.node("source", namespace="/polled")
        seen: list[int] = []  # a spun subscription of the same topic, in the same process
        source.create_subscription(Int32, "count", lambda msg: seen.append(msg.data), qos)
        pub = source.create_publisher(Int32, "count", qos)
        assert wait_for(lambda: pub.get_subscription_count() == 2, timeout=10.0)
        for k in range(20):
            pub.publish(Int32(data=k))
        assert wait_for(lambda: seen[-1:] == [19], timeout=10.0), seen
        assert got == []  # nothing was handed over without a poll
        assert wait_for(lambda: polled.poll() or got[-1:] == [19], timeout=10.0), got
        assert got[0] > 10 and got == sorted(set(got)), got  # the newest, each once
        n = len(got)
        polled.poll()
        assert len(got) == n  # nothing new: nothing handed over
        pub.publish(Int32(data=20))
        assert wait_for(lambda: polled.poll() or got[-1] == 20, timeout=10.0), got
        assert len(got) == n + 1
    finally:
        polled.destroy()


@pytest.mark.ros
def test_a_waited_subscription_hands_over_every_message_in_order_and_survives_errors(
        ros, monkeypatch):
    """Every message, oldest first, from its own thread (no executor spins the owner);
    an exception in the callback is reported and the next message still comes; destroy
    wakes the thread and ends it (its wait here is a minute: it is not waited out)."""
    from std_msgs.msg import Int32

    from tendon_arm_ros.nodes.offload import WaitedSubscription

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    owner = ros.node("owner", namespace="/waited")
    got: list[int] = []
    errors: list[BaseException] = []
    threads: set[str] = set()

    def callback(msg) -> None:
        threads.add(threading.current_thread().name)
        got.append(msg.data)
        if msg.data == 5:
            raise RuntimeError("a bad message")

    monkeypatch.setattr(WaitedSubscription, "WAIT_S", 60.0)
    waited = WaitedSubscription(owner, "side", Int32, "count", callback, qos,
                                on_error=errors.append)
    destroyed = False
    try:
        pub = ros.node("source", namespace="/waited").create_publisher(Int32, "count", qos)
        assert wait_for(lambda: pub.get_subscription_count() == 1, timeout=10.0)
        for k in range(50):
            pub.publish(Int32(data=k))
        assert wait_for(lambda: got[-1:] == [49], timeout=10.0), got
        assert got == list(range(50))
        assert [str(e) for e in errors] == ["a bad message"]
        assert threads == {"owner_side"}
        waited.destroy()
        destroyed = True
        assert not any(t.name == "owner_side" and t.is_alive() for t in threading.enumerate())
    finally:
        if not destroyed:
            waited.destroy()
