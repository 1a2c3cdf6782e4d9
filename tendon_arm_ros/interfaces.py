"""The names the arm's processes agree on, as plain data (no rclpy): namespace, frames,
joint names, node names, topics, services and QoS settings (docs/design.md §4).

Topic and service names are relative to the stack's namespace (the nodes are started
with ``__ns:=/tendon_arm``); :func:`absolute` gives the full name a bag records.  The
nodes build their rclpy ``QoSProfile`` objects from the :class:`QoS` settings here
(``nodes/messages.py``), so a recorder or a test that subscribes gets the same ones.
"""

from __future__ import annotations

from dataclasses import dataclass

NAMESPACE = "/tendon_arm"
FRAME_ID = "tendon_arm_base"

SECTIONS = 3
TENDONS_PER_SECTION = 3

# --- TF frames (docs/ros.md, "TF"): world -> tendon_arm_base (the mount, /tf_static)
# -> the end of each section (/tf, from the fk node) -> tendon_arm_tip (/tf_static) ------
#: The mount's default parent frame (the fk node's ``mount_parent_frame``).
WORLD_FRAME = "world"


def section_frame(section: int) -> str:
    """The frame at the end of ``section`` (from 1, base section = 1): its origin on the
    backbone, z along the tangent pointing back up the arm, as the model's section-end
    frame (before the next section's joint offset)."""
    return f"tendon_arm_section_{section}_end"


SECTION_FRAMES: tuple[str, ...] = tuple(section_frame(i) for i in range(1, SECTIONS + 1))
#: The tip: fixed to the end of the last section (identity), for tools to hang from.
TIP_FRAME = "tendon_arm_tip"


def joint_name(section: int, tendon: int) -> str:
    """``tendon_<section>_<tendon>``, both from 1, base section = 1."""
    return f"tendon_{section}_{tendon}"


#: Joint (tendon) order of every tension vector: base section first.
JOINT_NAMES: tuple[str, ...] = tuple(joint_name(i, j) for i in range(1, SECTIONS + 1)
                                     for j in range(1, TENDONS_PER_SECTION + 1))

# --- node names: each node is named like its executable (``ros2 run tendon_arm_ros
# driver_node`` starts the node /tendon_arm/driver_node) ---------------------------------
DRIVER_NODE = "driver_node"
MOCK_HARDWARE_NODE = "mock_hardware_node"
FK_NODE = "fk_node"
IK_NODE = "ik_node"
RECORDER_NODE = "tendon_arm_recorder"

# --- topics -----------------------------------------------------------------------------
TENSION_COMMAND = "tension_command"          # JointState (effort = tensions, N), to the driver
TENSION_TRAJECTORY = "tension_trajectory"    # JointTrajectory (effort), to the driver
TENDON_STATES = "tendon_states"              # JointState from the driver
TIP_POSE = "tip_pose"                        # PoseStamped from the fk node
BACKBONE = "backbone"                        # Path from the fk node
BACKBONE_MARKERS = "backbone_markers"        # MarkerArray from the fk node
PATH_REQUEST = "path_request"                # Path of tip waypoints, to the ik node
PLANNED_TRAJECTORY = "planned_trajectory"    # JointTrajectory from the ik node
PLANNED_PATH = "planned_path"                # Path (achieved tips) from the ik node
PLAN_STATUS = "plan_status"                  # tendon_arm_interfaces/PlanReport, ik node
EXECUTED_TRAJECTORY = "executed_trajectory"  # JointTrajectory the driver accepted (ik node)
MEASURED_MARKERS = "measured_markers"        # PoseArray from motion capture (the mock)
MEASURED_TIP = "measured_tip"                # PoseStamped from motion capture (the mock)
MARKER_STATIONS = "marker_stations"          # String (JSON), latched, from the mock
SCHEDULE_SEGMENT = "schedule_segment"        # Int32 pose id, from the recorder
DIAGNOSTICS = "/diagnostics"                 # DiagnosticArray (absolute, ROS convention)
TF = "/tf"                                   # tf2_msgs/TFMessage, section frames (fk node)
TF_STATIC = "/tf_static"                     # tf2_msgs/TFMessage, mount and tip (fk node)

# --- services ---------------------------------------------------------------------------
PLAN = "plan"                    # nav_msgs/GetPlan, ik node
PLAN_PATH = "plan_path"          # tendon_arm_interfaces/srv/PlanPath, ik node
EXECUTE = "execute"              # std_srvs/Trigger, ik node
ENABLE = "enable"                # std_srvs/SetBool, driver
ESTOP = "estop"                  # std_srvs/Trigger, driver
RESET_FAULT = "reset_fault"      # std_srvs/Trigger, driver
TARE = "tare"                    # std_srvs/Trigger, driver

# --- actions ----------------------------------------------------------------------------
FOLLOW_TENSION_TRAJECTORY = "follow_tension_trajectory"  # tendon_arm_interfaces, driver
MOCK_CLEAR_FAULTS = "mock/clear_faults"  # std_srvs/Trigger, mock


def absolute(name: str, namespace: str = NAMESPACE) -> str:
    """The full name of a relative topic or service in ``namespace``."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


# --- QoS --------------------------------------------------------------------------------
@dataclass(frozen=True)
class QoS:
    """A QoS profile as data: keep-last ``depth``; reliable or best effort; volatile or
    transient local (a late subscriber still gets the last ``depth`` messages)."""

    depth: int
    reliable: bool = True
    transient_local: bool = False


#: Commands: reliable, only the latest one matters.
COMMAND_QOS = QoS(depth=1)
#: Streams of states (tendon states, tip poses, markers): reliable, depth 10.
STATE_QOS = QoS(depth=10)
#: The publishers of the recorded streams (the driver's tendon_states, the mock's
#: markers and tip): a reliable writer keeps only ``depth`` messages for a reader that
#: has not acknowledged them, so 10 (50 ms at 200 Hz) would let a reader starved of CPU
#: for a moment lose samples.  1000 is five seconds of 200 Hz states, as deep as the
#: recorder's own queue (RECORD_QOS): a reader starved for a second still lost samples.
STATE_PUBLISHER_QOS = QoS(depth=1000)
#: Latched: plans and the marker stations reach subscribers that start later.
LATCHED_QOS = QoS(depth=1, transient_local=True)
#: Plan reports: the last few reach a client that subscribes after its request.
PLAN_STATUS_QOS = QoS(depth=10, transient_local=True)
#: Recorded streams: deep (seconds of 200 Hz states), so that a recorder starved of CPU
#: for a moment catches up instead of losing the oldest messages.
RECORD_QOS = QoS(depth=1000)
#: /diagnostics, as rclpy's default (depth 10, reliable, volatile).
DIAGNOSTICS_QOS = QoS(depth=10)
#: /tf, as tf2_ros' broadcasters and listeners (depth 100, reliable, volatile).
TF_QOS = QoS(depth=100)
#: /tf_static, as tf2_ros' static broadcaster (one message with every static transform,
#: transient local, so a listener that starts later still gets it).
TF_STATIC_QOS = QoS(depth=1, transient_local=True)
#: A /tf_static subscription, as tf2_ros' static listener (depth 100, transient local).
TF_STATIC_LISTENER_QOS = QoS(depth=100, transient_local=True)
