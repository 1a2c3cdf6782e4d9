"""Third-party recordings (another lab's CSV) read through a small mapping file.

The next robot's data is a new mapping, not a new module.  A mapping is YAML
(``docs/real_data.md``)::

    source: "who recorded it, licence"   # optional, copied into the metadata
    delimiter: ","                         # optional
    time: {column: timestamp, unit: s}     # unit s | ms | us | ns
    group: {column: pattern_label, pattern: "^(.*?)(_hold)?$"}   # optional pose groups
    displacement:                          # and/or tension: (the same layout)
      unit: mm                             # m | mm | um   (tension: N | kN | mN)
      sign: 1                              # multiply by this so that + = pulled in
      columns: {tendon_1_1: servo_4_mm, tendon_1_2: servo_3_mm, ...}   # all nine
    markers:
      - station: [3, 1.0]                  # (section, fraction) of the backbone
        columns: [tip_x, tip_y, tip_z]
        unit: mm
    frame: mocap                           # the frame the markers are in

``group`` turns a label column into integer pose-group ids (``segment``): rows
whose label (its ``pattern``'s first group, if given) is the same belong to one
group, so a held-out group is a pattern never seen in training.  Every error
names the file, the line or key and the problem; rows with a missing value are
skipped and counted in the skip report.
"""

from __future__ import annotations

import csv
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..model.params import joint_names
from .recording import Recording, RecordingError, SkipReport

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6}
FORCE_UNITS = {"N": 1.0, "kN": 1e3, "mN": 1e-3}
_TOP = {"source", "delimiter", "time", "group", "displacement", "tension", "markers", "frame"}
JOINTS = tuple(joint_names(3))
_JOINT = re.compile(r"^tendon_([1-9][0-9]*)_[123]$")


class MappingError(ValueError):
    """A mapping file is unusable; the message names the file, the key and the problem."""


def _need(block: Any, key: str, where: str) -> Any:
    if not isinstance(block, Mapping) or key not in block:
        raise MappingError(f"{where}: missing key {key!r}")
    return block[key]


def _unit(block: Mapping[str, Any], table: dict[str, float], where: str,
          default: str) -> float:
    unit = str(block.get("unit", default))
    if unit not in table:
        raise MappingError(f"{where}.unit: unknown unit {unit!r} (known: {', '.join(table)})")
    return table[unit]


class ColumnMapping:
    """A parsed mapping file: which column is what, in which unit and sign."""

    def __init__(self, data: Any, source: str = "<mapping>") -> None:
        if not isinstance(data, Mapping):
            raise MappingError(f"{source}: top level must be a mapping")
        unknown = sorted(set(data) - _TOP)
        if unknown:
            raise MappingError(f"{source}: unknown key {unknown[0]!r} "
                               f"(allowed: {', '.join(sorted(_TOP))})")
        self.source = source
        self.data = dict(data)
        self.delimiter = str(data.get("delimiter", ","))
        tb = _need(data, "time", source)
        self.time_column = str(_need(tb, "column", f"{source}: time"))
        self.time_scale = _unit(tb, TIME_UNITS, f"{source}: time", "s")
        self.group_column = self.group_pattern = None
        if data.get("group") is not None:
            gb = data["group"]
            self.group_column = str(_need(gb, "column", f"{source}: group"))
            if gb.get("pattern"):
                try:
                    self.group_pattern = re.compile(str(gb["pattern"]))
                except re.error as exc:
                    raise MappingError(f"{source}: group.pattern: not a regular expression: "
                                       f"{exc}") from None
        self.inputs: dict[str, tuple[list[str], float]] = {}
        self.n_sections = 0  # from the joints the input blocks name
        for kind, table, default in (("displacement", LENGTH_UNITS, "m"),
                                     ("tension", FORCE_UNITS, "N")):
            block = data.get(kind)
            if block is None:
                continue
            where = f"{source}: {kind}"
            cols = _need(block, "columns", where)
            if not isinstance(cols, Mapping):
                raise MappingError(f"{where}.columns: must map joint names to columns")
            bad = sorted(str(c) for c in cols if not _JOINT.match(str(c)))
            if bad:
                raise MappingError(f"{where}.columns: unknown joint {bad[0]!r} "
                                   f"(joints: {', '.join(JOINTS)}, or tendon_1_1 ... "
                                   "tendon_N_3 for an arm of N sections)")
            # the arm's sections: as many as the highest one named (every tendon of
            # every section needed)
            n_sections = max(int(_JOINT.match(str(c)).group(1)) for c in cols)
            missing = [j for j in joint_names(n_sections) if j not in cols]
            if missing:
                raise MappingError(f"{where}.columns: no column for {missing[0]}")
            if self.n_sections and n_sections != self.n_sections:
                raise MappingError(f"{where}.columns: {n_sections} sections, but the other "
                                   f"input block names {self.n_sections}")
            self.n_sections = n_sections
            sign = block.get("sign", 1)
            if sign not in (1, -1):
                raise MappingError(f"{where}.sign: must be 1 or -1, got {sign!r}")
            self.inputs[kind] = ([str(cols[j]) for j in joint_names(n_sections)],
                                 float(sign) * _unit(block, table, where, default))
        if not self.inputs:
            raise MappingError(f"{source}: needs a 'displacement' or a 'tension' block")
        markers = _need(data, "markers", source)
        if not isinstance(markers, list) or not markers:
            raise MappingError(f"{source}: markers: must be a non-empty list")
        self.markers: list[tuple[tuple[int, float], list[str], float]] = []
        for k, mb in enumerate(markers):
            where = f"{source}: markers[{k}]"
            st = _need(mb, "station", where)
            try:
                sec, frac = int(st[0]), float(st[1])
            except (TypeError, ValueError, IndexError):
                raise MappingError(f"{where}.station: expected [section, fraction], "
                                   f"got {st!r}") from None
            if sec < 1 or not 0.0 < frac <= 1.0:
                raise MappingError(f"{where}.station: need section >= 1 and fraction in "
                                   f"(0, 1], got {st!r}")
            cols = _need(mb, "columns", where)
            if not isinstance(cols, list) or len(cols) != 3:
                raise MappingError(f"{where}.columns: expected [x, y, z] column names")
            self.markers.append(((sec, frac), [str(c) for c in cols],
                                 _unit(mb, LENGTH_UNITS, where, "m")))
        self.frame = str(data.get("frame", "tendon_arm_base"))

    def columns(self) -> list[str]:
        out = [self.time_column]
        if self.group_column:
            out.append(self.group_column)
        for cols, _ in self.inputs.values():
            out.extend(cols)
        for _, cols, _ in self.markers:
            out.extend(cols)
        return out


