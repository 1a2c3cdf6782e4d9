"""The driver's tendon_states, kept serialised and refilled in place (nodes/messages.py):
the bytes rclpy would have made of the message, for any stamp and values."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from tendon_arm_ros.hardware.driver import JOINT_NAMES
from tendon_arm_ros.interfaces import FRAME_ID
from tendon_arm_ros.nodes.messages import SerializedJointState


def _message(stamp: float, position, velocity, effort) -> JointState:
    msg = JointState(name=list(JOINT_NAMES), position=list(position),
                     velocity=list(velocity), effort=list(effort))
    msg.header.frame_id = FRAME_ID
    sec = int(stamp)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, int((stamp - sec) * 1e9)
    return msg


def test_the_refilled_bytes_are_the_serialised_message() -> None:
    state = SerializedJointState(JOINT_NAMES, FRAME_ID)
    rng = np.random.default_rng(26)
    for k in range(300):
        values = rng.normal(scale=10.0 ** rng.integers(-6, 4), size=(3, 9))
        if k % 50 == 0:
            values[:, :3] = [np.nan, np.inf, -0.0]  # as they are, not checked here
        stamp = float(rng.uniform(0.0, 2.0 ** 31 - 1)) if k else 0.0
        data = state.fill(stamp, *values)
        assert data == serialize_message(_message(stamp, *values))
        back = deserialize_message(data, JointState)
        assert list(back.name) == list(JOINT_NAMES) and back.header.frame_id == FRAME_ID
        np.testing.assert_array_equal(np.array(back.effort), values[2])


def test_a_wrong_number_of_values_is_refused() -> None:
    state = SerializedJointState(JOINT_NAMES, FRAME_ID)
    with pytest.raises(ValueError, match="expected 9 values"):
        state.fill(1.0, np.zeros(9), np.zeros(8), np.zeros(9))
