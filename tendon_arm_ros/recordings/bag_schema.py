"""What a recording bag holds: its topics, their ROS 2 Jazzy message types (``rosbags``'
type store) and the ``marker_stations`` JSON payload.  Shared by the bag reader, the bag
writer and the recorder node."""

from __future__ import annotations

import json

import numpy as np

from .. import interfaces
from ..interfaces import NAMESPACE as NAMESPACE  # re-exported for the readers
from .recording import FRAME_ID, RecordingError

# the topics as the nodes name them in the stack's namespace
TOPIC_STATES = interfaces.absolute(interfaces.TENDON_STATES)
TOPIC_MARKERS = interfaces.absolute(interfaces.MEASURED_MARKERS)
TOPIC_TIP = interfaces.absolute(interfaces.MEASURED_TIP)
TOPIC_STATIONS = interfaces.absolute(interfaces.MARKER_STATIONS)
TOPIC_SEGMENT = interfaces.absolute(interfaces.SCHEDULE_SEGMENT)
STATIONS_CUSTOM_DATA_KEY = "tendon_arm.marker_stations"

BAG_STORAGES = ("mcap", "sqlite3")
MSG_JOINT_STATE = "sensor_msgs/msg/JointState"
MSG_POSE_ARRAY = "geometry_msgs/msg/PoseArray"
MSG_POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
MSG_STRING = "std_msgs/msg/String"
MSG_INT32 = "std_msgs/msg/Int32"
BAG_TOPICS = {
    TOPIC_STATES: MSG_JOINT_STATE,
    TOPIC_MARKERS: MSG_POSE_ARRAY,
    TOPIC_TIP: MSG_POSE_STAMPED,
    TOPIC_STATIONS: MSG_STRING,
    TOPIC_SEGMENT: MSG_INT32,
}


def typestore():
    """The ROS 2 Jazzy message definitions (rosbags), shared by readers and writers."""
    from rosbags.typesys import Stores, get_typestore

    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


_TYPESTORE = None


def stations_json(marker_stations: np.ndarray) -> str:
    """The ``/tendon_arm/marker_stations`` payload: which arc station each PoseArray entry is."""
    ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
    return json.dumps({"frame_id": FRAME_ID,
                       "stations": [[int(s), float(f)] for s, f in ms]})


def parse_stations_json(text: str, where: str) -> np.ndarray:
    try:
        data = json.loads(text)
        st = data["stations"] if isinstance(data, dict) else data
        arr = np.array(st, dtype=float).reshape(-1, 2)
    except (ValueError, KeyError, TypeError) as exc:
        raise RecordingError(f"{where}: marker stations are not JSON "
                             f'{{"stations": [[section, fraction], ...]}}: {exc}') from None
    for s, f in arr:
        if s != int(s) or s < 1 or not 0.0 < f <= 1.0:
            raise RecordingError(f"{where}: unknown marker station ({s:g}, {f:g}); need "
                                 "section >= 1 and fraction in (0, 1]")
    return arr
