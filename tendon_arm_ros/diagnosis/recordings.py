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
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..model.params import joint_names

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
        if not self.total:
            return "no samples skipped"
        parts = []
        for reason, n in self.counts.most_common():
            ex = self.examples.get(reason)
            parts.append(f"{n} {reason}" + (f" (first: {ex})" if ex else ""))
        return f"{self.total} skipped: " + "; ".join(parts)

    def to_dict(self) -> dict[str, object]:
        return {"total": self.total, "reasons": dict(self.counts), "first": dict(self.examples)}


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
