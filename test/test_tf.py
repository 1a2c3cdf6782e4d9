"""TF over DDS (docs/ros.md, "TF"): the fk node's /tf_static (the mount and the tip) and
/tf (the section-end frames), composed by a subscriber as a tf2 buffer does, give back
``tip_pose`` mapped through the mount; the frames move with the arm; a late subscriber
still gets the static frames; bad mount parameters are refused with the reason; and the
tf2_msgs/msg/TFMessage built here is upstream's type (its type hash)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import wait_for
from scipy.spatial.transform import Rotation
from stack_helpers import Inbox, publish_until, set_parameters

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.model.factory import load_model

pytestmark = pytest.mark.ros

#: tf2_msgs/msg/TFMessage's RIHS01 type hash on ROS 2 Jazzy, as `ros2 topic info -v /tf`
#: prints it for robot_state_publisher on a ROS install (the hash covers the type's name,
#: its fields and those of every type it contains, so a different definition differs).
UPSTREAM_TF_MESSAGE_HASH = \
    "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"

BENT = np.array([60.0, 15.0, 0.0, 0.0, 30.0, 5.0, 8.0, 0.0, 2.5])
OTHER = np.array([0.0, 40.0, 10.0, 20.0, 0.0, 25.0, 0.0, 9.0, 3.0])
# a ceiling mount: 2.5 m up, rotated 150 degrees about a tilted axis (not a simple flip)
MOUNT_T = [0.3, -0.2, 2.5]
MOUNT_R = Rotation.from_rotvec(np.radians(150.0) * np.array([0.6, 0.0, 0.8]))


def _joint_state(tensions, stamp):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.frame_id = api.FRAME_ID
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.name = list(api.JOINT_NAMES)
    msg.effort = [float(v) for v in tensions]
    return msg


def _edges(msgs) -> dict[str, tuple[str, np.ndarray, Rotation, tuple[int, int]]]:
    """child -> (parent, translation, rotation, stamp) of every transform in ``msgs``
    (later ones replace earlier ones, as a tf2 buffer keeps the latest)."""
    out = {}
    for msg in msgs:
        for ts in msg.transforms:
            t, q = ts.transform.translation, ts.transform.rotation
            out[ts.child_frame_id] = (ts.header.frame_id, np.array([t.x, t.y, t.z]),
                                      Rotation.from_quat([q.x, q.y, q.z, q.w]),
                                      (ts.header.stamp.sec, ts.header.stamp.nanosec))
    return out


def _lookup(edges, target: str, source: str) -> tuple[np.ndarray, Rotation]:
    """``source`` in ``target`` (which must be an ancestor), composing every edge."""
    p, R = np.zeros(3), Rotation.identity()
    frame = source
    while frame != target:
        assert frame in edges, f"no transform to {frame!r} (have {sorted(edges)})"
        parent, t, r, _ = edges[frame]
        p, R = r.apply(p) + t, r * R
        frame = parent
    return p, R


def _start(ros, **overrides):
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from tf2_msgs.msg import TFMessage

    from tendon_arm_ros.nodes import messages as m
    from tendon_arm_ros.nodes.fk_node import FkNode

    fk = ros.add(FkNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))
    probe = ros.node("tf_probe", namespace=api.NAMESPACE)
    pub = probe.create_publisher(JointState, api.TENDON_STATES, m.STATE_QOS)
    inboxes = {"tip": Inbox(probe, PoseStamped, api.TIP_POSE, m.STATE_QOS),
               "tf": Inbox(probe, TFMessage, api.TF, m.TF_QOS),
               "static": Inbox(probe, TFMessage, api.TF_STATIC, m.TF_STATIC_LISTENER_QOS)}
    return fk, probe, pub, inboxes


def _answer(inboxes, stamp):
    """The tip_pose and the /tf message of the input stamped ``stamp``, if both came."""
    tips = [t for t in inboxes["tip"].messages
            if (t.header.stamp.sec, t.header.stamp.nanosec) == stamp]
    tfs = [t for t in inboxes["tf"].messages
           if (t.transforms[0].header.stamp.sec, t.transforms[0].header.stamp.nanosec) == stamp]
    return (tips[-1], tfs[-1]) if tips and tfs else None


def test_static_and_dynamic_frames_compose_to_the_tip_pose_through_the_mount(ros):
    q = MOUNT_R.as_quat()  # x, y, z, w
    _fk, _probe, pub, inboxes = _start(
        ros, mount_parent_frame="ceiling", mount_translation=MOUNT_T,
        mount_rotation=[float(v) for v in q])
    assert wait_for(lambda: len(inboxes["static"]) > 0, timeout=15)
    static = inboxes["static"].latest()
    assert {(ts.header.frame_id, ts.child_frame_id) for ts in static.transforms} == {
        ("ceiling", api.FRAME_ID), (api.SECTION_FRAMES[-1], api.TIP_FRAME)}

    results = {}
    for tensions, stamp in ((BENT, (1234, 500)), (OTHER, (1235, 0))):
        assert publish_until(pub, _joint_state(tensions, stamp),
                             lambda s=stamp: _answer(inboxes, s) is not None)
        tip, tf = _answer(inboxes, stamp)
        # /tf: the chain base -> section 1 -> 2 -> 3, stamped with the input's stamp
        assert [(ts.header.frame_id, ts.child_frame_id) for ts in tf.transforms] == list(
            zip((api.FRAME_ID, *api.SECTION_FRAMES[:-1]), api.SECTION_FRAMES, strict=True))
        assert all((ts.header.stamp.sec, ts.header.stamp.nanosec) == stamp
                   for ts in tf.transforms)
        edges = _edges([static, tf])
        p_world, R_world = _lookup(edges, "ceiling", api.TIP_FRAME)
        # tip_pose is in tendon_arm_base: the mount maps it into the parent frame
        tp, tq = tip.pose.position, tip.pose.orientation
        assert tip.header.frame_id == api.FRAME_ID
        expected_p = MOUNT_R.apply([tp.x, tp.y, tp.z]) + MOUNT_T
        expected_R = MOUNT_R * Rotation.from_quat([tq.x, tq.y, tq.z, tq.w])
        print(f"composed vs tip_pose through the mount: "
              f"{np.linalg.norm(p_world - expected_p):.2e} m, "
              f"{(expected_R.inv() * R_world).magnitude():.2e} rad")
        assert np.linalg.norm(p_world - expected_p) < 1e-9, (p_world, expected_p)
        assert (expected_R.inv() * R_world).magnitude() < 1e-9
        # and the tip is the model's, section ends are the model's (not just consistent)
        model = load_model()
        np.testing.assert_allclose([tp.x, tp.y, tp.z], model.tip_pose(tensions).position[0],
                                   atol=1e-12)
        ends = model.backbone(tensions, stations=[1.0]).position[0, 1:]
        for k, frame in enumerate(api.SECTION_FRAMES):
            np.testing.assert_allclose(_lookup(edges, api.FRAME_ID, frame)[0], ends[k],
                                       atol=1e-12)
        results[stamp] = p_world
    # the frames move with the arm
    a, b = results.values()
    assert np.linalg.norm(a - b) > 0.05


def test_a_late_subscriber_gets_the_static_frames_and_a_new_mount(ros):
    from tf2_msgs.msg import TFMessage

    from tendon_arm_ros.nodes import messages as m

    _fk, probe, _pub, _inboxes = _start(ros)
    # the node published /tf_static once, in its constructor, before this subscription
    # existed: only the topic's durability (transient local) can bring it
    late = ros.node("late_listener")
    inbox = Inbox(late, TFMessage, api.TF_STATIC, m.TF_STATIC_LISTENER_QOS)
    assert wait_for(lambda: len(inbox) > 0, timeout=15)
    edges = _edges(inbox.messages)
    parent, t, r, _ = edges[api.FRAME_ID]
    assert parent == api.WORLD_FRAME  # the defaults: world, identity
    assert np.all(t == 0.0) and r.magnitude() == 0.0
    assert edges[api.TIP_FRAME][0] == api.SECTION_FRAMES[-1]

    # a new mount, set at run time, and a quaternion that is not of unit norm (normalised)
    results = set_parameters(probe, f"{api.NAMESPACE}/fk_node", {
        "mount_parent_frame": "flange", "mount_translation": [0.0, 0.0, 0.1],
        "mount_rotation": [0.0, 0.0, 2.0, 2.0]})
    assert all(r.successful for r in results), [r.reason for r in results]
    later = ros.node("later_listener")
    inbox2 = Inbox(later, TFMessage, api.TF_STATIC, m.TF_STATIC_LISTENER_QOS)
    assert wait_for(lambda: len(inbox2) > 0, timeout=15)
    assert len(inbox2) == 1  # depth 1: only the latest static message, the new mount
    parent, t, r, _ = _edges(inbox2.messages)[api.FRAME_ID]
    assert parent == "flange"
    np.testing.assert_allclose(t, [0.0, 0.0, 0.1])
    np.testing.assert_allclose(r.as_quat(), [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)],
                               atol=1e-15)


@pytest.mark.parametrize(("changes", "reason"), [
    ({"mount_rotation": [0.0, 0.0, 0.0, 0.0]}, "zero norm"),
    ({"mount_rotation": [0.0, 0.0, 0.0]}, "needs 4 values"),
    ({"mount_rotation": [0.0, float("nan"), 0.0, 1.0]}, "not finite"),
    ({"mount_translation": [0.0, float("inf"), 0.0]}, "not finite"),
    ({"mount_translation": [1.0, 2.0]}, "needs 3 values"),
    ({"mount_parent_frame": ""}, "non-empty"),
    ({"mount_parent_frame": "/world"}, "leading slash"),
    ({"mount_parent_frame": "my world"}, "whitespace"),
    ({"mount_parent_frame": api.TIP_FRAME}, "loop"),
])
def test_a_bad_mount_is_refused_with_the_reason_and_the_old_one_kept(ros, changes, reason):
    fk, probe, _pub, inboxes = _start(ros)
    assert wait_for(lambda: len(inboxes["static"]) > 0, timeout=15)
    results = set_parameters(probe, f"{api.NAMESPACE}/fk_node", changes)
    assert not results[0].successful and reason in results[0].reason, results[0].reason
    name = next(iter(changes))
    assert fk.get_parameter(name).value != changes[name]
    assert len(inboxes["static"]) == 1  # nothing republished


def test_a_bad_mount_at_start_up_is_a_clear_error(ros):
    from rclpy.parameter import Parameter

    from tendon_arm_ros.model.frames import FrameError
    from tendon_arm_ros.nodes.fk_node import FkNode

    with pytest.raises(FrameError, match="zero norm"):
        FkNode(context=ros.context, parameter_overrides=[
            Parameter("mount_rotation", value=[0.0, 0.0, 0.0, 0.0])])


def test_no_tf_when_publish_tf_is_off_and_tip_pose_still_follows(ros):
    _fk, _probe, pub, inboxes = _start(ros, publish_tf=False)
    assert wait_for(lambda: len(inboxes["static"]) > 0, timeout=15)
    # the mount is still there, the tip frame (a child of the /tf chain) is not
    assert {ts.child_frame_id for ts in inboxes["static"].latest().transforms} == {
        api.FRAME_ID}
    assert publish_until(pub, _joint_state(BENT, (77, 0)), lambda: len(inboxes["tip"]) > 3)
    assert len(inboxes["tf"]) == 0


def test_the_built_tf_message_is_upstreams_type(ros):
    """The hash rclpy's graph reports for /tf (what `ros2 topic info -v` prints), for the
    type built from interfaces/tf2_msgs (or a ROS install's), is upstream's; rosbags'
    Jazzy type store computes the same from its own copy of the definition."""
    from rosbags.typesys import Stores, get_typestore
    from tf2_msgs.msg import TFMessage

    from tendon_arm_ros.nodes import messages as m

    node = ros.node("hash_probe")
    node.create_publisher(TFMessage, api.TF, m.TF_QOS)
    assert wait_for(lambda: len(node.get_publishers_info_by_topic(api.TF)) > 0)
    (info,) = node.get_publishers_info_by_topic(api.TF)
    assert info.topic_type == "tf2_msgs/msg/TFMessage"
    assert str(info.topic_type_hash) == UPSTREAM_TF_MESSAGE_HASH
    store = get_typestore(Stores.ROS2_JAZZY)
    assert store.hash_rihs01("tf2_msgs/msg/TFMessage") == UPSTREAM_TF_MESSAGE_HASH
    assert TFMessage.get_fields_and_field_types() == {
        "transforms": "sequence<geometry_msgs/TransformStamped>"}
