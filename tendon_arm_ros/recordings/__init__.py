"""Recordings of the arm: tensions plus measured marker positions, in time order.

A :class:`Recording` is what every diagnosis and calibration tool consumes.  It
is read from (and written to) two formats, both documented in
``docs/recordings.md``:

* **CSV**: a header row ``time, t_1_1 … t_3_3, m_<section>_<percent>_x|_y|_z …``
  (SI units, base frame ``tendon_arm_base``), optional leading ``# key: value``
  metadata lines and an optional ``segment`` column (the excitation schedule's
  segment id of each sample).
* **rosbag2** (MCAP or sqlite3), read and written with ``rosbags`` using the
  ROS 2 Jazzy message definitions: ``/tendon_arm/tendon_states``
  (sensor_msgs/JointState, effort = tension), ``/tendon_arm/measured_markers``
  (geometry_msgs/PoseArray), ``/tendon_arm/measured_tip`` (geometry_msgs/PoseStamped)
  and ``/tendon_arm/marker_stations`` (std_msgs/String, JSON) naming the arc station
  of every PoseArray entry.

Nothing is dropped silently: every reader attaches a :class:`SkipReport` (count
of skipped samples per reason) to the recording it returns, and a broken file
raises :class:`RecordingError`, whose message names the file, the row or
message and the problem.

The package, by job: :mod:`.recording` (the :class:`Recording` and its validation),
:mod:`.csv_io`, :mod:`.bag_schema` (topics, message types, the stations payload),
:mod:`.bag_reader`, :mod:`.bag_writer` and :mod:`.bag_salvage` (an MCAP file never
closed); :mod:`.third_party` (another lab's CSV through a YAML mapping) and
:mod:`.excitation_schedule` (the tension schedule a recording session plays).  Every
public name of the formats is importable from here.
"""

from __future__ import annotations

import os
from pathlib import Path

from .bag_reader import DEFAULT_MATCH_TOLERANCE, read_bag
from .bag_schema import (
    BAG_STORAGES,
    BAG_TOPICS,
    MSG_INT32,
    MSG_JOINT_STATE,
    MSG_POSE_ARRAY,
    MSG_POSE_STAMPED,
    MSG_STRING,
    NAMESPACE,
    STATIONS_CUSTOM_DATA_KEY,
    TOPIC_MARKERS,
    TOPIC_SEGMENT,
    TOPIC_STATES,
    TOPIC_STATIONS,
    TOPIC_TIP,
    parse_stations_json,
    stations_json,
    typestore,
)
from .bag_writer import BagWriter, write_bag
from .csv_io import read_csv, write_csv
from .recording import (
    DISPLACEMENT_COLUMNS,
    FRAME_ID,
    JOINT_NAMES,
    N_TENSIONS,
    NEGATIVE_READING_LIMIT,
    TENSION_COLUMNS,
    Recording,
    RecordingError,
    SkipReport,
    concatenate,
    station_percent,
    time_blocks,
)

__all__ = [
    "BAG_STORAGES",
    "BAG_TOPICS",
    "DEFAULT_MATCH_TOLERANCE",
    "DISPLACEMENT_COLUMNS",
    "FRAME_ID",
    "JOINT_NAMES",
    "MSG_INT32",
    "MSG_JOINT_STATE",
    "MSG_POSE_ARRAY",
    "MSG_POSE_STAMPED",
    "MSG_STRING",
    "NAMESPACE",
    "NEGATIVE_READING_LIMIT",
    "N_TENSIONS",
    "STATIONS_CUSTOM_DATA_KEY",
    "TENSION_COLUMNS",
    "TOPIC_MARKERS",
    "TOPIC_SEGMENT",
    "TOPIC_STATES",
    "TOPIC_STATIONS",
    "TOPIC_TIP",
    "BagWriter",
    "Recording",
    "RecordingError",
    "SkipReport",
    "concatenate",
    "parse_stations_json",
    "read_bag",
    "read_csv",
    "read_recording",
    "station_percent",
    "stations_json",
    "time_blocks",
    "typestore",
    "write_bag",
    "write_csv",
]


def read_recording(path: str | os.PathLike[str], **bag_options: object) -> Recording:
    """Read a CSV (``.csv``) or a rosbag2 bag (a directory, ``.mcap`` or ``.db3``)."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        if bag_options:
            raise RecordingError(f"{p}: options {sorted(bag_options)} apply to bags only")
        return read_csv(p)
    if p.is_dir() or p.suffix.lower() in (".mcap", ".db3"):
        return read_bag(p, **bag_options)  # type: ignore[arg-type]
    if not p.exists():
        raise RecordingError(f"{p}: no such file or directory")
    raise RecordingError(f"{p}: unknown recording format {p.suffix!r}; expected .csv, a rosbag2 "
                         "directory, .mcap or .db3")
