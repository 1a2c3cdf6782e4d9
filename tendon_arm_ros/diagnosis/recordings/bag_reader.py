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
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...model.params import joint_names

N_TENSIONS = 9
TENSION_COLUMNS = tuple(f"t_{name[len('tendon_'):]}" for name in joint_names(3))
JOINT_NAMES = tuple(joint_names(3))
FRAME_ID = "tendon_arm_base"
NAMESPACE = "/tendon_arm"
TOPIC_STATES = f"{NAMESPACE}/tendon_states"
TOPIC_MARKERS = f"{NAMESPACE}/measured_markers"
TOPIC_TIP = f"{NAMESPACE}/measured_tip"
TOPIC_STATIONS = f"{NAMESPACE}/marker_stations"
TOPIC_SEGMENT = f"{NAMESPACE}/schedule_segment"
STATIONS_CUSTOM_DATA_KEY = "tendon_arm.marker_stations"
DEFAULT_MATCH_TOLERANCE = 0.05  # s; see docs/recordings.md, "Time matching"
_MARKER_RE = re.compile(r"^m_(\d+)_(\d+)_([xyz])$")


class RecordingError(ValueError):
    """A recording file is unusable; the message names the file, where, and what."""


@dataclass
class SkipReport:
    """How many samples (rows or messages) a reader skipped, and why."""

    counts: Counter = field(default_factory=Counter)
    examples: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # data read but not used, not samples lost
    adjusted: Counter = field(default_factory=Counter)  # values kept after a stated change

    def add(self, reason: str, where: str = "", n: int = 1) -> None:
        self.counts[reason] += n
        if where and reason not in self.examples:
            self.examples[reason] = where

    @property
    def total(self) -> int:
        return int(sum(self.counts.values()))

    def __bool__(self) -> bool:
        return self.total > 0

    def summary(self) -> str:
        kept = "".join(f"; {n} {reason}" for reason, n in self.adjusted.most_common())
        if not self.total:
            return "no samples skipped" + kept
        parts = []
        for reason, n in self.counts.most_common():
            ex = self.examples.get(reason)
            parts.append(f"{n} {reason}" + (f" (first: {ex})" if ex else ""))
        return f"{self.total} skipped: " + "; ".join(parts) + kept

    def to_dict(self) -> dict[str, object]:
        return {"total": self.total, "reasons": dict(self.counts), "first": dict(self.examples),
                "notes": list(self.notes), "adjusted": dict(self.adjusted)}


def station_percent(fraction: float) -> int:
    return round(float(fraction) * 100.0)


