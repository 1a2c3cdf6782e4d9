"""High-rate work kept off rclpy's MultiThreadedExecutor.

Under rclpy's (Jazzy) MultiThreadedExecutor every event rebuilds the node's whole wait
set in Python on the spinning thread and wakes it again when the worker finishes: about
2 ms of CPU per event for a node with a dozen entities, so a 200 Hz state stream costs
~40 % of a core (measured: ``tendon-arm bench --section nodes``, "idle stack CPU").  The
nodes that need a multi-threaded executor (the driver's long-running action, the ik
node's blocking execute) therefore publish and receive their high-rate messages here:

* :class:`PeriodicThread` calls a function at a fixed rate from a plain thread
  (``publish`` is thread-safe in rclpy);
* :class:`WaitedSubscription` receives one topic on a node of its own, in a thread of
  its own that waits on a wait set of that subscription alone (no executor: even a
  SingleThreadedExecutor of one subscription runs its task machinery for every message;
  a bare subscriber of the 200 Hz states cost 14.3 % of a core spun by one, 7.4 % so);
* :class:`PolledSubscription` keeps the newest message of a topic in the middleware and
  takes it only when asked (:meth:`PolledSubscription.poll`): a node that needs the
  state now and then (the ik node, when it plans) is not woken at the state's rate.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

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


class WaitedSubscription:
    """Every message of one topic, handed to ``callback`` from a thread of its own.

    The subscription lives on a node of its own (``<owner>_<suffix>``) that no executor
    spins; the thread waits (GIL released) on an rcl wait set holding that subscription
    and a guard condition that :meth:`destroy` triggers, then takes every message that
    is there, in order, as an executor takes one (the subscription handle's
    ``take_message``).  The messages and the callback an executor would give,
    for the cost of the wait and the take.  An exception in ``callback`` is reported by
    ``on_error`` and the loop goes on.
    """

    WAIT_S = 0.5  # the longest wait, so a context shut down under it is noticed

    def __init__(self, owner: Node, suffix: str, msg_type, topic: str,
                 callback: Callable, qos,
                 on_error: Callable[[BaseException], None] | None = None) -> None:
        import rclpy
        from rclpy.guard_condition import GuardCondition

        self.node = rclpy.create_node(f"{owner.get_name()}_{suffix}",
                                      namespace=owner.get_namespace(),
                                      context=owner.context,
                                      start_parameter_services=False)
        self.subscription = self.node.create_subscription(msg_type, topic, callback, qos)
        self._wake = GuardCondition(None, None, context=owner.context)
        self._callback, self._on_error = callback, on_error
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=self.node.get_name(),
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from rclpy.exceptions import InvalidHandle
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        context, sub, wake = self.node.context, self.subscription, self._wake
        timeout_ns = int(self.WAIT_S * 1e9)
        try:
            with context.handle:
                wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, context.handle)
            while not self._stopping and context.ok():
                with sub.handle, wake.handle, context.handle:
                    wait_set.clear_entities()
                    wait_set.add_subscription(sub.handle)
                    wait_set.add_guard_condition(wake.handle)
                    wait_set.wait(timeout_ns)
                    if self._stopping:
                        break
                    # every message there, oldest first (the history's depth bounds it)
                    while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) \
                            is not None:
                        try:
                            self._callback(taken[0])
                        except Exception as exc:
                            if self._on_error is None:
                                raise
                            self._on_error(exc)
        except (InvalidHandle, RuntimeError):
            if not self._stopping and context.ok():
                raise  # not the context going down with the process

    def destroy(self) -> None:
        self._stopping = True
        from rclpy.exceptions import InvalidHandle

        with contextlib.suppress(InvalidHandle, RuntimeError):
            self._wake.trigger()
        if threading.current_thread() is not self._thread:
            self._thread.join(2.0)
        self._wake.destroy()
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
