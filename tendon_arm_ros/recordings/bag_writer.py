"""Writing recordings as rosbag2 bags (MCAP or sqlite3) with ``rosbags``: incrementally
(:class:`BagWriter`, also used by the recorder node) or a whole :class:`Recording`."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .bag_schema import (
    BAG_STORAGES,
    MSG_INT32,
    MSG_JOINT_STATE,
    MSG_POSE_ARRAY,
    MSG_POSE_STAMPED,
    MSG_STRING,
    STATIONS_CUSTOM_DATA_KEY,
    TOPIC_MARKERS,
    TOPIC_SEGMENT,
    TOPIC_STATES,
    TOPIC_STATIONS,
    TOPIC_TIP,
    stations_json,
    typestore,
)
from .recording import FRAME_ID, JOINT_NAMES, Recording, RecordingError


def _ns(t: float) -> int:
    return round(float(t) * 1e9)


def _header(ts, t_ns: int):
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    return Header(stamp=Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000),
                  frame_id=FRAME_ID)


def _pose(ts, xyz: np.ndarray):
    P = ts.types
    return P["geometry_msgs/msg/Pose"](
        position=P["geometry_msgs/msg/Point"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=P["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))


class BagWriter:
    """Incremental rosbag2 writer for the recording topics (used by ``write_bag`` and the
    recorder node).  Messages are CDR bytes; ``close`` (also on exceptions, via ``with``)
    writes the index and ``metadata.yaml``."""

    def __init__(self, path: str | os.PathLike[str], storage: str = "mcap",
                 metadata: Mapping[str, str] | None = None,
                 marker_stations: np.ndarray | None = None) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in BAG_STORAGES:
            raise RecordingError(f"{path}: storage must be one of {BAG_STORAGES}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise RecordingError(f"{self.path}: already exists; choose a new bag directory")
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.ts = typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        for k, v in (metadata or {}).items():
            self._writer.set_custom_data(str(k), str(v))
        if marker_stations is not None:
            self._writer.set_custom_data(STATIONS_CUSTOM_DATA_KEY, stations_json(marker_stations))
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.counts: Counter = Counter()
        self._closed = False

    def _conn(self, topic: str, msgtype: str):
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype,
                                                                   typestore=self.ts)
        return self._connections[topic]

    def write_raw(self, topic: str, msgtype: str, t_ns: int, data: bytes | memoryview) -> None:
        self._writer.write(self._conn(topic, msgtype), int(t_ns), data)
        self.counts[topic] += 1

    def write_msg(self, topic: str, msgtype: str, t_ns: int, msg: object) -> None:
        self.write_raw(topic, msgtype, t_ns, self.ts.serialize_cdr(msg, msgtype))

    def write_stations(self, t_ns: int, marker_stations: np.ndarray) -> None:
        self.write_msg(TOPIC_STATIONS, MSG_STRING, t_ns,
                       self.ts.types[MSG_STRING](data=stations_json(marker_stations)))

    def write_segment(self, t_ns: int, segment: int) -> None:
        self.write_msg(TOPIC_SEGMENT, MSG_INT32, t_ns, self.ts.types[MSG_INT32](data=int(segment)))

    def write_tensions(self, t_ns: int, tensions: np.ndarray) -> None:
        msg = self.ts.types[MSG_JOINT_STATE](
            header=_header(self.ts, t_ns), name=list(JOINT_NAMES),
            position=np.zeros(0), velocity=np.zeros(0),
            effort=np.asarray(tensions, dtype=np.float64))
        self.write_msg(TOPIC_STATES, MSG_JOINT_STATE, t_ns, msg)

    def write_markers(self, t_ns: int, markers: np.ndarray) -> None:
        msg = self.ts.types[MSG_POSE_ARRAY](header=_header(self.ts, t_ns),
                                            poses=[_pose(self.ts, m) for m in markers])
        self.write_msg(TOPIC_MARKERS, MSG_POSE_ARRAY, t_ns, msg)

    def write_tip(self, t_ns: int, tip: np.ndarray) -> None:
        msg = self.ts.types[MSG_POSE_STAMPED](header=_header(self.ts, t_ns),
                                              pose=_pose(self.ts, tip))
        self.write_msg(TOPIC_TIP, MSG_POSE_STAMPED, t_ns, msg)

    def flush(self) -> None:
        """Put everything written so far on disk, so a killed process leaves it readable
        (by the salvage scan of :func:`read_bag`).  MCAP: end the open chunk (rosbags keeps
        up to 1 MiB in memory otherwise).  This uses rosbags' storage object, which has no
        public flush; without one (another rosbags version) it does nothing."""
        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        if chunk is not None and hasattr(storage, "close_chunk") and chunk.msgs:
            storage.close_chunk()
        bio = getattr(storage, "bio", None)
        if bio is not None:
            bio.flush()
            os.fsync(bio.fileno())

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_bag(rec: Recording, path: str | os.PathLike[str], storage: str = "mcap",
              tip_topic: bool = True) -> Path:
    """Write ``rec`` as a rosbag2 bag (``storage`` 'mcap' or 'sqlite3').

    Per sample: a JointState (effort = tensions) and a PoseArray of all markers (NaN
    where not seen) stamped with the sample's time; the tip also as a PoseStamped when
    ``tip_topic`` and the recording has a tip marker; the marker stations once, first.
    """
    tip = rec.tip_index()
    with BagWriter(path, storage, metadata=rec.metadata,
                   marker_stations=rec.marker_stations) as bag:
        t_ns = [_ns(t) for t in rec.time]
        bag.write_stations(t_ns[0] if t_ns else 0, rec.marker_stations)
        last_segment = None
        for i, t in enumerate(t_ns):
            if rec.segment is not None and rec.segment[i] != last_segment:
                last_segment = int(rec.segment[i])
                bag.write_segment(t, last_segment)
            bag.write_tensions(t, rec.tensions[i])
            if rec.n_markers:
                bag.write_markers(t, rec.markers[i])
            if tip_topic and tip is not None and np.all(np.isfinite(rec.markers[i, tip])):
                bag.write_tip(t, rec.markers[i, tip])
    return Path(path)