def load_mapping(path: str | os.PathLike[str]) -> ColumnMapping:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise MappingError(f"{p}: cannot read mapping: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise MappingError(f"{p}: broken YAML: {exc}") from exc
    return ColumnMapping(data, str(p))


def read_third_party(path: str | os.PathLike[str], mapping: ColumnMapping | str | os.PathLike
                     ) -> Recording:
    """Read another lab's CSV into a :class:`Recording` (SI, the project's tendon order).

    Tensions that the file does not have are NaN (not measured); the recording then
    carries ``displacements``.  Rows are kept in file order; time must increase."""
    m = mapping if isinstance(mapping, ColumnMapping) else load_mapping(mapping)
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    rows = list(csv.reader(text.splitlines(), delimiter=m.delimiter))
    if not rows:
        raise RecordingError(f"{p}: empty file")
    header = [h.strip() for h in rows[0]]
    index = {h: i for i, h in enumerate(header)}
    for col in m.columns():
        if col not in index:
            raise RecordingError(f"{p}: line 1 (header): no column {col!r} "
                                 f"(the mapping {m.source} names it)")
    skipped = SkipReport()
    times, groups = [], []
    inputs: dict[str, list[list[float]]] = {k: [] for k in m.inputs}
    marks: list[list[list[float]]] = []
    labels: dict[str, int] = {}
    for r, row in enumerate(rows[1:]):
        where = f"{p}: line {r + 2}"
        if not row or all(not c.strip() for c in row):
            skipped.add("blank line", where)
            continue
        if len(row) != len(header):
            raise RecordingError(f"{where}: expected {len(header)} fields, got {len(row)}")

        def num(col: str, where: str = where, row: list[str] = row) -> float:
            cell = row[index[col]].strip()
            if not cell:
                return math.nan
            try:
                return float(cell)
            except ValueError:
                raise RecordingError(f"{where}: column {col!r}: not a number: {cell!r}") from None

        t = num(m.time_column) * m.time_scale
        values = {k: [num(c) * scale for c in cols] for k, (cols, scale) in m.inputs.items()}
        if not math.isfinite(t) or any(not math.isfinite(v) for vs in values.values()
                                       for v in vs):
            skipped.add("missing time or actuation value", where)
            continue
        if times and t <= times[-1]:
            raise RecordingError(f"{where}: time {t!r} s is not after the previous row's "
                                 f"{times[-1]!r} s; rows must be in increasing time order")
        mv = []
        for _, cols, scale in m.markers:
            xyz = [num(c) * scale for c in cols]
            if not all(math.isfinite(v) for v in xyz):
                xyz = [math.nan] * 3  # not seen
            mv.append(xyz)
        if m.group_column:
            label = row[index[m.group_column]].strip()
            if m.group_pattern is not None:
                hit = m.group_pattern.match(label)
                if hit and hit.groups() and hit.group(1) is not None:
                    label = hit.group(1)
            groups.append(labels.setdefault(label, len(labels)))
        times.append(t)
        for k in m.inputs:
            inputs[k].append(values[k])
        marks.append(mv)
    if not times:
        raise RecordingError(f"{p}: no usable data rows")
    T, K = len(times), len(m.markers)
    tensions = np.array(inputs["tension"]) if "tension" in inputs \
        else np.full((T, 3 * m.n_sections), np.nan)
    if "tension" in inputs and np.any(tensions < 0):
        row = int(np.argwhere(tensions < 0)[0][0])
        raise RecordingError(f"{p}: sample {row}: negative tension after the mapping's sign "
                             "and unit (tensions are positive newtons)")
    metadata = {"converted_from": p.name, "mapping": Path(m.source).name, "frame": m.frame}
    if m.data.get("source"):
        metadata["source"] = str(m.data["source"])
    if "tension" not in inputs:
        metadata["tensions"] = "not measured"
    if labels:
        metadata["groups"] = " ".join(f"{v}={k}" for k, v in labels.items())
    return Recording(
        time=np.array(times), tensions=tensions,
        marker_stations=np.array([st for st, _, _ in m.markers], dtype=float).reshape(K, 2),
        markers=np.array(marks, dtype=float).reshape(T, K, 3), metadata=metadata,
        source=str(p), segment=np.array(groups) if groups else None, skipped=skipped,
        displacements=np.array(inputs["displacement"]) if "displacement" in inputs else None)
