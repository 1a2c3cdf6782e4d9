"""Message conversion shared by the nodes: pure translation, no mechanics.

JointState ↔ tensions (checked by joint name), poses, paths, trajectories, the TF of
the arm's frames and the RViz markers of a backbone, plus the rclpy QoS profiles built
from the settings in :mod:`tendon_arm_ros.interfaces` (docs/design.md §4).
Every message gets ``header.frame_id = tendon_arm_base`` and a stamp.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, TransformStamped
from nav_msgs.msg import Path
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Header
from tf2_msgs.msg import TFMessage
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from .. import interfaces
from ..interfaces import FRAME_ID, QoS
from ..interfaces import NAMESPACE as NAMESPACE  # re-exported for the nodes
from ..model.kinematics import rotation_to_quaternion as quaternion_from_rotation  # noqa: F401


def qos_profile(settings: QoS) -> QoSProfile:
    """The rclpy profile of a :class:`~tendon_arm_ros.interfaces.QoS` setting."""
    return QoSProfile(
        depth=settings.depth, history=HistoryPolicy.KEEP_LAST,
        reliability=(ReliabilityPolicy.RELIABLE if settings.reliable
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if settings.transient_local
                    else DurabilityPolicy.VOLATILE))


COMMAND_QOS = qos_profile(interfaces.COMMAND_QOS)
STATE_QOS = qos_profile(interfaces.STATE_QOS)
STATE_PUBLISHER_QOS = qos_profile(interfaces.STATE_PUBLISHER_QOS)
PLAN_QOS = qos_profile(interfaces.LATCHED_QOS)
LATCHED_QOS = PLAN_QOS
PLAN_STATUS_QOS = qos_profile(interfaces.PLAN_STATUS_QOS)
RECORD_QOS = qos_profile(interfaces.RECORD_QOS)
DIAGNOSTICS_QOS = qos_profile(interfaces.DIAGNOSTICS_QOS)
TF_QOS = qos_profile(interfaces.TF_QOS)
TF_STATIC_QOS = qos_profile(interfaces.TF_STATIC_QOS)
TF_STATIC_LISTENER_QOS = qos_profile(interfaces.TF_STATIC_LISTENER_QOS)


_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time: sec, nanosec
#: a stamp no real message carries: the serialised layouts below find their stamps by it
_MARK_SEC, _MARK_NANOSEC = 0x1A2B3C4D, 0x0E1F2A3B


class MessageError(ValueError):
    """A message that cannot be translated; the text says which field is wrong and why."""


# --- stamps -----------------------------------------------------------------------------

def is_zero_stamp(stamp: Time) -> bool:
    return stamp.sec == 0 and stamp.nanosec == 0


def stamp_to_seconds(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def seconds_to_duration(seconds: float) -> Duration:
    sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
    return Duration(sec=sec, nanosec=nanosec)


def duration_to_seconds(duration: Duration) -> float:
    return duration.sec + duration.nanosec * 1e-9


def header(stamp: Time) -> Header:
    return Header(stamp=stamp, frame_id=FRAME_ID)


def check_frame(frame_id: str, what: str) -> None:
    """Accept ``tendon_arm_base`` (or an empty frame, read as the base frame)."""
    if frame_id not in ("", FRAME_ID):
        raise MessageError(f"{what} is in frame {frame_id!r}; only {FRAME_ID!r} is supported")


# --- tensions ---------------------------------------------------------------------------

def tensions_from_joint_state(msg: JointState, joint_names: Sequence[str],
                              negative_tolerance: float = 0.0) -> np.ndarray:
    """The (9,) tensions (``effort``, N) of ``msg`` in the order of ``joint_names``.

    Names may come in any order but must be exactly the arm's joints, once each.
    Measured tensions within ``negative_tolerance`` below zero are load-cell noise
    around a slack tendon and read as 0 N; anything more negative is an error.
    """
    names = list(msg.name)
    effort = np.asarray(msg.effort, dtype=float)
    if not names:
        raise MessageError("JointState has no joint names; expected " + ", ".join(joint_names))
    if effort.size != len(names):
        raise MessageError(
            f"JointState has {len(names)} names but {effort.size} effort values")
    unknown = [n for n in names if n not in joint_names]
    if unknown:
        raise MessageError(f"JointState has unknown joint names {unknown}; "
                           f"expected {', '.join(joint_names)}")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise MessageError(f"JointState names joints {duplicates} more than once")
    missing = [n for n in joint_names if n not in names]
    if missing:
        raise MessageError(f"JointState lacks joints {missing}")
    order = [names.index(n) for n in joint_names]
    tensions = effort[order]
    bad = ~np.isfinite(tensions)
    if bad.any():
        raise MessageError(f"JointState effort of {joint_names[int(np.argmax(bad))]} is "
                           f"{float(tensions[bad][0])}, not a finite tension")
    if negative_tolerance > 0:
        tensions = np.where((tensions < 0) & (tensions >= -negative_tolerance), 0.0, tensions)
    if (tensions < 0).any():
        k = int(np.argmax(tensions < 0))
        raise MessageError(f"JointState effort of {joint_names[k]} is {float(tensions[k])} N; "
                           "tensions are positive newtons")
    return tensions


def joint_state_from_tensions(tensions: np.ndarray, joint_names: Sequence[str],
                              stamp: Time) -> JointState:
    """A tension command: names + effort (N)."""
    return JointState(header=header(stamp), name=list(joint_names),
                      effort=[float(v) for v in np.asarray(tensions, dtype=float)])


# --- poses and paths --------------------------------------------------------------------

def pose(position: np.ndarray, quaternion_xyzw: np.ndarray | None = None) -> Pose:
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (0.0, 0.0, 0.0, 1.0) if quaternion_xyzw is None else (
        float(v) for v in quaternion_xyzw)
    return Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def pose_stamped(position: np.ndarray, quaternion_xyzw: np.ndarray | None,
                 stamp: Time) -> PoseStamped:
    return PoseStamped(header=header(stamp), pose=pose(position, quaternion_xyzw))


def position_of(msg: PoseStamped | Pose) -> np.ndarray:
    p = msg.pose.position if isinstance(msg, PoseStamped) else msg.position
    return np.array([p.x, p.y, p.z], dtype=float)


def path_from_positions(positions: np.ndarray, quaternions_xyzw: np.ndarray | None,
                        stamp: Time) -> Path:
    """A Path of (N, 3) positions (with (N, 4) orientations, or identity)."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    h = header(stamp)
    poses = [PoseStamped(header=h, pose=pose(p, None if quaternions_xyzw is None else q))
             for p, q in zip(positions, (quaternions_xyzw if quaternions_xyzw is not None
                                         else [None] * len(positions)), strict=True)]
    return Path(header=h, poses=poses)


