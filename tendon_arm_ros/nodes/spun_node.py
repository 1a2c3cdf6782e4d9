"""A client node in a context of its own, spun in a background thread.

The apps that watch or drive a stack from outside it (the stack session of the main
job and the loop, the soak's observer, the live view) each need the same thing: an
rclpy context on a chosen domain, one node in it, an executor spinning in a thread, and
a teardown in the one order that leaves nothing behind (the thread stopped first, so no
callback is pending when the executor, the node and the context go; a pool's handler
that outlives its node prints rclpy's "The following exception was never retrieved").
"""

from __future__ import annotations

import threading
from typing import Any

#: How long one spin of the background thread waits for work (s): the latency of a stop.
SPIN_PERIOD_S = 0.05


class SpunNode:
    """``node`` named ``name`` in a context of its own (``domain_id``, else the
    environment's), spun by a single-threaded executor (or a pool of ``threads``) in a
    daemon thread from :meth:`start` until :meth:`close`.  ``signal_handlers=False``
    leaves SIGINT and SIGTERM to the caller.  A callback that raises stops the spinning
    and is kept in :attr:`error` for the caller to report."""

    def __init__(self, name: str, *, namespace: str = "", domain_id: int | None = None,
                 threads: int = 1, signal_handlers: bool = True) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        options: dict[str, Any] = {} if domain_id is None else {"domain_id": domain_id}
        if not signal_handlers:
            options["signal_handler_options"] = SignalHandlerOptions.NO
        rclpy.init(context=self.context, **options)
        try:
            self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        except BaseException:
            self.context.shutdown()
            raise
        self._threads = threads
        self.executor: Any = None
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def start(self) -> SpunNode:
        """Spin the node (call once its subscriptions and clients exist, or before)."""
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

        self.executor = (SingleThreadedExecutor(context=self.context) if self._threads == 1
                         else MultiThreadedExecutor(num_threads=self._threads,
                                                    context=self.context))
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"{self.node.get_name()} spin",
                                        daemon=True)
        self._thread.start()
        return self

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while not self._stop.is_set() and self.context.ok():
                self.executor.spin_once(timeout_sec=SPIN_PERIOD_S)
        except ExternalShutdownException:
            pass
        except BaseException as exc:  # a callback raised: the owner says so
            self.error = exc

    def close(self) -> None:
        """Stop the thread, then the executor, the node and the context; safe twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=5.0)
            self.executor = None
        if self.node is not None:
            self.node.destroy_node()
            self.node = None
        if self.context.ok():
            self.context.shutdown()
