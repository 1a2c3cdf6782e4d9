"""The fk node over DDS: tip pose equals the model's FK, Path and MarkerArray, bad input
skipped with a warning, parameters validated on set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import wait_for
from stack_helpers import Inbox, publish_until, rosout_qos, set_parameters

from tendon_arm_ros.model.arm_file import default_arm_path
from tendon_arm_ros.model.factory import load_model

pytestmark = pytest.mark.ros

TENSIONS = np.array([60.0, 15.0, 0.0, 0.0, 30.0, 5.0, 8.0, 0.0, 2.5])


def _joint_state(tensions, names=None, stamp=(1234, 567_000_000)):
    from sensor_msgs.msg import JointState

    from tendon_arm_ros.nodes.messages import FRAME_ID

    msg = JointState()
    msg.header.frame_id = FRAME_ID
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.name = list(names if names is not None else load_model().arm.joint_names)
    msg.effort = [float(v) for v in tensions]
    return msg


def _start(ros, **overrides):
    from rclpy.parameter import Parameter

    from tendon_arm_ros.nodes.fk_node import FkNode

    fk = ros.add(FkNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    probe = ros.node("fk_probe", namespace="/tendon_arm")
    pub = probe.create_publisher(JointState, "tendon_states", 10)
    inboxes = {
        "tip": Inbox(probe, PoseStamped, "tip_pose"),
        "path": Inbox(probe, PathMsg, "backbone"),
        "markers": Inbox(probe, MarkerArray, "backbone_markers"),
    }
    return fk, probe, pub, inboxes


def _received_all(inboxes):
    return lambda: all(len(b) > 0 for b in inboxes.values())


def test_tip_pose_path_and_markers_follow_the_model(ros):
    _fk, _probe, pub, inboxes = _start(ros, stations_per_section=7, spacers_per_section=4,
                                       visualization_rate=1.0)
    # names in a shuffled order: the node maps them by name
    names = list(load_model().arm.joint_names)
    order = [4, 0, 8, 2, 6, 1, 3, 7, 5]
    msg = _joint_state(TENSIONS[order], names=[names[k] for k in order])
    assert publish_until(pub, msg, _received_all(inboxes))

    expected = load_model().tip_pose(TENSIONS)
    tip = inboxes["tip"].latest()
    assert tip.header.frame_id == "tendon_arm_base"
    assert (tip.header.stamp.sec, tip.header.stamp.nanosec) == (1234, 567_000_000)
    p = tip.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], expected.position[0], atol=1e-12)
    q = tip.pose.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], expected.quaternion()[0], atol=1e-12)
    assert abs(np.linalg.norm(expected.position[0] - [0, 0, -1.40])) > 0.05  # really bent

    path = inboxes["path"].latest()
    assert len(path.poses) == 1 + 3 * 7
    assert path.header.frame_id == "tendon_arm_base"
    last = path.poses[-1].pose.position
    np.testing.assert_allclose([last.x, last.y, last.z], expected.position[0], atol=1e-12)
    assert all(ps.header.stamp.sec == 1234 for ps in path.poses)

    from visualization_msgs.msg import Marker

    markers = inboxes["markers"].latest().markers
    by_ns: dict[str, list] = {}
    for mk in markers:
        by_ns.setdefault(mk.ns, []).append(mk)
    (line,) = by_ns["backbone"]
    assert line.type == Marker.LINE_STRIP and len(line.points) == 1 + 3 * 7
    (spacers,) = by_ns["spacers"]
    assert spacers.type == Marker.SPHERE_LIST and len(spacers.points) == 3 * 4
    arrows = by_ns["section_frames"]
    assert len(arrows) == 3 * 4 and all(a.type == Marker.ARROW for a in arrows)
    assert len({a.id for a in arrows}) == len(arrows)
    tip_arrow_origin = arrows[-1].points[0]
    np.testing.assert_allclose([tip_arrow_origin.x, tip_arrow_origin.y, tip_arrow_origin.z],
                               expected.position[0], atol=1e-12)
    assert all(mk.header.frame_id == "tendon_arm_base" for mk in markers)

    # tip_pose answers every input exactly once (counted by the inputs' stamps: copies of
    # the first message may still be in flight); backbone and markers at most
    # visualization_rate (1 Hz)
    def answered(inbox) -> list[int]:
        return [m.header.stamp.sec for m in inbox.messages if m.header.stamp.sec >= 2000]

    for k in range(10):
        pub.publish(_joint_state(TENSIONS, stamp=(2000 + k, 0)))
        assert wait_for(lambda n=k: 2000 + n in answered(inboxes["tip"]), timeout=10)
    assert sorted(answered(inboxes["tip"])) == list(range(2000, 2010))
    assert len(answered(inboxes["path"])) < 10


def test_malformed_joint_states_are_skipped_with_a_throttled_warning(ros):
    from rcl_interfaces.msg import Log

    fk, probe, pub, inboxes = _start(ros)
    rosout = Inbox(probe, Log, "/rosout", rosout_qos())
    assert rosout.wait_matched(probe, minimum=2)  # the fk node's log writer and the probe's
    assert rosout.wait_delivering(fk)
    names = list(load_model().arm.joint_names)
    bad = [
        _joint_state(TENSIONS, names=[*names[:8], "elbow"]),          # unknown name
        _joint_state(TENSIONS[:8], names=names[:8]),                  # a joint missing
        _joint_state([*TENSIONS, 1.0], names=[*names, names[0]]),     # duplicate name
        _joint_state([np.nan, *TENSIONS[1:]]),                        # NaN
        _joint_state([-3.0, *TENSIONS[1:]]),                          # negative tension
        _joint_state(TENSIONS, names=[]),                             # no names
    ]
    wrong_length = _joint_state(TENSIONS)
    wrong_length.effort = wrong_length.effort[:5]
    bad.append(wrong_length)
    # first wait until the fk node hears us, with a valid message
    assert publish_until(pub, _joint_state(TENSIONS), lambda: len(inboxes["tip"]) > 0)
    inboxes["tip"].clear()
    rejected_before = fk.messages_rejected
    sent = 0
    for _ in range(5):
        for msg in bad:
            pub.publish(msg)
            sent += 1
            # one at a time: a burst would overflow the keep-last queues, not test the node
            assert wait_for(lambda n=sent: fk.messages_rejected - rejected_before == n,
                            timeout=10)
    assert len(inboxes["tip"]) == 0
    assert wait_for(lambda: any("skipping tendon_states" in log.msg for log in rosout.messages),
                    timeout=15)
    warnings = [log for log in rosout.messages if "skipping tendon_states" in log.msg]
    assert warnings[0].level == Log.WARN
    assert len(warnings) < 5 * len(bad)  # throttled, not one per message
    # still alive and publishing correct poses
    assert publish_until(pub, _joint_state(TENSIONS), lambda: len(inboxes["tip"]) > 0)
    p = inboxes["tip"].latest().pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], load_model().tip_pose(TENSIONS).position[0],
                               atol=1e-12)


def test_parameters_are_validated_on_set_and_a_broken_model_file_keeps_the_old_one(
        ros, tmp_path: Path):
    fk, probe, pub, inboxes = _start(ros)
    broken = tmp_path / "broken.yaml"
    data = yaml.safe_load(default_arm_path().read_text())
    data["arm"]["sections"][1]["length"] = -0.3
    broken.write_text(yaml.safe_dump(data))
    missing = tmp_path / "nowhere.yaml"
    source_before = fk.config.source

    results = set_parameters(probe, "/tendon_arm/fk_node", {"model_file": str(broken)})
    assert not results[0].successful and "broken.yaml" in results[0].reason
    results = set_parameters(probe, "/tendon_arm/fk_node", {"arm_file": str(missing)})
    assert not results[0].successful and "nowhere.yaml" in results[0].reason
    results = set_parameters(probe, "/tendon_arm/fk_node", {"variant": "cosserat"})
    assert not results[0].successful and "variant" in results[0].reason
    results = set_parameters(probe, "/tendon_arm/fk_node", {"stations_per_section": 0})
    assert not results[0].successful
    assert fk.config.source == source_before
    assert fk.get_parameter("model_file").value == ""

    # still serving the Table I model
    assert publish_until(pub, _joint_state(TENSIONS), lambda: len(inboxes["tip"]) > 0)

    consistent = tmp_path / "consistent.yaml"
    data = yaml.safe_load(default_arm_path().read_text())
    data["arm"]["variant"] = "consistent"
    consistent.write_text(yaml.safe_dump(data))
    results = set_parameters(probe, "/tendon_arm/fk_node", {"model_file": str(consistent),
                                                             "stations_per_section": 3})
    assert all(r.successful for r in results), [r.reason for r in results]
    expected = load_model(consistent).tip_pose(TENSIONS).position[0]
    assert np.linalg.norm(expected - load_model().tip_pose(TENSIONS).position[0]) > 1e-4
    inboxes["tip"].clear()
    inboxes["path"].clear()
    assert publish_until(pub, _joint_state(TENSIONS), lambda: len(inboxes["path"]) > 0)
    p = inboxes["tip"].latest().pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], expected, atol=1e-12)
    assert len(inboxes["path"].latest().poses) == 1 + 3 * 3


def test_an_augmented_model_file_from_the_doctor_is_served(ros, tmp_path: Path):
    fk, probe, pub, inboxes = _start(ros)
    augmented = tmp_path / "augmented.yaml"
    data = yaml.safe_load(default_arm_path().read_text())
    data["effects"] = {"gravity": {"vector": [0.0, 0.0, -9.80665], "linear_density": 0.2}}
    augmented.write_text(yaml.safe_dump(data))
    results = set_parameters(probe, "/tendon_arm/fk_node", {"model_file": str(augmented)})
    assert results[0].successful, results[0].reason
    assert type(fk.config.model).__name__ == "AugmentedModel"
    expected = load_model(augmented).tip_pose(TENSIONS).position[0]
    # gravity visibly changes the tip: the node really serves the augmented model
    assert np.linalg.norm(expected - load_model().tip_pose(TENSIONS).position[0]) > 0.01
    assert publish_until(pub, _joint_state(TENSIONS), lambda: len(inboxes["tip"]) > 0)
    p = inboxes["tip"].latest().pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], expected, atol=1e-9)
    # a broken effects block is refused with the reason, the augmented model stays
    data["effects"] = {"gravity": {"vector": [0.0, 0.0], "linear_density": 0.2}}
    broken = tmp_path / "broken_effects.yaml"
    broken.write_text(yaml.safe_dump(data))
    results = set_parameters(probe, "/tendon_arm/fk_node", {"model_file": str(broken)})
    assert not results[0].successful and "broken_effects.yaml" in results[0].reason
    assert type(fk.config.model).__name__ == "AugmentedModel"
    assert fk.get_parameter("model_file").value == str(augmented)


@pytest.mark.parametrize("stations, spacers", [(20, 5), (7, 4), (1, 3)])
def test_the_visuals_equal_the_direct_drawing(stations, spacers):
    """One backbone evaluation and refilled messages give exactly what two evaluations
    and freshly built messages gave: the Path at stations_per_section stations, the
    spacers and the base and section-end frames."""
    from builtin_interfaces.msg import Time
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    from tendon_arm_ros.nodes import messages as m
    from tendon_arm_ros.nodes.fk_node import build_config

    cfg = build_config("", "", "", stations, spacers, True)
    # the Python messages of the node's layout, refilled in place
    layout = m.BackboneMessages(cfg.line_index.size, cfg.spacer_index.size,
                                cfg.frame_index.size)
    model = cfg.model
    stamp = Time(sec=17, nanosec=5)
    for tensions in (TENSIONS, np.zeros(9), np.full(9, 40.0)):
        line = model.backbone(tensions, stations_per_section=stations)
        spacer_bb = model.backbone(tensions, stations=cfg.spacer_fractions)
        ends = np.concatenate([[0], np.flatnonzero(spacer_bb.fraction == 1.0)])
        path = m.path_from_positions(line.position[0],
                                     m.quaternion_from_rotation(line.rotation[0]), stamp)
        markers = m.backbone_markers(line.position[0], spacer_bb.position[0, 1:],
                                     spacer_bb.position[0, ends], spacer_bb.rotation[0, ends],
                                     stamp)
        bb = model.backbone(tensions, stations=cfg.fractions)
        pos, rot = bb.position[0], bb.rotation[0]
        assert layout.fill_path(pos[cfg.line_index], m.quaternion_from_rotation(
            rot[cfg.line_index]), stamp) == path
        assert layout.fill_markers(pos[cfg.line_index], pos[cfg.spacer_index],
                                   pos[cfg.frame_index], rot[cfg.frame_index],
                                   stamp) == markers
        # what the node publishes: the same messages kept serialised (compared as they
        # arrive: CDR's padding bytes are whatever the serialiser's buffer held)
        def wire(msg):
            return deserialize_message(serialize_message(msg), type(msg))

        assert deserialize_message(cfg.visuals.fill_path(
            pos[cfg.line_index], m.quaternion_from_rotation(rot[cfg.line_index]), stamp),
            Path) == wire(path)
        assert deserialize_message(cfg.visuals.fill_markers(
            pos[cfg.line_index], pos[cfg.spacer_index], pos[cfg.frame_index],
            rot[cfg.frame_index], stamp), MarkerArray) == wire(markers)


def test_the_node_follows_tendon_states_only_while_someone_listens(ros):
    """Nobody listening: no subscription (an idle fk node is not woken by the driver's
    200 Hz); a listener of tip_pose: subscribed and answering; the listener gone:
    unsubscribed again."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState

    from tendon_arm_ros.nodes.fk_node import FkNode

    fk = ros.add(FkNode(context=ros.context))
    probe = ros.node("listener_probe", namespace="/tendon_arm")
    pub = probe.create_publisher(JointState, "tendon_states", 10)
    assert not fk.following and pub.get_subscription_count() == 0
    tips = Inbox(probe, PoseStamped, "tip_pose")
    assert wait_for(lambda: fk.following, timeout=10)
    assert publish_until(pub, _joint_state(TENSIONS), lambda: len(tips) > 0)
    probe.destroy_subscription(tips.subscription)
    assert wait_for(lambda: not fk.following, timeout=10)
    assert wait_for(lambda: pub.get_subscription_count() == 0, timeout=10)
