"""High-rate work kept off rclpy's MultiThreadedExecutor.

Under rclpy's (Jazzy) MultiThreadedExecutor every event rebuilds the node's whole wait
set in Python on the spinning thread and wakes it again when the worker finishes: about
2 ms of CPU per event for a node with a dozen entities, so a 200 Hz state stream costs
~40 % of a core (measured: ``tendon-arm bench --section nodes``, "idle stack CPU").  The
nodes that need a multi-threaded executor (the driver's long-running action, the ik
node's blocking execute) therefore publish and receive their high-rate messages here:

* :class:`PeriodicThread` calls a function at a fixed rate from a plain thread
  (``publish`` is thread-safe in rclpy);
* :class:`SideSubscription` receives one topic on a node of its own, spun by a
  SingleThreadedExecutor in a thread of its own;
* :class:`PolledSubscription` keeps the newest message of a topic in the middleware and
  takes it only when asked (:meth:`PolledSubscription.poll`): a node that needs the
  state now and then (the ik node, when it plans) is not woken at the state's rate.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node


class PeriodicThread:
    """Call ``fn`` every ``period_s`` seconds (missed periods are skipped, not queued)
    until :meth:`stop`; an exception in ``fn`` is reported by ``on_error`` and the loop
    goes on."""

    def __init__(self, period_s: float, fn: Callable[[], None], *, name: str,
                 on_error: Callable[[BaseException], None] | None = None) -> None:
        self.period_s = float(period_s)
        if not self.period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self._fn, self._on_error = fn, on_error
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_at = time.monotonic()
        while not self._stop.is_set():
            try:
                self._fn()
            except Exception as exc:
                if self._on_error is not None:
                    self._on_error(exc)
            next_at += self.period_s
            now = time.monotonic()
            if next_at < now:  # late (a stall): skip the missed periods
                next_at = now + self.period_s - (now - next_at) % self.period_s
            self._stop.wait(next_at - now)

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)


class SideSubscription:
    """A subscription of ``owner``'s namespace and context on a node of its own
    (``<owner>_<suffix>``), spun by a SingleThreadedExecutor in a daemon thread."""

    def __init__(self, owner: Node, suffix: str, msg_type, topic: str,
                 callback: Callable, qos) -> None:
        import rclpy

        self.node = rclpy.create_node(f"{owner.get_name()}_{suffix}",
                                      namespace=owner.get_namespace(),
                                      context=owner.context,
                                      start_parameter_services=False)
        self.node.create_subscription(msg_type, topic, callback, qos)
        self._executor = SingleThreadedExecutor(context=owner.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=self.node.get_name(),
                                        daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # the context may go down with the process while spinning
        with contextlib.suppress(ExternalShutdownException, RuntimeError):
            self._executor.spin()

    def destroy(self) -> None:
        self._executor.shutdown(timeout_sec=2.0)
        self._thread.join(2.0)
        self.node.destroy_node()


class PolledSubscription:
    """The newest message of one topic, taken only on :meth:`poll`.

    The subscription (keep-last 1, the reliability of ``qos``) lives on a node of its
    own (``<owner>_<suffix>``) that no executor spins: the middleware keeps the newest
    message, nothing in Python runs when one arrives, and :meth:`poll` takes it (as an
    executor takes a message: the subscription handle's ``take_message``) and hands it
    to ``callback``, or nothing if none came since the last poll.  A 200 Hz stream costs
    the idle owner nothing but the middleware's receipt.
    """

    def __init__(self, owner: Node, suffix: str, msg_type, topic: str,
                 callback: Callable, qos) -> None:
        import rclpy
        from rclpy.qos import HistoryPolicy, QoSProfile

        self.node = rclpy.create_node(f"{owner.get_name()}_{suffix}",
                                      namespace=owner.get_namespace(),
                                      context=owner.context,
                                      start_parameter_services=False)
        newest = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                            reliability=qos.reliability, durability=qos.durability)
        self.subscription = self.node.create_subscription(msg_type, topic, callback, newest)
        self._callback = callback
        self._lock = threading.Lock()

    def poll(self) -> None:
        """Run ``callback`` on the newest message that arrived since the last poll."""
        from rclpy.exceptions import InvalidHandle

        sub = self.subscription
        with self._lock:
            try:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
            except InvalidHandle:  # destroyed meanwhile
                return
        if taken is not None:
            self._callback(taken[0])

    def destroy(self) -> None:
        with self._lock:
            self.node.destroy_node()
