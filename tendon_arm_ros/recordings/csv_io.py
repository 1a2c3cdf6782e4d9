"""Recordings as CSV (schema in ``docs/recordings.md``): a header row ``time, t_1_1 …
t_3_3, m_<section>_<percent>_x|_y|_z …``, optional leading ``# key: value`` metadata lines
and an optional ``segment`` column."""

from __future__ import annotations

import csv
import math
import os
import re
from pathlib import Path

import numpy as np

from .recording import (
    DISPLACEMENT_COLUMNS,
    NEGATIVE_READING_LIMIT,
    TENSION_COLUMNS,
    Recording,
    RecordingError,
    SkipReport,
    station_percent,
)

_MARKER_RE = re.compile(r"^m_(\d+)_(\d+)_([xyz])$")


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
    has_q = [c for c in DISPLACEMENT_COLUMNS if c in seen]
    if has_q and len(has_q) != len(DISPLACEMENT_COLUMNS):
        missing = next(c for c in DISPLACEMENT_COLUMNS if c not in seen)
        raise RecordingError(f"{where}: missing column {missing!r} (displacement columns come "
                             "as all nine or none)")
    has_t = [c for c in TENSION_COLUMNS if c in seen]
    # a displacement-driven recording may leave the tensions out (no load cells)
    needed = ("time",) if has_q and not has_t else ("time", *TENSION_COLUMNS)
    for required in needed:
        if required not in seen:
            raise RecordingError(f"{where}: missing column {required!r}")
    stations: list[tuple[int, int]] = []
    axes: dict[tuple[int, int], dict[str, int]] = {}
    for i, c in enumerate(cols):
        if c in ("time", "segment", *TENSION_COLUMNS, *DISPLACEMENT_COLUMNS):
            continue
        m = _MARKER_RE.match(c)
        if not m:
            if c.startswith("m_"):
                raise RecordingError(f"{where}: unknown marker column {c!r}; expected "
                                     "m_<section>_<percent>_x|_y|_z with percent in 1..100")
            raise RecordingError(f"{where}: unknown column {c!r} (allowed: time, "
                                 f"{', '.join(TENSION_COLUMNS)}, q_1_1 … q_3_3, segment, "
                                 "m_<sec>_<pct>_x|y|z)")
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
    t_idx = [cols[c] for c in TENSION_COLUMNS] if TENSION_COLUMNS[0] in cols else None
    q_idx = [cols[c] for c in DISPLACEMENT_COLUMNS] if DISPLACEMENT_COLUMNS[0] in cols else None
    times, tens, marks, segs, disps = [], [], [], [], []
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
        tv = [values[i] for i in t_idx] if t_idx else [math.nan] * len(TENSION_COLUMNS)
        if q_idx:
            qv = [values[i] for i in q_idx]
            for name, v in zip(DISPLACEMENT_COLUMNS, qv, strict=True):
                if not math.isfinite(v):
                    raise RecordingError(f"{where}: column {name!r}: NaN or empty displacement")
            disps.append(qv)
        measured = zip(TENSION_COLUMNS, tv, strict=True) if t_idx else ()
        for name, v in measured:
            if not math.isfinite(v):
                raise RecordingError(f"{where}: column {name!r}: NaN or empty tension")
            if v < -NEGATIVE_READING_LIMIT:
                raise RecordingError(f"{where}: column {name!r}: tension {v!r} N is more than "
                                     f"{NEGATIVE_READING_LIMIT:g} N below zero: not a load-cell "
                                     "offset (tensions are positive newtons)")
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
        displacements=np.array(disps) if q_idx else None,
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
    measured = bool(np.all(np.isfinite(rec.tensions)))
    if not measured and rec.displacements is None:
        raise RecordingError(f"{rec.source}: tensions are not finite and there are no "
                             "displacements: nothing drives this recording")
    with_q = rec.displacements is not None
    header = ["time", *(TENSION_COLUMNS if measured else ()),
              *(DISPLACEMENT_COLUMNS if with_q else ())]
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
            row = [repr(float(rec.time[i]))]
            if measured:
                row.extend(repr(float(v)) for v in rec.tensions[i])
            if with_q:
                row.extend(repr(float(v)) for v in rec.displacements[i])
            if rec.segment is not None:
                row.append(str(int(rec.segment[i])))
            for xyz in rec.markers[i]:
                row.extend("" if not math.isfinite(v) else repr(float(v)) for v in xyz)
            w.writerow(row)
    return p
