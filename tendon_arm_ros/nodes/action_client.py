"""An rclpy action client that does not drop a fast server's answers.

rclpy's :class:`~rclpy.action.ActionClient` (Jazzy) sends a goal, result or cancel
request first and registers the future that waits for its answer after.  Under a
multi-threaded executor another thread may take and execute the answer in between: it
finds no pending request, logs "Ignoring unexpected goal response. There may be more
than one action server", and the caller waits for an answer that already came.  The
driver answers a goal within a millisecond, so on a loaded host this happens.  Here the
requests and the handling of answers share one lock, so an answer is handled only after
its request is registered.
"""

from __future__ import annotations

import threading

from rclpy.action import ActionClient


class SafeActionClient(ActionClient):
    """:class:`~rclpy.action.ActionClient` whose requests are registered before their
    answers are handled (see the module docstring); same constructor and methods."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # reentrant: a future's done-callback may send the next request from inside execute
        self._request_lock = threading.RLock()

    def send_goal_async(self, goal, feedback_callback=None, goal_uuid=None):
        with self._request_lock:
            return super().send_goal_async(goal, feedback_callback, goal_uuid)

    def _cancel_goal_async(self, goal_handle):
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle):
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    async def execute(self, taken_data):
        with self._request_lock:  # nothing below awaits: the lock is never held across a yield
            return await super().execute(taken_data)