def quaternion_of(msg: PoseStamped | Pose) -> np.ndarray:
    """The (4,) orientation (x, y, z, w) of a pose, as sent (not normalised)."""
    q = msg.pose.orientation if isinstance(msg, PoseStamped) else msg.orientation
    return np.array([q.x, q.y, q.z, q.w], dtype=float)


def waypoints_of_path(msg: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(N, 3) positions, (N, 4) orientations (x, y, z, w) and the N frame ids of a
    Path's poses, as sent (the planner checks them)."""
    positions = np.array([position_of(ps) for ps in msg.poses], dtype=float).reshape(-1, 3)
    quaternions = np.array([quaternion_of(ps) for ps in msg.poses],
                           dtype=float).reshape(-1, 4)
    return positions, quaternions, [ps.header.frame_id for ps in msg.poses]


# --- trajectories -----------------------------------------------------------------------

def trajectory_from_tensions(tensions: np.ndarray, times_from_start: np.ndarray,
                             joint_names: Sequence[str], stamp: Time) -> JointTrajectory:
    """A JointTrajectory whose points carry tensions (N) as ``effort``."""
    tensions = np.asarray(tensions, dtype=float)
    points = [JointTrajectoryPoint(effort=[float(v) for v in row],
                                   time_from_start=seconds_to_duration(float(t)))
              for row, t in zip(tensions, times_from_start, strict=True)]
    return JointTrajectory(header=header(stamp), joint_names=list(joint_names), points=points)


def tensions_from_trajectory(msg: JointTrajectory,
                             joint_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(N, 9) tensions in ``joint_names`` order and (N,) times from start (s)."""
    names = list(msg.joint_names)
    if sorted(names) != sorted(joint_names) or len(set(names)) != len(names):
        raise MessageError(f"JointTrajectory joints {names} are not {list(joint_names)}")
    order = [names.index(n) for n in joint_names]
    rows, times = [], []
    for k, pt in enumerate(msg.points):
        if len(pt.effort) != len(names):
            raise MessageError(f"JointTrajectory point {k} has {len(pt.effort)} efforts, "
                               f"expected {len(names)}")
        rows.append(np.asarray(pt.effort, dtype=float)[order])
        times.append(duration_to_seconds(pt.time_from_start))
    return np.array(rows).reshape(-1, len(names)), np.array(times)


# --- TF -----------------------------------------------------------------------------

def transform_stamped(parent: str, child: str, translation: np.ndarray,
                      quaternion_xyzw: np.ndarray, stamp: Time) -> TransformStamped:
    """``child`` in ``parent``: a translation (m) and a quaternion (x, y, z, w)."""
    msg = TransformStamped(header=Header(stamp=stamp, frame_id=parent), child_frame_id=child)
    t, q = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(v) for v in translation)
    q.x, q.y, q.z, q.w = (float(v) for v in quaternion_xyzw)
    return msg


def section_transforms(chain: Sequence[tuple[np.ndarray, np.ndarray]],
                       stamp: Time) -> TFMessage:
    """The /tf message of the arm's section-end frames: ``chain`` (translation,
    quaternion) of each section's end in the frame before it (``model.frames.chain``),
    from ``tendon_arm_base`` to ``tendon_arm_section_<n>_end``."""
    parents = (FRAME_ID, *interfaces.SECTION_FRAMES)
    return TFMessage(transforms=[
        transform_stamped(parents[k], interfaces.SECTION_FRAMES[k], t, q, stamp)
        for k, (t, q) in enumerate(chain)])


def transforms_of(msg: TFMessage) -> dict[str, tuple[str, np.ndarray, np.ndarray, float]]:
    """child frame -> (parent frame, translation, quaternion x y z w, stamp in s)."""
    out = {}
    for ts in msg.transforms:
        t, q = ts.transform.translation, ts.transform.rotation
        out[ts.child_frame_id] = (ts.header.frame_id, np.array([t.x, t.y, t.z]),
                                  np.array([q.x, q.y, q.z, q.w]),
                                  stamp_to_seconds(ts.header.stamp))
    return out


# --- RViz markers -----------------------------------------------------------------------

_AXIS_COLOURS = ((1.0, 0.1, 0.1), (0.1, 0.8, 0.1), (0.2, 0.3, 1.0))


def _colour(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _point(p: np.ndarray) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def backbone_markers(backbone_positions: np.ndarray, spacer_positions: np.ndarray,
                     frame_positions: np.ndarray, frame_rotations: np.ndarray,
                     stamp: Time, *, line_width: float = 0.01, spacer_diameter: float = 0.03,
                     axis_length: float = 0.06) -> MarkerArray:
    """What an RViz user expects: the backbone as a line strip, the spacers as
    spheres and the frame at the base and at every section end as three arrows."""
    h = header(stamp)
    line = Marker(header=h, ns="backbone", id=0, type=Marker.LINE_STRIP, action=Marker.ADD,
                  color=_colour(0.9, 0.6, 0.1))
    line.pose.orientation.w = 1.0
    line.scale.x = line_width
    line.points = [_point(p) for p in backbone_positions]
    spheres = Marker(header=h, ns="spacers", id=0, type=Marker.SPHERE_LIST, action=Marker.ADD,
                     color=_colour(0.7, 0.7, 0.75))
    spheres.pose.orientation.w = 1.0
    spheres.scale.x = spheres.scale.y = spheres.scale.z = spacer_diameter
    spheres.points = [_point(p) for p in spacer_positions]
    markers = [line, spheres]
    for k, (origin, R) in enumerate(zip(frame_positions, frame_rotations, strict=True)):
        for axis in range(3):
            arrow = Marker(header=h, ns="section_frames", id=3 * k + axis, type=Marker.ARROW,
                           action=Marker.ADD, color=_colour(*_AXIS_COLOURS[axis]))
            arrow.pose.orientation.w = 1.0
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.006, 0.012, 0.015
            arrow.points = [_point(origin), _point(origin + axis_length * R[:, axis])]
            markers.append(arrow)
    return MarkerArray(markers=markers)


class BackboneMessages:
    """The backbone Path and MarkerArray of one layout (path poses, spacers, frames),
    built once and refilled in place for every drawing.

    Building sixty-odd poses and a hundred points afresh took a few ms of Python, almost
    all of it constructing message objects; refilling them is a tenth of that.  rclpy
    converts a message when it is published, so refilling the same objects for the next
    drawing is safe.  Every message of the layout shares one header.  The messages equal
    :func:`path_from_positions` and :func:`backbone_markers` of the same input
    (test_fk_node.py).
    """

    def __init__(self, n_path: int, n_spacers: int, n_frames: int, *,
                 axis_length: float = 0.06, **style: float) -> None:
        self.header = header(Time())
        self.axis_length = axis_length
        identity = np.tile([0.0, 0.0, 0.0, 1.0], (n_path, 1))
        self.path = path_from_positions(np.zeros((n_path, 3)), identity, Time())
        self.markers = backbone_markers(np.zeros((n_path, 3)), np.zeros((n_spacers, 3)),
                                        np.zeros((n_frames, 3)),
                                        np.tile(np.eye(3), (n_frames, 1, 1)), Time(),
                                        axis_length=axis_length, **style)
        self.path.header = self.header
        for ps in self.path.poses:
            ps.header = self.header
        for marker in self.markers.markers:
            marker.header = self.header
        line, spheres, *arrows = self.markers.markers
        #: the Point objects each drawing refills: the line's, the spacers', and per axis
        #: arrow of every frame its start and end
        self.line_points, self.spacer_points = line.points, spheres.points
        self.arrows = [arrow.points for arrow in arrows]

    def fill_path(self, positions: np.ndarray, quaternions_xyzw: np.ndarray,
                  stamp: Time) -> Path:
        self.header.stamp = stamp
        for ps, (x, y, z), (qx, qy, qz, qw) in zip(self.path.poses, positions.tolist(),
                                                   quaternions_xyzw.tolist(), strict=True):
            p, q = ps.pose.position, ps.pose.orientation
            p.x, p.y, p.z = x, y, z
            q.x, q.y, q.z, q.w = qx, qy, qz, qw
        return self.path

    def fill_markers(self, backbone_positions: np.ndarray, spacer_positions: np.ndarray,
                     frame_positions: np.ndarray, frame_rotations: np.ndarray,
                     stamp: Time) -> MarkerArray:
        self.header.stamp = stamp
        for points, positions in ((self.line_points, backbone_positions),
                                  (self.spacer_points, spacer_positions)):
            for pt, (x, y, z) in zip(points, positions.tolist(), strict=True):
                pt.x, pt.y, pt.z = x, y, z
        tips = frame_positions[:, None, :] + self.axis_length * np.swapaxes(frame_rotations,
                                                                            1, 2)
        arrows = iter(self.arrows)
        for origin, ends in zip(frame_positions.tolist(), tips.tolist(), strict=True):
            for end in ends:  # x, y, z axes
                start, stop = next(arrows)
                start.x, start.y, start.z = origin
                stop.x, stop.y, stop.z = end
        return self.markers


# --- a JointState serialised in place ----------------------------------------------------

class SerializedJointState:
    """A JointState of fixed names and frame, kept serialised (CDR, as the middleware
    sends it) and refilled in place: the stamp and the position, velocity and effort
    arrays are written at their offsets, and ``publish`` takes the bytes as they are.
    A Python message would be converted to C field by field on every publish, the nine
    names included (about 3x the cost of handing the middleware its bytes).

    The offsets are found by serialising the message once with rclpy itself (distinct
    marker values in every field written later), so the layout is the middleware's own;
    equal to ``serialize_message`` of the message it stands for (test_messages.py).
    """

    def __init__(self, names: Sequence[str], frame_id: str = FRAME_ID) -> None:
        from rclpy.serialization import serialize_message

        n = len(names)
        marks = [np.arange(n, dtype=float) + 0.125 + 1000.0 * k for k in range(1, 4)]
        msg = JointState(name=list(names), position=marks[0].tolist(),
                         velocity=marks[1].tolist(), effort=marks[2].tolist())
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = _MARK_SEC, _MARK_NANOSEC
        data = serialize_message(msg)
        stamp = _STAMP.pack(_MARK_SEC, _MARK_NANOSEC)
        found = [data.find(stamp)] + [data.find(m.astype("<f8").tobytes()) for m in marks]
        if min(found) < 0 or any(data.count(b) != 1 for b in
                                 [stamp] + [m.astype("<f8").tobytes() for m in marks]):
            raise RuntimeError("SerializedJointState: the serialised layout was not found")
        self.n = n
        self._stamp_at = found[0]
        self._arrays_at = found[1:]
        self._buffer = bytearray(data)
        self._view = memoryview(self._buffer)

    def fill(self, stamp: float, position: np.ndarray, velocity: np.ndarray,
             effort: np.ndarray) -> bytes:
        """The serialised message with this stamp (s) and these (n,) float arrays."""
        view, size = self._view, 8 * self.n
        sec = int(stamp)
        _STAMP.pack_into(view, self._stamp_at, sec, int((stamp - sec) * 1e9))
        for at, values in zip(self._arrays_at, (position, velocity, effort), strict=True):
            data = np.ascontiguousarray(values, dtype="<f8").data.cast("B")
            if data.nbytes != size:
                raise ValueError(f"expected {self.n} values, got {data.nbytes // 8}")
            view[at:at + size] = data
        return bytes(self._buffer)


# --- the backbone's Path and MarkerArray serialised in place ----------------------------

def _unique_floats(n: int, first: int) -> np.ndarray:
    """``n`` float64 values no message field holds (their 8 bytes are searched for)."""
    return 7.0e6 + first + np.arange(n) + 0.015625


class SerializedBackbone:
    """The Path and MarkerArray of a :class:`BackboneMessages` kept serialised (CDR) and
    refilled in place: every point, orientation and stamp written per drawing sits at a
    fixed byte offset, so a drawing is one numpy scatter per message and ``publish``
    takes the bytes as they are.  rclpy converts a Python message to C field by field
    when it is published, holding the GIL for milliseconds for sixty poses, while the fk
    node's tip poses wait for it.

    The offsets are found once by filling the template with distinct values and
    serialising it with rclpy (the layout is the middleware's own); equal to
    ``serialize_message`` of the Python messages (test_fk_node.py).
    """

    def __init__(self, layout: BackboneMessages) -> None:
        from rclpy.serialization import serialize_message

        self.axis_length = layout.axis_length
        poses = layout.path.poses
        self.n_path = len(poses)
        self.n_line, self.n_spacers = len(layout.line_points), len(layout.spacer_points)
        self.n_arrows = len(layout.arrows)
        path_values = _unique_floats(7 * self.n_path, 0)
        for ps, (x, y, z, qx, qy, qz, qw) in zip(poses, path_values.reshape(-1, 7).tolist(),
                                                strict=True):
            p, q = ps.pose.position, ps.pose.orientation
            p.x, p.y, p.z, q.x, q.y, q.z, q.w = x, y, z, qx, qy, qz, qw
        points = [*layout.line_points, *layout.spacer_points,
                  *(pt for arrow in layout.arrows for pt in arrow)]
        marker_values = _unique_floats(3 * len(points), path_values.size)
        for pt, (x, y, z) in zip(points, marker_values.reshape(-1, 3).tolist(), strict=True):
            pt.x, pt.y, pt.z = x, y, z
        saved = layout.header.stamp
        layout.header.stamp = Time(sec=_MARK_SEC, nanosec=_MARK_NANOSEC)
        try:
            self._path = self._layout(serialize_message(layout.path), path_values,
                                      1 + self.n_path, "Path")
            self._markers = self._layout(serialize_message(layout.markers), marker_values,
                                         len(layout.markers.markers), "MarkerArray")
        finally:
            layout.header.stamp = saved

    @staticmethod
    def _layout(data: bytes, values: np.ndarray, n_headers: int, what: str
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The message's bytes, the byte indices of ``values`` (K, 8) and of its stamps."""
        stamp = _STAMP.pack(_MARK_SEC, _MARK_NANOSEC)
        packed = values.astype("<f8").view("V8").tolist()
        at = [data.find(v) if data.count(v) == 1 else -1 for v in packed]
        stamps, start = [], data.find(stamp)
        while start >= 0:
            stamps.append(start)
            start = data.find(stamp, start + 1)
        if min(at, default=0) < 0 or len(stamps) != n_headers:
            raise RuntimeError(f"SerializedBackbone: the serialised {what} layout was not found")
        return (np.frombuffer(bytearray(data), dtype=np.uint8),
                np.asarray(at)[:, None] + np.arange(8), np.asarray(stamps)[:, None] + np.arange(8))

    @staticmethod
    def _fill(layout: tuple[np.ndarray, np.ndarray, np.ndarray], values: np.ndarray,
              stamp: Time) -> bytes:
        buffer, value_at, stamp_at = layout
        buffer[value_at] = np.ascontiguousarray(values, dtype="<f8").reshape(-1, 1).view(np.uint8)
        buffer[stamp_at] = np.frombuffer(_STAMP.pack(stamp.sec, stamp.nanosec), dtype=np.uint8)
        return buffer.tobytes()

    def fill_path(self, positions: np.ndarray, quaternions_xyzw: np.ndarray,
                  stamp: Time) -> bytes:
        """The serialised Path: (n, 3) positions and (n, 4) orientations, x y z w."""
        values = np.hstack([np.reshape(positions, (self.n_path, 3)),
                            np.reshape(quaternions_xyzw, (self.n_path, 4))])
        return self._fill(self._path, values, stamp)

    def fill_markers(self, backbone_positions: np.ndarray, spacer_positions: np.ndarray,
                     frame_positions: np.ndarray, frame_rotations: np.ndarray,
                     stamp: Time) -> bytes:
        """The serialised MarkerArray, as :meth:`BackboneMessages.fill_markers` draws it."""
        origins = np.asarray(frame_positions, dtype=float)
        tips = origins[:, None, :] + self.axis_length * np.swapaxes(frame_rotations, 1, 2)
        arrows = np.stack([np.broadcast_to(origins[:, None, :], tips.shape), tips], axis=2)
        values = np.concatenate([np.reshape(backbone_positions, (self.n_line, 3)),
                                 np.reshape(spacer_positions, (self.n_spacers, 3)),
                                 arrows.reshape(self.n_arrows * 2, 3)])
        return self._fill(self._markers, values, stamp)
