"""``tendon-arm watch``: the live tip pose and its tracking error, printed (rclpy).

Subscribes ``tip_pose`` (the fk node's model tip) and ``measured_tip`` (the mock's
motion capture, or a real tracker) and prints one line per tip pose with the
distance to the latest measured tip.  There is no ros2cli on a pip install; this
is the small stand-in for ``ros2 topic echo /tendon_arm/tip_pose``.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

import numpy as np

from .. import interfaces as api


def watch(namespace: str = api.NAMESPACE, count: int | None = None,
          duration: float | None = None, out: Callable[[str], None] = print,
          wait_timeout: float | None = None, rate: float = 10.0) -> int:
    """Print tip poses until ``count`` lines or ``duration`` seconds; the number printed.

    At most ``rate`` lines per second (0 = every tip pose; the fk node publishes at the
    driver's 200 Hz).  ``wait_timeout``: give up (return 0) if no tip pose arrives
    within this many seconds.
    """
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.context import Context
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from ..nodes import messages as m

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("tendon_arm_watch", namespace=namespace, context=context)
    lock = threading.Lock()
    latest_measured: list[np.ndarray] = []
    printed = 0
    done = threading.Event()
    period = 1.0 / rate if rate > 0 else 0.0
    last_print = [-float("inf")]

    def on_measured(msg: PoseStamped) -> None:
        with lock:
            latest_measured[:] = [m.position_of(msg)]

    def on_tip(msg: PoseStamped) -> None:
        nonlocal printed
        if done.is_set():
            return
        now = time.monotonic()
        if now - last_print[0] < period:
            return
        last_print[0] = now
        p = m.position_of(msg)
        q = msg.pose.orientation
        with lock:
            measured = latest_measured[0] if latest_measured else None
        line = (f"t={m.stamp_to_seconds(msg.header.stamp):.3f}  tip [{p[0]:+.4f} {p[1]:+.4f} "
                f"{p[2]:+.4f}] m  q [{q.x:+.3f} {q.y:+.3f} {q.z:+.3f} {q.w:+.3f}]")
        if measured is not None:
            line += f"  measured [{measured[0]:+.4f} {measured[1]:+.4f} {measured[2]:+.4f}] m" \
                    f"  error {np.linalg.norm(p - measured) * 1e3:7.2f} mm"
        else:
            line += "  (no measured_tip yet)"
        out(line)
        printed += 1
        if count is not None and printed >= count:
            done.set()

    node.create_subscription(PoseStamped, api.TIP_POSE, on_tip, m.STATE_QOS)
    node.create_subscription(PoseStamped, api.MEASURED_TIP, on_measured, m.STATE_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    start = time.monotonic()
    try:
        while not done.is_set():
            executor.spin_once(timeout_sec=0.1)
            elapsed = time.monotonic() - start
            if duration is not None and elapsed >= duration:
                break
            if wait_timeout is not None and printed == 0 and elapsed >= wait_timeout:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        with contextlib.suppress(Exception):
            context.shutdown()
    return printed
