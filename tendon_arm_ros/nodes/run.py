"""The one ``main()`` of every node: init, build the node, spin it on an executor, and
clean up on the end, Ctrl-C (SIGINT) or SIGTERM (rclpy's signal handlers turn both
into a context shutdown that ends the spin)."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node

SHUTDOWN_POLL_S = 0.5  # the longest an executor waits before it looks at the context


def run_node(make_node: Callable[[], Node], args: list[str] | None = None, *,
             name: str, threads: int = 1,
             startup_errors: tuple[type[BaseException], ...] = (ValueError,),
             startup_exit_code: int = 1) -> int:
    """Run the node ``make_node()`` builds until shutdown; the process exit code.

    ``threads`` > 1 spins a MultiThreadedExecutor (for reentrant callback groups).  An
    error of ``startup_errors`` while the node is built (bad parameters, an unreadable
    file) is printed as ``name: reason`` and gives ``startup_exit_code``.
    """
    rclpy.init(args=args)
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 \
        else SingleThreadedExecutor()
    node = None
    try:
        try:
            node = make_node()
        except startup_errors as exc:
            if not rclpy.ok():
                # SIGINT/SIGTERM arrived while the node was being built: its handles fail
                # on the shut-down context; that is a requested stop, not a startup error
                return 0
            print(f"{name}: {exc}", file=sys.stderr)
            return startup_exit_code
        executor.add_node(node)
        # spin() waits without a timeout, and a signal's wake-up can come before the
        # context is down (rclpy triggers the executor, then shuts the context down):
        # that wait then never ends (seen: an fk node alive 15 s after SIGTERM, its
        # executor in rcl_wait on a shut-down context).  A bounded wait looks again.
        while executor.context.ok():
            executor.spin_once(timeout_sec=SHUTDOWN_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # a take interrupted by the shutdown (a signal while a message arrives) is not
        # an error; anything while the context is still up is
        if rclpy.ok():
            raise
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
