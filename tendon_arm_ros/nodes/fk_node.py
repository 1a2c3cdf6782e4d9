"""Forward-kinematics publisher: ``tendon_states`` → tip pose, TF, backbone Path and RViz
markers.

Parameters (validated on set; a rejected change keeps the previous model):

- ``arm_file`` (string, ``""`` = the package's Table I arm): arm YAML.
- ``model_file`` (string, ``""`` = none): an arm YAML exported by the mismatch doctor
  (with an ``effects:`` block); when set it is used instead of ``arm_file``.
- ``variant`` (string, ``""`` = the file's): ``paper`` or ``consistent``.
- ``stations_per_section`` (int 1..500, 20): backbone Path stations per section.
- ``spacers_per_section`` (int 1..100, 5): spacer spheres per section in the markers.
- ``publish_markers`` (bool, true): publish ``backbone_markers``.
- ``visualization_rate`` (Hz, 30): ``backbone`` / ``backbone_markers`` are drawn from the
  latest input by a timer thread of their own at this rate (``tip_pose`` follows every
  input in the subscription's callback; 0 = draw every input).
- ``negative_tension_tolerance`` (N, 0.5): measured tensions this far below zero
  (load-cell noise on a slack tendon) read as 0 N; more negative ones are rejected.
- ``publish_tf`` (bool, true): the section-end frames on ``/tf`` (for every input, with
  its stamp, while anyone subscribes) and the tip on ``/tf_static``.
- ``publish_mount`` (bool, true): the mount on ``/tf_static``: ``tendon_arm_base`` in
  ``mount_parent_frame`` (string, ``world``) at ``mount_translation`` (m, [0, 0, 0])
  rotated by ``mount_rotation`` (quaternion x, y, z, w, [0, 0, 0, 1]; normalised).
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from tendon_arm_ros.interfaces import (
    BACKBONE,
    BACKBONE_MARKERS,
    FK_NODE,
    FRAME_ID,
    SECTION_FRAMES,
    TENDON_STATES,
    TF,
    TF_STATIC,
    TIP_FRAME,
    TIP_POSE,
    WORLD_FRAME,
)
from tendon_arm_ros.model import frames
from tendon_arm_ros.model.factory import load_model
from tendon_arm_ros.model.frames import section_frames
from tendon_arm_ros.model.params import VARIANTS
from tendon_arm_ros.model.protocol import ArmModel

from . import messages as m
from .offload import WaitedSubscription
from .parameters import NodeParameter, declare, table
from .run import run_node

WARN_THROTTLE_S = 2.0


#: The fk node's parameters; a model change is checked by building the model it describes.
PARAMETERS = table([
    NodeParameter("arm_file", "", "arm YAML; empty for the package's Table I arm"),
    NodeParameter("model_file", "",
                  "augmented model YAML (arm file with an effects: block) exported by the "
                  "mismatch doctor; overrides arm_file when set"),
    NodeParameter("variant", "", "coupling variant: paper | consistent | empty for the file's",
                  choices=("", *VARIANTS)),
    NodeParameter("stations_per_section", 20, "backbone Path stations per section",
                  range=(1, 500)),
    NodeParameter("spacers_per_section", 5, "spacer spheres per section in backbone_markers",
                  range=(1, 100)),
    NodeParameter("negative_tension_tolerance", 0.5,
                  "measured tensions this far below 0 N (load-cell noise on a slack tendon) "
                  "read as 0; more negative ones are rejected", range=(0.0, 10.0)),
    NodeParameter("visualization_rate", 30.0,
                  "rate (Hz) of the timer thread that draws backbone / backbone_markers from "
                  "the latest input; tip_pose follows every input; 0 = draw every input",
                  range=(0.0, 1000.0)),
    NodeParameter("publish_markers", True,
                  "publish backbone_markers (visualization_msgs/MarkerArray)"),
    NodeParameter("publish_tf", True,
                  "publish the section-end frames on /tf (while anyone subscribes) and the "
                  "tip frame on /tf_static"),
    NodeParameter("publish_mount", True,
                  "publish the mount (tendon_arm_base in mount_parent_frame) on /tf_static; "
                  "false where something else places the base (a robot's URDF)"),
    NodeParameter("mount_parent_frame", WORLD_FRAME,
                  "the frame the arm's base is mounted in (non-empty, no leading '/')"),
    NodeParameter("mount_translation", [0.0, 0.0, 0.0],
                  "the base's origin in mount_parent_frame: x, y, z (m)"),
    NodeParameter("mount_rotation", [0.0, 0.0, 0.0, 1.0],
                  "the base's orientation in mount_parent_frame: quaternion x, y, z, w "
                  "(normalised; [0, 0, 0, 1] = aligned, the arm hanging along -z; [1, 0, 0, 0] "
                  "= flipped about x, the arm pointing up)"),
])

#: The TF parameters: checked together by tf_config, applied without a model rebuild.
TF_PARAMETERS = ("publish_tf", "publish_mount", "mount_parent_frame", "mount_translation",
                 "mount_rotation")


class ModelConfigError(ValueError):
    """The node's parameters do not give a usable model; the text says why."""


