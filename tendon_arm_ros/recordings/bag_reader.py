"""Reading recordings from rosbag2 bags (MCAP or sqlite3) with ``rosbags``: time matching
of the measurement topics to the tensions (``docs/recordings.md``, "Time matching"), and
the salvage of a bag that was never closed (:mod:`.bag_salvage`)."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .bag_salvage import BagSource, salvage_mcap
from .bag_schema import (
    MSG_INT32,
    MSG_JOINT_STATE,
    MSG_POSE_ARRAY,
    MSG_POSE_STAMPED,
    MSG_STRING,
    NAMESPACE,
    STATIONS_CUSTOM_DATA_KEY,
    parse_stations_json,
    typestore,
)
from .recording import FRAME_ID, JOINT_NAMES, Recording, RecordingError, SkipReport

DEFAULT_MATCH_TOLERANCE = 0.05  # s; see docs/recordings.md, "Time matching"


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


def _open_bag(p: Path) -> BagSource:
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    try:
        reader = Reader(p)
        reader.open()
    except (ReaderError, FileNotFoundError, OSError) as exc:
        mcap = sorted(p.glob("*.mcap")) if p.is_dir() else [p] if p.suffix == ".mcap" else []
        if len(mcap) == 1:
            return salvage_mcap(mcap[0], f"{exc}")
        raise RecordingError(f"{p}: not a readable rosbag2 bag: {exc}") from None
    custom = getattr(getattr(reader.storage, "metadata", None), "custom", None) or {}
    mcap = sorted(p.glob("*.mcap")) if p.is_dir() else [p] if p.suffix == ".mcap" else []

    def messages(topics: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
        conns = [c for c in reader.connections if c.topic in topics]
        try:
            found = [(c.topic, c.msgtype, int(log_ns), raw)
                     for c, log_ns, raw in reader.messages(connections=conns)]
        except ReaderError as exc:
            # a closed bag whose index does not match its chunks (a write cut short):
            # every complete record is still in the file, in order
            if len(mcap) != 1:
                raise RecordingError(f"{p}: unreadable message data: {exc}") from None
            salvaged = salvage_mcap(mcap[0], f"its index does not match its data: {exc}")
            source.salvage_note = salvaged.salvage_note
            found = sorted(salvaged.messages(topics), key=lambda m: m[2])
        yield from found

    source = BagSource(topics={c.topic: c.msgtype for c in reader.connections},
                       metadata={str(k): str(v) for k, v in custom.items()},
                       message_count=reader.message_count, messages=messages,
                       close=reader.close)
    return source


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
        if source.salvage_note:  # set on opening, or while reading a broken index
            skipped.notes.append(source.salvage_note)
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