@dataclass
class Recording:
    """Tensions and measured marker positions over time.

    ``time`` (T,) s, increasing; ``tensions`` (T, 9) N, positive, order
    ``tendon_1_1 … tendon_3_3``; ``marker_stations`` (K, 2) rows of (section
    1-based, fraction of that section in (0, 1]); ``markers`` (T, K, 3) m in
    ``tendon_arm_base``, NaN where a marker was not seen.  ``segment`` is the
    optional (T,) integer id of the excitation-schedule segment (pose) each
    sample belongs to; ``skipped`` says what the reader left out and why.
    """

    time: np.ndarray
    tensions: np.ndarray
    marker_stations: np.ndarray
    markers: np.ndarray
    metadata: dict[str, str] = field(default_factory=dict)
    source: str = "<memory>"
    segment: np.ndarray | None = None
    skipped: SkipReport = field(default_factory=SkipReport)

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, dtype=float).reshape(-1)
        self.tensions = np.asarray(self.tensions, dtype=float)
        self.marker_stations = np.asarray(self.marker_stations, dtype=float).reshape(-1, 2)
        self.markers = np.asarray(self.markers, dtype=float)
        T, K = self.time.shape[0], self.marker_stations.shape[0]
        where = self.source
        if self.tensions.shape != (T, N_TENSIONS):
            raise RecordingError(f"{where}: tensions must be ({T}, {N_TENSIONS}), "
                                 f"got {self.tensions.shape}")
        if self.markers.shape != (T, K, 3):
            raise RecordingError(f"{where}: markers must be ({T}, {K}, 3), "
                                 f"got {self.markers.shape}")
        for sec, frac in self.marker_stations:
            if sec != int(sec) or sec < 1 or not 0.0 < frac <= 1.0:
                raise RecordingError(f"{where}: unknown marker station ({sec:g}, {frac:g}); "
                                     "need section >= 1 and fraction in (0, 1]")
        names = self.marker_names
        if len(set(names)) != len(names):
            raise RecordingError(f"{where}: duplicate marker stations {names}")
        if self.segment is not None:
            self.segment = np.asarray(self.segment).astype(int).reshape(-1)
            if self.segment.shape != (T,):
                raise RecordingError(f"{where}: segment must have {T} entries, "
                                     f"got {self.segment.shape}")
        self.metadata = {str(k): str(v) for k, v in dict(self.metadata).items()}

    @property
    def n_samples(self) -> int:
        return int(self.time.shape[0])

    @property
    def n_markers(self) -> int:
        return int(self.marker_stations.shape[0])

    @property
    def marker_names(self) -> list[str]:
        """``m_<section>_<percent>`` per marker (``m_3_100`` is the tip of a 3-section arm)."""
        return [f"m_{int(s)}_{station_percent(f)}" for s, f in self.marker_stations]

    def tip_index(self, n_sections: int = 3) -> int | None:
        """Index of the tip marker (station (n_sections, 1.0)), or None."""
        for k, (s, f) in enumerate(self.marker_stations):
            if int(s) == n_sections and abs(f - 1.0) < 1e-9:
                return k
        return None

    def pose_groups(self, n_blocks: int = 10) -> np.ndarray:
        """An integer group id per sample, for hold-out by groups of poses.

        The schedule's ``segment`` ids when the recording has them (repeated cycles
        of one pose share a group, so a held-out group is a pose never seen in
        training); otherwise ``n_blocks`` contiguous blocks in time (neighbouring
        samples are correlated through friction and motion, so they go together).
        """
        if self.segment is not None:
            _, ids = np.unique(self.segment, return_inverse=True)
            return ids.astype(int)
        T = self.n_samples
        n = max(1, min(int(n_blocks), T))
        return np.minimum((np.arange(T) * n) // max(T, 1), n - 1).astype(int)

    def select(self, mask: np.ndarray | Iterable[int]) -> Recording:
        """A recording with only the samples in ``mask`` (boolean (T,) or indices)."""
        idx = np.asarray(mask)
        if idx.dtype == bool:
            if idx.shape != (self.n_samples,):
                raise RecordingError(f"{self.source}: mask must have {self.n_samples} entries")
            idx = np.flatnonzero(idx)
        idx = idx.astype(int)
        return Recording(
            time=self.time[idx], tensions=self.tensions[idx],
            marker_stations=self.marker_stations.copy(), markers=self.markers[idx],
            metadata=dict(self.metadata), source=self.source,
            segment=None if self.segment is None else self.segment[idx],
            skipped=self.skipped,
        )

    def settled(self, settle: float) -> np.ndarray:
        """(T,) True for samples at least ``settle`` s after the start of their schedule
        segment (the ramp into a pose and the motion after it are left out).  Without
        segments every sample is kept."""
        if self.segment is None or settle <= 0:
            return np.ones(self.n_samples, dtype=bool)
        change = np.concatenate([[True], self.segment[1:] != self.segment[:-1]])
        start = np.maximum.accumulate(np.where(change, np.arange(self.n_samples), 0))
        return (self.time - self.time[start]) >= settle

    def visible(self) -> np.ndarray:
        """(T, K) True where the marker was seen (all three coordinates finite)."""
        return np.all(np.isfinite(self.markers), axis=2)


# --------------------------------------------------------------------------- CSV


def _parse_metadata_line(line: str) -> tuple[str, str] | None:
    body = line.lstrip("#").strip()
    if not body:
        return None
    key, sep, value = body.partition(":")
    if not sep:
        key, sep, value = body.partition("=")
    if not sep:
        return ("comment", body)
    return key.strip(), value.strip()


def _parse_header(path: Path, header: list[str], line_no: int
                  ) -> tuple[dict[str, int], list[tuple[int, int]], list[list[int]], int | None]:
    cols = [h.strip() for h in header]
    where = f"{path}: line {line_no} (header)"
    seen: dict[str, int] = {}
    for i, c in enumerate(cols):
        if c in seen:
            raise RecordingError(f"{where}: duplicate column {c!r}")
        seen[c] = i
    for required in ("time", *TENSION_COLUMNS):
        if required not in seen:
            raise RecordingError(f"{where}: missing column {required!r}")
    stations: list[tuple[int, int]] = []
    axes: dict[tuple[int, int], dict[str, int]] = {}
    for i, c in enumerate(cols):
        if c in ("time", "segment", *TENSION_COLUMNS):
            continue
        m = _MARKER_RE.match(c)
        if not m:
            if c.startswith("m_"):
                raise RecordingError(f"{where}: unknown marker column {c!r}; expected "
                                     "m_<section>_<percent>_x|_y|_z with percent in 1..100")
            raise RecordingError(f"{where}: unknown column {c!r} (allowed: time, "
                                 f"{', '.join(TENSION_COLUMNS)}, segment, m_<sec>_<pct>_x|y|z)")
        sec, pct = int(m.group(1)), int(m.group(2))
        if sec < 1 or not 1 <= pct <= 100:
            raise RecordingError(f"{where}: unknown station in column {c!r}: section must be "
                                 ">= 1 and percent in 1..100")
        key = (sec, pct)
        if key not in axes:
            axes[key] = {}
            stations.append(key)
        axes[key][m.group(3)] = i
    marker_idx = []
    for key in stations:
        missing = [a for a in "xyz" if a not in axes[key]]
        if missing:
            raise RecordingError(f"{where}: missing column m_{key[0]}_{key[1]}_{missing[0]}")
        marker_idx.append([axes[key][a] for a in "xyz"])
    return seen, stations, marker_idx, seen.get("segment")


def read_csv(path: str | os.PathLike[str]) -> Recording:
    """Read a recording CSV (schema in ``docs/recordings.md``)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    lines = text.splitlines()
    metadata: dict[str, str] = {}
    first = 0
    comments = []
    while first < len(lines) and (lines[first].startswith("#") or not lines[first].strip()):
        kv = _parse_metadata_line(lines[first])
        if kv:
            if kv[0] == "comment":
                comments.append(kv[1])
            else:
                metadata[kv[0]] = kv[1]
        first += 1
    if comments:
        metadata.setdefault("comment", " ".join(comments))
    if first >= len(lines):
        raise RecordingError(f"{p}: no header row (empty file or only comments)")
    rows = list(csv.reader(lines[first:]))
    header_line = first + 1
    cols, stations, marker_idx, seg_col = _parse_header(p, rows[0], header_line)
    n_cols = len(rows[0])
    t_idx = [cols[c] for c in TENSION_COLUMNS]
    times, tens, marks, segs = [], [], [], []
    skipped = SkipReport()
    for r, row in enumerate(rows[1:]):
        line_no = header_line + 1 + r
        where = f"{p}: line {line_no}"
        if not row or all(not c.strip() for c in row):
            skipped.add("blank line", where)
            continue
        if len(row) != n_cols:
            raise RecordingError(f"{where}: expected {n_cols} fields, got {len(row)}")
        try:
            values = [float(c) if c.strip() else math.nan for c in row]
        except ValueError:
            bad = next(c for c in row if not _is_float(c))
            col = rows[0][row.index(bad)].strip()
            raise RecordingError(f"{where}: column {col!r}: not a number: {bad!r}") from None
        t = values[cols["time"]]
        if not math.isfinite(t):
            raise RecordingError(f"{where}: column 'time': NaN or empty")
        if times and t <= times[-1]:
            raise RecordingError(f"{where}: time {t!r} is not after the previous row's "
                                 f"{times[-1]!r}; rows must be in increasing time order")
        tv = [values[i] for i in t_idx]
        for name, v in zip(TENSION_COLUMNS, tv, strict=True):
            if not math.isfinite(v):
                raise RecordingError(f"{where}: column {name!r}: NaN or empty tension")
            if v < 0:
                raise RecordingError(f"{where}: column {name!r}: negative tension {v!r} N "
                                     "(tensions are positive newtons)")
        mv = [[values[i] for i in idx] for idx in marker_idx]
        for (sec, pct), xyz in zip(stations, mv, strict=True):
            finite = [math.isfinite(v) for v in xyz]
            if any(finite) and not all(finite):
                raise RecordingError(f"{where}: marker m_{sec}_{pct}: only some of x, y, z "
                                     "are given (a marker not seen must be empty in all three)")
        if seg_col is not None:
            s = values[seg_col]
            if not math.isfinite(s) or s != int(s):
                raise RecordingError(f"{where}: column 'segment': expected an integer, "
                                     f"got {row[seg_col]!r}")
            segs.append(int(s))
        times.append(t)
        tens.append(tv)
        marks.append(mv)
    if not times:
        raise RecordingError(f"{p}: no data rows after the header")
    K = len(stations)
    return Recording(
        time=np.array(times),
        tensions=np.array(tens),
        marker_stations=np.array([(s, pct / 100.0) for s, pct in stations], dtype=float)
        .reshape(K, 2),
        markers=np.array(marks, dtype=float).reshape(len(times), K, 3),
        metadata=metadata, source=str(p),
        segment=np.array(segs) if seg_col is not None else None,
        skipped=skipped,
    )


def _is_float(s: str) -> bool:
    if not s.strip():
        return True  # empty means "not seen" / NaN
    try:
        float(s)
    except ValueError:
        return False
    return True


def _check_csv_stations(rec: Recording) -> None:
    for s, f in rec.marker_stations:
        if abs(station_percent(f) - f * 100.0) > 1e-6:
            raise RecordingError(f"{rec.source}: marker station ({int(s)}, {f!r}) is not a whole "
                                 "percentage of its section; the CSV schema names stations by "
                                 "integer percent")


def write_csv(rec: Recording, path: str | os.PathLike[str]) -> Path:
    """Write ``rec`` as CSV; values with 17 significant digits, so reading back is exact."""
    _check_csv_stations(rec)
    p = Path(path)
    header = ["time", *TENSION_COLUMNS]
    if rec.segment is not None:
        header.append("segment")
    for name in rec.marker_names:
        header.extend(f"{name}_{a}" for a in "xyz")
    with p.open("w", newline="") as fh:
        for k, v in rec.metadata.items():
            fh.write(f"# {k}: {' '.join(str(v).splitlines())}\n")
        w = csv.writer(fh)
        w.writerow(header)
        for i in range(rec.n_samples):
            row = [repr(float(rec.time[i]))] + [repr(float(v)) for v in rec.tensions[i]]
            if rec.segment is not None:
                row.append(str(int(rec.segment[i])))
            for xyz in rec.markers[i]:
                row.extend("" if not math.isfinite(v) else repr(float(v)) for v in xyz)
            w.writerow(row)
    return p


def metadata_from_mapping(data: Mapping[str, object]) -> dict[str, str]:
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}


# --------------------------------------------------------------------------- rosbag2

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


def _stamp(msg) -> int:
    """Header stamp in integer nanoseconds (exact; converted to seconds at the end)."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _nearest(sorted_times: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest entry of ``sorted_times`` to each ``t`` (ties → earlier) and |dt|."""
    j = np.searchsorted(sorted_times, t, side="left")
    lo = np.clip(j - 1, 0, len(sorted_times) - 1)
    hi = np.clip(j, 0, len(sorted_times) - 1)
    d_lo = np.abs(t - sorted_times[lo])
    d_hi = np.abs(sorted_times[hi] - t)
    pick = np.where(d_hi < d_lo, hi, lo)
    return pick, np.minimum(d_lo, d_hi)


@dataclass
class _BagSource:
    """Topics, metadata and a message iterator of a bag, from rosbags or salvaged."""

    topics: dict[str, str]
    metadata: dict[str, str]
    message_count: int
    messages: Callable[[set[str]], Iterator[tuple[str, str, int, bytes]]]
    close: Callable[[], None]
    salvage_note: str = ""


def _open_bag(p: Path) -> _BagSource:
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    try:
        reader = Reader(p)
        reader.open()
    except (ReaderError, FileNotFoundError, OSError) as exc:
        mcap = sorted(p.glob("*.mcap")) if p.is_dir() else [p] if p.suffix == ".mcap" else []
        if len(mcap) == 1:
            return _salvage_mcap(mcap[0], f"{exc}")
        raise RecordingError(f"{p}: not a readable rosbag2 bag: {exc}") from None
    custom = getattr(getattr(reader.storage, "metadata", None), "custom", None) or {}

    def messages(topics: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, log_ns, raw in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, int(log_ns), raw

    return _BagSource(topics={c.topic: c.msgtype for c in reader.connections},
                      metadata={str(k): str(v) for k, v in custom.items()},
                      message_count=reader.message_count, messages=messages,
                      close=reader.close)


def _salvage_mcap(path: Path, why: str) -> _BagSource:
    """Scan an MCAP file that was never closed (no summary, footer or metadata.yaml, e.g.
    the recorder was killed): every complete record up to the truncation is used.  Only
    uncompressed chunks (what the recorder writes) are supported."""
    data = path.read_bytes()
    if not data.startswith(b"\x89MCAP0\r\n"):
        raise RecordingError(f"{path}: not a readable rosbag2 bag ({why}) and not an MCAP file")

    def uint(size: int) -> Callable[[bytes, int], int]:
        return lambda b, o: int.from_bytes(b[o:o + size], "little")

    u16, u32, u64 = uint(2), uint(4), uint(8)

    def string(b: bytes, o: int) -> tuple[str, int]:
        n = u32(b, o)
        return b[o + 4:o + 4 + n].decode(), o + 4 + n

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    found: list[tuple[str, str, int, bytes]] = []
    truncated = compressed = 0

    def records(b: bytes, pos: int, top: bool) -> None:
        nonlocal truncated, compressed
        while pos + 9 <= len(b):
            op, length = b[pos], u64(b, pos + 1)
            body = b[pos + 9:pos + 9 + length]
            if len(body) < length:
                truncated += 1
                return
            pos += 9 + length
            if op == 0x03:
                schemas[u16(body, 0)] = string(body, 2)[0]
            elif op == 0x04:
                cid, sid = u16(body, 0), u16(body, 2)
                topic, _ = string(body, 4)
                channels[cid] = (topic, schemas.get(sid, ""))
            elif op == 0x05:
                cid = u16(body, 0)
                if cid in channels:
                    found.append((*channels[cid], u64(body, 6), bytes(body[22:])))
            elif op == 0x06 and top:
                comp, o = string(body, 28)
                if comp:
                    compressed += 1
                    continue
                size = u64(body, o)
                records(body[o + 8:o + 8 + size], 0, False)
            elif op == 0x02:  # footer: the file was closed after all
                return

    records(data, 8, True)
    topics = {t: m for t, m in channels.values()}
    note = (f"{path}: the bag was not closed ({why.strip()}); salvaged {len(found)} messages "
            "by scanning the MCAP file" + (f", {compressed} compressed chunks not read"
                                           if compressed else "")
            + ("; the last record was cut off" if truncated else ""))

    def messages(wanted: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
        return iter(sorted((m for m in found if m[0] in wanted), key=lambda m: m[2]))

    return _BagSource(topics=topics, metadata={}, message_count=len(found),
                      messages=messages, close=lambda: None, salvage_note=note)


def read_bag(path: str | os.PathLike[str], *, tolerance: float = DEFAULT_MATCH_TOLERANCE,
             marker_stations: np.ndarray | None = None, namespace: str = NAMESPACE,
             negative_tolerance: float = 0.5) -> Recording:
    """Read a rosbag2 bag (MCAP or sqlite3 directory, or a bare ``.mcap``/``.db3`` file).

    Time matching (header stamps): every measurement message (``measured_markers``, or
    ``measured_tip`` when the bag has no markers) becomes one sample, paired with the
    ``tendon_states`` message nearest in stamp, if within ``tolerance`` seconds; the tip
    topic is paired the same way with each marker sample.  Marker stations come from the
    ``marker_stations`` topic, else the bag's custom metadata, else ``marker_stations``.
    Measured tensions slightly below zero (load-cell noise on a slack tendon, down to
    ``-negative_tolerance`` N) are read as 0 N; lower ones skip the state message.  Both
    are counted in the skip report.
    """
    p = Path(path)
    ns = namespace.rstrip("/")
    topic_states, topic_markers = f"{ns}/tendon_states", f"{ns}/measured_markers"
    topic_tip, topic_stations = f"{ns}/measured_tip", f"{ns}/marker_stations"
    topic_segment = f"{ns}/schedule_segment"
    if not p.exists():
        raise RecordingError(f"{p}: no such bag")
    ts = typestore()
    skipped = SkipReport()
    states_t: list[int] = []
    states_v: list[np.ndarray] = []
    marker_msgs: list[tuple[int, list]] = []
    tip_msgs: list[tuple[int, np.ndarray]] = []
    stations_msgs: list[str] = []
    segment_msgs: list[tuple[int, int]] = []
    metadata: dict[str, str] = {}
    source = _open_bag(p)
    try:
        metadata = dict(source.metadata)
        if source.salvage_note:
            skipped.notes.append(source.salvage_note)
        if source.message_count == 0:
            raise RecordingError(f"{p}: empty bag (no messages)")
        wanted = {topic_states: MSG_JOINT_STATE, topic_markers: MSG_POSE_ARRAY,
                  topic_tip: MSG_POSE_STAMPED, topic_stations: MSG_STRING,
                  topic_segment: MSG_INT32}
        for topic, msgtype in source.topics.items():
            if topic in wanted and msgtype != wanted[topic]:
                raise RecordingError(f"{p}: topic {topic} has type {msgtype}, "
                                     f"expected {wanted[topic]}")
        found = set(source.topics) & set(wanted)
        if topic_states not in found or not ({topic_markers, topic_tip} & found):
            have = ", ".join(sorted(source.topics)) or "none"
            raise RecordingError(
                f"{p}: no matching topics: need {topic_states} and {topic_markers} or "
                f"{topic_tip}; the bag has: {have}")
        counter = Counter()
        for topic, msgtype, log_ns, raw in source.messages(found):
            counter[topic] += 1
            where = f"{p}: {topic} message {counter[topic]}"
            try:
                msg = ts.deserialize_cdr(raw, msgtype)
            except Exception as exc:  # rosbags raises many types for corrupt CDR
                skipped.add(f"undecodable {topic} message", f"{where}: {exc}")
                continue
            if topic == topic_stations:
                stations_msgs.append(msg.data)
                continue
            if topic == topic_segment:
                segment_msgs.append((int(log_ns), int(msg.data)))
                continue
            if msg.header.frame_id != FRAME_ID:
                skipped.add(f"{topic} frame_id is not {FRAME_ID}",
                            f"{where}: frame_id {msg.header.frame_id!r}")
                continue
            t = _stamp(msg)
            if topic == topic_states:
                v = _joint_state_tensions(msg, skipped, where, negative_tolerance)
                if v is not None:
                    states_t.append(t)
                    states_v.append(v)
            elif topic == topic_markers:
                pts = [[q.position.x, q.position.y, q.position.z] for q in msg.poses]
                marker_msgs.append((t, pts))
            else:
                q = msg.pose.position
                tip_msgs.append((t, np.array([q.x, q.y, q.z])))
    finally:
        source.close()
    # Marker stations.
    if stations_msgs:
        stations = parse_stations_json(stations_msgs[0], f"{p}: {topic_stations} message 1")
        for k, text in enumerate(stations_msgs[1:], start=2):
            other = parse_stations_json(text, f"{p}: {topic_stations} message {k}")
            if other.shape != stations.shape or not np.allclose(other, stations):
                raise RecordingError(f"{p}: {topic_stations} message {k}: the stations changed "
                                     "during the recording; split the bag")
    elif STATIONS_CUSTOM_DATA_KEY in metadata:
        stations = parse_stations_json(metadata[STATIONS_CUSTOM_DATA_KEY],
                                       f"{p}: metadata {STATIONS_CUSTOM_DATA_KEY}")
    elif marker_stations is not None:
        stations = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
    elif marker_msgs:
        raise RecordingError(f"{p}: {topic_markers} present but no marker stations: the bag "
                             f"has no {topic_stations} message and no {STATIONS_CUSTOM_DATA_KEY} "
                             "metadata; pass marker_stations")
    else:
        stations = np.zeros((0, 2))
    metadata.pop(STATIONS_CUSTOM_DATA_KEY, None)
    if not states_t:
        raise RecordingError(f"{p}: no usable {topic_states} messages "
                             f"({skipped.summary()})")
    st_t = np.array(states_t)
    order = np.argsort(st_t, kind="stable")
    st_t, st_v = st_t[order], np.array(states_v)[order]
    K = stations.shape[0]
    # Measurement samples: marker messages, else tip messages.
    tip_station = np.array([[3.0, 1.0]])
    tip_k = next((k for k, (s, f) in enumerate(stations) if int(s) == 3 and f == 1.0), None)
    if marker_msgs:
        good = []
        for m, (t, pts) in enumerate(marker_msgs, start=1):
            if len(pts) != K:
                skipped.add("measured_markers with the wrong number of poses",
                            f"{p}: {topic_markers} message {m}: {len(pts)} poses, {K} stations")
                continue
            good.append((t, pts))
        times = np.array([t for t, _ in good])
        markers = np.array([pts for _, pts in good], dtype=float).reshape(len(good), K, 3)
        if tip_msgs:
            if tip_k is None:
                stations = np.vstack([stations, tip_station])
                tip_k = K
                markers = np.concatenate([markers, np.full((len(good), 1, 3), np.nan)], axis=1)
                tt = np.array([t for t, _ in tip_msgs])
                tv = np.array([v for _, v in tip_msgs])
                o = np.argsort(tt, kind="stable")
                if len(times):
                    j, d = _nearest(tt[o], times)
                    ok = d <= round(tolerance * 1e9)
                    markers[ok, tip_k] = tv[o][j[ok]]
                    if (~ok).any():
                        skipped.add(f"marker samples without a measured_tip within "
                                    f"{tolerance} s (tip left NaN)", "", int((~ok).sum()))
            else:
                skipped.notes.append(f"{len(tip_msgs)} {topic_tip} messages not used: the tip "
                                     f"is a station of {topic_markers}")
    else:
        times = np.array([t for t, _ in tip_msgs])
        markers = np.array([v for _, v in tip_msgs], dtype=float).reshape(-1, 1, 3)
        stations = tip_station
    if len(times) == 0:
        raise RecordingError(f"{p}: no usable measurement messages ({skipped.summary()})")
    o = np.argsort(times, kind="stable")
    times, markers = times[o], markers[o]
    dup = np.concatenate([[False], np.diff(times) <= 0])
    if dup.any():
        skipped.add("measurement messages with a duplicate stamp", "", int(dup.sum()))
        times, markers = times[~dup], markers[~dup]
    tol_ns = round(tolerance * 1e9)
    j, d = _nearest(st_t, times)
    ok = d <= tol_ns
    if (~ok).any():
        first = int(times[~ok][0])
        skipped.add(f"measurements without tendon_states within {tolerance} s",
                    f"{p}: measurement stamped {first * 1e-9:.9f} s", int((~ok).sum()))
    if not ok.any():
        raise RecordingError(f"{p}: no measurement has a {topic_states} message within "
                             f"{tolerance} s ({skipped.summary()})")
    segment = None
    if segment_msgs:
        seg_t = np.array([t for t, _ in segment_msgs])
        seg_v = np.array([v for _, v in segment_msgs])
        k = np.searchsorted(seg_t, times[ok], side="right") - 1
        segment = np.where(k >= 0, seg_v[np.clip(k, 0, None)], -1)
    return Recording(time=times[ok] / 1e9, tensions=st_v[j[ok]], marker_stations=stations,
                     markers=markers[ok], metadata=metadata, source=str(p),
                     segment=segment, skipped=skipped)


def _joint_state_tensions(msg, skipped: SkipReport, where: str,
                          negative_tolerance: float) -> np.ndarray | None:
    names = list(msg.name)
    effort = np.asarray(msg.effort, dtype=float)
    if len(effort) != len(names):
        skipped.add("tendon_states with effort and name of different lengths",
                    f"{where}: {len(names)} names, {len(effort)} efforts")
        return None
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in JOINT_NAMES if n not in index]
    if missing:
        skipped.add("tendon_states missing joint names", f"{where}: no {missing[0]}")
        return None
    v = effort[[index[n] for n in JOINT_NAMES]]
    if not np.all(np.isfinite(v)):
        skipped.add("tendon_states with NaN/inf tension", where)
        return None
    if np.any(v < -negative_tolerance):
        skipped.add(f"tendon_states with a tension below -{negative_tolerance:g} N", where)
        return None
    if np.any(v < 0):
        # Load-cell noise around a slack tendon: read as 0 N, and counted.
        skipped.adjusted[f"tendon_states with a reading in [-{negative_tolerance:g}, 0) N, "
                         "read as 0 N"] += 1
        v = np.clip(v, 0.0, None)
    return v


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
