"""The ik node's action client keeps a fast server's answer (nodes/action_client.py).

rclpy's ActionClient registers a goal's future only after sending the request; the
tests widen that window on purpose (the request returns only once an executor thread
has started to handle the answer) and show that the stock client loses the answer there
while SafeActionClient keeps it."""

from __future__ import annotations

import threading

import pytest
from conftest import wait_for

pytestmark = [pytest.mark.ros, pytest.mark.multithreaded]

ACTION = "race_follow"


class _SlowHandle:
    """The client's C handle, except that sending a goal returns only after the client
    has begun to execute the answer (or 10 s passed)."""

    def __init__(self, handle, answered: threading.Event) -> None:
        self._handle, self._answered = handle, answered

    def send_goal_request(self, request):
        sequence = self._handle.send_goal_request(request)
        self._answered.wait(10.0)
        return sequence

    def __getattr__(self, name):
        return getattr(self._handle, name)


def _client(base, node):
    from tendon_arm_interfaces.action import FollowTensionTrajectory

    class Observed(base):
        answered = threading.Event()

        async def execute(self, taken_data):
            if "goal" in taken_data:
                self.answered.set()
            return await super().execute(taken_data)

    client = Observed(node, FollowTensionTrajectory, ACTION)
    client._client_handle = _SlowHandle(client._client_handle, client.answered)
    return client


@pytest.fixture
def server(ros):
    from rclpy.action import ActionServer, GoalResponse
    from tendon_arm_interfaces.action import FollowTensionTrajectory

    node = ros.node("race_server", namespace="/tendon_arm")

    def execute(handle):
        handle.succeed()
        return FollowTensionTrajectory.Result()

    srv = ActionServer(node, FollowTensionTrajectory, ACTION, execute_callback=execute,
                       goal_callback=lambda goal: GoalResponse.ACCEPT)
    yield node
    srv.destroy()


@pytest.mark.parametrize("safe", [False, True], ids=["rclpy ActionClient", "SafeActionClient"])
def test_a_goal_answered_before_its_future_is_registered(ros, server, safe):
    from rclpy.action import ActionClient
    from tendon_arm_interfaces.action import FollowTensionTrajectory

    from tendon_arm_ros.nodes.action_client import SafeActionClient

    node = ros.node("race_client", namespace="/tendon_arm")
    client = _client(SafeActionClient if safe else ActionClient, node)
    try:
        assert client.wait_for_server(timeout_sec=30), "the action server was not discovered"
        future = client.send_goal_async(FollowTensionTrajectory.Goal())
        assert client.answered.is_set(), "the executor never took the goal's answer"
        if safe:
            assert wait_for(future.done, timeout=10.0), "the goal's answer was lost"
            handle = future.result()
            assert handle.accepted
            result = handle.get_result_async()
            assert wait_for(result.done, timeout=10.0), "no result"
        else:  # the stock client dropped the answer: the race this module closes
            assert not wait_for(future.done, timeout=2.0)
    finally:
        client.destroy()