@dataclass(frozen=True)
class FkConfig:
    """Everything a message callback needs, swapped as one object when parameters change."""

    model: ArmModel
    source: str
    stations_per_section: int
    spacer_fractions: np.ndarray
    publish_markers: bool
    #: the visuals' stations, from one backbone evaluation at these fractions: the
    #: indices of the Path's stations (base first), the spacers' and the frames' (base
    #: and section ends) among them
    fractions: np.ndarray
    line_index: np.ndarray
    spacer_index: np.ndarray
    frame_index: np.ndarray
    #: the Path and MarkerArray of this layout, kept serialised and refilled for every
    #: drawing (rclpy's conversion of the Python messages held the GIL for ~0.5 ms each,
    #: while tip poses waited)
    visuals: m.SerializedBackbone


def _visual_layout(n_sections: int, stations_per_section: int, spacer_fractions: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fractions of one backbone evaluation that serves the Path (``stations_per_section``
    evenly spaced), the spacers and the section-end frames, and their station indices."""
    line = np.arange(1, stations_per_section + 1) / stations_per_section
    fractions = np.union1d(line, spacer_fractions)
    k = fractions.size

    def stations(fr: np.ndarray) -> np.ndarray:
        at = np.searchsorted(fractions, fr)
        return (1 + k * np.arange(n_sections)[:, None] + at[None, :]).ravel()
    return (fractions, np.concatenate([[0], stations(line)]), stations(spacer_fractions),
            np.concatenate([[0], stations(np.array([1.0]))]))


@dataclass(frozen=True)
class TfConfig:
    """What the node publishes on TF: the mount, and whether to publish at all."""

    publish_tf: bool
    publish_mount: bool
    parent: str
    mount: frames.Mount


def tf_config(publish_tf: bool, publish_mount: bool, mount_parent_frame: str,
              mount_translation: list[float], mount_rotation: list[float]) -> TfConfig:
    """The TF parameters checked together, or frames.FrameError with the reason."""
    parent = frames.check_frame_id(mount_parent_frame, "mount_parent_frame")
    if parent in (FRAME_ID, *SECTION_FRAMES, TIP_FRAME):
        raise frames.FrameError(f"mount_parent_frame {parent!r} is one of the arm's own "
                                "frames: the mount would make a loop in the TF tree")
    return TfConfig(publish_tf=bool(publish_tf), publish_mount=bool(publish_mount),
                    parent=parent, mount=frames.mount(mount_translation, mount_rotation))


def build_config(arm_file: str, model_file: str, variant: str, stations_per_section: int,
                 spacers_per_section: int, publish_markers: bool) -> FkConfig:
    """Load and smoke-test the model the parameters describe, or raise ModelConfigError."""
    if variant not in ("", *VARIANTS):
        raise ModelConfigError(f"variant {variant!r} is not one of {', '.join(VARIANTS)} "
                               "(or empty for the file's)")
    if not 1 <= stations_per_section <= 500:
        raise ModelConfigError(f"stations_per_section {stations_per_section} is not in 1..500")
    if not 1 <= spacers_per_section <= 100:
        raise ModelConfigError(f"spacers_per_section {spacers_per_section} is not in 1..100")
    path = model_file or arm_file or None
    which = "model_file" if model_file else "arm_file"
    try:
        model = load_model(path, variant or None)
        # A file can parse and still describe a model that cannot evaluate.
        zero = np.zeros(model.arm.n_tendons)
        tip = model.tip_pose(zero).position
        model.backbone(zero, stations_per_section=stations_per_section)
    except Exception as exc:  # any failure of a user's file is a rejection, never a crash
        raise ModelConfigError(f"{which} {path or '(package default)'}: "
                               f"{type(exc).__name__}: {exc}") from exc
    if not np.all(np.isfinite(tip)):
        raise ModelConfigError(f"{which} {path}: the model gives a non-finite tip at zero tension")
    spacers = np.arange(1, spacers_per_section + 1) / spacers_per_section
    n = model.arm.n_sections
    fractions, line, spacer, frame = _visual_layout(n, stations_per_section, spacers)
    return FkConfig(model=model, source=f"{which}={path or '(package default)'}",
                    stations_per_section=stations_per_section, spacer_fractions=spacers,
                    publish_markers=publish_markers, fractions=fractions, line_index=line,
                    spacer_index=spacer, frame_index=frame,
                    visuals=m.SerializedBackbone(m.BackboneMessages(line.size, spacer.size,
                                                                    frame.size)))


class FkNode(Node):
    """Publishes the model's tip pose, backbone and markers for every ``tendon_states``."""

    IDLE_CHECK_S = 1.0  # s, the visualisation thread's look for listeners while none

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", m.NAMESPACE)
        super().__init__(FK_NODE, **kwargs)
        declare(self, PARAMETERS)
        self._config = build_config(**self._current_values({}))
        self.messages_received = 0
        self.messages_rejected = 0
        self._negative_tolerance = float(self.get_parameter("negative_tension_tolerance").value)
        self._visualization_period = _period(self.get_parameter("visualization_rate").value)
        self._tf = tf_config(**{n: self.get_parameter(n).value for n in TF_PARAMETERS})
        self._warn_unit(self._tf)
        self.add_on_set_parameters_callback(self._validate_parameters)

        # a subscriber of an output coming or going: the node follows tendon_states only
        # while someone listens (an fk node nobody reads costs nothing), and the
        # visualisation thread draws only for listeners (it sleeps otherwise)
        listeners = PublisherEventCallbacks(matched=self._on_listeners)
        self._states_sub = None
        self._sub_lock = threading.Lock()
        self._tip_pub = self.create_publisher(PoseStamped, TIP_POSE, m.STATE_QOS,
                                              event_callbacks=listeners)
        self._tf_pub = self.create_publisher(TFMessage, TF, m.TF_QOS,
                                             event_callbacks=listeners)
        self._tf_static_pub = self.create_publisher(TFMessage, TF_STATIC, m.TF_STATIC_QOS)
        self._publish_static()
        self._path_pub = self.create_publisher(Path, BACKBONE, m.STATE_QOS,
                                               event_callbacks=listeners)
        self._marker_pub = self.create_publisher(MarkerArray, BACKBONE_MARKERS, m.STATE_QOS,
                                                 event_callbacks=listeners)
        # The tip first: its callback only computes and publishes the tip pose.  The
        # visuals (several ms of message building) are drawn from the latest input by a
        # timer thread of their own at visualization_rate, so a tip pose never waits
        # behind them in the executor (a multi-threaded executor would cost every tip
        # pose its thread hand-over instead).
        self._latest: tuple[int, np.ndarray, object] | None = None
        self._visualized = -1  # sequence number of the last input drawn
        self._visual_wake = threading.Event()  # before the publishers: their events set it
        self._visual_lock = threading.Lock()  # a drawing, or a change of parameters
        self._visual_stop = threading.Event()
        #: the publishers whose listeners make the node follow tendon_states
        self.outputs = [self._tip_pub, self._tf_pub, self._path_pub, self._marker_pub]
        self._follow_listeners()
        self._visual_thread = threading.Thread(target=self._visual_loop,
                                               name="fk_node visuals", daemon=True)
        self._visual_thread.start()
        self.get_logger().info(f"fk_node ready: {self._config.source}, "
                               f"variant {self._config.model.arm.variant}")

    @property
    def config(self) -> FkConfig:
        return self._config

    def _current_values(self, changes: dict[str, object]) -> dict[str, object]:
        names = ("arm_file", "model_file", "variant", "stations_per_section",
                 "spacers_per_section", "publish_markers")
        values = {n: self.get_parameter(n).value for n in names}
        values.update({k: v for k, v in changes.items() if k in values})
        return values

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        tolerance = changes.pop("negative_tension_tolerance", None)
        rate = changes.pop("visualization_rate", None)
        tf_changes = {k: changes.pop(k) for k in TF_PARAMETERS if k in changes}
        tf = None
        if tf_changes:
            try:
                tf = tf_config(**{n: tf_changes.get(n, self.get_parameter(n).value)
                                  for n in TF_PARAMETERS})
            except (frames.FrameError, TypeError) as exc:
                self.get_logger().warning(f"TF parameter change rejected: {exc}")
                return SetParametersResult(successful=False, reason=str(exc))
        if changes:
            try:
                candidate = build_config(**self._current_values(changes))
            except (ModelConfigError, TypeError) as exc:
                reason = str(exc)
                self.get_logger().warning(f"parameter change rejected, keeping "
                                          f"{self._config.source}: {reason}")
                return SetParametersResult(successful=False, reason=reason)
            with self._visual_lock:  # no backbone of the old parameters after this, and
                self._config = candidate  # none of an input from before the change
                self._latest = None
            self.get_logger().info(f"model now {candidate.source}, variant "
                                   f"{candidate.model.arm.variant}")
        # applied only once the whole set is accepted (a rejected set changes nothing)
        if tolerance is not None:
            self._negative_tolerance = float(tolerance)
        if rate is not None:
            self._visualization_period = _period(rate)
            self._visual_wake.set()  # the timer thread picks up the new period now
        if tf is not None:
            self._tf = tf
            self._warn_unit(tf)
            self._publish_static()
        return SetParametersResult(successful=True)

    def _warn_unit(self, tf: TfConfig) -> None:
        norm = tf.mount.normalised_from
        if abs(norm - 1.0) > frames.UNIT_TOLERANCE:
            self.get_logger().warning(
                f"mount_rotation has norm {norm:.6g}, not 1: normalised to "
                f"{np.round(tf.mount.quaternion, 9).tolist()} (x, y, z, w)")

    def _publish_static(self) -> None:
        """/tf_static: the mount and the tip, in one latched message (tf2_ros' static
        broadcaster sends every static transform of a node in one message)."""
        tf = self._tf
        stamp = self.get_clock().now().to_msg()
        transforms = []
        if tf.publish_mount:
            transforms.append(m.transform_stamped(tf.parent, FRAME_ID, tf.mount.translation,
                                                  tf.mount.quaternion, stamp))
        if tf.publish_tf:
            transforms.append(m.transform_stamped(SECTION_FRAMES[-1], TIP_FRAME, np.zeros(3),
                                                  np.array([0.0, 0.0, 0.0, 1.0]), stamp))
        self._tf_static_pub.publish(TFMessage(transforms=transforms))

    def _on_listeners(self, _info=None) -> None:
        self._follow_listeners()
        self._visual_wake.set()

    def _follow_listeners(self) -> None:
        """Subscribe to tendon_states while anyone listens to an output, not otherwise."""
        with self._sub_lock:
            listening = any(pub.get_subscription_count() > 0 for pub in self.outputs)
            if listening and self._states_sub is None:
                # on a node of its own, taken without an executor: rclpy's executor
                # rebuilds a node's whole wait set (a dozen publishers, services and
                # their events here) in Python for every message, and even a
                # SingleThreadedExecutor of this subscription alone costs more than the
                # FK at 200 Hz (nodes/offload.py)
                self._states_sub = WaitedSubscription(
                    self, "tendon_states", JointState, TENDON_STATES,
                    self._on_tendon_states, m.STATE_QOS,
                    on_error=lambda exc: self.get_logger().error(
                        f"tendon_states callback failed: {exc!r}",
                        throttle_duration_sec=WARN_THROTTLE_S))
            elif not listening and self._states_sub is not None:
                self._states_sub.destroy()
                self._states_sub = None

    @property
    def following(self) -> bool:
        """Subscribed to tendon_states (someone listens to an output)."""
        return self._states_sub is not None

    def _visuals_wanted(self) -> bool:
        return (self._path_pub.get_subscription_count() > 0
                or (self._config.publish_markers
                    and self._marker_pub.get_subscription_count() > 0))

    def _visual_loop(self) -> None:
        """The visualisation timer: every ``visualization_rate`` period (or every input
        when it is 0) draw the latest input, until the node is destroyed.  While nobody
        listens it sleeps until a listener comes (the publishers' matched events; a
        missed one is caught within a second)."""
        while not self._visual_stop.is_set():
            period = self._visualization_period
            self._follow_listeners()  # a missed matched event is caught here
            if not self._visuals_wanted():
                timeout = self.IDLE_CHECK_S
            else:  # at the rate, or woken by every input (rate 0)
                timeout = period if period > 0 else 0.5
            self._visual_wake.wait(timeout)
            self._visual_wake.clear()
            if self._visual_stop.is_set():
                break
            try:
                self._publish_visuals()
            except Exception as exc:  # the context went down under a publish
                if self.context.ok():
                    self.get_logger().error(f"visualisation stopped: {exc}")
                break

    def destroy_node(self) -> None:
        self._visual_stop.set()
        self._visual_wake.set()
        self._visual_thread.join(timeout=2.0)
        with self._sub_lock:
            if self._states_sub is not None:
                self._states_sub.destroy()
                self._states_sub = None
        super().destroy_node()

    def _on_tendon_states(self, msg: JointState) -> None:
        cfg = self._config
        self.messages_received += 1
        # the section-end frames only while anyone listens on /tf; then the tip is the
        # last of them (one FK for both)
        want_tf = self._tf.publish_tf and self._tf_pub.get_subscription_count() > 0
        try:
            tensions = m.tensions_from_joint_state(msg, cfg.model.arm.joint_names,
                                                   self._negative_tolerance)
            if want_tf:
                ends = section_frames(cfg.model, tensions)
                tip_position, tip_rotation = ends.position[0, -1], ends.rotation[0, -1]
            else:
                tip = cfg.model.tip_pose(tensions)
                tip_position, tip_rotation = tip.position[0], tip.rotation[0]
        except ValueError as exc:  # MessageError, TensionError: bad input, never a crash
            self.messages_rejected += 1
            self.get_logger().warning(f"skipping tendon_states: {exc}",
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        stamp = msg.header.stamp
        if m.is_zero_stamp(stamp):
            stamp = self.get_clock().now().to_msg()
        self._tip_pub.publish(m.pose_stamped(tip_position,
                                             m.quaternion_from_rotation(tip_rotation), stamp))
        if want_tf:
            self._tf_pub.publish(m.section_transforms(
                frames.chain(ends.position[0], ends.rotation[0]), stamp))
        self._latest = (self.messages_received, tensions, stamp)
        if self._visualization_period == 0:
            self._visual_wake.set()

    def _publish_visuals(self) -> None:
        """backbone and backbone_markers of the latest input, if it is new and anyone
        listens (in the visualisation thread)."""
        with self._visual_lock:
            self._draw_latest()

    def _draw_latest(self) -> None:
        latest = self._latest
        if latest is None or latest[0] == self._visualized:
            return
        seq, tensions, stamp = latest
        cfg = self._config
        want_path = self._path_pub.get_subscription_count() > 0
        want_markers = cfg.publish_markers and self._marker_pub.get_subscription_count() > 0
        if not (want_path or want_markers):
            return
        self._visualized = seq
        # one backbone evaluation for the Path, the spacers and the frames
        bb = cfg.model.backbone(tensions, stations=cfg.fractions)
        position, rotation = bb.position[0], bb.rotation[0]
        line = position[cfg.line_index]
        if want_path:
            self._path_pub.publish(cfg.visuals.fill_path(
                line, m.quaternion_from_rotation(rotation[cfg.line_index]), stamp))
        if want_markers:
            self._marker_pub.publish(cfg.visuals.fill_markers(
                line, position[cfg.spacer_index], position[cfg.frame_index],
                rotation[cfg.frame_index], stamp))


def _period(rate: float) -> float:
    return 1.0 / rate if rate > 0 else 0.0


def main(args: list[str] | None = None) -> int:
    # the visualisation thread hands the GIL back within 0.5 ms (not Python's 5 ms) when
    # a tendon_states arrives while it builds messages
    sys.setswitchinterval(0.0005)
    return run_node(FkNode, args, name="fk_node",
                    startup_errors=(ModelConfigError, frames.FrameError))


if __name__ == "__main__":
    sys.exit(main())
